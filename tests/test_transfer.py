"""The transfer stage on synthetic captures (self-transfer and cross-creature) and the transfer metrics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from transfer4d.errors import InputError, ShapeError
from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.metrics.transfer import (
    GroundTruthComparison,
    bbox_diagonal,
    joints_embedded_pct,
    local_pose_error,
    peak_rss_mb,
    relative_vertex_error,
)
from transfer4d.transfer.transfer import STEPS, TransferSettings, transfer


@pytest.fixture(scope="module")
def capture():
    from transfer4d.io.ground_truth import motion_skeleton_from_gt
    from transfer4d.synth.capture import make_synthetic_capture

    _, gt = make_synthetic_capture(
        family="quadruped", motion="walk", frames=8, vertices=3000, image_size=(72, 80)
    )
    return gt, motion_skeleton_from_gt(gt, rest_frame=0)


def _metrics(result, gt_vertices) -> dict:
    pred, kept = result.vertices_in_file_order()
    comparison = GroundTruthComparison.of(pred, gt_vertices[:, kept], "self")
    return {"joints_embedded_pct": joints_embedded_pct(result.embedding.embedded), **comparison.__dict__}


def test_self_transfer_reproduces_the_ground_truth(capture):
    gt, src = capture
    calls = []
    result = transfer(src, gt.vertices[0], gt.faces, progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (len(STEPS), len(STEPS)) and set(result.seconds) == set(STEPS)
    m = _metrics(result, gt.vertices)
    assert m["joints_embedded_pct"] == 100.0
    assert m["lpe_rel"] < 0.01 and m["re_rel"] < 0.01
    assert result.vertices.shape == (8, result.rest_vertices.shape[0], 3)
    assert np.allclose(result.skin_weights.sum(1), 1.0) and result.skin_joints.shape[1] == 4
    report = result.report()
    assert report["embedding"]["not_embedded_names"] == [] and report["weights"]["fallback_vertices"] == 0


def test_a_self_transfer_keeps_the_target_where_it_is_even_with_the_skeleton_partly_outside(capture):
    """The capture's own mesh is in the source frame, in metres (``--target gt``): a partial view's skeleton lies
    partly outside it, which sent the alignment searching (a real gallop's skeleton was scaled 1.58× and turned
    into another orientation, and its self-transfer measured that). In place, nothing moves or scales."""
    from dataclasses import replace

    gt, src = capture
    rest = np.array(src.rest_joint_positions, copy=True)
    outward = rest - rest.mean(0)
    rest[1::2] += 0.6 * outward[1::2]  # every other joint pushed out of the body
    shifted = replace(src, rest_joint_positions=rest)
    result = transfer(shifted, gt.vertices[0], gt.faces, settings=TransferSettings(in_place=True))
    report = result.report()["alignment"]
    assert report["orientation"].startswith("identity") and report["size_ratio"] == 1.0
    at_rest, kept = result.vertices_in_file_order()
    assert np.allclose(at_rest[0], gt.vertices[0][kept])  # not moved, not scaled
    searched = transfer(shifted, gt.vertices[0], gt.faces)  # without it, the skeleton sent the search elsewhere
    assert not searched.report()["alignment"]["orientation"].startswith("identity")


def test_cross_creature_turned_target(capture):
    """Bear motion onto a cow mesh given in its own frame (+y up) and turned 90° about the vertical."""
    from transfer4d.synth.target import target_ground_truth

    gt, src = capture
    # the cow's thin tail needs ~4k vertices to be resolved well enough to hold its joints
    cow, cow_gt = target_ground_truth(gt, preset="cow", vertices=4500)
    Ry = axis_angle_to_matrix(np.array([0.0, np.pi / 2, 0.0]))
    V = cow.rest_vertices @ Ry.T
    result = transfer(src, V, cow.faces)
    m = _metrics(result, cow_gt.vertices)
    assert m["joints_embedded_pct"] >= 95.0
    assert m["lpe_rel"] < 0.03
    # the animated target is where the capture was: in front of the camera
    assert result.vertices[..., 2].min() > 0.5


def test_dirty_target_in_centimetres_with_holes_and_loose_pieces(capture):
    """A user's mesh: centimetres, three holes, two loose eyeballs; cleaned, reported, and still animated."""
    import trimesh

    from transfer4d.synth.target import target_ground_truth

    gt, src = capture
    cow, cow_gt = target_ground_truth(gt, preset="cow", vertices=4500)
    V, F = cow.rest_vertices, cow.faces
    rng = np.random.default_rng(0)
    drop = np.zeros(len(F), dtype=bool)
    for c in rng.choice(len(V), 3, replace=False):
        drop |= np.linalg.norm(V[F].mean(1) - V[c], axis=1) < 0.04
    eye = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    head = cow.rest_joint_positions[cow.joint_index("head")]
    Ve = np.asarray(eye.vertices)
    V2 = np.vstack([V, Ve + head + [0.05, 0.2, 0.12], Ve + head + [0.05, 0.2, -0.12]]) * 100.0
    F2 = np.vstack([F[~drop], np.asarray(eye.faces) + len(V), np.asarray(eye.faces) + len(V) + len(Ve)])
    result = transfer(src, V2, F2, name="cow_cm.obj")
    rep = result.report()["target"]
    assert rep["unit_scale"] == 0.01 and rep["holes_filled"] == 3
    assert rep["components"] == 3 and rep["dropped_components"] == 2
    pred, kept = result.vertices_in_file_order()
    body = kept < len(V)
    assert np.all(kept[~body] >= len(V)) and not np.any(~body)  # the eyes were dropped, nothing else
    lpe = local_pose_error(pred, cow_gt.vertices[:, kept]).mean()
    assert result.embedding.joints_embedded_pct >= 95.0 and lpe < 0.03


