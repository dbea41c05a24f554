"""Gauss–Newton tracker: a known rigid motion and a known smooth bend are recovered (noise off).

Case builders (also used by test_track, test_sgd and benchmarks/bench_track.py): a bumpy ellipsoid rendered
with the project rasteriser, so source mesh and target frame come from real depth images.
"""

from dataclasses import replace

import numpy as np
import pytest
import trimesh

from transfer4d.errors import InputError
from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.render.rasterize import rasterize
from transfer4d.track.deformation_graph import build_deformation_graph, deform_points
from transfer4d.track.depth_mesh import build_depth_mesh
from transfer4d.track.solver import GNSettings, GraphRegistration
from transfer4d.track.target import TargetFrame

H, W = 240, 320
K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
CENTRE = np.array([0.0, 0.0, 2.0])


def bumpy_blob(subdivisions=5, size=(0.45, 0.25, 0.2)):
    """A closed bumpy ellipsoid centred at the origin: (V, 3) vertices, (F, 3) faces (metres)."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    V = m.vertices.copy()
    r = 1 + 0.15 * np.sin(9 * V[:, 0] + 1) * np.sin(7 * V[:, 1]) + 0.1 * np.cos(4 * V[:, 2])
    return V * r[:, None] * np.asarray(size), np.asarray(m.faces)


def bend(points, angle, axis=1):
    """Smooth bend: points with x > 0.1 m rotate by ``angle`` about ``axis`` through the origin, blending
    linearly over −0.1 < x < 0.1."""
    s = np.clip((points[:, 0] + 0.1) / 0.2, 0, 1)
    aa = np.zeros((len(points), 3))
    aa[:, axis] = angle * s
    return np.einsum("nab,nb->na", axis_angle_to_matrix(aa), points)


def render_depth(V, F, K=K, size=(H, W)):
    r = rasterize(V, F, K, size[0], size[1])
    return r.depth_m, r.face_id >= 0


def source_case(sigma=0.05):
    """Source mesh + graph of the blob at CENTRE."""
    V0, F = bumpy_blob()
    depth, mask = render_depth(V0 + CENTRE, F)
    mesh = build_depth_mesh(depth, mask, K)
    return V0, F, mesh, build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=sigma)


def _register(mesh, graph, target, **kw):
    reg = GraphRegistration(mesh.vertices, mesh.normals, graph, GNSettings(**kw))
    N = graph.num_nodes
    R, T, info = reg.register(target, np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3)))
    moved = deform_points(mesh.vertices, graph.vertex_nodes, graph.vertex_weights, graph.node_positions, R, T)
    return R, T, info, moved


@pytest.fixture(scope="module")
def case():
    return source_case()


def test_known_rigid_motion_recovered(case):
    V0, F, mesh, graph = case
    Rg = axis_angle_to_matrix(np.array([0.03, 0.06, -0.05]))
    tg = np.array([0.015, -0.01, 0.02])
    depth, mask = render_depth(V0 @ Rg.T + CENTRE + tg, F)
    target = TargetFrame.from_depth(depth, mask, K)
    R, T, info, moved = _register(mesh, graph, target, iterations=15, rigid_iterations=5)
    truth = (mesh.vertices - CENTRE) @ Rg.T + CENTRE + tg
    err = np.linalg.norm(moved - truth, axis=1)
    motion = np.linalg.norm(truth - mesh.vertices, axis=1)
    # pixel pitch here is ~6.7 mm: sub-pixel accuracy, > 20× smaller than the motion
    assert err.mean() < 1.5e-3 and np.percentile(err, 95) < 3e-3, (err.mean(), motion.mean())
    assert motion.mean() > 20 * err.mean()
    # node rotations are the rigid rotation (to ~1°) and stay orthonormal
    ang = np.arccos(np.clip((np.einsum("nij,ij->n", R, Rg) - 1) / 2, -1, 1))
    assert np.median(ang) < np.deg2rad(1.0)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.tile(np.eye(3), (len(R), 1, 1)), atol=1e-10)


def test_known_smooth_bend_recovered(case):
    V0, F, mesh, graph = case
    alpha = 0.1  # the right half turns 5.7° towards the camera: up to 5 cm of motion
    depth, mask = render_depth(bend(V0, alpha) + CENTRE, F)
    target = TargetFrame.from_depth(depth, mask, K)
    _, _, info, moved = _register(mesh, graph, target, iterations=10)
    truth = bend(mesh.vertices - CENTRE, alpha) + CENTRE
    err = np.linalg.norm(moved - truth, axis=1)
    motion = np.linalg.norm(truth - mesh.vertices, axis=1)
    assert err.mean() < 3e-3 and motion.mean() > 4 * err.mean(), (err.mean(), motion.mean())
    moving = motion > 0.03
    assert np.mean(err[moving]) < 0.2 * np.mean(motion[moving])
    # a rigid-only fit cannot do this well: the graph really bends
    _, _, _, rigid = _register(mesh, graph, target, iterations=1, rigid_iterations=15, lambda_arap=1e6)
    assert np.linalg.norm(rigid - truth, axis=1).mean() > 1.5 * err.mean()


def test_frame_registered_to_itself_gives_identity(case):
    V0, F, mesh, graph = case
    depth, mask = render_depth(V0 + CENTRE, F)
    target = TargetFrame.from_depth(depth, mask, K)
    R, T, info, moved = _register(mesh, graph, target, iterations=3, points=4000, linear_solver="cholesky")
    assert np.abs(T).max() < 1e-3
    assert np.abs(R - np.eye(3)).max() < 1e-2
    assert np.abs(moved - mesh.vertices).max() < 1e-3
    assert info.inliers > 0 and info.rmse_m < 1e-3


def test_cg_and_cholesky_agree(case):
    V0, F, mesh, graph = case
    depth, mask = render_depth(bend(V0, 0.05) + CENTRE, F)
    target = TargetFrame.from_depth(depth, mask, K)
    reg = GraphRegistration(mesh.vertices, mesh.normals, graph, GNSettings(points=4000, cg_iterations=400))
    N = graph.num_nodes
    R0, T0 = np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3))
    corr = reg._correspondences(target, R0, T0)
    blocks, rhs, _, _ = reg._assemble(*corr, R0, T0)
    x_cg = reg._solve(blocks, rhs, 1e-4)
    reg_ch = GraphRegistration(mesh.vertices, mesh.normals, graph, GNSettings(linear_solver="cholesky"))
    x_ch = reg_ch._solve(blocks, rhs, 1e-4)
    np.testing.assert_allclose(x_cg, x_ch, atol=1e-6 * max(1.0, np.abs(x_ch).max()))
    # the assembled matrix is symmetric
    from scipy.sparse import csr_matrix

    data = blocks.reshape(-1)[reg.pattern.csr_perm]
    A = csr_matrix((data, reg.pattern.csr_indices, reg.pattern.csr_indptr), shape=(6 * N, 6 * N))
    assert abs(A - A.T).max() < 1e-12 * abs(A).max()


def _residuals(reg, corr, R, T):
    """Stacked weighted residuals r (energy = r·r away from the Huber kink), from the model alone."""
    vid, p, n, cw, pw = corr
    v = deform_points(reg.V[vid], reg.nodes[vid], reg.weights[vid], reg.G, R, T)
    e = v - p
    plane = np.sqrt(cw) * np.einsum("ij,ij->i", e, n)
    point = np.sqrt(cw * pw)[:, None] * e
    i, j = reg.directed_edges.T
    G = reg.G
    arap = np.einsum("nab,nb->na", R[i], G[j] - G[i]) + G[i] + T[i] - G[j] - T[j]
    arap *= np.sqrt(reg._arap_weight() * reg.directed_edge_weights)[:, None]
    return np.concatenate([plane, point.ravel(), arap.ravel()])


def test_assembled_normal_equations_match_a_numerical_jacobian(case):
    """The data kernel's closed-form 6×6 blocks (written one-sided, then symmetrised) equal JᵀJ and −Jᵀr of a
    finite-difference Jacobian of the residuals in the solver's own tangent parametrisation (ARAP edges weighted
    unequally, as bridges are)."""
    V0, F, mesh, graph = case
    depth, mask = render_depth(bend(V0, 0.08) + CENTRE, F)
    target = TargetFrame.from_depth(depth, mask, K)
    rng = np.random.default_rng(3)
    graph = replace(graph, edge_weights=rng.uniform(0.05, 1.0, graph.node_edges.shape[0]))
    reg = GraphRegistration(mesh.vertices, mesh.normals, graph, GNSettings(points=300, huber_m=10.0))
    N = graph.num_nodes
    R = axis_angle_to_matrix(rng.normal(scale=0.05, size=(N, 3)))
    T = rng.normal(scale=0.005, size=(N, 3))
    corr = reg._correspondences(target, R, T)
    assert corr[0].size > 100 and np.any(corr[4] > 0)
    blocks, rhs, energy, _ = reg._assemble(*corr, R, T)
    from scipy.sparse import bsr_matrix

    H = bsr_matrix((blocks, reg.pattern.bsr_indices, reg.pattern.bsr_indptr), shape=(6 * N, 6 * N)).toarray()
    r0 = _residuals(reg, corr, R, T)
    assert energy == pytest.approx(r0 @ r0, rel=1e-9)
    h = 1e-6
    J = np.empty((r0.size, 6 * N))
    for col in range(6 * N):
        delta = np.zeros((N, 6))
        delta.flat[col] = h
        R1 = axis_angle_to_matrix(delta[:, :3]) @ R
        J[:, col] = (_residuals(reg, corr, R1, T + delta[:, 3:]) - r0) / h
    JtJ = J.T @ J
    np.testing.assert_allclose(H, JtJ, atol=1e-5 * np.abs(JtJ).max())
    np.testing.assert_allclose(rhs.ravel(), -J.T @ r0, atol=1e-5 * np.abs(J.T @ r0).max())


def test_projective_association_works(case):
    V0, F, mesh, graph = case
    tg = np.array([0.01, 0.0, 0.01])
    depth, mask = render_depth(V0 + CENTRE + tg, F)
    target = TargetFrame.from_depth(depth, mask, K)
    _, _, _, moved = _register(mesh, graph, target, iterations=10, association="projective")
    err = np.linalg.norm(moved - (mesh.vertices + tg), axis=1)
    assert err.mean() < 3e-3


def test_a_piece_of_the_mesh_with_no_data_moves_with_the_body_it_is_bridged_to():
    # a ball beside the body, cut from it by a depth step; the next frame moves the body 3.7 cm and does not see
    # the ball (as a real trunk tip seen end-on gives almost no data). Without a bridge nothing holds the ball.
    body_V, body_F = bumpy_blob(size=(0.3, 0.2, 0.2))
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.06)
    V = np.concatenate([body_V, ball.vertices + [body_V[:, 0].max() + 0.14, 0.0, 0.0]])
    F = np.concatenate([body_F, ball.faces + len(body_V)])
    depth, mask = render_depth(V + CENTRE, F)
    mesh = build_depth_mesh(depth, mask, K, min_component_fraction=0.0)
    shift = np.array([0.03, -0.02, 0.01])
    target = TargetFrame.from_depth(*render_depth(body_V + CENTRE + shift, body_F), K)
    in_ball = mesh.vertices[:, 0] > CENTRE[0] + body_V[:, 0].max() + 0.03
    assert in_ball.sum() > 100
    error = {}
    for links in (0, 3):
        graph = build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=0.05, bridge_links=links)
        _, _, _, moved = _register(mesh, graph, target, iterations=15, rigid_iterations=0)
        error[links] = np.linalg.norm(moved - (mesh.vertices + shift), axis=1)
        assert error[links][~in_ball].mean() < 2e-3  # the body is fitted either way
    assert error[0][in_ball].mean() > 0.03  # alone, the ball stays where it was
    assert error[3][in_ball].mean() < 0.005  # bridged, it goes with the body


def test_settings_validation():
    with pytest.raises(InputError):
        GNSettings(association="magic")
    with pytest.raises(InputError):
        GNSettings(linear_solver="lu")
    with pytest.raises(InputError):
        GNSettings(iterations=0)
