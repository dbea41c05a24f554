"""Folding joints the motion does not need: ``kinematics.merge_joints`` and ``skeleton.simplify``."""

import numpy as np

from transfer4d.kinematics import (
    axis_angle_to_matrix,
    forward_kinematics,
    linear_blend_skinning,
    merge_joints,
    skinning_matrices,
)
from transfer4d.records import MotionSkeleton
from transfer4d.skeleton.simplify import simplify_skeleton

# a chain root → a → b → c → tip along x; joint a never bends, joint c bends a lot, b a little
PARENTS = np.array([-1, 0, 1, 2, 3])
REST = np.array([[0.0, 0, 0], [0.25, 0, 0], [0.5, 0, 0], [0.75, 0, 0], [1.0, 0, 0]])
NAMES = ("root", "a", "b", "c", "tip")


def _chain(T=12):
    phase = np.linspace(0.0, 1.0, T)
    local = np.tile(np.eye(3), (T, 5, 1, 1))
    z = np.array([0.0, 0.0, 1.0])
    local[:, 0] = axis_angle_to_matrix(0.3 * phase[:, None] * z)
    local[:, 3] = axis_angle_to_matrix(1.2 * np.sin(3 * phase)[:, None] * z)
    root = np.tile(REST[0], (T, 1)) + phase[:, None] * [0.2, 0.0, 0.0]
    world = forward_kinematics(PARENTS, REST, local, root)
    skel = MotionSkeleton(NAMES, PARENTS, REST, local, root, world[..., :3, 3])
    x = np.linspace(0.0, 1.0, 400)
    X = np.stack([x, 0.03 * np.sin(40 * x), 0.03 * np.cos(40 * x)], axis=1)
    W = np.zeros((400, 5))
    seg = np.minimum((x / 0.25).astype(int), 3)  # each vertex on the bone starting at joint seg
    W[np.arange(400), seg] = 1.0
    Y = linear_blend_skinning(X, W, skinning_matrices(world, REST))
    return skel, W, X, Y


def test_merge_of_an_unbent_joint_changes_no_position():
    skel, W, X, Y = _chain()
    keep = np.array([True, False, True, True, True])
    merged, kept = merge_joints(skel, keep)
    assert kept.tolist() == [0, 2, 3, 4] and merged.joint_names == ("root", "b", "c", "tip")
    assert merged.joint_parents.tolist() == [-1, 0, 1, 2]
    assert np.allclose(merged.joint_positions, skel.joint_positions[:, kept])
    # a bent joint folded: its child follows the parent's rotation, positions below it change
    bent, _ = merge_joints(skel, np.array([True, True, True, False, True]))
    assert not np.allclose(bent.joint_positions[:, 3], skel.joint_positions[:, 4])
    assert np.allclose(bent.joint_positions[:, :3], skel.joint_positions[:, :3])


def test_simplify_folds_the_joints_that_do_not_move_and_keeps_the_one_that_bends():
    skel, W, X, Y = _chain()
    out = simplify_skeleton(skel, W, X, Y, relative_budget=0.1, diagonal_budget=0.001)
    assert set(out.report["joints_folded"]) == {"a", "b"}  # neither turns relative to its parent
    assert out.skeleton.joint_names == ("root", "c", "tip")
    assert np.allclose(out.skin_weights.sum(1), 1.0) and out.skin_weights.shape == (400, 3)
    assert out.owner.tolist() == [0, 0, 0, 1, 2]
    world = forward_kinematics(
        out.skeleton.joint_parents, out.skeleton.rest_joint_positions, out.skeleton.local_rotations,
        out.skeleton.root_translations,
    )  # fmt: skip
    pred = linear_blend_skinning(X, out.skin_weights, skinning_matrices(world, out.skeleton.rest_joint_positions))
    assert np.abs(pred - Y).max() < 1e-9  # the folded skeleton still reproduces the motion exactly
    assert out.report["sample_rms_after_m"] <= out.report["sample_rms_budget_m"]


def test_simplify_keeps_a_joint_whose_folding_would_cost_more_than_the_budget():
    skel, W, X, Y = _chain()
    local = skel.local_rotations.copy()
    local[:, 1] = axis_angle_to_matrix(np.linspace(0, 0.8, local.shape[0])[:, None] * [0.0, 1.0, 0.0])
    world = forward_kinematics(PARENTS, REST, local, skel.root_translations)
    skel = MotionSkeleton(NAMES, PARENTS, REST, local, skel.root_translations, world[..., :3, 3])
    Y = linear_blend_skinning(X, W, skinning_matrices(world, REST))
    out = simplify_skeleton(skel, W, X, Y)
    assert out.report["joints_folded"] == ["b"] and "a" in out.skeleton.joint_names
