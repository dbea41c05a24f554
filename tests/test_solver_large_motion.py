"""The Gauss–Newton tracker's large-motion stage (rigid chamfer ICP, annealed chamfer levels, coarse graph) and
its silhouette / coverage terms."""

from dataclasses import replace

import numpy as np
import pytest

from test_solver import CENTRE, K, bumpy_blob, render_depth, source_case
from transfer4d.errors import InputError
from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.track.deformation_graph import build_deformation_graph, deform_points
from transfer4d.track.settings import distant_frame_settings
from transfer4d.track.solver import GNSettings, GraphRegistration, transfer_node_transforms
from transfer4d.track.target import TargetFrame


def _identity(graph):
    N = graph.num_nodes
    return np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3))


def _moved(mesh, graph, R, T):
    return deform_points(mesh.vertices, graph.vertex_nodes, graph.vertex_weights, graph.node_positions, R, T)


@pytest.fixture(scope="module")
def blob():
    return source_case()


@pytest.fixture(scope="module")
def walk_jump():
    """A quadruped at walk frame 0 (source) and frame 6 shifted 35 px sideways (target): legs swung and the
    body moved ~0.3 m, so the silhouettes overlap by a third only. 144×160 px, noise off."""
    from transfer4d.synth.capture import make_synthetic_capture
    from transfer4d.track.depth_mesh import build_depth_mesh

    cap, gt = make_synthetic_capture(
        family="quadruped", motion="walk", frames=13, vertices=5000, image_size=(144, 160), noise="none"
    )
    mesh = build_depth_mesh(cap.depth_m[0], gt.pixel_face[0] >= 0, cap.K)
    depth = np.roll(cap.depth_m[6], 35, axis=1)
    mask = np.roll(gt.pixel_face[6] >= 0, 35, axis=1)
    return cap.K, mesh, TargetFrame.from_depth(depth, mask, cap.K), mask


def _render_iou(mesh, vertices, K, mask):
    from transfer4d.metrics.tracking import render_sequence_masks, silhouette_iou

    _, rendered = render_sequence_masks(vertices[None], mesh.faces, K, *mask.shape)
    return silhouette_iou(rendered[0], mask)


def test_large_motion_stage_recovers_a_jump_with_leg_swing(walk_jump):
    K, mesh, target, mask = walk_jump
    sigma = 0.07
    graph = build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=sigma)
    coarse = build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=2 * sigma)
    new = distant_frame_settings(GNSettings(points=1500))
    # the previous large-motion stage: one stiff chamfer level from the start pose, no silhouette terms
    old = replace(
        new, coarse_rigid_iterations=0, coarse_levels=1, coarse_arap=10.0, silhouette_weight=0, coverage_weight=0
    )
    iou = {}
    for name, settings, cg in (("old", old, None), ("new", new, coarse)):
        reg = GraphRegistration(mesh.vertices, mesh.normals, graph, settings, coarse_graph=cg)
        R, T, info = reg.register(target, *_identity(graph))
        assert info.iterations > 0 and np.isfinite(info.rmse_m)
        iou[name] = _render_iou(mesh, _moved(mesh, graph, R, T), K, mask)
    # measured (seed 0): old 0.887, new 0.923 with the camera looking down (0.3.0); old 0.85, new 0.92 before
    assert iou["new"] > 0.9 and iou["new"] > iou["old"] + 0.03, iou


def test_rigid_chamfer_icp_recovers_a_large_rigid_motion(blob):
    V0, F, mesh, graph = blob
    Rg = axis_angle_to_matrix(np.array([0.0, 0.35, 0.1]))  # 21° mostly about the vertical
    tg = np.array([0.12, -0.05, 0.08])
    depth, mask = render_depth(V0 @ Rg.T + CENTRE + tg, F)
    target = TargetFrame.from_depth(depth, mask, K)
    reg = GraphRegistration(mesh.vertices, mesh.normals, graph, GNSettings(points=2000))
    R, T = reg._rigid_chamfer(target, *_identity(graph), 40)
    # one rigid motion on every node, orthonormal
    assert np.abs(R - R[0]).max() < 1e-12
    np.testing.assert_allclose(R[0] @ R[0].T, np.eye(3), atol=1e-12)
    truth = (mesh.vertices - CENTRE) @ Rg.T + CENTRE + tg
    err = np.linalg.norm(_moved(mesh, graph, R, T) - truth, axis=1)
    start = np.linalg.norm(mesh.vertices - truth, axis=1)
    # the visible surfaces differ (a different side of the blob is seen), so not exact: ≤ 2.5 cm of 15 cm
    assert err.mean() < 0.025 and start.mean() > 6 * err.mean(), (err.mean(), start.mean())
    # as the whole large-motion stage (no non-rigid levels), then the default refinement: closer still
    settings = GNSettings(points=2000, coarse_rigid_iterations=40, iterations=10)
    R, T, info = GraphRegistration(mesh.vertices, mesh.normals, graph, settings).register(
        target, *_identity(graph)
    )
    refined = np.linalg.norm(_moved(mesh, graph, R, T) - truth, axis=1)
    assert info.iterations > 0 and refined.mean() < err.mean(), (refined.mean(), err.mean())


