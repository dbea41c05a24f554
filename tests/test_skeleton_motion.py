"""Joint tree (root, orientation, labels) and skeletal motion (local rotations, helper joints, FK
consistency)."""

from __future__ import annotations

import numpy as np
import pytest

from transfer4d.kinematics import axis_angle_to_matrix, forward_kinematics
from transfer4d.skeleton.fixtures import bending_tube
from transfer4d.skeleton.motion import skeletal_motion
from transfer4d.skeleton.ssdr import ssdr
from transfer4d.skeleton.tree import JointTree, build_joint_tree


def _angle(R):
    return np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1))


@pytest.fixture(scope="module")
def tube_case():
    V, F, N, traj, W, elbow = bending_tube(frames=12, blend_m=0.1)
    n_nodes = 20
    node = np.minimum((V[:, 0] / V[:, 0].max() * n_nodes).astype(np.int64), n_nodes - 1)
    positions = np.stack([[V[node == i, 0].mean(), 0.0, 0.0] for i in range(n_nodes)])
    positions[10] = elbow  # the split node placed at the true elbow
    tree = build_joint_tree(positions, [np.arange(n_nodes)], [[10]], node, V)
    return V, F, traj, elbow, tree


def test_tree_of_a_split_tube(tube_case):
    V, F, traj, elbow, tree = tube_case
    assert len(tree.joint_parents) == 3 and tree.num_bones == 2
    assert tree.joint_parents[0] == -1
    assert np.all(tree.joint_parents[1:] < np.arange(1, 3))
    # The most central joint is the elbow (middle of the chain).
    assert np.isclose(tree.joint_positions[0, 0], 1.0, atol=0.06)
    # Labels follow the two halves.
    assert set(np.unique(tree.vertex_bone)) == {0, 1}
    left = tree.vertex_bone[V[:, 0] < 0.8]
    right = tree.vertex_bone[V[:, 0] > 1.2]
    assert len(np.unique(left)) == 1 and len(np.unique(right)) == 1 and left[0] != right[0]


def test_split_node_vertices_go_with_the_piece_the_split_cost_gave_them():
    """Regression: a short limb cut off a long curve at a node with many vertices. The split cost counts the
    cut node in the piece after it (path[r..]); labelling its vertices by distance instead gave most of them to
    the short limb's bone, so a bear's tail bone was mostly rump."""
    n_nodes = 12
    positions = np.stack([np.arange(n_nodes) * 0.05, np.zeros(n_nodes), np.zeros(n_nodes)], axis=1)
    counts = np.full(n_nodes, 10)
    counts[4] = 200  # the cut node: a big lump of body surface at the limb's base
    node = np.repeat(np.arange(n_nodes), counts)
    rng = np.random.default_rng(0)
    V = positions[node] + rng.normal(scale=0.02, size=(len(node), 3))
    tree = build_joint_tree(positions, [np.arange(n_nodes)], [[4]], node, V)
    limb = np.unique(tree.vertex_bone[node < 4])
    body = np.unique(tree.vertex_bone[node > 4])
    assert len(limb) == 1 and len(body) == 1 and limb[0] != body[0]
    assert np.all(tree.vertex_bone[node == 4] == body[0])


