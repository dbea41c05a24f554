"""t4d import / info / run on recordings written in the cameras' formats (tests/recorders.py)."""

import json
import os

import numpy as np
import pytest
from PIL import Image

from recorders import Rig, k4a_rig, scene_frames, write_k4a_mkv, write_realsense_bag
from transfer4d.cli import main
from transfer4d.io.capture import read_capture
from transfer4d.io.intrinsics import read_intrinsics


@pytest.fixture(scope="module")
def mkv(tmp_path_factory):
    rig = k4a_rig()
    depth, color = scene_frames(rig, 5, empty_first=1)
    times = [0.5 + i / 30 for i in range(5)]
    path = write_k4a_mkv(tmp_path_factory.mktemp("mkv") / "rec.mkv", rig, depth, times, color, times)
    return path, rig, depth


def test_import_writes_a_capture_folder_that_reads_back_exactly(mkv, tmp_path, capsys):
    path, rig, depth = mkv
    out = tmp_path / "cap"
    assert main(["import", str(path), "-o", str(out)]) == 0
    assert "imported 4 frames, 4 with colour (30.00 fps)" in capsys.readouterr().out
    names = sorted(p.name for p in (out / "depth").iterdir())
    assert names == [f"frame_{i:06d}.png" for i in range(4)]
    for i, name in enumerate(names):
        assert np.array_equal(np.asarray(Image.open(out / "depth" / name)), depth[i + 1])  # bit for bit
    assert (out / "color" / names[0]).is_file()
    np.testing.assert_allclose(read_intrinsics(out / "intrinsics.json").K, rig.depth_K)
    info = json.loads((out / "capture.json").read_text())
    assert info["format"] == "Azure Kinect MKV" and info["skipped_without_depth"] == 1
    assert (
        info["frames"] == 4 and len(info["frame_times_s"]) == 4 and info["depth_distortion"]["model"] == "brown_conrady"
    )
    capture = read_capture(out)
    assert capture.fps == pytest.approx(30.0, rel=1e-3) and capture.color.shape == (4, *rig.depth_hw, 3)
    direct = read_capture(path)
    assert np.array_equal(capture.depth_m, direct.depth_m) and np.array_equal(capture.color, direct.color)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder left


