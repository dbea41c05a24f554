"""The track stage on tiny synthetic captures, and the ground-truth track."""

from dataclasses import replace

import numpy as np
import pytest

from transfer4d.errors import InputError
from transfer4d.records import Capture
from transfer4d.track.ground_truth import ground_truth_track
from transfer4d.track.solver import GNSettings
from transfer4d.track.track import TrackSettings, run_track, track


def every_nth_frame(capture, gt, step):
    """Keep frames 0, step, 2·step, … of a capture and its ground truth (larger motion per frame)."""
    idx = np.arange(0, capture.num_frames, step)
    cap = Capture(
        depth_m=capture.depth_m[idx], K=capture.K, frame_names=tuple(capture.frame_names[i] for i in idx)
    )
    gt = replace(
        gt,
        vertices=gt.vertices[idx],
        pixel_face=gt.pixel_face[idx],
        pixel_bary=gt.pixel_bary[idx],
        joint_positions=gt.joint_positions[idx],
        joint_transforms=gt.joint_transforms[idx],
        local_rotations=gt.local_rotations[idx],
        root_translations=gt.root_translations[idx],
    )
    return cap, gt


@pytest.fixture(scope="module")
def walk():
    """5 frames (every 3rd of 13) of a quadruped walk, 144×160 px, noise off."""
    from transfer4d.synth.capture import make_synthetic_capture

    capture, gt = make_synthetic_capture(
        family="quadruped", motion="walk", frames=13, vertices=5000, image_size=(144, 160), noise="none"
    )
    return every_nth_frame(capture, gt, 3)


def test_track_follows_synthetic_walk(walk):
    capture, gt = walk
    tr, metrics = track(capture, settings=TrackSettings(), gt=gt)
    T, V = capture.num_frames, tr.vertices.shape[0]
    assert tr.trajectory.shape == (T, V, 3) and tr.node_rotations.shape[:2] == (T, tr.node_positions.shape[0])
    s = tr.source_frame  # the default, "auto": the medoid of the silhouettes
    assert metrics["source_frame_auto"] and 0 <= s < T
    np.testing.assert_array_equal(tr.trajectory[s], tr.vertices)
    np.testing.assert_allclose(tr.node_rotations[s], np.tile(np.eye(3), (tr.node_positions.shape[0], 1, 1)))
    R = tr.node_rotations
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    for key in (
        "iou_mean",
        "dic_mean",
        "track_err_mean_m",
        "track_err_median_m",
        "track_err_rel",
        "bbox_diag_m",
        "frames",
        "vertices",
        "nodes",
        "seconds",
        "seconds_per_frame",
        "peak_rss_mb",
        "solver",
    ):
        assert key in metrics, key
    assert metrics["frames"] == T and metrics["vertices"] == V and metrics["solver"] == "gn"
    assert metrics["iou_mean"] > 0.88, metrics["iou_per_frame"]
    assert metrics["track_err_rel"] < 0.01
    # tracking beats standing still
    frozen = replace(tr, trajectory=np.broadcast_to(tr.vertices, tr.trajectory.shape).copy())
    from transfer4d.track.track import ground_truth_error

    assert ground_truth_error(frozen, gt)["track_err_mean_m"] > 1.6 * metrics["track_err_mean_m"]


def test_end_point_error_is_the_error_at_the_far_end_of_tracking(walk):
    """epe_last_m is the mean error at the last frame (frame 0 when the source is the last frame); the GT track
    has none, a frozen track the true motion between the source frame and that end."""
    from transfer4d.track.track import ground_truth_error

    capture, gt = walk
    T = capture.num_frames
    for source in (0, T - 1):
        truth = ground_truth_track(capture, gt, source_frame=source)
        m = ground_truth_error(truth, gt)
        end = T - 1 if source == 0 else 0
        assert m["epe_last_frame"] == end and m["epe_last_m"] < 1e-3
        frozen = replace(truth, trajectory=np.broadcast_to(truth.vertices, truth.trajectory.shape).copy())
        f = ground_truth_error(frozen, gt)
        moved = np.linalg.norm(truth.trajectory[end] - truth.vertices, axis=1).mean()
        assert f["epe_last_m"] == pytest.approx(moved, rel=0.01, abs=1e-3) and f["epe_last_m"] > 0.01
        assert f["epe_last_rel"] == pytest.approx(f["epe_last_m"] / f["bbox_diag_m"])
        assert f["epe_last_m"] == pytest.approx(f["track_err_per_frame_m"][end])