def test_settings_and_errors(capture):
    gt, src = capture
    Rx = axis_angle_to_matrix(np.array([np.pi, 0.0, 0.0]))
    # an explicit rotation is used as given: the camera-frame GT turned upside down and turned back
    result = transfer(src, gt.vertices[0] @ Rx.T, gt.faces, settings=TransferSettings(rotate=Rx.T))
    R = result.aligned.source_from_file[:3, :3]
    assert np.allclose(R, Rx.T)
    with pytest.raises(InputError, match="flat.obj"):
        V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
        transfer(src, V, np.array([[0, 1, 2], [1, 3, 2]]), name="flat.obj")


def test_metrics_hand_computed():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(3, 50, 3))
    diag = bbox_diagonal(gt[0])
    shifted = gt + np.array([0.3, 0.0, 0.4])
    assert np.allclose(relative_vertex_error(shifted, gt), 0.5 / diag)
    R = axis_angle_to_matrix(np.array([0.2, -0.4, 0.9]))
    moved = gt @ R.T + 2.0
    assert np.allclose(local_pose_error(moved, gt), 0.0, atol=1e-12)  # rigid motion: no local pose error
    assert np.all(relative_vertex_error(moved, gt) > 0.1)
    assert joints_embedded_pct(np.array([True, True, False, True])) == 75.0
    m = GroundTruthComparison.of(shifted, gt, "cross")
    assert np.isclose(m.re_rel, 0.5 / diag) and m.lpe_rel < 1e-12 and m.frames_compared == 3
    assert peak_rss_mb() > 10.0
    with pytest.raises(ShapeError):
        relative_vertex_error(gt[:, :10], gt)


def test_a_joint_the_target_cannot_host_is_folded_into_its_parent(capture, monkeypatch):
    """An embedding that leaves a joint outside: the exported skeleton drops it, its parent drives its part."""
    from dataclasses import replace

    import transfer4d.transfer.transfer as stage

    gt, src = capture
    inner = int(np.flatnonzero(np.bincount(src.joint_parents[1:], minlength=len(src.joint_names)) == 1)[1])
    real = stage.embed_skeleton

    def leaves_one_out(*args, **kwargs):
        e = real(*args, **kwargs)
        embedded = e.embedded.copy()
        embedded[inner] = False
        return replace(e, embedded=embedded, report={**e.report, "not_embedded": [inner]})

    monkeypatch.setattr(stage, "embed_skeleton", leaves_one_out)
    result = transfer(src, gt.vertices[0], gt.faces)
    name = src.joint_names[inner]
    assert name not in result.motion.joint_names and inner not in result.kept_joints
    assert len(result.motion.joint_names) == len(src.joint_names) - 1
    report = result.report()["embedding"]
    assert report["not_embedded_names"] == [name] and report["merged_into_ancestor"] == 1
    assert result.skin_joints.max() < len(result.motion.joint_names)
    assert np.allclose(result.vertices[0], result.rest_vertices)  # rest frame = bind pose still
    kept_only = transfer(src, gt.vertices[0], gt.faces, settings=TransferSettings(merge_unembedded=False))
    assert name in kept_only.motion.joint_names


