"""BVH writer / reader round trip."""

from __future__ import annotations

import numpy as np
import pytest

from transfer4d.errors import InputError
from transfer4d.io.bvh import read_bvh, write_bvh
from transfer4d.kinematics import axis_angle_to_matrix, forward_kinematics
from transfer4d.records import MotionSkeleton


def _random_skeleton(T=7, seed=0) -> MotionSkeleton:
    rng = np.random.default_rng(seed)
    # root(0) → 1 → 2 (leaf), root → 3 → 4 (leaf), root → 5 (leaf); depth-first order already
    parents = np.array([-1, 0, 1, 0, 3, 0])
    rest = rng.normal(size=(6, 3))
    local = axis_angle_to_matrix(rng.uniform(-1.2, 1.2, size=(T, 6, 3)))
    root = rng.normal(size=(T, 3))
    world = forward_kinematics(parents, rest, local, root)
    names = ("root", "spine", "head end", "leg", "foot", "tail")
    return MotionSkeleton(names, parents, rest, local, root, world[:, :, :3, 3].copy())


def test_round_trip(tmp_path):
    ms = _random_skeleton()
    path = write_bvh(tmp_path / "a.bvh", ms, fps=24.0)
    back, fps = read_bvh(path, return_fps=True)
    assert np.isclose(fps, 24.0)
    assert back.joint_names == ("root", "spine", "head_end", "leg", "foot", "tail")  # spaces replaced
    assert np.array_equal(back.joint_parents, ms.joint_parents)
    assert np.allclose(back.rest_joint_positions, ms.rest_joint_positions, atol=1e-6)
    assert np.allclose(back.root_translations, ms.root_translations, atol=1e-6)
    assert np.allclose(back.local_rotations, ms.local_rotations, atol=1e-6)
    assert np.allclose(back.joint_positions, ms.joint_positions, atol=1e-5)


def test_file_layout(tmp_path):
    ms = _random_skeleton(T=3)
    text = write_bvh(tmp_path / "b.bvh", ms, scale=100.0).read_text()
    assert text.startswith("HIERARCHY\nROOT root")
    assert text.count("End Site") == 3  # three leaves
    assert "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation" in text
    assert "Frames: 3" in text and "Frame Time: 0.03333333" in text
    lines = text.strip().splitlines()
    assert len(lines[-1].split()) == 6 + 3 * 5
    # Scale: centimetres in the file, metres back.
    back = read_bvh(tmp_path / "b.bvh", scale=100.0)
    assert np.allclose(back.rest_joint_positions, ms.rest_joint_positions, atol=1e-6)


def test_other_rotation_order_is_read(tmp_path):
    text = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
  JOINT knee
  {
    OFFSET 0 -1 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 -1 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.5
1 2 3 90 0 0 0 0 0
"""
    (tmp_path / "c.bvh").write_text(text)
    ms, fps = read_bvh(tmp_path / "c.bvh", return_fps=True)
    assert fps == 2.0
    # Hips rotated 90° about x: the knee offset (0, −1, 0) turns into (0, 0, −1).
    assert np.allclose(ms.joint_positions[0, 1], [1, 2, 2], atol=1e-9)


@pytest.mark.parametrize(
    "text",
    [
        "",
        "HIERARCHY\nJOINT a\n{\n}\n",
        "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n}\n"
        "MOTION\nFrames: 2\nFrame Time: 0.1\n0 0 0\n",
    ],
)
def test_bad_files_raise_input_error(tmp_path, text):
    (tmp_path / "bad.bvh").write_text(text)
    with pytest.raises(InputError, match="bad.bvh"):
        read_bvh(tmp_path / "bad.bvh")


def test_missing_file_and_bad_fps(tmp_path):
    with pytest.raises(InputError):
        read_bvh(tmp_path / "nope.bvh")
    with pytest.raises(InputError):
        write_bvh(tmp_path / "x.bvh", _random_skeleton(), fps=0)