def test_transfer_node_transforms_reproduces_a_rigid_motion_and_a_bend(blob):
    V0, F, mesh, graph = blob
    coarse = build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=0.12)
    assert coarse.num_nodes < graph.num_nodes / 3
    # rigid: exact on every fine node
    Q = axis_angle_to_matrix(np.array([0.2, -0.4, 0.1]))
    d = np.array([0.3, 0.0, -0.1])
    G = coarse.node_positions
    Rc, Tc = np.tile(Q, (coarse.num_nodes, 1, 1)), G @ Q.T + d - G
    Rf, Tf = transfer_node_transforms(coarse, Rc, Tc, graph)
    np.testing.assert_allclose(Rf, np.tile(Q, (graph.num_nodes, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(_moved(mesh, graph, Rf, Tf), mesh.vertices @ Q.T + d, atol=1e-12)
    # a smooth non-rigid deformation of the coarse graph: the fine graph follows it to well under its size
    rng = np.random.default_rng(1)
    Rc = axis_angle_to_matrix(0.15 * (G - G.mean(axis=0)) @ rng.normal(size=(3, 3)))
    Tc = 0.05 * np.sin(4 * G)
    coarse_v = _moved(mesh, coarse, Rc, Tc)
    Rf, Tf = transfer_node_transforms(coarse, Rc, Tc, graph)
    fine_v = _moved(mesh, graph, Rf, Tf)
    motion = np.linalg.norm(coarse_v - mesh.vertices, axis=1).mean()
    assert np.linalg.norm(fine_v - coarse_v, axis=1).mean() < 0.1 * motion
    np.testing.assert_allclose(Rf @ np.swapaxes(Rf, 1, 2), np.tile(np.eye(3), (graph.num_nodes, 1, 1)), atol=1e-10)


def test_silhouette_and_coverage_pairs_pull_towards_the_mask(blob):
    V0, F, mesh, graph = blob
    settings = GNSettings(points=100_000, silhouette_weight=1.0, coverage_weight=1.0)
    reg = GraphRegistration(mesh.vertices, mesh.normals, graph, settings)
    R, T = _identity(graph)
    allv = np.arange(mesh.num_vertices)
    # the source frame itself: nothing lies off the mask, (almost) nothing is uncovered
    depth, mask = render_depth(bumpy_blob()[0] + CENTRE, F)
    same = TargetFrame.from_depth(depth, mask, K)
    assert reg._silhouette_pairs(same, allv, mesh.vertices)[0].size == 0
    assert reg._coverage_pairs(same, R, T)[0].size < 0.01 * mask.sum()
    # the object moved 4 cm right (+x): the left rim of the source lies off the new mask, the right part of the
    # new mask is uncovered; every pull points right (+x) and lies in the image plane (z kept)
    depth, mask = render_depth(V0 + CENTRE + [0.04, 0.0, 0.0], F)
    moved = TargetFrame.from_depth(depth, mask, K)
    for vid, p, n, w, pw in (
        reg._silhouette_pairs(moved, allv, mesh.vertices),
        reg._coverage_pairs(moved, R, T),
    ):
        assert vid.size > 50
        assert (n[:, 0] > -1e-9).all() and np.median(n[:, 0]) > 0.7, np.percentile(n[:, 0], [0, 10, 50])
        np.testing.assert_allclose(p[:, 2], mesh.vertices[vid, 2])
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
        assert (pw == 0).all() and (w > 0).all()
        # pulls are at most the motion (plus a pixel, ~7 mm here)
        assert np.linalg.norm(p - mesh.vertices[vid], axis=1).max() < 0.04 + 0.01
    # the terms enter the correspondences only when their weight is set
    n_plain = GraphRegistration(mesh.vertices, mesh.normals, graph, GNSettings(points=100_000))._correspondences(
        moved, R, T
    )[0].size
    assert reg._correspondences(moved, R, T)[0].size > n_plain


def test_coarse_schedule_anneals_stiffness_and_distance(blob):
    V0, F, mesh, graph = blob
    s = GNSettings(
        coarse_iterations=100, coarse_levels=5, coarse_arap=30.0, lambda_arap=0.05, max_distance_m=0.1
    )
    levels = GraphRegistration(mesh.vertices, mesh.normals, graph, s).coarse_schedule()
    assert [lv.iterations for lv in levels] == [20] * 5
    arap = [lv.lambda_arap for lv in levels]
    dist = [lv.max_distance_m for lv in levels]
    np.testing.assert_allclose([arap[0], arap[-1]], [1.5, 0.05])
    np.testing.assert_allclose([dist[0], dist[-1]], [1.0, 0.1])
    assert np.all(np.diff(arap) < 0) and np.all(np.diff(dist) < 0)
    # one level: the historical single chamfer stage
    one = GraphRegistration(mesh.vertices, mesh.normals, graph, replace(s, coarse_levels=1)).coarse_schedule()
    assert len(one) == 1 and one[0].iterations == 100 and one[0].lambda_arap == pytest.approx(1.5)
    assert all(lv.silhouette_weight == 0 and lv.coverage_weight == 0 for lv in levels)


def test_new_settings_validation():
    with pytest.raises(InputError):
        GNSettings(coarse_levels=0)
    with pytest.raises(InputError):
        GNSettings(silhouette_weight=-1.0)
    with pytest.raises(InputError):
        GNSettings(coverage_weight=-0.5)
