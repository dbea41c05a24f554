"""Tests for transfer4d.synth.motions: proper rotations, each motion moves what it should, skinning stays sane."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from transfer4d.errors import InputError
from transfer4d.kinematics import forward_kinematics, linear_blend_skinning, skinning_matrices
from transfer4d.synth.creatures import FAMILIES, Creature, creature_rig, make_creature
from transfer4d.synth.motions import MOTIONS, make_motion

FRAMES = 90  # 3 s at 30 fps
ALL = [(family, preset) for family, presets in FAMILIES.items() for preset in presets]


@cache
def creature(family: str, preset: str | None = None) -> Creature:
    return make_creature(family, preset=preset, vertices=5000)


def _world(c: Creature, rotations, root):
    return forward_kinematics(c.joint_parents, c.rest_joint_positions, rotations, root)


def _joint_track(c: Creature, world, name: str) -> np.ndarray:
    return world[:, c.joint_index(name), :3, 3]


def test_motion_names():
    assert MOTIONS == ("walk", "nod", "jump", "turn", "spin")


@pytest.mark.parametrize("family", list(FAMILIES))
@pytest.mark.parametrize("motion", MOTIONS)
def test_shapes_rotations_and_rest_start(family, motion):
    c = creature(family)
    R, root = make_motion(c, motion, FRAMES)
    J = len(c.joint_names)
    assert R.shape == (FRAMES, J, 3, 3) and root.shape == (FRAMES, 3)
    assert R.dtype == np.float64 and root.dtype == np.float64
    assert np.all(np.isfinite(R)) and np.all(np.isfinite(root))
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-10)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-10)
    # frame 0 is the rest pose, and the root translation is the root joint's position
    np.testing.assert_allclose(R[0], np.broadcast_to(np.eye(3), (J, 3, 3)), atol=1e-9)
    np.testing.assert_allclose(root[0], c.rest_joint_positions[0], atol=1e-9)
    np.testing.assert_allclose(_world(c, R, root)[:, 0, :3, 3], root, atol=1e-12)


@pytest.mark.parametrize("motion", MOTIONS)
def test_deterministic_in_seed(motion):
    c = creature("quadruped")
    a = make_motion(c, motion, 40, seed=3)
    b = make_motion(c, motion, 40, seed=3)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    d = make_motion(c, motion, 40, seed=4)
    assert not np.allclose(a[0], d[0])


@pytest.mark.parametrize("family", list(FAMILIES))
def test_walk_moves_the_feet_and_progresses_slowly(family):
    c = creature(family)
    rig = creature_rig(c)
    R, root = make_motion(c, "walk", FRAMES)
    world = _world(c, R, root)
    travel = root[-1, 0] - root[0, 0]
    assert 0.1 < travel <= 0.6
    assert np.abs(root[:, 2] - root[0, 2]).max() < 1e-9
    for leg in rig.legs:
        toe = _joint_track(c, world, leg.joints[3])
        rel = toe - root  # feet swing relative to the body
        assert np.ptp(rel[:, 0]) > 0.05, leg.joints[3]
        assert toe[:, 1].max() - toe[0, 1] > 0.01, leg.joints[3]  # the foot lifts
    # legs move in the gait's phase pattern: feet of opposite phase are not in step
    toes = [_joint_track(c, world, leg.joints[3])[:, 1] for leg in rig.legs]
    lifted = np.array([h - h[0] > 0.005 for h in toes])
    assert not np.all(lifted.all(axis=0)[FRAMES // 3 :])
    # some foot is on the ground at every frame
    low = np.min(
        [
            h - c.rest_joint_positions[c.joint_index(leg.joints[3]), 1]
            for h, leg in zip(toes, rig.legs, strict=True)
        ],
        0,
    )
    assert np.abs(low).max() < 0.02


@pytest.mark.parametrize("family", list(FAMILIES))
def test_nod_moves_the_head(family):
    c = creature(family)
    rig = creature_rig(c)
    R, root = make_motion(c, "nod", FRAMES)
    world = _world(c, R, root)
    head = _joint_track(c, world, rig.head_end)
    assert np.linalg.norm(head - head[0], axis=1).max() > 0.04
    assert max(np.ptp(head[:, 0]), np.ptp(head[:, 1])) > 0.03  # pitches in the sagittal plane
    assert np.ptp(head[:, 2]) < 1e-9
    np.testing.assert_allclose(root, np.broadcast_to(root[0], root.shape), atol=0.01)  # stays in place
    if rig.tail:
        tip = int(np.flatnonzero(c.joint_parents == c.joint_index(rig.tail[-1]))[0])  # the tail's end joint
        tail = world[:, tip, :3, 3]
        assert np.ptp(tail[:, 2]) > 0.01  # wags sideways


@pytest.mark.parametrize("family", list(FAMILIES))
def test_jump_crouches_lifts_and_lands(family):
    c = creature(family)
    R, root = make_motion(c, "jump", FRAMES)
    rest_y = c.rest_joint_positions[0, 1]
    assert root[:, 1].max() - rest_y > 0.15
    assert root[:, 1].max() - rest_y < 0.45
    assert root[:, 1].min() < rest_y - 0.02  # crouch lowers the body
    assert abs(root[-1, 1] - rest_y) < 0.01  # back to standing
    peak = int(np.argmax(root[:, 1]))
    world = _world(c, R, root)
    toes = np.stack([_joint_track(c, world, leg.joints[3]) for leg in creature_rig(c).legs])
    assert toes[:, peak, 1].min() > 0.1  # all feet off the ground at the top


@pytest.mark.parametrize("family", list(FAMILIES))
@pytest.mark.parametrize("seed", [0, 5])
def test_turn_yaws_the_root_in_place(family, seed):
    c = creature(family)
    R, root = make_motion(c, "turn", FRAMES, seed=seed)
    yaw = np.degrees(np.arctan2(-R[:, 0, 2, 0], R[:, 0, 0, 0]))
    assert 45.0 < abs(yaw[-1]) <= 95.0
    np.testing.assert_allclose(
        R[:, 0, 1], np.broadcast_to([0.0, 1.0, 0.0], (FRAMES, 3)), atol=1e-9
    )  # about +y
    # the body centre (x = z = 0 at rest) stays put while the root swings around it
    centre = root - np.einsum(
        "tab,b->ta", R[:, 0], c.rest_joint_positions[0] - [0.0, c.rest_joint_positions[0, 1], 0.0]
    )
    assert np.abs(centre[:, [0, 2]]).max() < 1e-9
    world = _world(c, R, root)
    leg = creature_rig(c).legs[0]
    toe_height = _joint_track(c, world, leg.joints[3])[:, 1]
    assert toe_height.max() - toe_height[0] > 0.005  # stepping


@pytest.mark.parametrize("family", list(FAMILIES))
@pytest.mark.parametrize("seed", [0, 1, 5])
def test_spin_half_turns_in_place_showing_both_sides(family, seed):
    c = creature(family)
    R, root = make_motion(c, "spin", FRAMES, seed=seed)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-10)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-10)
    yaw = np.degrees(np.unwrap(np.arctan2(-R[:, 0, 2, 0], R[:, 0, 0, 0])))
    assert yaw[0] == pytest.approx(0.0, abs=1e-9)
    if seed == 0:
        assert yaw[-1] == pytest.approx(180.0, abs=0.5)  # the last frame is t = (T - 1) / fps, just short of the end
    else:
        assert 165.0 < abs(yaw[-1]) <= 190.0
    assert np.all(np.diff(yaw) * np.sign(yaw[-1]) >= -1e-9)  # one way round, no back-and-forth
    np.testing.assert_allclose(
        R[:, 0, 1], np.broadcast_to([0.0, 1.0, 0.0], (FRAMES, 3)), atol=1e-9
    )  # about +y
    # the body centre (x = z = 0 at rest) stays put; the root keeps its rest distance from it
    rest_root = c.rest_joint_positions[0]
    centre = root - np.einsum("tab,b->ta", R[:, 0], rest_root - [0.0, rest_root[1], 0.0])
    assert np.abs(centre[:, [0, 2]]).max() < 1e-9
    np.testing.assert_allclose(
        np.linalg.norm(root[:, [0, 2]], axis=1), np.linalg.norm(rest_root[[0, 2]]), atol=1e-9
    )
    world = _world(c, R, root)
    S = skinning_matrices(world, c.rest_joint_positions)
    V = linear_blend_skinning(c.rest_vertices, c.skin_weights, S)
    # the mesh stays over its rest footprint: its centroid never wanders more than a few cm from the spin axis
    centroid = np.linalg.norm(V.mean(axis=1)[:, [0, 2]], axis=1)
    assert centroid.max() < np.linalg.norm(c.rest_vertices.mean(axis=0)[[0, 2]]) + 0.03
    # the side facing +z at rest faces -z at the end (a fixed camera sees both sides), and the head end swaps x
    right = c.rest_vertices[:, 2] > 0.5 * c.rest_vertices[:, 2].max()
    assert V[0, right, 2].mean() > 0.0 and V[-1, right, 2].mean() < 0.0
    front = c.rest_vertices[:, 0] > 0.5 * c.rest_vertices[:, 0].max()
    assert V[-1, front, 0].mean() < 0.0
    leg = creature_rig(c).legs[0]
    toe_height = _joint_track(c, world, leg.joints[3])[:, 1]
    assert toe_height.max() - toe_height[0] > 0.005  # stepping


def _edges(faces: np.ndarray) -> np.ndarray:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


@pytest.mark.parametrize(("family", "preset"), ALL)
def test_skinned_motions_stay_reasonable(family, preset):
    """Edges stretch < 30 % at the 99th percentile; LBS stays near the dominant joint's rigid motion."""
    c = creature(family, preset)
    E = _edges(c.faces)
    l0 = np.linalg.norm(c.rest_vertices[E[:, 0]] - c.rest_vertices[E[:, 1]], axis=1)
    keep = l0 > 0.5 * np.median(l0)  # marching-cubes slivers make relative stretch of tiny edges meaningless
    dominant = c.skin_weights.argmax(axis=1)
    size = np.linalg.norm(np.ptp(c.rest_vertices, axis=0))
    for motion in MOTIONS:
        for seed in (0, 1):
            R, root = make_motion(c, motion, 45, seed=seed)
            S = skinning_matrices(_world(c, R, root), c.rest_joint_positions)
            V = linear_blend_skinning(c.rest_vertices, c.skin_weights, S)
            l = np.linalg.norm(V[:, E[:, 0]] - V[:, E[:, 1]], axis=-1)
            stretch = np.abs(l / l0 - 1.0)[:, keep]
            assert np.percentile(stretch, 99) < 0.30, (motion, seed)
            Sd = S[:, dominant]
            rigid = np.einsum("tvab,vb->tva", Sd[..., :3, :3], c.rest_vertices) + Sd[..., :3, 3]
            assert np.linalg.norm(V - rigid, axis=-1).max() < 0.06 * size, (motion, seed)
            # nothing sinks through the ground
            assert V[..., 1].min() > -0.05, (motion, seed)


def test_bad_inputs_raise_input_error():
    c = creature("biped")
    with pytest.raises(InputError, match="walk.*nod.*jump.*turn"):
        make_motion(c, "dance", 10)
    with pytest.raises(InputError, match="frames"):
        make_motion(c, "walk", 0)
    with pytest.raises(InputError, match="fps"):
        make_motion(c, "walk", 10, fps=0.0)
    with pytest.raises(InputError, match="Creature"):
        make_motion("biped", "walk", 10)


def test_single_frame_is_rest():
    c = creature("hexapod")
    R, root = make_motion(c, "walk", 1)
    np.testing.assert_allclose(R[0], np.broadcast_to(np.eye(3), R[0].shape), atol=1e-12)
    np.testing.assert_allclose(root[0], c.rest_joint_positions[0])
