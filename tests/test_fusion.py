"""Model growth (track.fusion): what a frame shows that the model does not explain, the patch it adds, the graph
extension and the new nodes' transforms in the frames already fitted."""

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components

from transfer4d.errors import InputError
from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.track.deformation_graph import build_deformation_graph, deform_points, mesh_edge_graph
from transfer4d.track.depth_mesh import DepthMesh, build_depth_mesh
from transfer4d.track.fusion import (
    FusionSettings,
    Model,
    anchor_motion,
    attached_node_transforms,
    extend_motion,
    grow_model,
    new_patch,
    unexplained_pixels,
)
from transfer4d.track.target import TargetFrame

H, W = 60, 80
K = np.array([[200.0, 0.0, W / 2], [0.0, 200.0, H / 2], [0.0, 0.0, 1.0]])  # 5 mm pixels at 1 m
SIGMA = 0.05


def wall(z=1.0):
    """(H, W) depth of a wall facing the camera at ``z`` metres, and its whole mask."""
    return np.full((H, W), z), np.ones((H, W), dtype=bool)


def left_half():
    mask = np.zeros((H, W), dtype=bool)
    mask[:, : W // 2] = True
    return mask


def source_model(depth, mask):
    mesh = build_depth_mesh(depth, mask, K)
    graph = build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=SIGMA)
    return Model.from_source(mesh, graph, 0)


def identity(model: Model):
    N = model.graph.num_nodes
    return np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3))


def rigid_node_transforms(model: Model, R, t):
    """Node transforms that move the whole graph by x ↦ R x + t."""
    g = model.graph.node_positions
    N = g.shape[0]
    return np.tile(R, (N, 1, 1)), g @ R.T + t - g


def test_settings_are_checked():
    with pytest.raises(InputError, match="fusion-gap"):
        FusionSettings(gap_m=0.0)
    with pytest.raises(InputError, match="min_explained"):
        FusionSettings(min_explained=1.5)
    with pytest.raises(InputError, match="min_pixels"):
        FusionSettings(min_pixels=0)