# The fold tests need a target that tears: with bone heat's medial ranking the whipping tail stretches the
# creature only 1.40× (below the 1.5× at which folding is tried); ranked as Pinocchio does, 1.95×.
TEARS = {"medial_rank": 0.0}


def _flailing_tail(src, angle_rad: float):
    """``src`` with its tail chain whipping through ``angle_rad`` about x at every other frame."""
    from dataclasses import replace

    local = np.array(src.local_rotations, copy=True)
    tail = [src.joint_names.index(n) for n in ("tail1", "tail2", "tail3")]
    for t in range(1, local.shape[0], 2):
        local[t, tail] = axis_angle_to_matrix(np.array([angle_rad, 0.0, 0.0]))
    return replace(src, local_rotations=local), tail


def _as_if_the_tail_had_no_tip(monkeypatch, tail):
    import transfer4d.transfer.transfer as stage

    real = stage.embed_skeleton

    def no_tail_tip(*args, **kwargs):
        e = real(*args, **kwargs)
        return type(e)(**{**e.__dict__, "report": {**e.report, "limbs_without_a_tip": [tail + [tail[-1] + 1]]}})

    monkeypatch.setattr(stage, "embed_skeleton", no_tail_tip)


def test_a_limb_without_a_part_that_tears_the_target_is_folded(capture, monkeypatch):
    """A limb whose leaf ends far from every target tip is folded when its motion tears the target (the
    elephant's trunk laid through a wolf's chest), and the result is then less stretched."""
    gt, src = capture
    wild, tail = _flailing_tail(src, 2.5)
    torn = transfer(wild, gt.vertices[0], gt.faces, settings=TransferSettings(merge_unembedded=False, **TEARS))
    _as_if_the_tail_had_no_tip(monkeypatch, tail)
    result = transfer(wild, gt.vertices[0], gt.faces, settings=TransferSettings(**TEARS))
    report = result.report()["embedding"]
    assert report["limbs_without_a_part_folded"] is True
    assert "tail1" in report["not_embedded_names"] and "tail1" not in result.motion.joint_names
    assert result.plausibility().stretch_p99_worst < torn.plausibility().stretch_p99_worst / 1.15
    assert np.allclose(result.vertices[0], result.rest_vertices)  # the rest frame is still the bind pose


def test_the_end_of_a_chain_that_crumples_the_target_is_folded_even_where_it_has_a_tip(capture):
    """A limb that reaches a target tip but whose motion tears the mesh there (the elephant's trunk on a wolf's
    snout, crumpling its head) has the end of its chain folded when that clearly lowers the stretch."""
    gt, src = capture
    wild, tail = _flailing_tail(src, 2.5)
    torn = transfer(wild, gt.vertices[0], gt.faces, settings=TransferSettings(merge_unembedded=False, **TEARS))
    result = transfer(wild, gt.vertices[0], gt.faces, settings=TransferSettings(**TEARS))
    folded = result.report()["embedding"].get("stretching_chain_folded", [])
    assert folded and set(folded) <= {src.joint_names[j] for j in range(len(src.joint_names))} - {"root"}
    assert any(name.startswith("tail") for name in folded)
    assert result.plausibility().stretch_p99_worst < torn.plausibility().stretch_p99_worst / 1.15
    calm = transfer(src, gt.vertices[0], gt.faces)  # the same skeleton moving as it should: nothing folded
    assert "stretching_chain_folded" not in calm.report()["embedding"]


