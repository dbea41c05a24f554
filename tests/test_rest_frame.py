"""The transfer's rest frame: re-basing a motion keeps its world motion, and ``auto`` takes the pose medoid."""

from __future__ import annotations

import numpy as np
import pytest

from transfer4d.errors import InputError
from transfer4d.kinematics import axis_angle_to_matrix, forward_kinematics
from transfer4d.records import MotionSkeleton
from transfer4d.transfer.rest_frame import (
    mean_pose_distances,
    pose_medoid_frame,
    rebased,
    resolve_rest_frame,
)
from transfer4d.transfer.retarget import deform, retarget_motion

PARENTS = np.array([-1, 0, 1, 2, 1, 4])
REST = np.array([[0.0, 0, 0], [0, -0.5, 0], [-0.3, -0.6, 0], [-0.6, -0.6, 0], [0.3, -0.6, 0], [0.6, -0.6, 0]])


def _motion(axis_angles: np.ndarray, seed: int = 0) -> MotionSkeleton:
    T = axis_angles.shape[0]
    local = axis_angle_to_matrix(axis_angles)
    root = REST[0] + np.random.default_rng(seed).normal(scale=0.1, size=(T, 3))
    world = forward_kinematics(PARENTS, REST, local, root)
    return MotionSkeleton(tuple(f"j{i}" for i in range(6)), PARENTS, REST, local, root, world[..., :3, 3])


def _gait(T: int = 40, odd_frames: tuple[int, ...] = ()) -> MotionSkeleton:
    """Joints swing about z as sines of different phases; ``odd_frames`` are thrown into a far pose."""
    t = np.arange(T)[:, None]
    angles = np.zeros((T, 6, 3))
    angles[:, 1:, 2] = 0.5 * np.sin(2 * np.pi * t / 20 + np.array([0.0, 0.3, 0.6, 0.9, 1.2]))
    angles[:, 0] = np.random.default_rng(1).normal(scale=0.8, size=(T, 3))  # the root turns a lot: left out
    for f in odd_frames:
        angles[f, 1:] = [1.2, -1.0, 0.0]
    return _motion(angles)


@pytest.mark.parametrize("frame", [0, 7, 39])
def test_rebased_motion_keeps_the_world_motion(frame):
    motion = _gait()
    out = rebased(motion, frame)
    assert np.allclose(out.rest_joint_positions, motion.joint_positions[frame])
    assert np.allclose(out.local_rotations[frame], np.eye(3))
    world = forward_kinematics(out.joint_parents, out.rest_joint_positions, out.local_rotations, out.root_translations)
    assert np.allclose(world[..., :3, 3], motion.joint_positions, atol=1e-12)
    # delta retargeting onto any bind pose: at the new rest frame the target is its bind pose (up to the root)
    target = REST * 1.4 + [0.0, 0.0, 0.2]
    moved = retarget_motion(out, target, size_ratio=1.4)
    V = np.random.default_rng(3).normal(scale=0.3, size=(30, 3))
    W = np.random.default_rng(4).random((30, 6))
    W /= W.sum(1, keepdims=True)
    shift = moved.root_translations[frame] - target[0]
    assert np.allclose(deform(moved, V, W)[frame], V + shift)


def test_auto_takes_the_pose_medoid_not_an_odd_source_frame():
    motion = rebased(_gait(odd_frames=(0, 1, 2)), 0)  # tracked from an odd first pose
    d = mean_pose_distances(motion.joint_positions)
    assert d.shape == (40,) and np.all(d >= 0)
    frame = resolve_rest_frame("auto", motion, 0)
    assert frame not in (0, 1, 2) and d[frame] == d.min()
    # the medoid of a sine gait: the joints nearer the middle of their swing than in the average frame
    swing = np.abs(0.5 * np.sin(2 * np.pi * np.arange(40)[:, None] / 20 + np.array([0.0, 0.3, 0.6, 0.9, 1.2])))
    assert swing[frame].mean() < swing[3:].mean().mean() - 0.05
    assert resolve_rest_frame("source", motion, 0) == 0 and resolve_rest_frame("5", motion, 0) == 5
    # re-basing does not change the distances: they are between poses (frames 8 and 28, a period apart, tie)
    assert np.allclose(mean_pose_distances(rebased(motion, 17).joint_positions), d)


def test_auto_keeps_the_skeletons_rest_frame_within_the_margin(monkeypatch):
    import transfer4d.transfer.rest_frame as rest_frame

    motion = _gait()
    d = mean_pose_distances(motion.joint_positions)
    near = int(np.argsort(d)[1])
    monkeypatch.setattr(rest_frame, "AUTO_REST_MARGIN", d[near] - d.min() + 1e-9)
    assert pose_medoid_frame(motion, prefer=near) == near
    far = int(np.argmax(d))
    assert pose_medoid_frame(motion, prefer=far) == int(np.argmin(d))


def test_long_motions_score_against_a_bounded_sample():
    motion = _gait(T=450)
    d = mean_pose_distances(motion.joint_positions)
    assert d.shape == (450,) and np.isfinite(d).all()
    periodic = d[:400].reshape(20, 20)  # period 20 frames: every period scores alike against the sample
    assert np.allclose(periodic, periodic[:1], atol=0.02)


@pytest.mark.parametrize(("spec", "message"), [("frog", "auto, source or a frame number"), ("40", "outside 0..39"),
                                               ("-1", "outside 0..39")])  # fmt: skip
def test_bad_rest_frames_are_input_errors(spec, message):
    with pytest.raises(InputError, match=message):
        resolve_rest_frame(spec, _gait(), 0)


def test_transfer_command_rebases_an_estimated_skeleton_at_the_pose_medoid():
    from transfer4d.commands.transfer import _rest_frame

    motion = rebased(_gait(odd_frames=(5, 6, 7)), 6)  # a skeleton whose own rest (its source frame) is odd
    skeleton, frame = _rest_frame(motion, 6, "auto", None, False)
    assert frame not in (5, 6, 7) and np.allclose(skeleton.rest_joint_positions, motion.joint_positions[frame])
    assert np.allclose(skeleton.local_rotations[frame], np.eye(3))
    same, frame = _rest_frame(motion, 6, "source", None, False)
    assert same is motion and frame == 6
    # the ground truth's own rest pose is its rest: auto does not guess there
    assert _rest_frame(motion, 6, "auto", None, True)[1] == 6
    assert _rest_frame(motion, 6, "auto", 9, False)[1] == 9  # --source-frame N, the old spelling