def test_source_frame_in_the_middle_and_masks(walk):
    capture, gt = walk
    masks = gt.pixel_face >= 0
    present = np.zeros(capture.num_frames, bool)
    present[2] = True  # a mask only for the source frame: the rest are segmented around the tracked object
    cap = Capture(
        depth_m=capture.depth_m,
        K=capture.K,
        frame_names=capture.frame_names,
        masks=masks,
        mask_present=present,
    )
    out = run_track(cap, settings=TrackSettings(source_frame=2, gn=GNSettings(iterations=4)), gt=gt)
    assert out.track.source_frame == 2
    np.testing.assert_array_equal(out.track.trajectory[2], out.track.vertices)
    assert out.masks.shape == capture.depth_m.shape and out.masks.any(axis=(1, 2)).all()
    assert out.metrics["iou_mean"] > 0.85 and out.metrics["track_err_rel"] < 0.015


def test_poor_frames_are_flagged_and_retried(walk, caplog):
    capture, gt = walk
    depth = capture.depth_m.copy()
    depth[3:] = np.roll(depth[3:], 25, axis=2)  # the object jumps 25 px sideways at frame 3
    cap = Capture(depth_m=depth, K=capture.K, frame_names=capture.frame_names)
    gn = GNSettings(iterations=3)  # source frame 0: the jump is three frames after it
    with caplog.at_level("WARNING"):
        # without the flow matches and the shape matches (which follow the jump: below) nothing recovers it
        _, metrics = track(
            cap,
            settings=TrackSettings(
                source_frame=0, gn=gn, retry_poor=False, distant_iou=0.0, flow=False, features=False
            ),
        )
    assert 3 in metrics["poor_frames"] and metrics["retried_frames"] == []
    assert any("fit poorly" in r.message for r in caplog.records)
    # the large-motion retry recovers (most of) the jump, judged on the quick check alone (stretch cost 0)
    bare = TrackSettings(source_frame=0, gn=gn, distant_iou=0.0, flow=False, features=False, stretch_cost=0.0)
    _, retried = track(cap, settings=bare)
    assert 3 in retried["retried_frames"]
    assert retried["iou_per_frame"][3] > max(0.7, metrics["iou_per_frame"][3] + 0.2)
    # its fit gains 0.063 of quick IoU for 0.196 more median stretch, and the default cost refuses it: with the
    # flow and the shape matches off, nothing else recovers the jump (with them on, they do: below)
    _, refused = track(cap, settings=replace(bare, stretch_cost=TrackSettings().stretch_cost))
    assert 3 in refused["retried_frames"] and refused["strategy_per_frame"][3] == "local"
    # the flow matches alone, without retry or distant-frame handling, follow it too
    _, flowed = track(cap, settings=TrackSettings(source_frame=0, gn=gn, retry_poor=False, distant_iou=0.0))
    assert flowed["iou_per_frame"][3] > max(0.7, metrics["iou_per_frame"][3] + 0.2), flowed["iou_per_frame"]
    assert 3 in flowed["flow_used_frames"] and flowed["flow_matches_kept_per_frame"][3] > 0
    # so do the shape matches (FPFH) alone: a frame the local fit leaves poor is fitted from them too
    _, shaped = track(cap, settings=TrackSettings(source_frame=0, gn=gn, retry_poor=False, distant_iou=0.0, flow=False))
    assert 3 in shaped["feature_frames"] and shaped["feature_matches_per_frame"][3] >= 30
    assert shaped["strategy_per_frame"][3] == "features"
    assert shaped["iou_per_frame"][3] > max(0.7, metrics["iou_per_frame"][3] + 0.2), shaped["iou_per_frame"]
    # a shape-match fit that is not kept (margin 1) leaves the track as it was without it, bit for bit
    plain = TrackSettings(source_frame=0, gn=gn, retry_poor=False, distant_iou=0.0, flow=False)
    tried_only = track(cap, settings=replace(plain, feature_margin=1.0))
    without = track(cap, settings=replace(plain, features=False))
    assert 3 in tried_only[1]["feature_frames"] and "features" not in tried_only[1]["strategy_per_frame"]
    np.testing.assert_array_equal(tried_only[0].trajectory, without[0].trajectory)
    # the lost frames after the jump are poor one after another, and none is mended (margin 1): the shape
    # matches are tried on ``feature_patience`` of them in a row, then no more
    lost = [t for t in without[1]["poor_frames"] if t >= 3]
    for patience in (0, 1, 2):
        _, patient = track(cap, settings=replace(plain, feature_margin=1.0, feature_patience=patience))
        assert len(lost) >= 2 and patient["feature_frames"] == lost[:patience], (lost, patient["feature_frames"])
    # by default the jump is seen before fitting (the silhouettes barely overlap): registered at once as a
    # distant frame (frame 4 too: the constant-velocity prediction repeats the jump), no retry, as well
    _, distant = track(cap, settings=TrackSettings(source_frame=0, gn=gn, flow=False, features=False))
    assert 3 in distant["distant_frames"] and 3 not in distant["retried_frames"]
    # the kept strategy of every frame is in the metrics
    assert retried["strategy_per_frame"][0] == "source" and retried["strategy_per_frame"][1] == "local"
    assert retried["strategy_per_frame"][3] in ("local", "retry")
    assert distant["strategy_per_frame"][3] in ("distant-global", "distant-local")
    assert (distant["strategy_per_frame"][3] == "distant-local") == (3 in distant["distant_local_frames"])
    assert distant["iou_per_frame"][3] > max(0.8, retried["iou_per_frame"][3] - 0.02), distant["iou_per_frame"]