def test_a_chain_past_a_joint_the_target_cannot_host_is_folded_when_it_crumples_the_target(capture, monkeypatch):
    """Regression (the real chicken from the front → cheburashka, 2.39×): a joint the target cannot host is
    folded, and the bone left in its place (shoulder → ear tip) tore the head. Its chain ran through that joint,
    so it was never tried; chains are now read in the skeleton that drives the target."""
    from dataclasses import replace

    import transfer4d.transfer.transfer as stage

    gt, src = capture
    wild, tail = _flailing_tail(src, 2.5)
    middle = tail[1]
    real = stage.embed_skeleton

    def middle_left_out(*args, **kwargs):
        e = real(*args, **kwargs)
        embedded = e.embedded.copy()
        embedded[middle] = False
        return replace(e, embedded=embedded)

    monkeypatch.setattr(stage, "embed_skeleton", middle_left_out)
    merged = transfer(wild, gt.vertices[0], gt.faces, settings=TransferSettings(fold_rounds=0, **TEARS))
    assert src.joint_names[middle] in merged.report()["embedding"]["not_embedded_names"]
    result = transfer(wild, gt.vertices[0], gt.faces, settings=TransferSettings(**TEARS))
    folded = result.report()["embedding"].get("stretching_chain_folded", [])
    assert any(name.startswith("tail") for name in folded) and src.joint_names[middle] not in folded
    assert result.plausibility().stretch_p99_worst < merged.plausibility().stretch_p99_worst / 1.15
    assert np.allclose(result.vertices[0], result.rest_vertices)


def test_driven_children_skip_the_joints_the_target_does_not_host():
    from transfer4d.kinematics import merge_joints
    from transfer4d.records import MotionSkeleton
    from transfer4d.transfer.transfer import _driven_children

    parents = np.array([-1, 0, 1, 2, 2, 0])
    hosted = np.array([True, True, False, True, False, True])
    rest = np.arange(18, dtype=np.float64).reshape(6, 3)
    source = MotionSkeleton(
        joint_names=tuple(f"j{k}" for k in range(6)), joint_parents=parents, rest_joint_positions=rest,
        local_rotations=np.broadcast_to(np.eye(3), (2, 6, 3, 3)).copy(), root_translations=np.zeros((2, 3)),
        joint_positions=np.broadcast_to(rest, (2, 6, 3)).copy(),
    )  # fmt: skip
    driven, kept = merge_joints(source, hosted)
    assert _driven_children(driven.joint_parents, kept, 6) == [[1, 5], [3], [], [], [], []]


def test_two_chains_that_crumple_the_target_are_both_folded(capture):
    """Two leaf chains flailing at once (two legs laid in one chest) tear the target together: folding the worst
    alone leaves the other, so the fold is repeated on its result, and stops at ``fold_rounds``."""
    from dataclasses import replace

    gt, src = capture
    wild, tail = _flailing_tail(src, 2.5)
    local = np.array(wild.local_rotations, copy=True)
    leg = [src.joint_names.index(n) for n in ("hind_left_knee", "hind_left_ankle")]
    for t in range(1, local.shape[0], 2):
        local[t, leg] = axis_angle_to_matrix(np.array([0.0, 0.0, 2.5]))
    wild = replace(wild, local_rotations=local)
    once = transfer(wild, gt.vertices[0], gt.faces, settings=TransferSettings(fold_rounds=1, **TEARS))
    again = transfer(wild, gt.vertices[0], gt.faces, settings=TransferSettings(**TEARS))
    folded_once = once.report()["embedding"]["stretching_chain_folded"]
    folded = again.report()["embedding"]["stretching_chain_folded"]
    assert len(folded) > len(folded_once) and folded[: len(folded_once)] == folded_once
    assert any(n.startswith("tail") for n in folded) and any(n.startswith("hind_left") for n in folded)
    assert again.plausibility().stretch_p99_worst < once.plausibility().stretch_p99_worst / 1.15
    assert np.allclose(again.vertices[0], again.rest_vertices)  # the rest frame is still the bind pose


def test_a_quiet_limb_without_a_part_keeps_its_joints(capture, monkeypatch):
    gt, src = capture
    _, tail = _flailing_tail(src, 0.0)
    _as_if_the_tail_had_no_tip(monkeypatch, tail)
    result = transfer(src, gt.vertices[0], gt.faces)
    assert "tail1" in result.motion.joint_names and result.embedding.joints_embedded_pct == 100.0
    assert "limbs_without_a_part_folded" not in result.report()["embedding"]  # stretch low: not even tried


def test_folding_never_leaves_a_skeleton_without_a_bone():
    """Regression (full suite, hexapod ant turn, 0.3.0): the fold of a stretching chain took every hosted joint but
    the root, and bone heat refused the one-joint skeleton (ShapeError). Such a fold is not tried."""
    from transfer4d.transfer.transfer import _fold_if_better, _Skinned

    skinned = _Skinned(*([None] * 7), hosted=np.array([True, True, False, False]))
    before = object()
    assert _fold_if_better(None, None, None, skinned, [1], None, {}, before) == (skinned, before)


