"""Skeletal pose fitted over the whole tree (``skeleton.pose_fit``): exact recovery, the rest frame kept, the
prior that keeps an invisible twist at zero, and weights refitted to the skeleton's transforms."""

from __future__ import annotations

import numpy as np
import pytest

from transfer4d.kinematics import axis_angle_to_matrix, forward_kinematics, skinning_matrices
from transfer4d.records import MotionSkeleton
from transfer4d.skeleton.pose_fit import fit_joint_positions, fit_pose, refit_weights
from transfer4d.skeleton.ssdr import reconstruct


def _chain_case(frames: int = 6, seed: int = 0):
    """A 5-joint chain along x (4 bones, the last joint a leaf), a tube of vertices around each bone, one-hot
    weights, and a true motion of up to ±0.6 rad per joint plus a drifting root."""
    rng = np.random.default_rng(seed)
    rest = np.stack([np.arange(5) * 0.25, np.zeros(5), np.zeros(5)], axis=1)
    parents = np.array([-1, 0, 1, 2, 3])
    per = 120
    u = rng.uniform(0.0, 0.25, size=(4, per))
    phi = rng.uniform(0, 2 * np.pi, size=(4, per))
    X = np.concatenate([
        np.stack([rest[b, 0] + u[b], 0.04 * np.cos(phi[b]), 0.04 * np.sin(phi[b])], axis=1) for b in range(4)
    ])  # fmt: skip
    labels = np.repeat(np.arange(4), per)
    W = np.zeros((len(X), 5))
    W[np.arange(len(X)), labels] = 1.0
    local = axis_angle_to_matrix(rng.uniform(-0.6, 0.6, size=(frames, 5, 3)))
    local[:, 4] = np.eye(3)
    local[0] = np.eye(3)
    root = rest[0] + np.cumsum(rng.normal(scale=0.02, size=(frames, 3)), axis=0)
    root[0] = rest[0]
    truth = _skeleton(parents, rest, local, root)
    world = forward_kinematics(parents, rest, local, root)
    Y = reconstruct(X, W, skinning_matrices(world, rest))
    faces = np.stack([np.arange(len(X) - 2), np.arange(1, len(X) - 1), np.arange(2, len(X))], axis=1)
    return truth, W, X, Y, faces, world


def _skeleton(parents, rest, local, root):
    world = forward_kinematics(parents, rest, local, root)
    return MotionSkeleton(
        joint_names=tuple(f"j{i}" for i in range(len(parents))), joint_parents=parents, rest_joint_positions=rest,
        local_rotations=local, root_translations=root, joint_positions=world[:, :, :3, 3].copy(),
    )  # fmt: skip


def _rms(skeleton, W, X, Y):
    world = forward_kinematics(
        skeleton.joint_parents, skeleton.rest_joint_positions, skeleton.local_rotations, skeleton.root_translations
    )
    return float(np.sqrt(((reconstruct(X, W, skinning_matrices(world, skeleton.rest_joint_positions)) - Y) ** 2)
                         .sum(-1).mean()))  # fmt: skip


def test_fit_pose_recovers_the_true_motion_from_a_perturbed_start():
    truth, W, X, Y, _faces, world = _chain_case()
    rng = np.random.default_rng(1)
    start_local = truth.local_rotations @ axis_angle_to_matrix(rng.uniform(-0.3, 0.3, size=(6, 5, 3)))
    start_local[0] = np.eye(3)
    start_root = truth.root_translations + rng.normal(scale=0.05, size=(6, 3))
    start_root[0] = truth.root_translations[0]
    start = _skeleton(truth.joint_parents, truth.rest_joint_positions, start_local, start_root)
    carriers = np.arange(4)
    assert _rms(start, W, X, Y) > 0.05
    fitted = fit_pose(start, W, carriers, world[:, carriers, :3, :3], X, Y, fixed_frame=0, iterations=15)
    assert _rms(fitted, W, X, Y) < 1e-5
    assert np.allclose(fitted.local_rotations[0], np.eye(3)) and np.allclose(
        fitted.root_translations[0], truth.root_translations[0]
    )
    again = forward_kinematics(fitted.joint_parents, fitted.rest_joint_positions, fitted.local_rotations,
                               fitted.root_translations)  # fmt: skip
    assert np.allclose(again[:, :, :3, 3], fitted.joint_positions)


