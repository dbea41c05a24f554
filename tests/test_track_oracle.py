"""The IoU ceiling (``iou_oracle_*``), ``--source-frame auto``, and the track command reading only the
source frame's per-pixel truth."""

import json
from dataclasses import replace

import numpy as np
import pytest

from conftest import write_capture_with_truth
from transfer4d.cli import main
from transfer4d.records import Capture, FrameSubset, GroundTruth
from transfer4d.track.evaluate import silhouette_summary
from transfer4d.track.ground_truth import ground_truth_track
from transfer4d.track.source import resolve_source_frame, segment_source, silhouette_medoid_scores
from transfer4d.track.track import TrackSettings, run_track

SIZE = (144, 160)


def _rigid_capture(angles_deg, shifts_m) -> tuple[Capture, GroundTruth]:
    """A creature moved rigidly: rotated about the camera's optical axis (through its centroid) and shifted,
    so almost no surface hidden in frame 0 comes into view. Noise off."""
    from transfer4d.synth.capture import make_synthetic_capture, render_sequence

    capture, gt = make_synthetic_capture(
        family="quadruped", motion="walk", frames=1, vertices=3000, image_size=SIZE, noise="none"
    )
    V0 = gt.vertices[0]
    c = V0.mean(axis=0)
    frames = []
    for a, d in zip(np.deg2rad(angles_deg), shifts_m, strict=True):
        R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        frames.append((V0 - c) @ R.T + c + np.asarray(d))
    V = np.stack(frames)
    rendered = render_sequence(V, gt.faces, capture.K, SIZE)
    T = V.shape[0]
    cap = Capture(depth_m=rendered.depth_m, K=capture.K, frame_names=tuple(f"f{t}" for t in range(T)))
    truth = GroundTruth(
        faces=gt.faces,
        vertices=V,
        rest_vertices=V0,
        pixel_face=rendered.pixel_face,
        pixel_bary=rendered.pixel_bary,
    )
    return cap, truth


@pytest.fixture(scope="module")
def rigid():
    return _rigid_capture([0.0, 3.0, 6.0, 9.0], [(0, 0, 0), (0.01, 0, 0), (0.02, 0.005, 0), (0.03, 0.01, 0)])


def test_oracle_equals_the_ground_truth_track_and_bounds_the_tracker(rigid):
    capture, gt = rigid
    out = run_track(capture, settings=TrackSettings(source_frame=0), gt=gt)
    m = out.metrics
    assert len(m["iou_oracle_per_frame"]) == capture.num_frames
    # the oracle IS the IoU of the ground-truth track of the same source mesh, on the same masks
    gt_track = ground_truth_track(capture, gt, source_frame=0, mask=out.masks[0])
    gt_iou = silhouette_summary(gt_track, capture, out.masks)
    np.testing.assert_allclose(m["iou_oracle_per_frame"], gt_iou["iou_per_frame"], atol=1e-9)
    assert m["iou_oracle_mean"] == pytest.approx(gt_iou["iou_mean"], abs=1e-9)
    assert m["iou_oracle_min"] == pytest.approx(min(gt_iou["iou_per_frame"]), abs=1e-9)
    assert m["iou_oracle_per_frame"][0] == pytest.approx(m["iou_per_frame"][0])  # same mesh, source frame
    assert m["iou_oracle_mean"] > 0.9  # rigid in-plane motion: almost nothing new comes into view
    assert m["iou_vs_oracle"] == pytest.approx(m["iou_mean"] / m["iou_oracle_mean"])
    assert 0.9 < m["iou_vs_oracle"] < 1.05
    # only the source frame's pixel correspondence is used
    s = FrameSubset(gt.pixel_face[:1], [0], capture.num_frames)
    b = FrameSubset(gt.pixel_bary[:1], [0], capture.num_frames)
    m1 = run_track(capture, settings=TrackSettings(source_frame=0), gt=replace(gt, pixel_face=s, pixel_bary=b)).metrics
    assert m1["iou_oracle_per_frame"] == m["iou_oracle_per_frame"]
    assert m1["track_err_per_frame_m"] == m["track_err_per_frame_m"]
    # no silhouette metrics → no oracle either; the error metrics stay
    m2 = run_track(capture, settings=TrackSettings(source_frame=0, metrics=False), gt=gt).metrics
    assert "iou_oracle_mean" not in m2 and "iou_vs_oracle" not in m2 and "track_err_rel" in m2