def test_limbs_that_share_a_foot_are_laid_to_the_free_one_when_that_tears_the_target_less(monkeypatch):
    """Two limbs swinging against each other inside one leg of a two-legged body tear it (stretch > 1.5×): the
    transfer's last step lays the limb farther from that foot down the other leg and keeps that result, which
    is less stretched, with every joint still hosted."""
    import transfer4d.transfer.embed as embed
    from test_embed import _body_with_two_slanted_legs, _down_first_leg
    from transfer4d.kinematics import forward_kinematics
    from transfer4d.records import MotionSkeleton
    from transfer4d.transfer.transfer import _lay_limbs_to_free_tips, _skin_and_retarget, _stretch

    V, F, feet = _body_with_two_slanted_legs()
    P = np.array([[0.3, -0.12, 0.0], [-0.3, -0.15, 0.0]] + [_down_first_leg(s) for s in (0.02, 0.14, 0.26, 0.38, 0.5)]
                 + [_down_first_leg(s) for s in (0.0, 0.12, 0.24, 0.36, 0.45)])  # fmt: skip
    parents = np.array([-1, 0, 0, 2, 3, 4, 5, 0, 7, 8, 9, 10])
    frames = 12
    swing = 0.6 * np.sin(np.linspace(0, 2 * np.pi, frames))[:, None] * np.array([0.0, 0.0, 1.0])
    local = np.tile(np.eye(3), (frames, len(P), 1, 1))
    local[:, 2], local[:, 7] = axis_angle_to_matrix(swing), axis_angle_to_matrix(-swing)
    root = np.tile(P[0], (frames, 1))
    motion = MotionSkeleton(tuple(f"j{i}" for i in range(len(P))), parents, P, local, root,
                            forward_kinematics(parents, P, local, root)[..., :3, 3])  # fmt: skip
    settings = TransferSettings(rotate=np.eye(3), fold_rounds=0)  # no folds: the limbs stay where they are
    result = transfer(motion, V, F, settings=settings)
    embedding, aligned = result.embedding, result.aligned
    # put both limbs back down the first leg, as a partial view's skeleton would have them, and give the target
    # its two feet as its tips (a box body's corners outrank them in this toy)
    A = aligned.source_from_file  # the target as the transfer placed it
    P_target, feet_target = P @ A[:3, :3].T + A[:3, 3], feet @ A[:3, :3].T + A[:3, 3]
    embedding = dataclasses.replace(embedding, rest_joint_positions=P_target, embedded=np.ones(len(P), bool))
    monkeypatch.setattr(embed, "_target_tips", lambda target, joint_parents: feet_target)
    seconds: dict = {}
    skinned = _skin_and_retarget(motion, aligned, embedding, embedding.embedded, settings, seconds)
    stretch = _stretch(aligned, skinned)
    assert stretch.p99_worst > 1.5
    laid, other, other_stretch = _lay_limbs_to_free_tips(motion, aligned, embedding, skinned, stretch, settings,
                                                         seconds)  # fmt: skip
    assert laid.report["limbs_laid_to_free_tips"] == 1
    assert other_stretch.p99_worst < stretch.p99_worst and other.hosted.all()
    assert np.allclose(laid.rest_joint_positions[:7], P_target[:7])  # the nearer limb stays in its leg
    assert np.linalg.norm(laid.rest_joint_positions[11] - feet_target[1]) < 0.08  # the other: to the free foot


def test_bones_ranked_from_the_centre_tear_a_whipping_tail_less(capture):
    """The creature's own skeleton with its tail whipping 143° every other frame: with bone heat ranking each
    vertex's bones from its medial point (the default), the rump skin does not follow the tail as it does with
    Pinocchio's ranking by the vertex's own distance (1.40× against 1.95× when measured)."""
    gt, src = capture
    wild, _ = _flailing_tail(src, 2.5)

    def torn(**settings):
        result = transfer(wild, gt.vertices[0], gt.faces, settings=TransferSettings(merge_unembedded=False, **settings))
        return result.plausibility().stretch_p99_worst

    assert torn() < torn(**TEARS) / 1.2
