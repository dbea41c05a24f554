import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from transfer4d.kinematics import (
    axis_angle_to_matrix,
    forward_kinematics,
    kabsch,
    linear_blend_skinning,
    rebase_motion,
    skinning_matrices,
)

PARENTS = np.array([-1, 0, 1, 0])
REST = np.array([[0.0, 0, 0], [0, 1, 0], [0, 2, 0], [1, 0, 0]])


def _random_motion(T=4, seed=0):
    rng = np.random.default_rng(seed)
    rot = Rotation.random(T * len(PARENTS), random_state=seed).as_matrix().reshape(T, len(PARENTS), 3, 3)
    return rot, rng.normal(size=(T, 3))


def test_fk_identity_is_rest():
    T = 2
    world = forward_kinematics(PARENTS, REST, np.tile(np.eye(3), (T, 4, 1, 1)), np.tile(REST[0], (T, 1)))
    assert np.allclose(world[..., :3, 3], REST) and np.allclose(world[..., :3, :3], np.eye(3))


def test_fk_bone_lengths_preserved():
    rot, root = _random_motion()
    pos = forward_kinematics(PARENTS, REST, rot, root)[..., :3, 3]
    for j in (1, 2, 3):
        p = PARENTS[j]
        assert np.allclose(np.linalg.norm(pos[:, j] - pos[:, p], axis=-1), np.linalg.norm(REST[j] - REST[p]))


def test_lbs_single_rigid_transform_equals_transform():
    rot, root = _random_motion(T=3, seed=1)
    rot[:, 1:] = np.eye(3)  # only the root moves: every joint moves rigidly with it
    world = forward_kinematics(PARENTS, REST, rot, root)
    rng = np.random.default_rng(2)
    verts = rng.normal(size=(50, 3))
    w = rng.dirichlet(np.ones(4), size=50)
    out = linear_blend_skinning(verts, w, skinning_matrices(world, REST))
    expected = np.einsum("tab,vb->tva", rot[:, 0], verts - REST[0]) + root[:, None]
    assert np.allclose(out, expected)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3))
def test_axis_angle_is_rotation(aa):
    R = axis_angle_to_matrix(np.array(aa))
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R, Rotation.from_rotvec(aa).as_matrix(), atol=1e-12)


def test_kabsch_recovers_motion_including_reflection_case():
    rng = np.random.default_rng(3)
    P = rng.normal(size=(5, 30, 3))
    R = Rotation.random(5, random_state=4).as_matrix()
    t = rng.normal(size=(5, 3))
    R_est, t_est = kabsch(P, np.einsum("bij,bnj->bni", R, P) + t[:, None])
    assert np.allclose(R_est, R) and np.allclose(t_est, t)
    flat = np.zeros((30, 3))
    flat[:, :2] = rng.normal(size=(30, 2))  # planar points: SVD is degenerate, det must still be +1
    R_flat, _ = kabsch(flat, flat)
    assert np.isclose(np.linalg.det(R_flat), 1.0) and np.allclose(R_flat, np.eye(3), atol=1e-9)


def test_rebase_keeps_world_motion():
    rot, root = _random_motion(T=5, seed=5)
    world = forward_kinematics(PARENTS, REST, rot, root)
    rest2, rot2, root2 = rebase_motion(PARENTS, world[..., :3, 3], rot, 2)
    world2 = forward_kinematics(PARENTS, rest2, rot2, root2)
    assert np.allclose(world2[..., :3, 3], world[..., :3, 3])
    assert np.allclose(rot2[2], np.eye(3), atol=1e-12)
    # Each joint's rest→frame map is the old one composed after undoing frame 2: S'[t] = S[t] S[2]⁻¹.
    S, S2 = skinning_matrices(world, REST), skinning_matrices(world2, rest2)
    assert np.allclose(S2, S @ np.linalg.inv(S[2])[None])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=9, max_size=9))
def test_nearest_rotation_is_a_rotation_and_fixes_rotations(values):
    """Every rigid fit's Procrustes step: a proper rotation, the input itself when it is one, and no rotation is
    nearer (checked against random rotations)."""
    from transfer4d.kinematics import nearest_rotation

    M = np.array(values).reshape(3, 3)
    R = nearest_rotation(M)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert abs(np.linalg.det(R) - 1.0) < 1e-9
    others = Rotation.random(200, random_state=0).as_matrix()
    assert np.linalg.norm(R - M) <= np.linalg.norm(others - M, axis=(1, 2)).min() + 1e-9
    Q = Rotation.from_rotvec(np.array(values[:3])).as_matrix()
    np.testing.assert_allclose(nearest_rotation(Q), Q, atol=1e-9)
    np.testing.assert_allclose(nearest_rotation(np.stack([M, Q])), np.stack([R, Q]), atol=1e-9)  # batched


def test_skew_is_the_cross_product_and_descendants_follow_the_tree():
    from transfer4d.kinematics import descendant_matrix, skew

    rng = np.random.default_rng(3)
    v, a = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    assert np.allclose(np.einsum("nab,nb->na", skew(v), a), np.cross(v, a))
    D = descendant_matrix(np.array([-1, 0, 1, 0, 3]))
    assert D[0].all() and D[1].tolist() == [False, True, True, False, False]
    assert D[3].tolist() == [False, False, False, True, True] and D[4].sum() == 1
