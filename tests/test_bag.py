"""RealSense .bag: files in librealsense's topic layout, written by tests/recorders.py with rosbags, read back."""

import numpy as np
import pytest

from recorders import realsense_rig, scene_frames, truth_color_pixels, write_realsense_bag
from transfer4d.errors import InputError
from transfer4d.io.recording import RecordingReader, read_recording

FRAMES = 4


@pytest.fixture(scope="module")
def scene():
    rig = realsense_rig()
    depth, color = scene_frames(rig, FRAMES, empty_first=1)
    return rig, depth, color


def _times(n, start=1.5):
    return [start + i / 30 for i in range(n)]


@pytest.mark.parametrize("color_encoding", ["rgb8", "bgr8", "bgra8"])
def test_depth_bit_for_bit_and_colour_registered(scene, tmp_path, color_encoding):
    rig, depth, color = scene
    path = write_realsense_bag(
        tmp_path / "rec.bag", rig, depth, _times(FRAMES), color, _times(FRAMES, 1.501), color_encoding=color_encoding
    )
    capture, report = read_recording(path)
    assert capture.num_frames == FRAMES - 1 and report.skipped_without_depth == 1
    assert np.array_equal(np.rint(capture.depth_m / 0.001).astype(np.uint16), np.stack(depth[1:]))
    np.testing.assert_allclose(capture.K, rig.depth_K)
    assert report.device == "Intel RealSense D435" and report.depth_scale == 0.001
    for k in range(capture.num_frames):
        _, truth, seen = truth_color_pixels(rig, depth[k + 1], k + 1)
        error = np.abs(capture.color[k].astype(float) - truth)[seen]
        assert np.median(error) < 1.0
    assert {s["stream"]: s["encoding"] for s in report.streams} == {"depth": "mono16", "color": color_encoding}


def test_depth_unit_from_newer_writers_trailing_float(scene, tmp_path):
    rig, depth, _ = scene
    path = write_realsense_bag(
        tmp_path / "rec.bag",
        rig,
        depth,
        _times(FRAMES),
        units_option=False,
        trailing_units=True,
        depth_encoding="16UC1",
    )
    capture, report = read_recording(path)
    assert report.depth_scale == pytest.approx(0.001) and capture.depth_m.max() == pytest.approx(depth[1].max() / 1000)


def test_bad_bags_name_the_file_and_what_is_missing(scene, tmp_path):
    rig, depth, color = scene
    no_depth = write_realsense_bag(
        tmp_path / "nodepth.bag", rig, depth, _times(FRAMES), color, _times(FRAMES), with_depth=False
    )
    with pytest.raises(InputError, match=r"nodepth.bag: no depth stream .*Color_0/image/data"):
        RecordingReader(no_depth)
    whole = write_realsense_bag(tmp_path / "whole.bag", rig, depth, _times(FRAMES)).read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(whole[: len(whole) // 2])
    with pytest.raises(InputError, match="cut.bag"):
        list(RecordingReader(cut).frames())
    garbage = tmp_path / "garbage.bag"
    garbage.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 100)
    with pytest.raises(InputError, match="garbage.bag"):
        list(RecordingReader(garbage).frames())
    with pytest.raises(InputError, match="no such recording"):
        RecordingReader(tmp_path / "absent.bag")