def test_sgd_solver_runs(walk):
    capture, gt = walk
    cap = Capture(depth_m=capture.depth_m[:2], K=capture.K, frame_names=capture.frame_names[:2])
    from transfer4d.track.sgd import SGDSettings

    settings = TrackSettings(solver="sgd", sgd=SGDSettings(iterations=20, points=1000), metrics=False)
    tr, metrics = track(cap, settings=settings)
    assert metrics["solver"] == "sgd" and tr.trajectory.shape[0] == 2 and "iou_mean" not in metrics


def test_ground_truth_track(walk):
    capture, gt = walk
    tr = ground_truth_track(capture, gt)
    assert tr.node_positions.shape == (0, 3) and tr.node_edges.shape == (0, 2)
    assert tr.node_rotations.shape == (capture.num_frames, 0, 3, 3)
    assert tr.node_translations.shape == (capture.num_frames, 0, 3)
    assert np.isfinite(tr.trajectory).all()
    # noise off: the source-frame depth mesh lies on the GT surface, so trajectory[0] ≈ vertices
    assert np.abs(tr.trajectory[0] - tr.vertices).max() < 1e-4
    # every vertex's pixel has a GT face
    px = tr.vertex_pixel
    assert (gt.pixel_face[0][px[:, 0], px[:, 1]] >= 0).all()
    assert tr.faces.max() < tr.vertices.shape[0]
    with pytest.raises(InputError):
        ground_truth_track(capture, gt, source_frame=9)
    with pytest.raises(InputError):
        ground_truth_track(capture, replace(gt, pixel_face=None, pixel_bary=None))


def test_errors(walk):
    capture, _ = walk
    with pytest.raises(InputError):
        track(capture, settings=TrackSettings(source_frame=5))
    with pytest.raises(InputError):
        TrackSettings(solver="adam")
    with pytest.raises(InputError):
        TrackSettings(near_m=2.0, far_m=1.0)
    with pytest.raises(InputError):
        TrackSettings(sigma_m=0)
    for links in (-1, 1.5, True):
        with pytest.raises(InputError, match="bridge-links"):
            TrackSettings(bridge_links=links)
    for weight in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="bridge-weight"):
            TrackSettings(bridge_weight=weight)


