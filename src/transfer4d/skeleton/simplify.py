"""Fewer joints: fold the joints the motion does not need into their parents.

A curve skeleton of a partial view splits a body into many short bones (and helper joints at branchings), 55–85
joints on a real quadruped where an animator's rig has 15–30. Each extra joint turns its part of a *target*
mesh on its own, so a torso cut into many small bones tears when their noisy relative motion is put onto another
body. A joint is folded into its parent (``kinematics.merge_joints``: its skin weight added to the parent's,
kept joints keep their world rotations) when that costs little reconstruction:

1. the cost of folding each inner joint alone is measured exactly, as the skeletal LBS RMS error of a vertex
   subsample against the tracked trajectory;
2. joints are folded cheapest first, as many as keep the whole skeleton's RMS within the budget
   ``rms₀ + max(relative_budget · rms₀, diagonal_budget · diagonal)`` (bisection over the count, each tried
   count evaluated on the merged skeleton, not summed from single costs).

Leaves and the root stay (a leaf carries no weight but ends its bone, which the target's embedding needs).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from transfer4d.kinematics import forward_kinematics, merge_joints, skinning_matrices
from transfer4d.metrics.reconstruction import reconstruction_error
from transfer4d.records import MotionSkeleton
from transfer4d.skeleton.ssdr import reconstruct

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Simplified:
    """A simplified motion skeleton.

    skeleton     : the kept joints' MotionSkeleton
    kept         : (J_kept,) int64 — original joint index of each kept joint
    owner        : (J,) int64 — kept joint (new index) that each original joint was folded into (itself if kept)
    skin_weights : (V, J_kept) float64 — folded joints' weight added to their owner's
    report       : joints before/after, folded names, RMS before/after on the subsample (m)
    """

    skeleton: MotionSkeleton
    kept: np.ndarray
    owner: np.ndarray
    skin_weights: np.ndarray
    report: dict


def _owners(parents: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """(J,) new index of the nearest kept joint at or above each joint."""
    new_index = np.cumsum(keep) - 1
    owner = np.zeros(parents.shape[0], dtype=np.int64)
    for j in range(parents.shape[0]):
        owner[j] = new_index[j] if keep[j] else owner[parents[j]]
    return owner


def _fold(skeleton: MotionSkeleton, weights: np.ndarray, keep: np.ndarray):
    merged, kept = merge_joints(skeleton, keep)
    keep_all = np.zeros(len(skeleton.joint_names), dtype=bool)
    keep_all[kept] = True
    owner = _owners(np.asarray(skeleton.joint_parents), keep_all)
    folded = np.zeros((weights.shape[0], kept.size))
    np.add.at(folded.T, owner, weights.T)
    return merged, kept, owner, folded


def _rms(skeleton: MotionSkeleton, weights: np.ndarray, X: np.ndarray, Y: np.ndarray) -> float:
    """Skeletal LBS RMS error (m) of ``skeleton`` with ``weights`` against the trajectory ``Y``."""
    world = forward_kinematics(
        skeleton.joint_parents, skeleton.rest_joint_positions, skeleton.local_rotations,
        skeleton.root_translations,
    )  # fmt: skip
    pred = reconstruct(X, weights, skinning_matrices(world, skeleton.rest_joint_positions))
    return reconstruction_error(Y, pred, diagonal_m=1.0)["re_m"]


def simplify_skeleton(
    skeleton: MotionSkeleton,
    skin_weights: np.ndarray,
    rest_vertices: np.ndarray,
    trajectory: np.ndarray,
    *,
    relative_budget: float = 0.1,
    diagonal_budget: float = 0.001,
    sample_vertices: int = 1500,
    sample_frames: int = 24,
    seed: int = 0,
) -> Simplified:
    """Fold the joints whose removal costs least, within the RMS budget (module docstring).

    skin_weights  : (V, J) over the skeleton's joints
    rest_vertices : (V, 3) metres; trajectory : (T, V, 3) metres
    """
    parents = np.asarray(skeleton.joint_parents, dtype=np.int64)
    J = parents.shape[0]
    W = np.asarray(skin_weights, dtype=np.float64)
    X = np.asarray(rest_vertices, dtype=np.float64)
    Y = np.asarray(trajectory, dtype=np.float64)
    rng = np.random.default_rng(seed)
    v = np.arange(X.shape[0])
    if v.size > sample_vertices:
        v = np.sort(rng.choice(v.size, sample_vertices, replace=False))
    frames = np.unique(np.linspace(0, Y.shape[0] - 1, min(sample_frames, Y.shape[0])).round().astype(int))
    sub = MotionSkeleton(
        joint_names=tuple(skeleton.joint_names), joint_parents=parents,
        rest_joint_positions=skeleton.rest_joint_positions, local_rotations=skeleton.local_rotations[frames],
        root_translations=skeleton.root_translations[frames], joint_positions=skeleton.joint_positions[frames],
    )  # fmt: skip
    Xs, Ys, Ws = X[v], Y[frames][:, v], W[v]
    diagonal = float(np.linalg.norm(X.max(0) - X.min(0)))
    rms0 = _rms(sub, Ws, Xs, Ys)
    budget = rms0 + max(relative_budget * rms0, diagonal_budget * diagonal)
    has_child = np.zeros(J, dtype=bool)
    has_child[parents[parents >= 0]] = True
    candidates = np.flatnonzero(has_child & (np.arange(J) > 0))
    costs = []
    for j in candidates:
        keep = np.ones(J, dtype=bool)
        keep[j] = False
        merged, _, _, folded = _fold(sub, Ws, keep)
        costs.append(_rms(merged, folded, Xs, Ys))
    order = candidates[np.argsort(costs, kind="stable")]

    def keep_for(m: int) -> np.ndarray:
        keep = np.ones(J, dtype=bool)
        keep[order[:m]] = False
        return keep

    def fits(m: int) -> tuple[bool, float]:
        merged, _, _, folded = _fold(sub, Ws, keep_for(m))
        rms = _rms(merged, folded, Xs, Ys)
        return rms <= budget, rms

    lo, hi, rms_lo = 0, order.size, rms0  # largest m that fits, by bisection (cost grows with m, mostly)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        ok, rms = fits(mid)
        if ok:
            lo, rms_lo = mid, rms
        else:
            hi = mid - 1
    keep = keep_for(lo)
    merged, kept, owner, folded = _fold(skeleton, W, keep)
    report = {
        "joints_before": J,
        "joints_after": int(kept.size),
        "joints_folded": [skeleton.joint_names[j] for j in order[:lo]],
        "why": "folding them keeps the skeletal RMS within the budget",
        "sample_rms_before_m": rms0,
        "sample_rms_after_m": rms_lo,
        "sample_rms_budget_m": budget,
    }
    log.info("skeleton simplified: %d → %d joints (sample RMS %.4f → %.4f m, budget %.4f m)",
             J, kept.size, rms0, rms_lo, budget)  # fmt: skip
    return Simplified(skeleton=merged, kept=kept, owner=owner, skin_weights=folded, report=report)


def fold_unsupported(motion, min_bone_weight: float) -> tuple:
    """(``SkeletalMotion`` without its ``unsupported`` joints, report). Those follow their parent exactly (local
    rotation identity at every frame), so folding them into it changes no vertex's skinned position beyond their
    own few (which then move with the parent, as they already turned with it): the skeleton loses joints that
    only added noise for a target to copy.

    motion : ``motion.SkeletalMotion`` from ``skeletal_motion`` (``unsupported`` set)
    """
    report = {"joints_unsupported_folded": [], "min_bone_weight": float(min_bone_weight)}
    if motion.unsupported is None or not motion.unsupported.any():
        return motion, report
    keep = ~motion.unsupported
    keep[0] = True
    merged, kept, owner, weights = _fold(motion.skeleton, motion.joint_skin_weights, keep)
    report["joints_unsupported_folded"] = [motion.skeleton.joint_names[j] for j in np.flatnonzero(~keep)]
    report["why"] = "their bones carry too little skin weight to fix a rotation; they followed their parents"
    log.info("skeleton: %d joints with too light a bone folded into their parents", int((~keep).sum()))
    return folded_motion(motion, merged, kept, owner, weights), report


def folded_motion(motion, skeleton: MotionSkeleton, kept: np.ndarray, owner: np.ndarray, skin_weights: np.ndarray):
    """``motion`` (a ``motion.SkeletalMotion``) after a fold: ``skeleton`` over the ``kept`` joints, ``owner``
    (J,) the new index each old joint went to, ``skin_weights`` (V, J_kept); the bookkeeping follows."""
    from transfer4d.skeleton.motion import SkeletalMotion

    return SkeletalMotion(
        skeleton=skeleton,
        bone_joint=owner[motion.bone_joint],
        tree_joint=motion.tree_joint[kept],
        is_helper=motion.is_helper[kept],
        joint_skin_weights=skin_weights,
        unsupported=None if motion.unsupported is None else motion.unsupported[kept],
    )
