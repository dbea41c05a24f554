"""Shared fixtures: tiny captures written to tmp folders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
MOOSE = SHARED_DATA / "moose_pair"
# A user's plain clone has no ../shared beside it: tests of the shared data skip there, saying why.
requires_moose = pytest.mark.skipif(
    not (MOOSE / "depth").is_dir(), reason=f"{MOOSE} not present (shared data beside the checkout)"
)
K_SMALL = np.array([[60.0, 0.0, 16.0], [0.0, 60.0, 12.0], [0.0, 0.0, 1.0]])


def write_depth_folder(folder: Path, frames: np.ndarray, *, names=None, K=K_SMALL) -> Path:
    """Write (T, H, W) uint16 frames as depth/*.png plus intrinsics.txt."""
    (folder / "depth").mkdir(parents=True, exist_ok=True)
    names = names or [f"frame_{t}" for t in range(len(frames))]
    for name, frame in zip(names, frames, strict=True):
        Image.fromarray(frame.astype(np.uint16)).save(folder / "depth" / f"{name}.png")
    if K is not None:
        np.savetxt(folder / "intrinsics.txt", K)
    return folder


def write_capture_with_truth(folder: Path, capture, gt) -> Path:
    """Write a synthetic capture folder with its gt.npz beside it, as `t4d synth` does."""
    from transfer4d.io.capture import write_capture_folder
    from transfer4d.io.ground_truth import GT_FILENAME, save_ground_truth

    write_capture_folder(folder, capture)
    save_ground_truth(folder / GT_FILENAME, gt)
    return folder


@pytest.fixture
def small_capture_dir(tmp_path) -> Path:
    """3 frames of 24×32 px: a box at 1.5 m on a 0 background."""
    frames = np.zeros((3, 24, 32), dtype=np.uint16)
    frames[:, 6:18, 8:24] = 1500
    return write_depth_folder(tmp_path / "cap", frames)
