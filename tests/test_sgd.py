"""Reference optimiser (Adam on chamfer + ARAP): analytic gradient, published defaults, it converges."""

import numpy as np
import pytest

from test_solver import CENTRE, K, bumpy_blob, render_depth, source_case
from transfer4d.errors import InputError
from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.track.deformation_graph import deform_points
from transfer4d.track.sgd import SGDRegistration, SGDSettings
from transfer4d.track.target import TargetFrame


@pytest.fixture(scope="module")
def case():
    return source_case(sigma=0.08)


def test_published_defaults():
    s = SGDSettings()
    assert (s.iterations, s.points, s.learning_rate, s.decay) == (100, 5000, 6e-2, 0.999)
    assert (s.lambda_data, s.lambda_arap) == (1000.0, 10.0)


def test_gradient_matches_finite_differences(case):
    V0, F, mesh, graph = case
    depth, mask = render_depth(V0 + CENTRE + np.array([0.01, 0.0, 0.0]), F)
    target = TargetFrame.from_depth(depth, mask, K)
    reg = SGDRegistration(mesh.vertices, mesh.normals, graph)
    N = graph.num_nodes
    rng = np.random.default_rng(1)
    R = axis_angle_to_matrix(rng.normal(scale=0.02, size=(N, 3)))
    T = rng.normal(scale=0.005, size=(N, 3))
    vid = rng.choice(len(mesh.vertices), 800, replace=False)
    tid = rng.choice(target.num_points, 800, replace=False)
    _, g_theta, g_t = reg._energy_and_gradient(target, R, T, vid, tid)
    eps = 1e-7
    for j in rng.choice(N, 4, replace=False):
        for d in range(3):
            dT = np.zeros((N, 3))
            dT[j, d] = eps
            e_p, _, _ = reg._energy_and_gradient(target, R, T + dT, vid, tid)
            e_m, _, _ = reg._energy_and_gradient(target, R, T - dT, vid, tid)
            assert (e_p - e_m) / (2 * eps) == pytest.approx(g_t[j, d], rel=1e-3, abs=1e-6)
            aa = np.zeros((N, 3))
            aa[j, d] = eps
            e_p, _, _ = reg._energy_and_gradient(target, axis_angle_to_matrix(aa) @ R, T, vid, tid)
            e_m, _, _ = reg._energy_and_gradient(target, axis_angle_to_matrix(-aa) @ R, T, vid, tid)
            assert (e_p - e_m) / (2 * eps) == pytest.approx(g_theta[j, d], rel=1e-3, abs=1e-6)


def test_sgd_reduces_error_on_a_small_translation(case):
    V0, F, mesh, graph = case
    tg = np.array([0.02, -0.01, 0.01])
    depth, mask = render_depth(V0 + CENTRE + tg, F)
    target = TargetFrame.from_depth(depth, mask, K)
    reg = SGDRegistration(mesh.vertices, mesh.normals, graph, SGDSettings(points=2000))
    N = graph.num_nodes
    R, T, info = reg.register(target, np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3)))
    moved = deform_points(mesh.vertices, graph.vertex_nodes, graph.vertex_weights, graph.node_positions, R, T)
    err = np.linalg.norm(moved - (mesh.vertices + tg), axis=1)
    assert err.mean() < 0.5 * np.linalg.norm(tg)
    assert info.iterations == 100 and info.energy.shape == (100,)
    assert np.mean(info.energy[-10:]) < 0.5 * info.energy[0]


def test_settings_validation():
    with pytest.raises(InputError):
        SGDSettings(iterations=0)
    with pytest.raises(InputError):
        SGDSettings(learning_rate=0.0)


def test_blob_builder_is_closed():
    V, F = bumpy_blob(subdivisions=2)
    assert V.shape[1] == 3 and F.max() < len(V)
