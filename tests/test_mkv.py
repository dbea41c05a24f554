"""Azure Kinect .mkv: files in k4arecorder's layout, written by tests/recorders.py, read back against their truth."""

import json

import numpy as np
import pytest

from recorders import k4a_rig, scene_frames, truth_color_pixels, write_k4a_mkv
from transfer4d.errors import InputError
from transfer4d.io.capture import read_capture
from transfer4d.io.recording import MAX_COLOR_OFFSET_S, RecordingReader, Selection, read_recording

FRAMES = 5


@pytest.fixture(scope="module")
def scene():
    rig = k4a_rig()
    depth, color = scene_frames(rig, FRAMES, empty_first=1)
    return rig, depth, color


def _times(n, rate=30.0, start=0.25):
    return [start + i / rate for i in range(n)]


def test_depth_is_read_bit_for_bit_with_the_mode_intrinsics(scene, tmp_path):
    rig, depth, color = scene
    path = write_k4a_mkv(tmp_path / "rec.mkv", rig, depth, _times(FRAMES), color, _times(FRAMES))
    capture, report = read_recording(path)
    assert capture.num_frames == FRAMES - 1 and report.skipped_without_depth == 1  # the empty first frame
    raw = np.rint(capture.depth_m / 0.001).astype(np.uint16)
    assert np.array_equal(raw, np.stack(depth[1:]))
    np.testing.assert_allclose(capture.K, rig.depth_K, atol=1e-9)
    assert capture.frame_names[0] == "frame_000000" and capture.fps == pytest.approx(30.0, rel=1e-3)
    streams = {s["stream"]: s for s in report.streams}
    assert streams["depth"]["encoding"] == "b16g" and streams["depth"]["frames"] == FRAMES
    assert streams["color"]["encoding"] == "MJPG" and streams["color"]["gaps"] == 0
    assert "Azure Kinect 000123456789" in report.lines()[0]


@pytest.mark.parametrize("color_format", ["MJPG", "BGRA", "NV12"])
def test_colour_is_registered_to_depth(scene, tmp_path, color_format):
    rig, depth, color = scene
    path = write_k4a_mkv(
        tmp_path / "rec.mkv", rig, depth[:3], _times(3), color[:3], _times(3), color_format=color_format
    )
    capture, _ = read_recording(path)
    tolerance = {"MJPG": 2.0, "BGRA": 1.0, "NV12": 3.0}[color_format]  # lossy formats lose a little
    for k, t in enumerate((1, 2)):
        _, truth, seen = truth_color_pixels(rig, depth[t], t)
        error = np.abs(capture.color[k].astype(float) - truth)[seen]
        assert np.median(error) < tolerance, (color_format, np.median(error))


def test_colour_at_another_rate_takes_the_nearest_frame_and_gaps_are_reported(scene, tmp_path):
    rig, depth, color = scene
    depth_times = _times(FRAMES)
    depth_times[3:] = [t + 3 / 30 for t in depth_times[3:]]  # three depth frames dropped before frame 3
    color_times = _times(3, rate=15.0, start=0.251)  # colour at 15 fps
    path = write_k4a_mkv(tmp_path / "rec.mkv", rig, depth, depth_times, color[:3], color_times)
    reader = RecordingReader(path)
    frames = list(reader.frames())
    report = reader.report()
    depth_stream = next(s for s in report.streams if s["stream"] == "depth")
    assert depth_stream["gaps"] == 1 and depth_stream["dropped_frames"] == 3
    assert next(s for s in report.streams if s["stream"] == "color")["rate_hz"] == pytest.approx(15.0, rel=1e-3)
    for frame, time_s in zip(frames, depth_times[1:], strict=True):  # frame 0 has no depth: skipped
        nearest = min(abs(c - time_s) for c in color_times)
        if nearest <= MAX_COLOR_OFFSET_S:
            assert frame.color_offset_s == pytest.approx(nearest, abs=2e-6) and frame.color is not None
        else:
            assert frame.color is None
    assert frames[-1].color is None  # 0.1 s after the last colour frame
    assert "gap" in "\n".join(report.lines())


