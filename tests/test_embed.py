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


def _body_with_two_slanted_legs():
    """A box body with two thin legs (radius 4 cm) 24 cm apart, slanted forward by 25°: vertices, faces, and the
    surface points at the feet."""
    import trimesh

    body = trimesh.creation.box(extents=(1.0, 0.3, 0.4))
    body.apply_translation([0.0, -0.15, 0.0])
    parts, feet = [body], []
    tilt = axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(25.0)]))
    for z in (-0.12, 0.12):
        leg = trimesh.creation.cylinder(radius=0.04, height=0.6, sections=24)
        leg.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # along y
        leg.apply_translation([0.0, 0.3, 0.0])  # from y = 0 down to 0.6
        leg.vertices = leg.vertices @ tilt.T + np.array([0.3, -0.05, z])
        parts.append(leg)
        feet.append(tilt @ np.array([0.0, 0.6, 0.0]) + np.array([0.3, -0.05, z]))
    mesh = trimesh.util.concatenate(parts)
    mesh = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, 0.03))
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), np.array(feet)


def _down_first_leg(s: float) -> np.ndarray:
    """(3,) the point of ``_body_with_two_slanted_legs``' z = −0.12 leg axis, ``s`` metres below its top."""
    tilt = axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(25.0)]))
    return tilt @ np.array([0.0, s, 0.0]) + np.array([0.3, -0.05, -0.12])


def test_a_limb_between_two_legs_is_laid_into_one():
    """A partial view's one chain for a pair of legs: straight down the body's mid-plane, between the target's
    two slanted legs and outside both. Laid along the medial graph to a foot, every joint of it is inside."""
    from scipy.spatial import cKDTree

    from transfer4d.transfer.embed import _embedded_joints, snap_limbs
    from transfer4d.transfer.medial import medial_samples

    V, F, feet = _body_with_two_slanted_legs()
    joints = np.array([
        [0.0, -0.15, 0.0],  # root, in the body
        [0.3, -0.15, 0.0],  # the limb's first joint, in the body (the limb branches off at the root)
        [0.3, 0.15, 0.0], [0.3, 0.35, 0.0], [0.3, 0.55, 0.0],  # then straight down between the legs
        [-0.4, -0.15, 0.0],  # another limb, inside already
    ])  # fmt: skip
    parents = np.array([-1, 0, 1, 2, 3, 0])
    step = float(np.linalg.norm(np.ptp(V, axis=0))) / 80.0
    tree = cKDTree(medial_samples(V, F).points)
    before = _embedded_joints(joints, parents, V, F, step, 0.75)
    assert not before[2:5].any()
    moved, count = snap_limbs(joints, parents, V, F, tree, step=step, threshold=0.75, tips=feet)
    after = _embedded_joints(moved, parents, V, F, step, 0.75)
    assert count == 1 and after.all(), after
    assert np.allclose(moved[[0, 5]], joints[[0, 5]])  # only the limb below its branch moved
    # the leaf ends near a foot, the chain keeps its order down the leg
    assert np.linalg.norm(feet - moved[4], axis=1).min() < 0.08
    assert moved[2, 1] < moved[3, 1] < moved[4, 1]
    # without the feet (no tips), the whole-limb translations alone cannot follow the slant
    shifted, _ = snap_limbs(joints, parents, V, F, tree, step=step, threshold=0.75, tips=None)
    assert _embedded_joints(shifted, parents, V, F, step, 0.75)[2:5].sum() < 3


def test_medial_graph_does_not_step_between_legs():
    from scipy.sparse.csgraph import dijkstra

    from transfer4d.transfer.embed import medial_graph
    from transfer4d.transfer.medial import medial_samples

    V, F, feet = _body_with_two_slanted_legs()
    M = medial_samples(V, F).points
    graph = medial_graph(V, F, M)
    low = M[:, 1] > 0.35  # the legs' lower halves
    left, right = np.flatnonzero(low & (M[:, 2] < 0)), np.flatnonzero(low & (M[:, 2] > 0))
    assert left.size and right.size
    assert graph[left][:, right].nnz == 0  # 24 cm apart, 16 cm of air between them: no direct edge
    # but they are joined through the body: the path is longer than the straight gap
    d = dijkstra(graph, indices=int(left[0]))[right[0]]
    assert np.isfinite(d) and d > 2 * np.linalg.norm(M[left[0]] - M[right[0]])


def test_medial_graph_is_built_once_for_the_rigid_copies_of_a_target():
    from transfer4d.transfer.embed import medial_graph
    from transfer4d.transfer.medial import medial_samples

    V, F, _ = _body_with_two_slanted_legs()
    samples = medial_samples(V, F)
    shared = samples.shared
    first = medial_graph(V, F, samples.points, shared=shared)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    turned = medial_graph(V @ R.T, F, samples.points @ R.T, shared=shared)  # an orientation candidate
    assert turned is first
    fresh = medial_graph(V @ R.T, F, samples.points @ R.T)
    differ = (abs(fresh - first) > 1e-9).nnz
    assert differ <= 0.01 * first.nnz  # edges whose midpoints lie on the surface, to rounding (8 of 4266)


