"""Tests for transfer4d.synth.creatures: mesh validity, skeleton layout, skin weights, skinning invariants."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
import trimesh

from transfer4d.errors import InputError
from transfer4d.kinematics import (
    axis_angle_to_matrix,
    forward_kinematics,
    linear_blend_skinning,
    skinning_matrices,
)
from transfer4d.synth.creatures import FAMILIES, Creature, creature_rig, make_creature

TARGET = 5000
ALL = [(family, preset) for family, presets in FAMILIES.items() for preset in presets]


@cache
def creature(family: str, preset: str, seed: int = 0, vertices: int = TARGET) -> Creature:
    return make_creature(family, preset=preset, seed=seed, vertices=vertices)


def test_families_and_defaults():
    assert set(FAMILIES) == {"quadruped", "biped", "hexapod"}
    assert {"bear", "cow"} <= set(FAMILIES["quadruped"]) and FAMILIES["quadruped"][0] == "bear"
    assert len(FAMILIES["biped"]) >= 2 and len(FAMILIES["hexapod"]) >= 2
    assert make_creature("hexapod", vertices=TARGET).preset == FAMILIES["hexapod"][0]


@pytest.mark.parametrize(("family", "preset"), ALL)
def test_mesh_is_closed_manifold_outward_one_component(family, preset):
    c = creature(family, preset)
    assert c.rest_vertices.dtype == np.float64 and c.faces.dtype == np.int64
    assert c.faces.min() == 0 and c.faces.max() == len(c.rest_vertices) - 1
    mesh = trimesh.Trimesh(c.rest_vertices, c.faces, process=False)
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.volume > 0  # outward
    assert len(mesh.split(only_watertight=False)) == 1
    # manifold: every edge shared by exactly two faces
    edges = np.sort(mesh.edges, axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)
    assert abs(len(c.rest_vertices) / TARGET - 1.0) < 0.25


def test_vertex_count_follows_target():
    c = creature("quadruped", "cow", vertices=20000)
    assert abs(len(c.rest_vertices) / 20000 - 1.0) < 0.25
    assert len(c.rest_vertices) > 3 * len(creature("quadruped", "cow").rest_vertices)


@pytest.mark.parametrize(("family", "preset"), ALL)
def test_skeleton_layout_in_creature_frame(family, preset):
    c = creature(family, preset)
    J = len(c.joint_names)
    assert c.joint_parents.shape == (J,) and c.joint_parents.dtype == np.int64
    assert c.joint_parents[0] == -1 and np.all(c.joint_parents[1:] >= 0)
    assert np.all(c.joint_parents[1:] < np.arange(1, J))  # parents before children
    assert c.rest_joint_positions.shape == (J, 3)
    assert len(set(c.joint_names)) == J
    V = c.rest_vertices
    assert abs(V[:, 1].min()) < 0.01  # feet on the ground
    assert abs(V[:, 0].min() + V[:, 0].max()) < 0.05 and abs(V[:, 2].min() + V[:, 2].max()) < 0.02  # centred
    rig = creature_rig(c)
    pos = {n: c.rest_joint_positions[i] for i, n in enumerate(c.joint_names)}
    assert pos[rig.head_end][0] > pos[rig.spine[0]][0] or family == "biped"  # head towards +x
    for leg in rig.legs + rig.arms:
        assert np.sign(pos[leg.joints[0]][2]) == leg.side  # left = −z, right = +z
        assert pos[leg.joints[3]][1] < 0.1 * V[:, 1].max() or leg.kind == "arm"  # feet reach the ground
    # every joint lies in or near the body (a missing limb would leave its joints in the air)
    mesh = trimesh.Trimesh(V, c.faces, process=False)
    inside = mesh.contains(c.rest_joint_positions)
    near = np.linalg.norm(c.rest_joint_positions[:, None, :] - V[None, :, :], axis=2).min(axis=1) < 0.03
    assert np.all(inside | near), [n for n, ok in zip(c.joint_names, inside | near, strict=True) if not ok]


def test_real_sizes():
    def dims(c):
        lo, hi = c.rest_vertices.min(axis=0), c.rest_vertices.max(axis=0)
        return hi - lo

    bear = dims(creature("quadruped", "bear"))
    cow = dims(creature("quadruped", "cow"))
    human = dims(creature("biped", "human"))
    assert 1.6 < bear[0] < 2.2 and 0.9 < bear[1] < 1.3
    assert 2.0 < cow[0] < 2.9 and 1.3 < cow[1] < 1.8
    assert 1.70 < human[1] < 1.80
    assert cow[1] > bear[1] and human[1] > dims(creature("biped", "child"))[1]


def _proportions(c: Creature) -> np.ndarray:
    """Scale-free proportions over the root → chest length: leg length, girth, chest → head-end, tail reach."""
    rig = creature_rig(c)
    p = {n: c.rest_joint_positions[i] for i, n in enumerate(c.joint_names)}
    spine = sum(np.linalg.norm(p[b] - p[a]) for a, b in zip(rig.spine[:-1], rig.spine[1:], strict=True))
    spine = spine if len(rig.spine) > 1 else np.ptp(c.rest_vertices[:, 0])
    leg = rig.legs[0].joints
    leg_len = p[leg[0]][1] - p[leg[3]][1]
    girth = np.ptp(c.rest_vertices[:, 2])
    head = np.linalg.norm(p[rig.head_end] - p[rig.spine[-1]])
    tail = np.linalg.norm(p[rig.tail[-1]] - p[rig.spine[0]]) if rig.tail else 1.0
    return np.array([leg_len, girth, head, tail]) / spine


@pytest.mark.parametrize("family", list(FAMILIES))
def test_presets_share_topology_but_not_proportions(family):
    cs = [creature(family, preset) for preset in FAMILIES[family]]
    for other in cs[1:]:
        assert other.joint_names == cs[0].joint_names
        np.testing.assert_array_equal(other.joint_parents, cs[0].joint_parents)
    props = [_proportions(c) for c in cs]
    for i in range(len(props)):
        for j in range(i + 1, len(props)):
            assert np.max(np.abs(props[i] / props[j] - 1.0)) > 0.15, (
                FAMILIES[family][i],
                FAMILIES[family][j],
            )


def test_bear_and_cow_differ_as_animals():
    bear, cow = creature("quadruped", "bear"), creature("quadruped", "cow")
    pb, pc = _proportions(bear), _proportions(cow)
    assert pc[0] > 1.15 * pb[0] or pb[0] > 1.15 * pc[0]  # leg length ratio
    tail = lambda c: np.linalg.norm(  # noqa: E731
        c.rest_joint_positions[c.joint_index("tail_end")] - c.rest_joint_positions[c.joint_index("tail1")]
    )
    assert tail(cow) > 3 * tail(bear)


def test_seed_jitters_proportions_deterministically():
    a = creature("quadruped", "dog", seed=0)
    b = make_creature("quadruped", preset="dog", seed=7, vertices=TARGET)
    b2 = make_creature("quadruped", preset="dog", seed=7, vertices=TARGET)
    np.testing.assert_array_equal(b.rest_vertices, b2.rest_vertices)
    np.testing.assert_array_equal(b.skin_weights, b2.skin_weights)
    assert a.joint_names == b.joint_names
    shift = np.abs(a.rest_joint_positions - b.rest_joint_positions).max()
    assert 0.005 < shift < 0.2


@pytest.mark.parametrize(("family", "preset"), ALL)
def test_skin_weights_valid_and_attached_to_segment_start(family, preset):
    c = creature(family, preset)
    W = c.skin_weights
    assert W.shape == (len(c.rest_vertices), len(c.joint_names))
    assert np.all(W >= 0)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-12)
    assert np.count_nonzero(W, axis=1).max() <= 4
    # the middle of the upper leg segment is driven by the hip/shoulder joint, not the knee
    rig = creature_rig(c)
    for leg in rig.legs:
        a, b = (c.rest_joint_positions[c.joint_index(n)] for n in leg.joints[:2])
        mid = 0.5 * (a + b)
        near = np.argsort(np.linalg.norm(c.rest_vertices - mid, axis=1))[:20]
        assert np.all(W[near].argmax(axis=1) == c.joint_index(leg.joints[0])), leg.joints[0]
    # end joints (nothing hangs below them) carry no weight
    leaves = np.setdiff1d(np.arange(len(c.joint_names)), c.joint_parents[1:])
    assert np.all(W[:, leaves] == 0)


@pytest.mark.parametrize("family", list(FAMILIES))
def test_identity_pose_reproduces_rest_mesh(family):
    c = creature(family, FAMILIES[family][0])
    J = len(c.joint_names)
    rot = np.broadcast_to(np.eye(3), (1, J, 3, 3))
    world = forward_kinematics(c.joint_parents, c.rest_joint_positions, rot, c.rest_joint_positions[:1])
    np.testing.assert_allclose(world[0, :, :3, 3], c.rest_joint_positions, atol=1e-12)
    V = linear_blend_skinning(
        c.rest_vertices, c.skin_weights, skinning_matrices(world, c.rest_joint_positions)
    )
    np.testing.assert_allclose(V[0], c.rest_vertices, atol=1e-10)


@pytest.mark.parametrize("family", list(FAMILIES))
def test_rigid_root_transform_moves_mesh_rigidly(family):
    c = creature(family, FAMILIES[family][0])
    J = len(c.joint_names)
    R = axis_angle_to_matrix(np.array([0.3, -1.1, 0.4]))
    t = np.array([0.5, 0.2, -1.0])
    rot = np.broadcast_to(np.eye(3), (1, J, 3, 3)).copy()
    rot[0, 0] = R
    root = (R @ c.rest_joint_positions[0] + t)[None]
    world = forward_kinematics(c.joint_parents, c.rest_joint_positions, rot, root)
    V = linear_blend_skinning(
        c.rest_vertices, c.skin_weights, skinning_matrices(world, c.rest_joint_positions)
    )
    np.testing.assert_allclose(V[0], c.rest_vertices @ R.T + t, atol=1e-10)


def test_unknown_names_raise_input_error_listing_valid_ones():
    with pytest.raises(InputError, match="quadruped.*biped.*hexapod"):
        make_creature("dragon")
    with pytest.raises(InputError, match="bear.*cow"):
        make_creature("quadruped", preset="cat")
    with pytest.raises(InputError, match="vertices"):
        make_creature("quadruped", vertices=10)
    with pytest.raises(InputError, match="seed"):
        make_creature("quadruped", seed=-1)
    with pytest.raises(InputError, match="no joint named"):
        creature("biped", "human").joint_index("tail1")
    with pytest.raises(InputError, match="unknown creature family"):
        creature_rig("dragon")