def test_import_trims_refuses_to_overwrite_and_leaves_nothing_on_error(mkv, tmp_path, capsys):
    path, _, depth = mkv
    out = tmp_path / "cap"
    assert main(["import", str(path), "-o", str(out), "--start", "1", "--step", "2", "--no-color"]) == 0
    assert sorted(p.name for p in (out / "depth").iterdir()) == ["frame_000001.png", "frame_000003.png"]
    assert not (out / "color").exists()
    assert json.loads((out / "capture.json").read_text())["fps"] == pytest.approx(15.0, rel=1e-3)
    assert main(["import", str(path), "-o", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    bad = write_k4a_mkv(tmp_path / "bad.mkv", k4a_rig(), depth, [0.5 + i / 30 for i in range(5)], short_depth_frame=3)
    assert main(["import", str(bad), "-o", str(tmp_path / "never")]) == 2
    assert "bad.mkv: the depth frame at 0.600 s has" in capsys.readouterr().err
    assert not (tmp_path / "never").exists() and not list(tmp_path.glob(".never*"))
    assert main(["import", str(tmp_path), "-o", str(tmp_path / "x")]) == 2
    assert main(["import", str(tmp_path / "notes.txt"), "-o", str(tmp_path / "x")]) == 2
    assert "reads RealSense .bag and Azure Kinect .mkv" in capsys.readouterr().err


def test_info_reports_the_recording(mkv, capsys):
    path, _, _ = mkv
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "recording   Azure Kinect MKV" in out and "b16g 320×288, 5 frames, 30.00 fps" in out
    assert "MJPG 1280×720" in out and "skipped   1 leading frame(s)" in out and "registered to depth" in out


def test_info_and_import_of_a_bag_with_a_gap(tmp_path, capsys):
    from recorders import realsense_rig

    rig = realsense_rig()
    depth, color = scene_frames(rig, 4)
    times = [10.0, 10.0 + 1 / 30, 10.0 + 2 / 30, 10.0 + 5 / 30]  # two frames dropped before the last
    path = write_realsense_bag(tmp_path / "rec.bag", rig, depth, times, color, times, color_encoding="bgr8")
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "recording   RealSense bag (Intel RealSense D435)" in out and "mono16 424×240, 4 frames" in out
    assert "1 gap(s), ~2 dropped frame(s)" in out and "bgr8 640×360" in out
    assert main(["import", str(path), "-o", str(tmp_path / "cap")]) == 0
    info = json.loads((tmp_path / "cap" / "capture.json").read_text())
    assert info["format"] == "RealSense bag" and info["frames_with_color"] == 4 and info["depth_scale"] == 0.001
    for i in range(4):
        assert np.array_equal(np.asarray(Image.open(tmp_path / "cap" / "depth" / f"frame_{i:06d}.png")), depth[i])


def _synthetic_rig(capture, color_hw=None) -> Rig:
    """The synthetic capture's camera as both depth and colour camera (no distortion, no baseline)."""
    hw = capture.image_size
    return Rig(
        depth_K=capture.K,
        depth_hw=hw,
        depth_coeffs=np.zeros(8),
        color_K=capture.K,
        color_hw=color_hw or hw,
        color_coeffs=np.zeros(8),
        rotation=np.eye(3),
        translation=np.zeros(3),
    )


@pytest.mark.parametrize("fmt", ["bag", "mkv"])
def test_run_takes_a_recording(tmp_path, fmt):
    """`t4d run REC --target gt`: a synthetic creature recorded as a .bag (with colour) or .mkv (depth only),
    its truth beside it; the frame rate comes from the recording."""
    from conftest import write_capture_with_truth
    from transfer4d.artefacts import load_npz
    from transfer4d.synth.capture import make_synthetic_capture

    capture, gt = make_synthetic_capture(frames=4, vertices=5000, image_size=(288, 320), noise="none")
    write_capture_with_truth(tmp_path / "synth", capture, gt)
    depth = [np.rint(d * 1000).astype(np.uint16) for d in capture.depth_m]
    times = [2.0 + i / 15 for i in range(len(depth))]  # 15 fps
    rig = _synthetic_rig(capture)
    path = tmp_path / "synth" / f"rec.{fmt}"
    if fmt == "bag":
        color = [np.dstack([np.clip(d // 8, 0, 255).astype(np.uint8)] * 3) for d in depth]
        write_realsense_bag(path, rig, depth, times, color, times)
    else:
        write_k4a_mkv(path, rig, depth, times)
    out = tmp_path / "out"
    viewer = [] if fmt == "bag" else ["--no-viewer"]  # the viewer reads the recording again, for its depth frames
    assert main(["run", str(path), "--target", "gt", "-o", str(out), *viewer]) == 0
    assert (out / "result.glb").is_file() and (out / "index.html").is_file() == (fmt == "bag")
    assert float(load_npz(out / "track.npz")["fps"]) == pytest.approx(15.0, rel=1e-3)
    metrics = json.loads((out / "track_metrics.json").read_text())
    assert metrics["frames"] == 4 and metrics["iou_mean"] > 0.8


@pytest.fixture(scope="module")
def small_recordings(tmp_path_factory):
    """A 3-frame .bag and .mkv of the synthetic creature's camera (small, for byte-level fuzzing)."""
    from transfer4d.synth.capture import make_synthetic_capture

    capture, _ = make_synthetic_capture(frames=3, vertices=2000, image_size=(288, 320), noise="none")
    depth = [np.rint(d * 1000).astype(np.uint16) for d in capture.depth_m]
    color = [np.dstack([np.clip(d // 8, 0, 255).astype(np.uint8)] * 3) for d in depth]
    times = [0.1 + i / 30 for i in range(3)]
    root = tmp_path_factory.mktemp("fuzz")
    rig = _synthetic_rig(capture)
    return {
        "bag": write_realsense_bag(root / "rec.bag", rig, depth, times, color, times).read_bytes(),
        "mkv": write_k4a_mkv(root / "rec.mkv", rig, depth, times).read_bytes(),
    }


@pytest.mark.parametrize("fmt", ["bag", "mkv"])
def test_damaged_recordings_give_one_line_errors_never_a_traceback(small_recordings, tmp_path, fmt):
    """Random byte damage anywhere in the file: either the frames that survive, or an InputError naming the file."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from transfer4d.errors import InputError
    from transfer4d.io.recording import read_recording

    data = small_recordings[fmt]

    @settings(
        max_examples=int(os.environ.get("T4D_FUZZ_EXAMPLES", 25)),
        deadline=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture],
    )
    @given(st.lists(st.tuples(st.integers(0, len(data) - 1), st.integers(0, 255)), min_size=1, max_size=8),
           st.integers(0, len(data) // 2))  # fmt: skip
    def damaged(flips, cut):
        blob = bytearray(data[: len(data) - cut])
        for at, value in flips:
            if at < len(blob):
                blob[at] = value
        path = tmp_path / f"damaged.{fmt}"
        path.write_bytes(bytes(blob))
        try:
            capture, _ = read_recording(path)
        except InputError as exc:
            assert str(path) in str(exc) and "\n" not in str(exc)
        else:
            assert capture.num_frames >= 1 and np.isfinite(capture.depth_m).all()

    damaged()
