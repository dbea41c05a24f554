"""Retargeting: rest alignment, bone directions follow the source, root scaling, LBS deform."""

from __future__ import annotations

import numpy as np
import pytest

from transfer4d.errors import ShapeError
from transfer4d.kinematics import axis_angle_to_matrix, forward_kinematics
from transfer4d.records import MotionSkeleton
from transfer4d.transfer.retarget import deform, rest_alignment, retarget_motion, rotation_between

# a small Y-shaped skeleton: root → spine → (left arm → hand, right arm → hand)
PARENTS = np.array([-1, 0, 1, 2, 1, 4])
REST = np.array([[0.0, 0, 0], [0, -0.5, 0], [-0.3, -0.6, 0], [-0.6, -0.6, 0], [0.3, -0.6, 0], [0.6, -0.6, 0]])


def _motion(T=6, seed=0):
    rng = np.random.default_rng(seed)
    aa = rng.normal(scale=0.4, size=(T, len(PARENTS), 3))
    L = axis_angle_to_matrix(aa)
    root = REST[0] + rng.normal(scale=0.1, size=(T, 3))
    world = forward_kinematics(PARENTS, REST, L, root)
    return MotionSkeleton(
        joint_names=tuple(f"j{i}" for i in range(6)),
        joint_parents=PARENTS,
        rest_joint_positions=REST,
        local_rotations=L,
        root_translations=root,
        joint_positions=world[..., :3, 3],
    )


@pytest.mark.parametrize("seed", range(5))
def test_rotation_between(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=3), rng.normal(size=3)
    for bb in (b, -a, a):  # generic, antiparallel, identical
        R = rotation_between(a, bb)
        assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
        assert np.allclose(R @ (a / np.linalg.norm(a)), bb / np.linalg.norm(bb))


def test_same_rest_reproduces_the_source():
    src = _motion()
    assert np.allclose(rest_alignment(PARENTS, REST, REST), np.eye(3))
    out = retarget_motion(src, REST, size_ratio=1.0)
    assert np.allclose(out.joint_positions, src.joint_positions)
    assert np.allclose(out.local_rotations, src.local_rotations)


def _posed_target():
    tgt = REST.copy()
    tgt[1] = [0.0, -0.75, 0.0]
    tgt[2] = tgt[1] + [-0.2, 0.2, 0.1]
    tgt[3] = tgt[2] + [-0.25, 0.3, 0.0]
    tgt[4] = tgt[1] + [0.2, 0.2, -0.1]
    tgt[5] = tgt[4] + [0.3, 0.25, 0.0]
    return tgt


def test_absolute_mode_differently_posed_longer_target_follows_bone_directions():
    src = _motion()
    # target: arms bent down at rest, spine 1.5× longer; the motion must still point every bone where the
    # source's bone points at every frame
    tgt = _posed_target()
    out = retarget_motion(src, tgt, size_ratio=1.3, mode="absolute", max_correction_deg=None)
    kids = np.arange(1, 6)
    d_src = src.joint_positions[:, kids] - src.joint_positions[:, PARENTS[kids]]
    d_out = out.joint_positions[:, kids] - out.joint_positions[:, PARENTS[kids]]
    cos = (d_src * d_out).sum(-1) / np.linalg.norm(d_src, axis=-1) / np.linalg.norm(d_out, axis=-1)
    single = np.array([np.sum(PARENTS == PARENTS[k]) == 1 for k in kids])
    assert np.all(cos[:, single] > 1 - 1e-9)  # one child: exact direction
    # several children (the spine's two arms): one rotation cannot match both; the best fit at rest is kept
    # rigidly through the motion (same misfit at every frame)
    assert np.allclose(cos[:, ~single], cos[:1, ~single]) and np.all(cos[:, ~single] > 0.8)
    # bone lengths are the target's
    assert np.allclose(
        np.linalg.norm(d_out, axis=-1), np.linalg.norm(tgt[kids] - tgt[PARENTS[kids]], axis=-1)
    )
    # root displacement scaled by the size ratio
    assert np.allclose(out.root_translations - tgt[0], 1.3 * (src.root_translations - REST[0]))
    # rotations stay proper
    assert np.allclose(np.linalg.det(out.local_rotations), 1.0)