def test_a_flipped_bone_is_not_a_resting_place():
    """The greedy top-down fit could leave a bone 150–180° off (its pivot drifted past its own length). Started
    there, with the prior at the true direction, the whole-tree fit turns it back."""
    truth, W, X, Y, _faces, world = _chain_case(seed=2)
    local = truth.local_rotations.copy()
    local[1:, 2] = local[1:, 2] @ axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(170.0)]))
    start = _skeleton(truth.joint_parents, truth.rest_joint_positions, local, truth.root_translations)
    carriers = np.arange(4)
    fitted = fit_pose(start, W, carriers, world[:, carriers, :3, :3], X, Y, fixed_frame=0, iterations=25)
    assert _rms(start, W, X, Y) > 0.05
    assert _rms(fitted, W, X, Y) < 1e-4


def test_the_prior_keeps_a_twist_the_data_cannot_see():
    """Vertices on the bone's axis: a twist about it changes nothing in the data, so the fit must not move the
    bone away from its prior (no own twist) however it is started."""
    truth, W, X, Y, _faces, world = _chain_case(seed=3)
    thin = X.copy()
    thin[:, 1:] = 0.0
    world_thin = forward_kinematics(truth.joint_parents, truth.rest_joint_positions, truth.local_rotations,
                                    truth.root_translations)  # fmt: skip
    Y_thin = reconstruct(thin, W, skinning_matrices(world_thin, truth.rest_joint_positions))
    local = truth.local_rotations.copy()
    local[1:, 3] = local[1:, 3] @ axis_angle_to_matrix(np.array([np.radians(60.0), 0.0, 0.0]))  # own-axis twist
    start = _skeleton(truth.joint_parents, truth.rest_joint_positions, local, truth.root_translations)
    carriers = np.arange(4)
    fitted = fit_pose(start, W, carriers, world[:, carriers, :3, :3], thin, Y_thin, fixed_frame=0, iterations=20)
    G = forward_kinematics(fitted.joint_parents, fitted.rest_joint_positions, fitted.local_rotations,
                           fitted.root_translations)[:, 3, :3, :3]  # fmt: skip
    off = np.arccos(np.clip((np.trace(G @ np.swapaxes(world[:, 3, :3, :3], 1, 2), axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert np.degrees(off).max() < 5.0


@pytest.mark.parametrize("blur", [0.0, 0.3])
def test_refit_weights_reproduces_the_skinning_of_its_own_transforms(blur):
    truth, W, X, Y, faces, _world = _chain_case(seed=4)
    start = (1 - blur) * W + blur * np.roll(W, 1, axis=1)  # wrong weights, rows still sum to 1
    refit = refit_weights(truth, np.arange(4), start, X, Y, faces, smoothness=0.0)
    assert np.allclose(refit.sum(axis=1), 1.0)
    assert (refit >= 0).all() and np.allclose(refit[:, 4], 0.0)  # the leaf carries no bone
    assert _rms(truth, refit, X, Y) < 1e-6


def test_joint_positions_move_to_where_the_bones_turn():
    """Rotations fixed at the truth, joints placed 3 cm off: the positions the motion implies are found again
    (and the rest frame still reproduces the rest pose)."""
    truth, W, X, Y, _faces, _world = _chain_case(seed=5)
    moved = truth.rest_joint_positions.copy()
    moved[1:4] += np.array([[0.03, 0.02, 0.0], [0.0, -0.03, 0.01], [-0.02, 0.0, 0.03]])
    start = _skeleton(truth.joint_parents, moved, truth.local_rotations, truth.root_translations)
    assert _rms(start, W, X, Y) > 0.005
    fitted = fit_joint_positions(start, W, X, Y, fixed_frame=0, max_move=np.full(5, 0.1))
    assert np.abs(fitted.rest_joint_positions[:4] - truth.rest_joint_positions[:4]).max() < 0.003
    assert _rms(fitted, W, X, Y) < 0.002
    assert np.allclose(fitted.root_translations[0], fitted.rest_joint_positions[0])
    # Limited: a joint may not move further than max_move from where it was.
    held = fit_joint_positions(start, W, X, Y, fixed_frame=0, max_move=np.full(5, 0.01))
    assert np.allclose(held.rest_joint_positions[1:4], moved[1:4])


def test_rotations_stay_rotations_along_a_long_sweep():
    """Regression: each frame of the sweep starts from its neighbour's fit, and the rounding of the increment
    products grew from frame to frame (a quick-suite horse turn reached |det − 1| = 0.005 and its skeleton.npz
    was refused on load)."""
    truth, W, X, Y, _faces, world = _chain_case(frames=40, seed=6)
    identity = np.broadcast_to(np.eye(3), truth.local_rotations.shape).copy()
    start = _skeleton(truth.joint_parents, truth.rest_joint_positions, identity, truth.root_translations)
    fitted = fit_pose(start, W, np.arange(4), world[:, :4, :3, :3], X, Y, fixed_frame=0, iterations=10)
    assert np.abs(np.linalg.det(fitted.local_rotations) - 1.0).max() < 1e-9
    R = fitted.local_rotations
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-9)
