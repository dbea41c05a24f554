"""Embedding a synthetic creature's own skeleton into its own mesh lands near the truth — in place, in another
frame, turned 90° about the vertical, and re-posed (legs spread, head down)."""

from __future__ import annotations

import numpy as np
import pytest

from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.transfer.embed import embed_skeleton
from transfer4d.transfer.prepare import align_target_candidates, prepare_target
from transfer_fixtures import pose_creature, spread_legs_head_down

# source in a camera-like frame: creature +y up → camera −y, looking at its side from 2.5 m
CAMERA_FROM_CREATURE = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]) @ axis_angle_to_matrix(
    np.array([0.0, np.radians(20.0), 0.0])
)
OFFSET = np.array([0.1, 0.2, 2.5])


@pytest.fixture(scope="module")
def creature():
    from transfer4d.synth.creatures import make_creature

    return make_creature("quadruped", vertices=2500)


def _embed(source_joints, parents, V, F):
    cands = align_target_candidates(prepare_target(V, F), source_joints, parents, top_k=3)
    tried = [(a, embed_skeleton(a, source_joints, parents)) for a in cands]
    return min(tried, key=lambda ae: ae[1].report["total_cost"])


def _errors(aligned, embedding, truth_file_frame):
    M = aligned.source_from_file
    truth = truth_file_frame @ M[:3, :3].T + M[:3, 3]
    diag = np.linalg.norm(np.ptp(aligned.vertices, axis=0))
    return np.linalg.norm(embedding.rest_joint_positions - truth, axis=1) / diag


def test_own_skeleton_in_place_is_exact(creature):
    src = creature.rest_joint_positions @ CAMERA_FROM_CREATURE.T + OFFSET
    V = creature.rest_vertices @ CAMERA_FROM_CREATURE.T + OFFSET
    a, e = _embed(src, creature.joint_parents, V, creature.faces)
    assert a.report["orientation"].startswith("identity")
    assert np.allclose(e.rest_joint_positions, src)
    assert e.joints_embedded_pct == 100.0


@pytest.mark.parametrize("turn_deg", [0.0, 90.0])
def test_own_skeleton_into_mesh_in_its_own_frame(creature, turn_deg):
    src = creature.rest_joint_positions @ CAMERA_FROM_CREATURE.T + OFFSET
    Ry = axis_angle_to_matrix(np.array([0.0, np.radians(turn_deg), 0.0]))
    a, e = _embed(src, creature.joint_parents, creature.rest_vertices @ Ry.T, creature.faces)
    err = _errors(a, e, creature.rest_joint_positions @ Ry.T)
    R = a.source_from_file[:3, :3] @ Ry
    angle = np.degrees(np.arccos(np.clip((np.trace(R @ CAMERA_FROM_CREATURE.T) - 1) / 2, -1, 1)))
    assert angle < 8.0  # the file→source rotation is found without --rotate
    assert e.joints_embedded_pct == 100.0
    assert np.median(err) < 0.04 and err.max() < 0.08  # fraction of the target's diagonal


def test_reposed_target_legs_spread_head_down(creature):
    src = creature.rest_joint_positions @ CAMERA_FROM_CREATURE.T + OFFSET
    Vp, Jp = pose_creature(creature, spread_legs_head_down(creature))
    a, e = _embed(src, creature.joint_parents, Vp, creature.faces)
    err = _errors(a, e, Jp)
    assert e.joints_embedded_pct >= 95.0
    assert np.median(err) < 0.05 and err.max() < 0.15
    names = creature.joint_names
    # the spread toes were reached: far from where the straight-legged source put them
    for leg in ("front_left_toe", "hind_right_toe"):
        assert err[names.index(leg)] < 0.06


def test_a_limb_ending_far_from_every_tip_of_the_target_is_reported():
    """A capsule has two tips (its ends): the legs reaching them are hosted, a third limb ending in the middle
    of the body is a part the target does not have."""
    from transfer4d.transfer.embed import _limbs_without_a_tip, _target_tips
    from transfer_fixtures import tube_mesh

    V, F = tube_mesh(length=2.0, radius=0.2)
    P = np.array([
        [0, 0, 0], [0, 0, 0.5], [0, 0, 1.1],  # root, a leg to the +z end
        [0, 0, -0.5], [0, 0, -1.1],  # a leg to the −z end
        [0.05, 0, 0.25], [0.05, 0, 0.45],  # a short side limb ending mid-body
    ], dtype=np.float64)  # fmt: skip
    parents = np.array([-1, 0, 1, 0, 3, 0, 5])
    aligned = align_target_candidates(prepare_target(V, F), P, parents, top_k=1)[0]
    diag = float(np.linalg.norm(np.ptp(aligned.vertices, axis=0)))
    far = _limbs_without_a_tip(_target_tips(aligned, parents), P, parents, diag)
    assert [list(c) for c in far] == [[5, 6]]