def test_tips_are_found_once_for_the_rigid_copies_of_a_target(monkeypatch):
    """The orientation candidates share the tips found on the first: each takes the same medial samples in its
    own frame, where a fresh search finds the same tips (its geodesics are the same, to rounding)."""
    from transfer4d.transfer import medial
    from transfer4d.transfer.medial import MedialSamples, extremities, medial_samples

    V, F, _ = _body_with_two_slanted_legs()
    samples = medial_samples(V, F)
    first, first_persistence = extremities(V, F, samples)
    assert first.shape == (2, 3)  # the body's two ends
    R = axis_angle_to_matrix(np.array([0.3, 1.2, -0.4]))
    shift = np.array([0.5, -0.2, 1.0])
    copy = MedialSamples(points=samples.points @ R.T + shift, radii=samples.radii, shared=samples.shared)
    calls = []
    monkeypatch.setattr(medial, "_extremity_samples", lambda *a: calls.append(a))
    turned, turned_persistence = extremities(V @ R.T + shift, F, copy, max_tips=1)
    assert not calls  # reused, not searched again
    np.testing.assert_allclose(turned, first[:1] @ R.T + shift, atol=1e-12)
    np.testing.assert_array_equal(turned_persistence, first_persistence[:1])
    monkeypatch.undo()
    fresh = MedialSamples(points=copy.points, radii=copy.radii)
    np.testing.assert_allclose(extremities(V @ R.T + shift, F, fresh)[0], first @ R.T + shift, atol=1e-9)


def test_helper_joints_move_into_the_target_with_their_joint():
    """A branching joint left just outside the target (a partial view's back, on a slimmer body) has helper joints
    at its own point, the pivots of its other child bones. Repaired, it takes them along to the medial axis:
    moved alone, it would leave their bones poking out, and they would not count as embedded."""
    from transfer4d.transfer.medial import inside
    from transfer_fixtures import tube_mesh

    V, F = tube_mesh(length=2.0, radius=0.2)
    parents = np.array([-1, 0, 1, 2, 2, 2, 5, 3, 4])
    along = np.array([-0.6, -0.3, 0, 0, 0, 0.4, 0.8, 0.3, 0.3])
    sideways = np.array([0, 0, 0, 0, 0, 0, 0, 0.1, -0.1])
    first = np.stack([sideways, np.zeros(9), along], axis=1)
    aligned = align_target_candidates(prepare_target(V, F), first, parents, rotate=np.eye(3), top_k=1)[0]
    centre = (aligned.vertices.max(0) + aligned.vertices.min(0)) / 2
    top = float(aligned.vertices[:, 1].max())
    wanted = centre + first  # inside, along the tube's axis in the aligned frame
    wanted[2:5, 1] = top + 0.03  # the branching joint and its helpers 3 cm outside the top
    assert not inside(aligned.vertices, aligned.faces, wanted[2:5]).any()
    assert inside(aligned.vertices, aligned.faces, wanted[[0, 1, 5, 6, 7, 8]]).all()
    root, s = aligned.root_position, aligned.size_ratio
    P = (wanted - root) / s + root  # the source skeleton that embed_skeleton scales onto ``wanted``
    # one repair round: each round moves a joint's descendants only after it, so helpers left behind needed a round
    # of their own, and on a real skeleton (a chain of bad joints above) the three rounds ran out before them
    e = embed_skeleton(aligned, P, parents, refine=False, snap=False, repair_rounds=1)
    assert e.embedded[2:5].all(), e.embedded
    assert np.allclose(e.rest_joint_positions[3:5], e.rest_joint_positions[2])  # still one point


def test_two_limbs_in_one_leg_give_the_free_leg_one_of_them():
    """Two limbs laid down the same leg (a partial view's pair of legs, both fitted to one): the limb whose leaf
    is farther from that foot goes down the other leg, whose foot no leaf had; the nearer limb stays."""
    from scipy.spatial import cKDTree

    from transfer4d.transfer.embed import _embedded_joints, claim_free_tips
    from transfer4d.transfer.medial import medial_samples

    V, F, feet = _body_with_two_slanted_legs()

    # the root in the body above the legs; two five-joint limbs from it down the z = −0.12 leg
    joints = np.array([[0.3, -0.12, 0.0]] + [_down_first_leg(s) for s in (0.02, 0.14, 0.26, 0.38, 0.5)]
                      + [_down_first_leg(s) for s in (0.0, 0.12, 0.24, 0.36, 0.45)])  # fmt: skip
    parents = np.array([-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9])
    step = float(np.linalg.norm(np.ptp(V, axis=0))) / 80.0
    tree = cKDTree(medial_samples(V, F).points)
    assert _embedded_joints(joints, parents, V, F, step, 0.75).all()  # both limbs are inside already
    moved, count = claim_free_tips(joints, parents, V, F, tree, step=step, threshold=0.75, tips=feet)
    assert count == 1
    assert np.allclose(moved[:6], joints[:6])  # the root and the limb nearer the foot stay
    assert np.linalg.norm(moved[10] - feet[1]) < 0.08  # the other limb's leaf is at the free foot
    assert (moved[7:, 2] > 0.08).all()  # its chain runs down that leg (z = +0.12), not the first
    assert _embedded_joints(moved, parents, V, F, step, 0.75).all()
    # one limb per tip already: nothing moves
    again, none = claim_free_tips(moved, parents, V, F, tree, step=step, threshold=0.75, tips=feet)
    assert none == 0 and np.array_equal(again, moved)