def test_oracle_is_below_one_when_the_source_frame_hides_surface():
    """Turning about a vertical axis brings the far side into view: the ceiling drops below 1."""
    capture, gt = _rigid_capture([0.0, 0.0], [(0, 0, 0), (0, 0, 0)])
    c = gt.vertices[0].mean(axis=0)
    a = np.deg2rad(60.0)
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    from transfer4d.synth.capture import render_sequence

    V = np.stack([gt.vertices[0], (gt.vertices[0] - c) @ R.T + c])
    r = render_sequence(V, gt.faces, capture.K, SIZE)
    capture = replace(capture, depth_m=r.depth_m)
    gt = replace(gt, vertices=V, pixel_face=r.pixel_face, pixel_bary=r.pixel_bary)
    m = run_track(capture, settings=TrackSettings(), gt=gt).metrics
    assert m["iou_oracle_per_frame"][0] > 0.95 and m["iou_oracle_per_frame"][1] < 0.95


def test_auto_source_frame_is_the_medoid_of_the_silhouettes_not_an_odd_first_frame():
    """Frame 0 in an odd pose (turned 90° in the image plane), the others alike and moving across the image:
    the medoid is one of the alike frames, not an end of their turn; translation does not count."""
    angles = [90.0, 0.0, 5.0, 10.0, 15.0, 20.0]
    shifts = [(0, 0, 0), (-0.06, 0, 0), (-0.03, 0, 0), (0.0, 0, 0), (0.03, 0, 0), (0.06, 0, 0)]
    capture, _ = _rigid_capture(angles, shifts)
    masks = [segment_source(capture, TrackSettings(source_frame=t)).mask for t in range(6)]
    scores = silhouette_medoid_scores(masks, masks)
    best = int(np.argmax(scores))
    assert best in (2, 3, 4) and scores[0] < scores[1:].min()
    assert resolve_source_frame(capture, TrackSettings(source_frame="auto")) == best
    assert resolve_source_frame(capture, TrackSettings()) == best  # "auto" is the default
    assert resolve_source_frame(capture, TrackSettings(source_frame=1)) == 1
    # a picked pixel was read off frame 0: with --pick, "auto" is frame 0
    assert resolve_source_frame(capture, TrackSettings(pick=(70, 80))) == 0
    out = run_track(capture, settings=TrackSettings(metrics=False))
    assert out.track.source_frame == best and out.metrics["source_frame"] == best and out.metrics["source_frame_auto"]


def test_auto_source_frame_keeps_frame_0_when_the_medoid_is_barely_better(monkeypatch):
    """Frames all but alike (turned by 0.2° a frame): the medoid is a frame in the middle, but frame 0 scores
    within ``AUTO_SOURCE_MARGIN`` of it and stays the source; with the margin at 0 the medoid is taken."""
    import transfer4d.track.source as tt

    capture, _ = _rigid_capture([0.0, 0.2, 0.4, 0.6, 0.8], [(0, 0, 0)] * 5)
    masks = [segment_source(capture, TrackSettings(source_frame=t)).mask for t in range(5)]
    scores = silhouette_medoid_scores(masks, masks)
    best = int(np.argmax(scores))
    assert best != 0 and scores[0] >= scores[best] - tt.AUTO_SOURCE_MARGIN
    assert resolve_source_frame(capture, TrackSettings()) == 0
    monkeypatch.setattr(tt, "AUTO_SOURCE_MARGIN", 0.0)
    assert resolve_source_frame(capture, TrackSettings()) == best


def test_medoid_scores_ignore_translation_and_leave_empty_frames_out():
    H, W = 60, 80
    rows, cols = np.mgrid[:H, :W]
    square = lambda r, c, half: (np.abs(rows - r) <= half) & (np.abs(cols - c) <= half)  # noqa: E731
    masks = [square(30, 40, 10), square(12, 15, 10), square(45, 60, 10), np.zeros((H, W), bool)]
    scores = silhouette_medoid_scores(masks, masks)
    # the three squares are one shape wherever they lie: each overlaps the other two fully, the empty one not
    np.testing.assert_allclose(scores[:3], 2 / 3)
    assert scores[3] == -1.0
    # a candidate that is not one of the references is compared with all of them
    np.testing.assert_allclose(silhouette_medoid_scores([square(20, 20, 10)], masks[:3]), 1.0)