def test_unexplained_pixels_are_the_depth_away_from_the_model_or_seen_from_its_other_side():
    depth, mask = wall()
    model = source_model(depth, left_half())
    target = TargetFrame.from_depth(depth, mask, K)
    m = model.mesh
    out = unexplained_pixels(target, m.vertices, m.normals, FusionSettings(gap_m=0.03, open_px=1))
    assert not out[:, : W // 2].any()  # the model's own half
    assert not out[:, W // 2 : W // 2 + 5].any()  # within 3 cm (6 pixels) of its edge
    assert out[2:-2, W // 2 + 8 : -2].all()  # beyond: new surface
    # the same surface, but the model faces away from the camera there: its other side is seen
    back = unexplained_pixels(target, m.vertices, -m.normals, FusionSettings(open_px=1))
    assert back[2:-2, 2 : W // 2].all()


def test_large_frames_are_tested_at_every_second_pixel_with_the_same_answer(monkeypatch):
    import transfer4d.track.fusion as fusion

    big_h, big_w = 240, 320
    K_big = np.array([[800.0, 0.0, big_w / 2], [0.0, 800.0, big_h / 2], [0.0, 0.0, 1.0]])
    depth = np.full((big_h, big_w), 1.0)
    half = np.zeros((big_h, big_w), dtype=bool)
    half[:, : big_w // 2] = True
    mesh = build_depth_mesh(depth, half, K_big)
    target = TargetFrame.from_depth(depth, np.ones((big_h, big_w), dtype=bool), K_big)
    settings = FusionSettings()
    coarse = unexplained_pixels(target, mesh.vertices, mesh.normals, settings)
    monkeypatch.setattr(fusion, "FULL_RESOLUTION_PIXELS", 10**9)
    full = unexplained_pixels(target, mesh.vertices, mesh.normals, settings)
    assert full.sum() > 10000 and target.points.shape[0] > 20000
    assert (coarse & full).sum() / (coarse | full).sum() > 0.97


def test_new_patch_keeps_pieces_large_enough_and_faces_that_stitch_them_to_the_model():
    depth, mask = wall()
    frame_mesh = build_depth_mesh(depth, mask, K)
    unexplained = np.zeros((H, W), dtype=bool)
    unexplained[:, 50:] = True  # a large piece
    unexplained[:3, 10:13] = True  # a speck
    explained_model = np.arange(frame_mesh.num_vertices)  # any model vertex per explained one
    is_new, faces = new_patch(frame_mesh, unexplained, 50, explained_model)
    cols = frame_mesh.vertex_pixel[:, 1]
    np.testing.assert_array_equal(is_new, cols >= 50)
    assert is_new[faces].any(axis=1).all()
    stitching = ~is_new[faces].all(axis=1)
    assert stitching.any() and (cols[faces[stitching]].min() == 49)  # one pixel column of explained vertices


def test_a_wall_seen_whole_grows_the_half_wall_model_into_one_surface():
    depth, mask = wall()
    model = source_model(depth, left_half())
    R, T = identity(model)
    target = TargetFrame.from_depth(depth, mask, K)
    settings = FusionSettings(min_pixels=50, min_share=0.0)
    growth = grow_model(model, 3, target, depth, R, T, settings=settings, max_edge_m=0.05, source_vertices=10**6)
    assert growth is not None and growth.explained_share < 0.8
    grown, V0 = growth.model, model.num_vertices
    added = np.arange(grown.num_vertices) >= V0
    assert added.sum() > 0.3 * V0
    np.testing.assert_array_equal(grown.mesh.vertex_pixel[added], -1)
    assert (grown.first_seen[added] == 3).all() and (grown.first_seen[~added] == 0).all()
    # no motion: the canonical positions are where the frame saw them
    p = grown.mesh.vertices[added]
    rows, cols = grown.first_pixel[added].T
    np.testing.assert_allclose(p[:, 2], 1.0)
    np.testing.assert_allclose(p[:, 0], (cols - K[0, 2]) / K[0, 0], atol=1e-9)
    np.testing.assert_allclose(p[:, 1], (rows - K[1, 2]) / K[1, 1], atol=1e-9)
    # one surface (stitched), one graph (linked), σ-covered, ≤ 8 neighbours per new node, skinning normalised
    mesh_graph, _ = mesh_edge_graph(grown.mesh.vertices, grown.mesh.faces)
    assert connected_components(mesh_graph, directed=False)[0] == 1
    g = grown.graph
    node_graph = np.zeros((g.num_nodes, g.num_nodes), dtype=bool)
    node_graph[g.node_edges[:, 0], g.node_edges[:, 1]] = True
    assert connected_components(node_graph, directed=False)[0] == 1
    new_nodes = np.arange(g.num_nodes) >= model.graph.num_nodes
    assert (np.bincount(g.node_edges.ravel(), minlength=g.num_nodes)[new_nodes] <= 8).all()
    gap = np.linalg.norm(p[:, None] - g.node_positions[new_nodes][None], axis=2).min(axis=1)
    assert gap.max() <= SIGMA + 1e-9
    np.testing.assert_allclose(g.vertex_weights.sum(axis=1), 1.0)
    assert (g.vertex_nodes[added] < g.num_nodes).all() and (g.vertex_nodes[added, 0] >= 0).all()
    # seen again, the same wall adds nothing: no second layer
    R2, T2 = identity(grown)
    again = grow_model(grown, 4, target, depth, R2, T2, settings=settings, max_edge_m=0.05, source_vertices=10**6)
    assert again is None


def test_a_piece_that_touches_the_model_at_a_point_is_not_added():
    """A far leg seen below the belly joins the model through a few pixels: held by ARAP at a point, it drifted.
    The same block joined along its whole side is added."""
    depth, _ = wall()
    model = source_model(depth, left_half())
    R, T = identity(model)
    block = np.zeros((H, W), dtype=bool)
    block[10:50, 50:] = True
    bridge = block | left_half()
    bridge[28:31, W // 2 : 50] = True  # three rows of pixels link the block to the model
    side = block | left_half()
    side[10:50, W // 2 : 50] = True
    settings = FusionSettings(min_pixels=50, min_share=0.0)
    kw = dict(settings=settings, max_edge_m=0.05, source_vertices=10**6)
    for mask, grows in ((bridge, False), (side, True)):
        target = TargetFrame.from_depth(depth, mask, K)
        growth = grow_model(model, 1, target, depth, R, T, **kw)
        assert (growth is not None) == grows


def test_no_growth_from_a_lost_fit_or_beyond_the_size_cap():
    depth, mask = wall()
    model = source_model(depth, left_half())
    target = TargetFrame.from_depth(depth, mask, K)
    away = rigid_node_transforms(model, np.eye(3), np.array([0.0, 0.0, 0.5]))  # the fit is half a metre off
    settings = FusionSettings(min_pixels=50, min_share=0.0)
    kw = dict(settings=settings, max_edge_m=0.05)
    assert grow_model(model, 1, target, depth, *away, source_vertices=10**6, **kw) is None
    capped = grow_model(model, 1, target, depth, *identity(model), source_vertices=model.num_vertices // 3, **kw)
    assert capped is None


def test_new_nodes_move_with_their_anchors_in_the_frames_already_fitted():
    """A rigidly moving wall: the half seen in the source frame is fitted exactly in frames 0–2; frame 2 shows
    the whole wall. The added half must sit in canonical space where the rigid motion says, and its nodes must
    move rigidly with the body in frames 0 and 1 (consistent with their neighbours)."""
    depth0, _ = wall()
    model = source_model(depth0, left_half())
    motions = [
        (axis_angle_to_matrix(np.array([0.0, a, 0.0])), np.array([0.03 * f, 0.0, 0.02 * f]))
        for f, a in enumerate((0.0, 0.08, 0.16))
    ]
    T_frames = 4
    rotations = np.tile(np.eye(3), (T_frames, model.graph.num_nodes, 1, 1))
    translations = np.zeros((T_frames, model.graph.num_nodes, 3))
    trajectory = np.zeros((T_frames, model.num_vertices, 3))
    for f, (R, t) in enumerate(motions):
        rotations[f], translations[f] = rigid_node_transforms(model, R, t)
        trajectory[f] = model.mesh.vertices @ R.T + t
    fitted = np.array([True, True, True, False])
    # frame 2: the whole wall moved by motion 2, rendered as depth
    R2, t2 = motions[2]
    from transfer4d.synth.capture import render_sequence

    corners = np.array([[-0.5, -0.5, 1.0], [0.5, -0.5, 1.0], [0.5, 0.5, 1.0], [-0.5, 0.5, 1.0]])
    quad = np.array([[0, 2, 1], [0, 3, 2]])
    rendered = render_sequence((corners @ R2.T + t2)[None], quad, K, (H, W))
    depth2 = rendered.depth_m[0].astype(np.float64)
    target = TargetFrame.from_depth(depth2, depth2 > 0, K)
    growth = grow_model(
        model,
        2,
        target,
        depth2,
        rotations[2],
        translations[2],
        settings=FusionSettings(min_pixels=50, min_share=0.0),
        max_edge_m=0.05,
        source_vertices=10**6,
    )
    assert growth is not None
    V0, N0 = model.num_vertices, model.graph.num_nodes
    canonical = growth.model.mesh.vertices[V0:]
    np.testing.assert_allclose(canonical[:, 2], 1.0, atol=2e-3)  # back on the source frame's wall
    R, T, traj = extend_motion(growth, model, rotations, translations, trajectory, fitted)
    g_new = growth.model.graph.node_positions[N0:]
    for f, (Rf, tf) in enumerate(motions):
        np.testing.assert_allclose(R[f, N0:], np.broadcast_to(Rf, R[f, N0:].shape), atol=1e-6)
        np.testing.assert_allclose(T[f, N0:], g_new @ Rf.T + tf - g_new, atol=1e-6)
        np.testing.assert_allclose(traj[f, V0:], canonical @ Rf.T + tf, atol=1e-6)
    np.testing.assert_array_equal(R[3, N0:], np.broadcast_to(np.eye(3), R[3, N0:].shape))  # not fitted yet
    # frame 2 reproduces what it saw
    np.testing.assert_allclose(traj[2, V0:, 2], depth2[tuple(growth.model.first_pixel[V0:].T)], atol=2e-3)


def test_anchor_motion_is_the_rigid_motion_of_the_neighbourhood():
    rng = np.random.default_rng(0)
    canonical = rng.normal(size=(300, 3))
    R = axis_angle_to_matrix(np.array([[0.3, -0.2, 0.5]]))[0]
    t = np.array([0.1, 0.2, 0.3])
    positions = np.stack([canonical, canonical @ R.T + t])
    Ra, ta = anchor_motion(np.array([3, 10]), canonical, positions, frames=np.array([0, 1]))
    one_R, one_t = anchor_motion(np.array([3, 10]), canonical, positions[1])
    np.testing.assert_allclose(one_R, Ra[1])
    np.testing.assert_allclose(one_t, ta[1])
    np.testing.assert_allclose(Ra[1], np.broadcast_to(R, (2, 3, 3)), atol=1e-9)
    np.testing.assert_allclose(ta[1], np.broadcast_to(t, (2, 3)), atol=1e-9)
    np.testing.assert_allclose(Ra[0], np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-9)
    g = rng.normal(size=(4, 3))
    Rn, Tn = attached_node_transforms(g, np.array([0, 1, 1, 0]), Ra, ta)
    moved = deform_points(g, np.arange(4)[:, None], np.ones((4, 1)), g, Rn[1], Tn[1])
    np.testing.assert_allclose(moved, g @ R.T + t, atol=1e-9)


def test_model_from_source_marks_every_vertex_as_seen_in_the_source_frame():
    depth, _ = wall()
    mesh = build_depth_mesh(depth, left_half(), K)
    graph = build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=SIGMA)
    model = Model.from_source(mesh, graph, 5)
    assert (model.first_seen == 5).all()
    np.testing.assert_array_equal(model.first_pixel, mesh.vertex_pixel)
    assert isinstance(model.mesh, DepthMesh)


@pytest.fixture(scope="module")
def turn_tracks():
    """A bear turning 75° in 20 frames (288 × 320 px), tracked without and with fusion."""
    from transfer4d.synth.capture import make_synthetic_capture
    from transfer4d.track.track import TrackSettings, run_track

    capture, gt = make_synthetic_capture(motion="turn", frames=20, vertices=4000, image_size=(288, 320), masks=True)
    # from the start of the turn: the medoid source frame (the default) would see its middle, and less is new
    plain = run_track(capture, settings=TrackSettings(source_frame=0), gt=gt)
    fused = run_track(capture, settings=TrackSettings(source_frame=0, fusion=True), gt=gt)
    return capture, gt, plain, fused


def test_a_turning_animal_grows_the_model_with_the_side_it_turns_towards(turn_tracks):
    _, _, plain, fused = turn_tracks
    p, f = plain.metrics, fused.metrics
    assert p["fusion"] is False and "vertices_added" not in p
    assert f["fusion"] is True and f["vertices_added"] > 0.03 * f["vertices_source"] and f["growth_frames"]
    tr = fused.track
    assert tr.vertices.shape[0] == f["vertices_source"] + f["vertices_added"] == tr.trajectory.shape[1]
    assert tr.added.sum() == f["vertices_added"] and (tr.first_seen[tr.added] > 0).all()
    assert fused.graph.num_nodes == tr.node_positions.shape[0] == p["nodes"] + f["nodes_added"]
    # the grown model renders more of the animal than the source mesh alone can, with the same ceiling
    assert f["iou_oracle_mean"] == pytest.approx(p["iou_oracle_mean"], abs=0.02)
    assert f["iou_mean"] > p["iou_mean"] + 0.03 and f["iou_min"] > p["iou_min"] + 0.1
    # and covers more of the true surface at the end than its source vertices do
    assert f["coverage_final"] > f["coverage_final_source"] + 0.02
    assert f["track_err_rel_added"] < 0.05


def test_added_vertices_are_where_the_frame_saw_them_and_their_truth_is_their_first_pixels(turn_tracks):
    from transfer4d.camera import backproject_pixels
    from transfer4d.track.evaluate import source_truth

    capture, gt, _, fused = turn_tracks
    tr = fused.track
    truth, ok = source_truth(tr, gt)
    assert ok[tr.added].mean() > 0.95
    for f in np.unique(tr.first_seen[tr.added]):
        ids = np.flatnonzero(tr.added & (tr.first_seen == f))
        rows, cols = tr.first_pixel[ids].T
        seen = backproject_pixels(rows, cols, capture.depth_m[f][rows, cols], capture.K)
        # exact where a vertex's nodes share its anchor; blended with the old nodes it is stitched to, a few mm
        assert np.median(np.linalg.norm(tr.trajectory[f, ids] - seen, axis=1)) < 0.008
        assert np.nanmedian(np.linalg.norm(truth[f, ids] - seen, axis=1)) < 0.005


def test_track_artefact_keeps_first_seen_and_reads_older_files(turn_tracks, tmp_path):
    from transfer4d.track.track import load_track, save_track, track_arrays

    tr = turn_tracks[3].track
    path = save_track(tmp_path / "track.npz", tr, graph=turn_tracks[3].graph)
    back = load_track(path)
    np.testing.assert_array_equal(back.first_seen, tr.first_seen)
    np.testing.assert_array_equal(back.first_pixel, tr.first_pixel)
    np.testing.assert_array_equal(back.vertex_pixel[tr.added], -1)
    # a track written before fusion: every vertex is the source frame's
    arrays = {k: v for k, v in track_arrays(turn_tracks[2].track).items() if k not in ("first_seen", "first_pixel")}
    np.savez(tmp_path / "old.npz", **arrays)
    old = load_track(tmp_path / "old.npz")
    assert (old.first_seen == old.source_frame).all() and not old.added.any()
    np.testing.assert_array_equal(old.first_pixel, old.vertex_pixel)
