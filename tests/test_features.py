"""Shape correspondences (track/features.py): FPFH, mutual matching, the spectral consistency filter and the
"features" strategy of the frame fit, on the hand-made scene of shape_fixtures.py with known motion: a rigid 30°
turn and a 10 cm limb swing that nearest-point association from the previous pose gets wrong."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from shape_fixtures import K, body_and_limb, render_depth
from transfer4d.track.deformation_graph import build_deformation_graph
from transfer4d.track.depth_mesh import build_depth_mesh
from transfer4d.track.features import (
    FeatureSettings,
    describe,
    feature_matches,
    fpfh,
    rigid_start,
    smoothed_normals,
    spectral_inliers,
    voxel_sample,
)
from transfer4d.track.flow import Matches
from transfer4d.track.frame_fit import FrameFitter
from transfer4d.track.settings import TrackSettings
from transfer4d.track.solver import GNSettings, GraphRegistration
from transfer4d.track.target import TargetFrame

SWING = np.array([0.10, 0.0, 0.0])
CENTRE = np.array([0.0, 0.0, 1.5])
TURN = trimesh.transformations.rotation_matrix(np.radians(30.0), [0, 1, 0], point=CENTRE)
FEATURES = FeatureSettings(voxel_m=0.015)  # the scene is 0.7 m across: a finer grid than a body's default


@pytest.fixture(scope="module")
def source():
    """The source frame's depth mesh and its graph."""
    depth, mask = render_depth(body_and_limb(np.zeros(3)))
    mesh = build_depth_mesh(depth, mask, K, max_edge_m=0.05)
    return mesh, build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=0.05)


def _target(scene: trimesh.Trimesh) -> TargetFrame:
    depth, mask = render_depth(scene)
    return TargetFrame.from_depth(depth, mask, K)


@pytest.fixture(scope="module")
def turned():
    scene = body_and_limb(np.zeros(3))
    scene.apply_transform(TURN)
    return _target(scene)


@pytest.fixture(scope="module")
def swung():
    return _target(body_and_limb(SWING))


def _turn(points: np.ndarray) -> np.ndarray:
    return points @ TURN[:3, :3].T + TURN[:3, 3]


def _swing(points: np.ndarray) -> np.ndarray:
    return points + np.where(points[:, 2:3] < 1.4, SWING, 0.0)  # the limb is in front (z < 1.4 m)


def test_voxel_sample_keeps_one_point_per_occupied_voxel():
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 0.1, (2000, 3))
    ids = voxel_sample(points, 0.025)
    keys = np.floor(points / 0.025).astype(int)
    assert len(ids) == len(np.unique(keys, axis=0)) == len(np.unique(keys[ids], axis=0))


@settings(max_examples=10, deadline=None)
@given(
    angles=st.lists(st.floats(-np.pi, np.pi), min_size=3, max_size=3),
    shift=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
)
def test_fpfh_is_unchanged_by_a_rigid_motion(source, angles, shift):
    mesh, _ = source
    ids = voxel_sample(mesh.vertices, 0.02)
    P, N = mesh.vertices[ids], mesh.normals[ids]
    R = Rotation.from_euler("xyz", angles).as_matrix()
    before = fpfh(P, N, 0.1)
    after = fpfh(P @ R.T + np.asarray(shift), N @ R.T, 0.1)
    assert before.shape == (len(ids), 33)
    np.testing.assert_allclose(before.reshape(-1, 3, 11).sum(axis=2)[before.any(axis=1)], 200.0)
    np.testing.assert_allclose(after, before, atol=1e-6)


def test_smoothed_normals_average_out_noise_and_keep_the_orientation():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.2, 0.2, (3000, 2))
    points = np.c_[xy, np.full(len(xy), 1.0)]
    noisy = np.c_[rng.normal(0, 0.3, (len(xy), 2)), -np.ones(len(xy))]
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    smooth = smoothed_normals(points, noisy, 0.03)
    assert np.median(smooth[:, 2]) < -0.999 < np.median(noisy[:, 2]) + 0.9  # towards the camera, as given


def test_feature_matches_follow_a_30_degree_turn_that_nearest_points_miss(source, turned):
    mesh, _ = source
    vid, points = feature_matches(
        describe(mesh.vertices, mesh.normals, FEATURES), describe(turned.points, turned.normals, FEATURES), FEATURES
    )
    truth = _turn(mesh.vertices[vid])
    error = np.linalg.norm(points - truth, axis=1)
    _, nearest = turned.tree.query(mesh.vertices[vid])
    nearest_error = np.linalg.norm(turned.points[nearest] - truth, axis=1)
    assert vid.size >= 40
    assert np.mean(error < 2 * FEATURES.voxel_m) > 0.8, np.median(error)  # 83% measured
    assert np.median(nearest_error) > 2 * np.median(error), (np.median(nearest_error), np.median(error))


def test_too_few_consistent_matches_give_none(source, turned):
    """A cluster of a dozen consistent matches can be chance on a smooth body (a synthetic turn's fits from 12–14
    were kept and turned the body onto its unseen side), so the frame gets none below ``min_matches``."""
    assert FeatureSettings().min_matches >= 30
    mesh, _ = source
    model, frame = describe(mesh.vertices, mesh.normals, FEATURES), describe(turned.points, turned.normals, FEATURES)
    found, _ = feature_matches(model, frame, FEATURES)
    fewer, points = feature_matches(model, frame, replace(FEATURES, min_matches=found.size + 1))
    assert found.size >= FEATURES.min_matches and fewer.size == 0 and points.shape == (0, 3)