def test_skeletal_motion_of_a_bending_tube(tube_case):
    V, F, traj, elbow, tree = tube_case
    fit = ssdr(V, traj, F, tree.vertex_bone, iterations=6)
    sm = skeletal_motion(tree, fit.weights, fit.transforms, V, traj, source_frame=0)
    ms = sm.skeleton
    assert np.allclose(ms.local_rotations[0], np.eye(3))
    assert np.allclose(ms.root_translations[0], ms.rest_joint_positions[0])
    # Forward kinematics reproduces the stored joint positions.
    world = forward_kinematics(
        ms.joint_parents, ms.rest_joint_positions, ms.local_rotations, ms.root_translations
    )
    assert np.allclose(world[:, :, :3, 3], ms.joint_positions)
    # The root (elbow) has two child bones: one carried by it, one by a helper joint at that bone's pivot —
    # here the elbow itself.
    assert sm.is_helper.sum() == 1
    h = int(np.flatnonzero(sm.is_helper)[0])
    assert np.allclose(ms.rest_joint_positions[h], ms.rest_joint_positions[ms.joint_parents[h]], atol=1e-3)
    assert np.allclose(ms.rest_joint_positions[h], elbow, atol=0.01)
    # Relative rotation of the two bones at the last frame is the bend (1.2 rad).
    G = world[-1, :, :3, :3]
    a, b = sm.bone_joint
    assert np.isclose(_angle(G[a].T @ G[b]), 1.2, atol=0.02)
    # The elbow follows the drift of the fixture.
    drift = np.array([1.0, 0.5, 0.0]) * 0.1
    assert np.allclose(ms.root_translations[-1] - ms.root_translations[0], drift, atol=0.01)
    # Skin weights over motion-skeleton joints are the bone weights moved to the carrying joints.
    assert np.allclose(sm.joint_skin_weights[:, sm.bone_joint], fit.weights)


def _star(dirs: np.ndarray, R: np.ndarray, counts: list[int], noise: float = 0.0):
    """Three straight arms from the origin along ``dirs`` (3, 3), arm k with ``counts[k]`` vertices turning
    rigidly by ``R[:, k]`` (T, 3, 3, 3) about the root: rest vertices, trajectory, exact bone transforms, the
    joint tree and one-hot weights."""
    X = np.concatenate([np.linspace(0.05, 1.0, n)[:, None] * d for n, d in zip(counts, dirs, strict=True)])
    X = X + noise * np.random.default_rng(0).normal(size=X.shape)
    labels = np.repeat(np.arange(3), counts)
    traj = np.einsum("tvab,vb->tva", R[:, labels], X)
    M = np.zeros((R.shape[0], 3, 4, 4))
    M[..., :3, :3] = R
    M[..., 3, 3] = 1.0
    tree = JointTree(
        joint_node=np.arange(4), joint_positions=np.concatenate([np.zeros((1, 3)), dirs]),
        joint_parents=np.array([-1, 0, 0, 0]), bone_joints=np.array([[0, 1], [0, 2], [0, 3]]),
        bone_nodes=(np.array([1]), np.array([2]), np.array([3])), vertex_bone=labels,
    )  # fmt: skip
    return X, traj, M, tree, np.eye(3)[labels]


def test_star_tree_helper_joints_and_exact_motion():
    # Root at the origin with three straight arms; each arm rotates rigidly about the root.
    dirs = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    T = 5
    ang = np.linspace(0, 0.6, T)
    axes = np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]])
    R = np.stack([axis_angle_to_matrix(ang[:, None] * ax) for ax in axes], axis=1)  # (T, 3, 3, 3)
    X, traj, M, tree, W = _star(dirs, R, [300, 200, 100], noise=0.01)
    sm = skeletal_motion(tree, W, M, X, traj, source_frame=0)
    ms = sm.skeleton
    assert len(ms.joint_names) == 6 and sm.is_helper.sum() == 2
    assert sm.bone_joint[0] == 0  # the heaviest bone is carried by the root itself
    world = forward_kinematics(
        ms.joint_parents, ms.rest_joint_positions, ms.local_rotations, ms.root_translations
    )
    tips = np.einsum("tkab,kb->tka", R, dirs)
    leaf_of_bone = [ms.joint_names.index(f"joint_{b + 1:02d}") for b in range(3)]
    assert np.allclose(world[:, leaf_of_bone][:, :, :3, 3], tips, atol=1e-3)
    assert len(set(ms.joint_names)) == len(ms.joint_names)


