"""Skeleton embedding: place every source joint inside the (aligned) target, keeping topology and bone ratios.

Design (instead of Pinocchio's discrete embedding on a medial sphere graph, whose failure cases are pose and
orientation differences): the orientation and scale come from ``prepare.align_target`` (a search over candidate
rotations scored by symmetric ICP against the target's medial samples, so a target turned 90° needs no flag).
Then an *articulated* symmetric ICP, root outward: for every joint with children, the whole subtree below it is
rotated (and mildly scaled, which keeps the bone-length ratios within the subtree) about the joint so that its bone
samples lie on the target's medial samples and the medial samples nearest to the subtree are covered. This moves a
straight source leg into a spread target leg and a raised head into a lowered one. Joints still outside the volume
afterwards are pulled to the nearest medial sample; a joint is *embedded* when it ends inside the target with most
of its bone inside too. Joints that are not are reported by name (never dropped).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from transfer4d.transfer.medial import inside
from transfer4d.transfer.prepare import AlignedTarget, bone_samples

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Embedding:
    """A source skeleton embedded into a target (source frame).

    rest_joint_positions : (J, 3) float64 — metres, source frame (the target's rest skeleton)
    embedded             : (J,) bool — joint inside the target and its bone mostly inside
    bone_inside_fraction : (J,) float64 — fraction of the bone parent→j inside (1 for the root)
    moved_to_medial      : (J,) bool — joint pulled to the nearest medial sample as a last resort
    size_ratio           : target / source size used for the initial placement
    """

    rest_joint_positions: np.ndarray
    embedded: np.ndarray
    bone_inside_fraction: np.ndarray
    moved_to_medial: np.ndarray
    size_ratio: float
    report: dict = field(default_factory=dict)

    @property
    def joints_embedded_pct(self) -> float:
        return 100.0 * float(self.embedded.mean())


def _descendants(parents: np.ndarray) -> list[np.ndarray]:
    """For each joint, itself and all joints below it (parents precede children)."""
    J = parents.shape[0]
    member = np.eye(J, dtype=bool)
    for j in range(J - 1, 0, -1):
        member[parents[j]] |= member[j]
    return [np.nonzero(member[j])[0] for j in range(J)]


def _rotation_scale_about(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """R, k minimising Σ w |k R a − b|² (a, b are vectors from the pivot)."""
    H = (w[:, None] * a).T @ b
    U, _, Vt = np.linalg.svd(H)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ D @ U.T
    k = float((w * np.einsum("ij,ij->i", a @ R.T, b)).sum() / max((w * (a * a).sum(1)).sum(), 1e-300))
    return R, k


def _bone_inside_fraction(V, F, joints, parents, step) -> np.ndarray:
    pts, owner, _ = bone_samples(joints, parents, step=step)
    ins = inside(V, F, pts)
    J = joints.shape[0]
    total = np.bincount(owner, minlength=J).astype(np.float64)
    hits = np.bincount(owner, weights=ins.astype(np.float64), minlength=J)
    return np.where(total > 0, hits / np.maximum(total, 1), 1.0)


def _fit_cost(V, F, joints, parents, M, step) -> float:
    """Symmetric mean distance skeleton samples ↔ medial samples / medial spread + half the outside fraction."""
    pts, _, _ = bone_samples(joints, parents, step=step)
    d1, _ = cKDTree(M).query(pts)
    d2, _ = cKDTree(pts).query(M)
    spread = float(np.sqrt(((M - M.mean(0)) ** 2).sum(1).mean()))
    outside = 1.0 - float(inside(V, F, pts).mean())
    return float((d1.mean() + d2.mean()) / 2 / max(spread, 1e-12) + 0.5 * outside)


def embed_skeleton(
    target: AlignedTarget,
    rest_joint_positions: np.ndarray,
    joint_parents: np.ndarray,
    *,
    sweeps: int = 8,
    refine: bool | None = None,
    max_step_scale: float = 1.15,
    scale_bounds: tuple[float, float] = (0.6, 1.6),
    inside_threshold: float = 0.75,
) -> Embedding:
    """Embed the source skeleton into the aligned target.

    rest_joint_positions : (J, 3) source rest skeleton, metres, source frame
    joint_parents        : (J,) root first
    refine               : run the articulated ICP (None: unless the skeleton already sits inside unscaled)
    returns              : the embedding (joints in the source frame, where ``target.vertices`` are)
    """
    V, F = target.vertices, target.faces
    parents = np.asarray(joint_parents, dtype=np.int64)
    src = np.asarray(rest_joint_positions, dtype=np.float64)
    s = target.size_ratio
    root = target.root_position
    joints = s * (src - root) + root
    J = joints.shape[0]
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    step = diag / 80.0
    M = target.medial.points
    tree_m = cKDTree(M)
    desc = _descendants(parents)
    if refine is None:
        refine = not target.report.get("orientation", "").startswith("identity")
    cumulative = np.ones(J)
    if refine and M.shape[0] >= 4:
        for _ in range(sweeps):
            for j in range(1, J):
                sub = desc[j]
                if sub.size <= 1:  # leaf: nothing hangs below it
                    continue
                pivot = joints[j]
                pts, owner, _ = bone_samples(joints, parents, step=step)
                in_sub = np.isin(owner, sub) & (owner != j)  # bones below joint j
                if not np.any(in_sub):
                    continue
                Y = pts[in_sub]
                d1, i1 = tree_m.query(Y)
                d2, i2 = cKDTree(pts).query(M)
                rev = in_sub[i2]
                a = np.vstack([Y - pivot, pts[i2[rev]] - pivot])
                b = np.vstack([M[i1] - pivot, M[rev] - pivot])
                d = np.concatenate([d1, d2[rev]])
                cutoff = 3.0 * max(float(np.median(d)), 1e-9)
                w = (d <= cutoff).astype(np.float64)
                if w.sum() < 3:
                    continue
                R, k = _rotation_scale_about(a, b, w)
                k = float(np.clip(k, 1.0 / max_step_scale, max_step_scale))
                k = float(np.clip(cumulative[j] * k, *scale_bounds) / cumulative[j])
                cumulative[sub] *= k
                below = sub[sub != j]
                joints[below] = pivot + k * (joints[below] - pivot) @ R.T
    # last resort: joints outside the volume go to the nearest medial sample
    moved = ~inside(V, F, joints)
    if np.any(moved):
        _, idx = tree_m.query(joints[moved])
        joints[moved] = M[idx]
    frac = _bone_inside_fraction(V, F, joints, parents, step)
    ok_joint = inside(V, F, joints)
    embedded = ok_joint & (frac >= inside_threshold)
    fit_cost = _fit_cost(V, F, joints, parents, M, step)
    report = {
        "fit_cost": fit_cost,
        "refined": bool(refine),
        "moved_to_medial": int(moved.sum()),
        "not_embedded": [int(j) for j in np.nonzero(~embedded)[0]],
        "min_bone_inside_fraction": float(frac.min()),
    }
    log.info("embedding: %d/%d joints embedded (%d pulled to the medial axis)", int(embedded.sum()), J,
             int(moved.sum()))
    return Embedding(
        rest_joint_positions=joints,
        embedded=embedded,
        bone_inside_fraction=frac,
        moved_to_medial=moved,
        size_ratio=float(s),
        report=report,
    )