def test_auto_source_frame_on_a_long_capture_uses_a_grid_and_refines():
    """More frames than the grid: an ellipse that stretches and relaxes; the grid's medoid, refined, is as good
    (mean IoU with every frame) as the best of all frames within a small margin, from few segmentations."""
    import transfer4d.track.source as tt

    H, W, T = 48, 64, 100
    rows, cols = np.mgrid[:H, :W]
    stretch = 1.0 + 0.8 * np.sin(np.linspace(0.0, 1.3 * np.pi, T)) ** 2
    inside = ((cols - W / 2) / (9.0 * stretch[:, None, None])) ** 2 + ((rows - H / 2) / 9.0) ** 2 < 1
    depth = np.where(inside, 1.0, 3.0)
    K = np.array([[60.0, 0, W / 2], [0, 60.0, H / 2], [0, 0, 1]])
    capture = Capture(depth_m=depth.astype(np.float32), K=K, frame_names=tuple(f"f{t}" for t in range(T)))
    calls = []
    real = tt.segment_source

    def counting(cap, settings, scene=None):
        calls.append(settings.source_frame)
        return real(cap, settings, scene)

    tt.segment_source = counting
    try:
        best = resolve_source_frame(capture, TrackSettings(source_frame="auto", near_m=0.5, far_m=2.0))
    finally:
        tt.segment_source = real
    masks = [real(capture, TrackSettings(source_frame=t, near_m=0.5, far_m=2.0)).mask for t in range(T)]
    every = silhouette_medoid_scores(masks, masks)
    assert every[best] > every.max() - 0.01 and best % -(-T // tt.AUTO_SOURCE_GRID) != 0
    assert len(set(calls)) <= tt.AUTO_SOURCE_GRID + 2 * 2


@pytest.mark.parametrize("value", ["foo", "-1", "1.5"])
def test_bad_source_frame_settings(value):
    from transfer4d.errors import InputError

    with pytest.raises(InputError, match="--source-frame"):
        TrackSettings(source_frame=value if value == "foo" else float(value))


# --- the command ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory):
    capture, gt = _rigid_capture([0.0, 2.0, 4.0], [(0, 0, 0), (0, 0, -0.15), (0.01, 0, -0.05)])
    return write_capture_with_truth(tmp_path_factory.mktemp("cap"), capture, gt)


def test_cli_track_reports_errors_and_oracle_with_auto_source(capture_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["track", str(capture_dir), "-o", str(out), "--source-frame", "auto", "--iterations", "4"]) == 0
    assert "track error" in capsys.readouterr().out
    m = json.loads((out / "track_metrics.json").read_text())
    # frame 1 is nearest the camera (largest), frame 0 farthest: the medoid is the one between, frame 2
    assert m["source_frame"] == 2 and m["source_frame_auto"] is True and m["source_frame_select_s"] >= 0
    for key in ("track_err_mean_m", "track_err_rel", "iou_oracle_mean", "iou_oracle_min", "iou_vs_oracle"):
        assert np.isfinite(m[key]), key
    assert m["track_err_rel"] < 0.05 and m["iou_oracle_mean"] > 0.9
    # --frames with a source frame beyond frame 0: the truth of that frame only, cut to the first frames
    out2 = tmp_path / "out2"
    args = ["track", str(capture_dir), "-o", str(out2), "--source-frame", "1", "--frames", "2", "--iterations", "4"]
    assert main(args) == 0
    m2 = json.loads((out2 / "track_metrics.json").read_text())
    assert m2["frames"] == 2 and m2["source_frame_auto"] is False and len(m2["track_err_per_frame_m"]) == 2


def test_cli_track_builds_the_scene_once(capture_dir, tmp_path, monkeypatch):
    """A capture without masks: choosing the source frame and tracking share one scene model (0.7 s at 640×576)."""
    import transfer4d.track.source as tt

    calls = []
    real = tt.build_scene
    monkeypatch.setattr(tt, "build_scene", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert main(["track", str(capture_dir), "-o", str(tmp_path / "out"), "--iterations", "2"]) == 0
    assert len(calls) == 1


@pytest.mark.parametrize(
    ("value", "message"), [("foo", "'auto'"), ("-1", "≥ 0"), ("7", "out of range"), ("2.5", "'auto'")]
)
def test_cli_bad_source_frame_is_one_line_exit_2(capture_dir, tmp_path, capsys, value, message):
    assert main(["track", str(capture_dir), "-o", str(tmp_path / "x"), "--source-frame", value]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("t4d: error:") and "\n" not in err and message in err


def test_run_passes_auto_through(tmp_path, capsys):
    from transfer4d.pipeline import STAGES, resolve_settings, settings_to_args

    settings = resolve_settings(STAGES["track"], {"source_frame": "auto"})
    assert settings["source_frame"] == "auto"
    args = settings_to_args(STAGES["track"], settings)
    assert args[args.index("--source-frame") + 1] == "auto"
    assert resolve_settings(STAGES["track"], {})["source_frame"] == "auto"  # the default
    assert main(["run", str(tmp_path), "--target", "gt", "-o", str(tmp_path / "o"), "--source-frame", "x"]) == 2
    assert capsys.readouterr().err.startswith("t4d: error: --source-frame")