def test_a_twist_the_data_cannot_see_is_not_invented():
    """A bone whose vertices lie on its axis shows no twist in the data; a twist in its SSDR transform (what a
    thin, half-seen trunk gets from noise) must not reach the motion skeleton, where it would spin a target's
    thick part (a 90–170° local spin on a real elephant's trunk tore a wolf's chest)."""
    n = 10
    positions = np.stack([np.arange(n) * 0.1, np.zeros(n), np.zeros(n)], axis=1)
    node = np.repeat(np.arange(n), 5)
    X = positions[node] + np.stack([np.tile(np.linspace(-0.02, 0.02, 5), n), np.zeros(5 * n), np.zeros(5 * n)], 1)
    tree = build_joint_tree(positions, [np.arange(n)], [[5]], node, X)
    W = np.eye(tree.num_bones)[tree.vertex_bone]
    Y = np.stack([X, X])  # nothing moves
    M = np.tile(np.eye(4), (2, tree.num_bones, 1, 1))
    end_bone = int(tree.vertex_bone[np.argmax(X[:, 0])])
    pivot = tree.joint_positions[tree.bone_joints[end_bone, 0]]
    R = axis_angle_to_matrix(np.array([np.radians(120.0), 0.0, 0.0]))  # about the bone's own axis
    M[1, end_bone, :3, :3] = R
    M[1, end_bone, :3, 3] = pivot - R @ pivot
    twist = {}
    for prior in (0.0, 0.02):
        sm = skeletal_motion(tree, W, M, X, Y, source_frame=0, rest_prior=prior)
        twist[prior] = np.degrees(_angle(sm.skeleton.local_rotations[1, sm.bone_joint[end_bone]]))
    assert twist[0.0] > 90.0  # without the prior the invisible twist is copied from SSDR
    assert twist[0.02] < 45.0


def test_a_bone_too_light_to_fix_a_rotation_follows_its_parent_and_is_folded():
    """A bone with a handful of vertices (a half-seen toe or trunk tip) gets whatever rotation its noisy SSDR
    transform has: 65–155° from one frame to the next on real captures, which a target then copies. Below
    ``min_bone_weight`` its joint follows its parent, and folding it away is then exact."""
    from transfer4d.kinematics import skinning_matrices
    from transfer4d.skeleton.simplify import fold_unsupported
    from transfer4d.skeleton.ssdr import reconstruct

    dirs = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    T = 6
    rng = np.random.default_rng(1)
    R = np.stack([axis_angle_to_matrix(np.linspace(0, 0.5, T)[:, None] * d) for d in dirs], axis=1)
    R[1:, 2] = [axis_angle_to_matrix(rng.normal(size=3) * 1.5) for _ in range(T - 1)]  # the light bone jitters
    X, traj, M, tree, W = _star(dirs, R, [300, 200, 6])
    free = skeletal_motion(tree, W, M, X, traj, source_frame=0)
    sm = skeletal_motion(tree, W, M, X, traj, source_frame=0, min_bone_weight=20.0)
    light = sm.bone_joint[2]
    assert np.flatnonzero(sm.unsupported).tolist() == [light]
    assert _angle(free.skeleton.local_rotations[:, light]).max() > np.radians(60)  # the jitter, copied
    assert np.allclose(sm.skeleton.local_rotations[:, light], np.eye(3))  # now: no rotation of its own
    others, others_free = sm.bone_joint[:2], free.bone_joint[:2]
    assert np.allclose(sm.skeleton.local_rotations[:, others], free.skeleton.local_rotations[:, others_free])

    def skinned(motion):
        ms = motion.skeleton
        world = forward_kinematics(
            ms.joint_parents, ms.rest_joint_positions, ms.local_rotations, ms.root_translations
        )
        return reconstruct(X, motion.joint_skin_weights, skinning_matrices(world, ms.rest_joint_positions))

    folded, report = fold_unsupported(sm, 20.0)
    assert report["joints_unsupported_folded"] == [sm.skeleton.joint_names[light]]
    assert len(folded.skeleton.joint_names) == len(sm.skeleton.joint_names) - 1
    assert "joint_03" in folded.skeleton.joint_names  # the light bone's end joint stays, hanging from the root
    assert np.allclose(skinned(folded), skinned(sm))  # exact: the folded joint had only followed its parent
    assert not folded.unsupported.any()