def test_feature_matches_follow_a_limb_swing_that_nearest_points_miss(source, swung):
    mesh, _ = source
    vid, points = feature_matches(
        describe(mesh.vertices, mesh.normals, FEATURES), describe(swung.points, swung.normals, FEATURES), FEATURES
    )
    error = np.linalg.norm(points - _swing(mesh.vertices[vid]), axis=1)
    assert vid.size >= 40 and np.mean(error < 2 * FEATURES.voxel_m) > 0.95


def test_spectral_filter_drops_an_outlier_and_a_mirror_image():
    rng = np.random.default_rng(2)
    source = rng.uniform(-0.2, 0.2, (60, 3))
    normals = rng.normal(size=(60, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    R = Rotation.from_euler("y", 40, degrees=True).as_matrix()
    target = source @ R.T + [0.3, 0.0, 0.1]
    target[7] += [0.0, 0.25, 0.0]  # one wrong match
    keep = spectral_inliers(source, target, tolerance_m=0.01, tolerance_rel=0.05)
    assert not keep[7] and keep.sum() == 59
    # a mirror image keeps every distance: only the normals' triple products tell it
    mirror = np.diag([-1.0, 1.0, 1.0])
    args = dict(tolerance_m=0.01, tolerance_rel=0.05)
    assert spectral_inliers(source, source @ mirror, **args).all()
    kept = spectral_inliers(
        source, source @ mirror, source_normals=normals, target_normals=normals @ mirror, local_m=1.0, **args
    )
    assert kept.sum() < 0.2 * len(source)  # 6 of 60 measured


def test_rigid_start_moves_the_graph_by_the_matches_rigid_motion(source):
    mesh, graph = source
    N = graph.num_nodes
    vid = np.arange(0, mesh.num_vertices, 50)
    R, T = rigid_start(
        graph.node_positions, np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3)), mesh.vertices[vid],
        _turn(mesh.vertices[vid]),
    )  # fmt: skip
    fitter = FrameFitter(mesh, graph, TrackSettings(), K)
    np.testing.assert_allclose(fitter.deform(R, T), _turn(mesh.vertices), atol=1e-6)


def test_the_matches_alone_carry_the_graph_without_depth_data(source, swung):
    mesh, graph = source
    N = graph.num_nodes
    limb = np.flatnonzero(mesh.vertices[:, 2] < 1.4)[::10]
    body = np.flatnonzero(mesh.vertices[:, 2] > 1.4)[::200]
    vid = np.r_[limb, body]
    matched = Matches(vid, _swing(mesh.vertices[vid]), vid.size)
    swung_with_matches = TargetFrame(**{**swung.__dict__, "matches": matched})
    reg = GraphRegistration(
        mesh.vertices, mesh.normals, graph, GNSettings(data_term=False, iterations=20, match_scale_m=0.1, tol=0.0)
    )
    R, T, _ = reg.register(swung_with_matches, np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3)))
    moved = FrameFitter(mesh, graph, TrackSettings(), K).deform(R, T)
    on_limb = mesh.vertices[:, 2] < 1.4
    assert np.median(np.linalg.norm(moved[on_limb] - _swing(mesh.vertices[on_limb]), axis=1)) < 0.01


def test_the_feature_fit_recovers_a_limb_swing_the_local_fit_leaves_behind(source, swung):
    mesh, graph = source
    N = graph.num_nodes
    fitter = FrameFitter(mesh, graph, TrackSettings(feature_settings=FEATURES), K)
    I, Z = np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3))
    local = fitter.local(swung, swung.mask, I, Z)
    fit = fitter.features(1, swung, swung.mask, I, Z, mesh.vertices)
    on_limb = mesh.vertices[:, 2] < 1.4
    truth = _swing(mesh.vertices)

    def limb_error(f):
        return float(np.median(np.linalg.norm(f.moved[on_limb] - truth[on_limb], axis=1)))

    assert fit.strategy == "features" and fit.matches >= 40
    assert limb_error(local) > 0.05 and limb_error(fit) < 0.01, (limb_error(local), limb_error(fit))


def test_features_are_tried_only_on_frames_that_need_them(source, swung):
    mesh, graph = source
    fitter = FrameFitter(mesh, graph, TrackSettings(), K)

    N = graph.num_nodes

    def fit(quick, moved):
        fields = {"quick_iou": quick, "moved": moved, "rotations": np.tile(np.eye(3), (N, 1, 1))}
        return type("F", (), {**fields, "translations": np.zeros((N, 3))})()

    on_depth = _swing(mesh.vertices)  # the true pose: on the frame's depth
    off_depth = mesh.vertices + [0.0, 0.0, 0.2]  # 20 cm behind it
    assert not fitter.wants_features([fit(0.95, off_depth)], swung)  # a good overlap
    assert fitter.wants_features([fit(0.95, on_depth), fit(0.9, on_depth)], swung)  # distant or retried
    assert fitter.wants_features([fit(0.5, off_depth)], swung)  # poor and off the depth
    assert not fitter.wants_features([fit(0.5, on_depth)], swung)  # poor but on it: new surface
    assert not FrameFitter(mesh, graph, TrackSettings(features=False), K).wants_features([fit(0.5, off_depth)], swung)


def test_feature_settings_are_checked():
    from transfer4d.errors import InputError

    with pytest.raises(InputError):
        FeatureSettings(voxel_m=0.0)
    with pytest.raises(InputError):
        FeatureSettings(ratio=1.5)