def test_deform_rigid_when_one_bone():
    src = _motion()
    V = np.random.default_rng(1).normal(size=(20, 3))
    W = np.zeros((20, 6))
    W[:, 0] = 1.0
    out = deform(src, V, W)
    world = forward_kinematics(PARENTS, REST, src.local_rotations, src.root_translations)
    expect = np.einsum("tab,vb->tva", world[:, 0, :3, :3], V - REST[0]) + world[:, 0, None, :3, 3]
    assert np.allclose(out, expect)


def test_shape_error():
    with pytest.raises(ShapeError):
        retarget_motion(_motion(), REST[:4])


def test_deform_matches_kinematics_lbs():
    from transfer4d.kinematics import linear_blend_skinning, skinning_matrices

    src = _motion()
    rng = np.random.default_rng(2)
    V = rng.normal(size=(30, 3))
    W = rng.random((30, 6)) * (rng.random((30, 6)) < 0.5)
    W[:, 0] += 1e-3
    W /= W.sum(1, keepdims=True)
    world = forward_kinematics(PARENTS, REST, src.local_rotations, src.root_translations)
    expect = linear_blend_skinning(V, W, skinning_matrices(world, REST))
    assert np.allclose(deform(src, V, W), expect)
    with pytest.raises(ShapeError):
        deform(src, V, W[:, :5])


def test_large_rest_difference_is_copied_not_corrected():
    """A bone bent 90° away from the source's at rest is anatomy: it keeps its offset from the parent."""
    src = _motion()
    tgt = REST.copy()
    tgt[3] = tgt[2] + [0.0, -0.3, 0.0]  # left hand bone: 90° off the source's (which points along −x)
    A = rest_alignment(PARENTS, REST, tgt, max_correction_deg=50.0)
    assert np.allclose(A[2], A[1])  # joint 2 keeps its parent's alignment (here: identity)
    out = retarget_motion(src, tgt, mode="absolute", max_correction_deg=50.0)
    assert np.allclose(out.local_rotations[:, 2], src.local_rotations[:, 2])  # copied
    bent = retarget_motion(src, tgt, mode="absolute", max_correction_deg=None)
    d = bent.joint_positions[:, 3] - bent.joint_positions[:, 2]
    d_src = src.joint_positions[:, 3] - src.joint_positions[:, 2]
    assert np.allclose(np.cross(d, d_src), 0.0, atol=1e-9)  # with no limit it is straightened to the source


def test_delta_mode_rest_frame_reproduces_the_bind_pose():
    """At the source's rest frame (identity rotations) the default retargeting leaves the differently posed
    target exactly in its bind pose, up to the root motion; later frames apply the source's rotations."""
    src = _motion()
    rest_motion = MotionSkeleton(
        joint_names=src.joint_names,
        joint_parents=src.joint_parents,
        rest_joint_positions=src.rest_joint_positions,
        local_rotations=np.concatenate([np.tile(np.eye(3), (1, 6, 1, 1)), src.local_rotations]),
        root_translations=np.concatenate([REST[:1], src.root_translations]),
        joint_positions=np.concatenate([REST[None], src.joint_positions]),
    )
    tgt = _posed_target()
    out = retarget_motion(rest_motion, tgt, size_ratio=1.3)
    assert np.allclose(out.joint_positions[0], tgt)
    V = np.random.default_rng(3).normal(scale=0.3, size=(40, 3))
    W = np.random.default_rng(4).random((40, 6))
    W /= W.sum(1, keepdims=True)
    assert np.allclose(deform(out, V, W)[0], V)
    assert np.allclose(out.local_rotations, rest_motion.local_rotations)  # the source's rotations, unchanged
    assert not np.allclose(retarget_motion(rest_motion, tgt, mode="absolute").joint_positions[0], tgt)
    with pytest.raises(ValueError, match="mode"):
        retarget_motion(rest_motion, tgt, mode="copy")