def test_constant_velocity_prediction_is_exact_for_constant_motion():
    from transfer4d.kinematics import axis_angle_to_matrix
    from transfer4d.track.frame_fit import predict_constant_velocity

    rng = np.random.default_rng(0)
    g = rng.normal(size=(5, 3))
    step = axis_angle_to_matrix(np.array([0.1, -0.05, 0.2]))
    d = np.array([0.03, 0.0, -0.01])

    def node_maps(k):  # the rigid map x ↦ step^k x + k d, written as per-node (R, T)
        Rk = np.linalg.matrix_power(step, k)
        offset = sum((np.linalg.matrix_power(step, i) @ d for i in range(k)), np.zeros(3))
        return np.tile(Rk, (5, 1, 1)), g @ Rk.T + offset - g

    R2, T2 = node_maps(1)
    R1, T1 = node_maps(2)
    R_pred, T_pred = predict_constant_velocity(R2, T2, R1, T1)
    R3, T3 = node_maps(3)
    np.testing.assert_allclose(R_pred, R3, atol=1e-12)
    np.testing.assert_allclose(T_pred, T3, atol=1e-12)


def test_tracked_frame_segmentation_follows_an_object_beyond_its_predicted_region():
    """A frame without a mask is segmented around the tracked object; an object that moved far (here: a box
    whose previous position covers only its left part) is kept whole, not cut at the predicted region."""
    from transfer4d.track.source import segment_tracked as _segment_tracked

    K = np.array([[100.0, 0.0, 40.0], [0.0, 100.0, 30.0], [0.0, 0.0, 1.0]])
    depth = np.zeros((2, 60, 80))
    depth[:, 20:40, 10:70] = 1.0
    cap = Capture(depth_m=depth, K=K, frame_names=("a", "b"))
    # previous vertices: a 1 m-deep patch projecting onto columns 10..30 only
    u, v = np.meshgrid(np.arange(10, 31), np.arange(20, 40))
    prev = np.stack([(u.ravel() - 40) / 100.0, (v.ravel() - 30) / 100.0, np.ones(u.size)], axis=1)
    settings = TrackSettings(erode_px=0, region_margin_px=2, region_grow=2.0)
    whole = _segment_tracked(cap, 1, prev, settings)
    assert whole.sum() == 20 * 60
    # the default growth (half the region's larger side, 12 px here) bounds it: columns 10..44
    assert _segment_tracked(cap, 1, prev, replace(settings, region_grow=0.5)).sum() == 20 * 35
    cut = _segment_tracked(cap, 1, prev, replace(settings, region_grow=0.0))
    assert cut.sum() < 20 * 30


def test_flow_matches_are_used_only_where_they_say_more_than_the_prediction():
    from transfer4d.track.flow import FlowSettings, Matches
    from transfer4d.track.track import _flow_needed

    rng = np.random.default_rng(0)
    start = rng.uniform(-0.3, 0.3, size=(500, 3))
    vid = np.arange(0, 500, 2)
    gentle = Matches(vid, start[vid] + rng.normal(0, 0.003, size=(vid.size, 3)), vid.size)
    assert not _flow_needed(gentle, start, FlowSettings())  # within a few mm of the prediction
    swung = gentle.points.copy()
    swung[: vid.size // 5] += [0.08, 0.0, 0.0]  # a fifth of them (a leg) 8 cm from where it was predicted
    assert _flow_needed(Matches(vid, swung, vid.size), start, FlowSettings())
    assert _flow_needed(gentle, start, FlowSettings(gate_m=0.0))  # gate off: always
    assert not _flow_needed(None, start, FlowSettings()) and not _flow_needed(Matches.empty(), start, FlowSettings())


def test_stage_packages_export_their_entry_points():
    import transfer4d.skeleton as skeleton_pkg
    import transfer4d.track as track_pkg
    import transfer4d.transfer as transfer_pkg
    from transfer4d.skeleton.skeleton import skeletonize as skeletonize_impl
    from transfer4d.track import TrackSettings as Settings
    from transfer4d.track import run_track as entry

    assert entry is run_track and Settings is TrackSettings
    from transfer4d.transfer.transfer import transfer as transfer_impl

    assert skeleton_pkg.skeletonize is skeletonize_impl and transfer_pkg.run_transfer is transfer_impl
    assert set(track_pkg.__all__) >= {"run_track", "TrackSettings", "load_track", "save_track"}
    with pytest.raises(AttributeError):
        track_pkg.no_such_entry_point  # noqa: B018
