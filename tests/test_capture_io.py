import json

import numpy as np
import pytest
from PIL import Image

from conftest import MOOSE, requires_moose, write_depth_folder
from transfer4d.camera import backproject_image, project
from transfer4d.errors import InputError
from transfer4d.io.capture import read_capture, write_capture_folder


def test_reads_folder_in_numeric_order(tmp_path):
    frames = np.stack([np.full((4, 5), 1000 + t, dtype=np.uint16) for t in range(3)])
    write_depth_folder(tmp_path, frames, names=["f10", "f2", "f1"])
    cap = read_capture(tmp_path)
    assert cap.frame_names == ("f1", "f2", "f10")
    assert np.allclose(cap.depth_m[:, 0, 0], [1.002, 1.001, 1.0])  # f1 holds 1002 mm
    assert cap.depth_m.dtype == np.float32
    assert cap.masks is None


def test_depth_scale(small_capture_dir):
    cap = read_capture(small_capture_dir, depth_scale=0.0001)
    assert np.isclose(cap.depth_m.max(), 0.15)


@requires_moose
def test_moose_pair_loads_and_backprojects():
    cap = read_capture(MOOSE)
    assert cap.num_frames == 2 and cap.image_size == (500, 512)
    assert np.isclose(cap.K[0, 0], 443.67694, atol=1e-4)
    points = backproject_image(cap.depth_m[0], cap.K)
    valid = cap.depth_m[0] > 0
    assert valid.sum() > 10000
    rows, cols = np.nonzero(valid)
    uv, z = project(points[valid], cap.K)
    assert np.allclose(uv[:, 0], cols, atol=1e-6) and np.allclose(uv[:, 1], rows, atol=1e-6)
    assert np.allclose(z, cap.depth_m[0][valid])
    assert 0.5 < np.median(z) < 4.0  # a moose a few metres away


def _expect(path, message, **kw):
    with pytest.raises(InputError, match=message):
        read_capture(path, **kw)


def test_empty_folder(tmp_path):
    (tmp_path / "depth").mkdir()
    _expect(tmp_path, "no depth frames")


def test_missing_folder_and_depth_dir(tmp_path):
    _expect(tmp_path / "nope", "no such capture")
    _expect(tmp_path, "no depth/ folder")


def test_8bit_png_rejected(tmp_path):
    write_depth_folder(tmp_path, np.zeros((1, 4, 4), dtype=np.uint16))
    Image.fromarray(np.zeros((4, 4), dtype=np.uint8)).save(tmp_path / "depth" / "frame_1.png")
    _expect(tmp_path, r"frame_1.png: L 8-bit image")


def test_rgb_png_rejected(tmp_path):
    (tmp_path / "depth").mkdir()
    Image.fromarray(np.zeros((4, 4, 3), dtype=np.uint8)).save(tmp_path / "depth" / "0.png")
    np.savetxt(tmp_path / "intrinsics.txt", np.eye(3))
    _expect(tmp_path, r"0.png: RGB colour image")


def test_frames_of_different_sizes(tmp_path):
    write_depth_folder(tmp_path, np.zeros((1, 4, 4), dtype=np.uint16))
    Image.fromarray(np.zeros((5, 4), dtype=np.uint16)).save(tmp_path / "depth" / "frame_9.png")
    _expect(tmp_path, r"frame_9.png: frame size 4×5 differs from frame_0.png \(4×4\)")


def test_unreadable_file(tmp_path):
    write_depth_folder(tmp_path, np.zeros((1, 4, 4), dtype=np.uint16))
    (tmp_path / "depth" / "frame_3.png").write_bytes(b"not a png")
    _expect(tmp_path, r"frame_3.png: unreadable image")


def test_mask_size_mismatch(small_capture_dir):
    (small_capture_dir / "mask").mkdir()
    Image.fromarray(np.zeros((5, 5), dtype=np.uint8)).save(small_capture_dir / "mask" / "frame_1.png")
    _expect(
        small_capture_dir, r"frame_1.png: mask size 5×5 differs from its depth frame frame_1.png \(32×24\)"
    )


def test_partial_masks(small_capture_dir):
    (small_capture_dir / "mask").mkdir()
    m = np.zeros((24, 32), dtype=np.uint8)
    m[8:10, 10:12] = 255
    Image.fromarray(m).save(small_capture_dir / "mask" / "mask_0001.png")  # pairs by number with frame_1
    cap = read_capture(small_capture_dir)
    assert cap.mask_present.tolist() == [False, True, False]
    assert cap.masks[1].sum() == 4 and cap.masks[0].sum() == 0


