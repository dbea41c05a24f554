"""``gt.npz`` reading: the per-pixel truth of chosen frames only (``pixel_frames``), and ``FrameSubset``."""

from dataclasses import replace

import numpy as np
import pytest

from transfer4d.errors import InputError, ShapeError
from transfer4d.io.ground_truth import find_ground_truth, load_ground_truth, save_ground_truth
from transfer4d.records import FrameNotLoadedError, FrameSubset, GroundTruth


def _gt(T=5, H=6, W=7, seed=0) -> GroundTruth:
    rng = np.random.default_rng(seed)
    face = rng.integers(-1, 4, size=(T, H, W)).astype(np.int32)
    bary = rng.random((T, H, W, 3)).astype(np.float32)
    return GroundTruth(
        faces=np.array([[0, 1, 2], [1, 2, 3], [0, 2, 3], [0, 1, 3]]),
        vertices=rng.normal(size=(T, 4, 3)),
        rest_vertices=rng.normal(size=(4, 3)),
        pixel_face=face,
        pixel_bary=bary,
        metadata={"family": "test"},
    )


@pytest.mark.parametrize("compress", [True, False])
def test_subset_equals_full_load_on_those_frames(tmp_path, monkeypatch, compress):
    import transfer4d.io.ground_truth as gio
    from transfer4d.artefacts import save_npz

    if not compress:  # the reader streams stored (uncompressed) members the same way
        monkeypatch.setattr(gio, "save_npz", lambda path, arrays: save_npz(path, arrays, compress=False))
    import zipfile

    path = save_ground_truth(tmp_path / "gt.npz", _gt())
    with zipfile.ZipFile(path) as archive:
        stored = archive.getinfo("pixel_bary.npy").compress_type == zipfile.ZIP_STORED
    assert stored == (not compress)
    full = load_ground_truth(path)
    sub = load_ground_truth(path, pixel_frames=[3, 1, 3])
    assert isinstance(sub.pixel_face, FrameSubset) and sub.pixel_face.frames == (1, 3)
    assert sub.pixel_face.shape == full.pixel_face.shape and sub.pixel_bary.shape == full.pixel_bary.shape
    assert sub.pixel_bary.dtype == np.float32 and sub.pixel_face.dtype == np.int32
    for t in (1, 3):
        np.testing.assert_array_equal(sub.pixel_face[t], full.pixel_face[t])
        np.testing.assert_array_equal(sub.pixel_bary[t], full.pixel_bary[t])
    np.testing.assert_array_equal(sub.pixel_bary[3, 2, [1, 4]], full.pixel_bary[3, 2, [1, 4]])
    np.testing.assert_array_equal(sub.pixel_face[-2], full.pixel_face[3])  # negative frame index
    np.testing.assert_array_equal(sub.vertices, full.vertices)
    np.testing.assert_array_equal(sub.faces, full.faces)
    assert sub.metadata == full.metadata
    found = find_ground_truth(tmp_path, pixel_frames=[0])
    np.testing.assert_array_equal(found.pixel_bary[0], full.pixel_bary[0])


def test_unloaded_frame_raises_never_zeros(tmp_path):
    path = save_ground_truth(tmp_path / "gt.npz", _gt())
    sub = load_ground_truth(path, pixel_frames=[2])
    for key in (0, 4, -1, (1, 0, 0)):
        with pytest.raises(FrameNotLoadedError, match="not loaded"):
            sub.pixel_face[key]
        with pytest.raises(FrameNotLoadedError):
            sub.pixel_bary[key]
    with pytest.raises(TypeError):
        np.asarray(sub.pixel_bary)
    with pytest.raises(TypeError):
        sub.pixel_face >= 0  # noqa: B015 — whole-array use must fail
    with pytest.raises(TypeError):
        list(sub.pixel_face)
    with pytest.raises(ValueError, match="some frames"):
        save_ground_truth(tmp_path / "again.npz", sub)


def test_slicing_keeps_loaded_frames_renumbered(tmp_path):
    path = save_ground_truth(tmp_path / "gt.npz", _gt())
    full = load_ground_truth(path)
    sub = load_ground_truth(path, pixel_frames=[1, 4])
    first3 = sub.pixel_face[:3]
    assert first3.shape == (3, 6, 7) and first3.frames == (1,)
    np.testing.assert_array_equal(first3[1], full.pixel_face[1])
    tail = sub.pixel_bary[2:]
    assert tail.frames == (2,) and tail.num_frames == 3
    np.testing.assert_array_equal(tail[2], full.pixel_bary[4])
    # the first-frames cut of ``t4d track --frames`` keeps a valid record
    cut = replace(sub, vertices=sub.vertices[:3], pixel_face=first3, pixel_bary=sub.pixel_bary[:3])
    assert cut.num_frames == 3
    with pytest.raises(FrameNotLoadedError):
        cut.pixel_bary[0]


def test_bad_requests(tmp_path):
    path = save_ground_truth(tmp_path / "gt.npz", _gt())
    with pytest.raises(InputError, match="5 frames"):
        load_ground_truth(path, pixel_frames=[5])
    with pytest.raises(ShapeError, match="same frames"):
        a = load_ground_truth(path, pixel_frames=[0])
        b = load_ground_truth(path, pixel_frames=[1])
        replace(a, pixel_bary=b.pixel_bary)
    with pytest.raises(ShapeError):
        FrameSubset(np.zeros((2, 3)), [1, 0], 4)
    none = load_ground_truth(save_ground_truth(tmp_path / "plain.npz", replace(_gt(), pixel_face=None,
                                                                               pixel_bary=None)),
                             pixel_frames=[0])  # fmt: skip
    assert none.pixel_face is None and none.pixel_bary is None