def test_selection_keeps_start_end_step(scene, tmp_path):
    rig, depth, _ = scene
    path = write_k4a_mkv(tmp_path / "rec.mkv", rig, depth, _times(FRAMES))
    capture, report = read_recording(path, selection=Selection(start=1, end=4, step=2))
    assert capture.frame_names == ("frame_000001", "frame_000003")
    assert capture.color is None and capture.fps == pytest.approx(15.0, rel=1e-3)
    assert np.array_equal(np.rint(capture.depth_m[1] * 1000).astype(np.uint16), depth[4])
    with pytest.raises(InputError, match="start < end"):
        Selection(start=3, end=2)


def test_read_capture_takes_a_recording_and_refuses_intrinsics(scene, tmp_path):
    rig, depth, _ = scene
    path = write_k4a_mkv(tmp_path / "rec.mkv", rig, depth, _times(FRAMES))
    capture = read_capture(path)
    assert capture.num_frames == FRAMES - 1 and capture.source == str(path)
    assert read_capture(path, depth_scale=0.002).depth_m.max() == pytest.approx(2 * capture.depth_m.max())
    with pytest.raises(InputError, match="own calibration"):
        read_capture(path, intrinsics=tmp_path / "K.txt")


def test_bad_files_name_the_file_and_what_is_missing(scene, tmp_path):
    rig, depth, color = scene
    cases = {
        "no_calibration": dict(calibration=None),
        "bad_calibration": dict(calibration=b"{not json"),
        "no_depth": dict(depth_track=False),
    }
    messages = {}
    for name, kwargs in cases.items():
        path = write_k4a_mkv(tmp_path / f"{name}.mkv", rig, depth, _times(FRAMES), **kwargs)
        with pytest.raises(InputError) as info:
            list(RecordingReader(path).frames())
        messages[name] = str(info.value)
        assert str(path) in messages[name]
    assert "calibration.json" in messages["no_calibration"]
    assert "calibration" in messages["bad_calibration"]
    assert "no DEPTH track" in messages["no_depth"]
    no_color_camera = json.loads(__import__("recorders").k4a_calibration_json(rig).rstrip(b"\0"))
    no_color_camera["CalibrationInformation"]["Cameras"].pop()
    path = write_k4a_mkv(
        tmp_path / "c.mkv",
        rig,
        depth,
        _times(FRAMES),
        color,
        _times(FRAMES),
        calibration=json.dumps(no_color_camera).encode(),
    )
    with pytest.raises(InputError, match="no colour camera"):
        RecordingReader(path)
    garbage = tmp_path / "garbage.mkv"
    garbage.write_bytes(b"\x1a\x45\xdf\xa3 this is not matroska" * 10)
    with pytest.raises(InputError, match="garbage.mkv"):
        list(RecordingReader(garbage).frames())


def test_a_truncated_file_gives_its_complete_frames_and_a_warning(scene, tmp_path, caplog):
    rig, depth, _ = scene
    path = write_k4a_mkv(tmp_path / "cut.mkv", rig, depth, _times(FRAMES), truncate_bytes=250_000)
    capture, _ = read_recording(path)
    assert "cut.mkv: the file ends" in caplog.text
    assert capture.num_frames == FRAMES - 2  # the last depth frame was cut
    assert np.array_equal(np.rint(capture.depth_m / 0.001).astype(np.uint16), np.stack(depth[1:-1]))
    header_only = write_k4a_mkv(
        tmp_path / "head.mkv", rig, depth, _times(FRAMES), truncate_bytes=len(path.read_bytes()) + 250_000 - 3000
    )
    with pytest.raises(InputError, match="head.mkv"):
        read_recording(header_only)