def test_missing_intrinsics(tmp_path):
    write_depth_folder(tmp_path, np.zeros((1, 4, 4), dtype=np.uint16), K=None)
    _expect(tmp_path, "no intrinsics file found")


def test_intrinsics_size_mismatch(tmp_path):
    write_depth_folder(tmp_path, np.zeros((1, 4, 4), dtype=np.uint16), K=None)
    (tmp_path / "intrinsics.json").write_text(
        json.dumps({"fx": 5, "fy": 5, "cx": 2, "cy": 2, "width": 640, "height": 480})
    )
    _expect(tmp_path, "intrinsics are for 640×480 images but the depth frames are 4×4")


def test_explicit_intrinsics_overrides(small_capture_dir, tmp_path):
    K = np.array([[99.0, 0, 1], [0, 99.0, 2], [0, 0, 1]])
    np.savetxt(tmp_path / "k.txt", K)
    assert np.allclose(read_capture(small_capture_dir, intrinsics=tmp_path / "k.txt").K, K)


def test_npy_and_npz_stacks(tmp_path):
    stack = np.full((2, 6, 7), 2000, dtype=np.uint16)
    np.save(tmp_path / "d.npy", stack)
    np.savetxt(tmp_path / "intrinsics.txt", np.array([[5.0, 0, 3], [0, 5.0, 3], [0, 0, 1]]))
    cap = read_capture(tmp_path / "d.npy")
    assert cap.depth_m.shape == (2, 6, 7) and np.isclose(cap.depth_m.max(), 2.0)
    np.savez(tmp_path / "s.npz", depth=stack.astype(np.float32) / 1000, K=np.eye(3) * 5 + np.diag([0, 0, -4]))
    cap = read_capture(tmp_path / "s.npz")
    assert np.isclose(cap.depth_m.max(), 2.0) and cap.K[0, 0] == 5
    np.savez(tmp_path / "bad.npz", a=stack, b=stack)
    _expect(tmp_path / "bad.npz", "needs a 'depth' array")
    np.save(tmp_path / "bad.npy", np.zeros((2, 2, 2, 2)))
    _expect(tmp_path / "bad.npy", "must be")


def test_write_read_round_trip(small_capture_dir, tmp_path):
    cap = read_capture(small_capture_dir)
    write_capture_folder(tmp_path / "copy", cap)
    again = read_capture(tmp_path / "copy")
    assert np.array_equal(again.depth_m, cap.depth_m) and np.allclose(again.K, cap.K)


def test_background_of_the_empty_scene_is_the_median_of_its_frames(small_capture_dir, tmp_path):
    empty = np.full((3, 24, 32), 3000, dtype=np.uint16)
    empty[0] = 2000  # one odd frame: the median ignores it
    empty[:, 0, 0] = 0  # never read
    empty[1:, 1, 1] = 0  # read in one frame only
    write_depth_folder(tmp_path / "empty", empty)
    cap = read_capture(small_capture_dir, background=tmp_path / "empty")
    assert cap.background_m.shape == (24, 32) and cap.background_source == str(tmp_path / "empty")
    assert cap.background_m[5, 5] == pytest.approx(3.0) and cap.background_m[0, 0] == 0.0
    assert cap.background_m[1, 1] == pytest.approx(2.0)
    one = read_capture(small_capture_dir, background=tmp_path / "empty" / "depth" / "frame_1.png")
    assert one.background_m[5, 5] == pytest.approx(3.0)


def test_background_errors_name_the_file(small_capture_dir, tmp_path):
    _expect(small_capture_dir, "no such background", background=tmp_path / "nothing")
    write_depth_folder(tmp_path / "small", np.full((1, 12, 16), 3000, dtype=np.uint16))
    _expect(small_capture_dir, "background frames are 16×12", background=tmp_path / "small")
    write_depth_folder(tmp_path / "zeros", np.zeros((2, 24, 32), dtype=np.uint16))
    _expect(small_capture_dir, "no depth readings", background=tmp_path / "zeros")
    (tmp_path / "note.txt").write_text("x")
    _expect(small_capture_dir, "16-bit depth PNG", background=tmp_path / "note.txt")
