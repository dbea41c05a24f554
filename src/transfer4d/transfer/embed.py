"""Skeleton embedding: place every source joint inside the (aligned) target, keeping topology and bone ratios.

Design (instead of Pinocchio's discrete embedding on a medial-sphere graph, whose failure cases are large
pose and global orientation differences):

1. orientation and scale come from ``prepare.align_target_candidates`` (candidate rotations scored by a
   symmetric ICP of bone samples against the target's medial samples, so a target turned 90° needs no flag);
   the stage gives the 6 best distinct ones a quick trial embedding, embeds the best two fully and keeps the
   one with the lowest fit + articulation + rigid cost;
2. tips: the target's most persistent geodesic extremities (feet, hands, head, tail; ``medial.extremities``)
   are matched to the skeleton's leaf joints (Hungarian); a leaf that sticks out of the target is pulled to
   its tip, which lets a straight source leg reach a spread target foot;
3. articulated symmetric ICP, root outward, for a few sweeps: one trimmed similarity step of the whole
   skeleton, then for every inner joint a rotation (and mild scale, keeping the ratios inside the subtree)
   of its subtree about it, so that the bone samples lie on the medial samples and the medial samples near
   the subtree are covered;
4. joints still outside, or whose bones leave the volume, go to the nearest medial sample when that helps.

A joint is *embedded* when it ends inside the target with at least ``inside_threshold`` of its bone inside.
Joints that are not are reported by name, never dropped.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from transfer4d.kinematics import descendant_matrix, limb_chains, nearest_rotation
from transfer4d.transfer.medial import inside
from transfer4d.transfer.prepare import AlignedTarget, _umeyama, bone_samples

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
    return [np.nonzero(row)[0] for row in descendant_matrix(parents)]


def _rotation_scale_about(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, float]:
    """R, k minimising Σ w |k R a − b|² (a, b are vectors from the pivot)."""
    H = (w[:, None] * a).T @ b
    R = nearest_rotation(H.T)
    k = float((w * np.einsum("ij,ij->i", a @ R.T, b)).sum() / max((w * (a * a).sum(1)).sum(), 1e-300))
    return R, k


def _fraction_by_owner(ins: np.ndarray, owner: np.ndarray, J: int) -> np.ndarray:
    """Fraction of each bone's samples inside (1 for joints without a bone, i.e. the root)."""
    total = np.bincount(owner, minlength=J).astype(np.float64)
    hits = np.bincount(owner, weights=ins.astype(np.float64), minlength=J)
    return np.where(total > 0, hits / np.maximum(total, 1), 1.0)


def _articulation(initial: np.ndarray, final: np.ndarray, parents: np.ndarray) -> float:
    """Mean bone-direction change (radians, bone-length weighted) once the best similarity is
    removed: how much
    the embedding had to re-pose the skeleton."""
    s, R, t = _umeyama(initial, final, rotate=True)
    a = s * initial @ R.T + t
    kids = np.arange(1, parents.shape[0])
    da = a[kids] - a[parents[kids]]
    df = final[kids] - final[parents[kids]]
    la, lf = np.linalg.norm(da, axis=1), np.linalg.norm(df, axis=1)
    cos = np.einsum("ij,ij->i", da, df) / np.maximum(la * lf, 1e-300)
    ang = np.arccos(np.clip(cos, -1.0, 1.0))
    return float((ang * la).sum() / max(la.sum(), 1e-300))


def _fit_cost(pts: np.ndarray, ins: np.ndarray, M: np.ndarray) -> float:
    """Symmetric mean distance skeleton samples ↔ medial samples / medial spread, plus half the fraction of
    skeleton samples outside the target."""
    d1, _ = cKDTree(M).query(pts)
    d2, _ = cKDTree(pts).query(M)
    spread = float(np.sqrt(((M - M.mean(0)) ** 2).sum(1).mean()))
    return float((d1.mean() + d2.mean()) / 2 / max(spread, 1e-12) + 0.5 * (1.0 - float(ins.mean())))


def _target_tips(target: AlignedTarget, parents: np.ndarray) -> np.ndarray:
    """(n, 3) the target's most persistent tips (``medial.extremities``), most persistent first: two more than
    the skeleton has leaves (the anchors use the first ones; the limb check looks at all)."""
    from transfer4d.transfer.medial import extremities

    leaves = np.setdiff1d(np.arange(parents.shape[0]), parents[parents >= 0])
    return extremities(target.vertices, target.faces, target.medial, max_tips=leaves.size + 2)[0]


def _assign_anchors(tips: np.ndarray, joints: np.ndarray, parents: np.ndarray, diag: float) -> tuple:
    """Match leaf joints to the target's most persistent tips (as many as there are leaves;
    Hungarian on distance;
    leaves farther than 0.3 × diag from every free tip stay unanchored). returns joint ids (n,),
    points (n, 3)."""
    from scipy.optimize import linear_sum_assignment

    leaves = np.setdiff1d(np.arange(joints.shape[0]), parents[parents >= 0])
    tips = tips[: leaves.size]
    if tips.shape[0] == 0 or leaves.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    cost = np.linalg.norm(joints[leaves][:, None] - tips[None], axis=-1)
    limit = 0.3 * diag
    padded = np.hstack([cost, np.full((leaves.size, leaves.size), limit)])  # dummy columns = "no tip"
    rows, cols = linear_sum_assignment(padded)
    real = cols < tips.shape[0]
    return leaves[rows[real]], tips[cols[real]]


def _limbs_without_a_tip(tips: np.ndarray, joints: np.ndarray, parents: np.ndarray, diag: float) -> list:
    """Limbs whose embedded leaf ends far from every protrusion of the target (``_target_tips``, two more than
    there are limbs): a part the target may not have (an elephant's trunk in a wolf), whose chain the fit could
    only lay through another part (the chest). ``transfer`` folds them when that makes the animated target more
    plausible. returns : joint-id chains, branch end first"""
    if tips.shape[0] == 0:
        return []
    return [c for c in limb_chains(parents) if np.linalg.norm(tips - joints[c[-1]], axis=1).min() > TIP_REACH * diag]


TIP_REACH = 0.15  # × target diagonal: a limb whose leaf ends farther than this from every tip has no part


def _embedded_joints(joints: np.ndarray, parents: np.ndarray, V, F, step: float, threshold: float) -> np.ndarray:
    """(J,) bool: joint inside the target with at least ``threshold`` of its bone inside."""
    joint_in, frac = _test_trials([joints], parents, V, F, step)[0]
    return joint_in & (frac >= threshold)


def _test_trials(trials: list[np.ndarray], parents: np.ndarray, V, F, step: float) -> list[tuple]:
    """Several trial skeletons (each (J, 3)) tested in one winding-number call: per trial, (J,) bool joint inside
    and (J,) fraction of its bone inside."""
    samples = [bone_samples(t, parents, step=step) for t in trials]
    ins = inside(V, F, np.vstack([pts for pts, _, _ in samples]))
    bounds = np.cumsum([0] + [pts.shape[0] for pts, _, _ in samples])
    out = []
    for n, (_, owner, _) in enumerate(samples):
        part = ins[bounds[n] : bounds[n + 1]]
        J = trials[n].shape[0]
        out.append((part[:J], _fraction_by_owner(part, owner, J)))
    return out


def medial_graph(V, F, medial: np.ndarray, *, k: int = 8, shared: dict | None = None) -> sp.csr_matrix:
    """Graph over the target's medial samples (n, 3): each to its ``k`` nearest, kept where the edge's midpoint
    is inside the target (an edge between two legs, or a leg and the belly, runs outside). Weights: lengths.

    shared : ``MedialSamples.shared`` of these samples: the graph is built once there and reused (a rigid copy of
             the samples with the same mesh has the same graph, lengths and insides unchanged, but for the few
             edges whose midpoints lie on the surface to rounding)
    """
    if shared is not None and ("medial_graph", k) in shared:
        return shared[("medial_graph", k)]
    n = medial.shape[0]
    k = min(k, n - 1)
    dist, idx = cKDTree(medial).query(medial, k=k + 1)
    rows = np.repeat(np.arange(n), k)
    cols, length = idx[:, 1:].ravel(), dist[:, 1:].ravel()
    keep = inside(V, F, 0.5 * (medial[rows] + medial[cols]))
    graph = sp.csr_matrix((length[keep], (rows[keep], cols[keep])), shape=(n, n))
    graph = graph.maximum(graph.T).tocsr()
    if shared is not None:
        shared[("medial_graph", k)] = graph
    return graph


def _along(path: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """Points at the given fractions (m,) of the arc length of a polyline path (p, 3)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] <= 0:
        return np.repeat(path[:1], fractions.size, axis=0)
    return np.stack([np.interp(fractions * arc[-1], arc, path[:, d]) for d in range(3)], axis=1)


def _medial_paths(chain, joints, parents, tips, graph, tree_medial) -> list[np.ndarray]:
    """Placements of a limb along the target's medial graph, from its branch joint to each of the two tips
    nearest its leaf: its joints at the arc-length fractions their bones have in the limb."""
    from scipy.sparse.csgraph import dijkstra

    if tips.shape[0] == 0 or graph is None:
        return []
    medial = tree_medial.data
    branch = int(parents[chain[0]])
    points = joints[np.concatenate([[branch], chain])]
    bones = np.linalg.norm(np.diff(points, axis=0), axis=1)
    fractions = np.cumsum(bones) / max(float(bones.sum()), 1e-12)
    start = int(tree_medial.query(joints[branch])[1])
    _, pred = dijkstra(graph, indices=start, return_predecessors=True)
    nearest_tips = tips[np.argsort(np.linalg.norm(tips - joints[chain[-1]], axis=1))[:2]]
    placements = []
    for end in tree_medial.query(nearest_tips)[1]:
        if end != start and pred[end] < 0:
            continue  # not reachable inside the target
        path = [int(end)]
        while path[-1] != start:
            path.append(int(pred[path[-1]]))
        placements.append(_along(np.vstack([joints[branch], medial[path[::-1]]]), fractions))
    return placements


def snap_limbs(
    joints: np.ndarray,
    parents: np.ndarray,
    V,
    F,
    tree_medial: cKDTree,
    *,
    step: float,
    threshold: float,
    tips: np.ndarray | None = None,
    shared: dict | None = None,
) -> tuple[np.ndarray, int]:
    """Limbs with joints outside the target, placed again whole where more of their joints are embedded.

    A skeleton from a partial view has one chain for a pair of legs (seen from the side, the far leg hides behind
    the near one), and another animal's leg bends elsewhere; placed in the target such a limb lands between its
    two legs or across a thin leg, outside, and moving each joint to its own nearest medial sample can split the
    chain over two legs. Candidates for the limb's joints below its branch: the whole limb translated by the
    offset of each of its joints to the nearest medial sample, and the limb laid along the target's medial graph
    from its branch joint to each of the two tips (``tips``) nearest its leaf. The best is kept when it embeds
    more of the limb's joints than before (the bone into the limb counts: it is the limb's first joint's).

    joints (J, 3), parents (J,); tree_medial: k-d tree of the target's medial samples; tips (n, 3) or None;
    shared: the samples' ``MedialSamples.shared`` (the medial graph is built once per target, not per embedding)
    returns : joints (J, 3) and how many limbs were placed again
    """
    now = _embedded_joints(joints, parents, V, F, step, threshold)
    medial = tree_medial.data
    chains = [c for c in limb_chains(parents) if not now[c].all()]
    if not chains:
        return joints, 0
    graph = medial_graph(V, F, medial, shared=shared) if tips is not None and tips.shape[0] else None
    trials: list[tuple[np.ndarray, np.ndarray]] = []
    for chain in chains:
        offsets = medial[tree_medial.query(joints[chain])[1]] - joints[chain]
        placements = [joints[chain] + d for d in np.unique(np.round(offsets, 6), axis=0)]
        placements += _medial_paths(chain, joints, parents, tips, graph, tree_medial) if graph is not None else []
        for placed in placements:
            trial = joints.copy()
            trial[chain] = placed
            trials.append((chain, trial))
    tested = _test_trials([t for _, t in trials], parents, V, F, step)
    best: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}  # limb leaf → (embedded joints, chain, trial)
    for (chain, trial), (joint_in, frac) in zip(trials, tested, strict=True):
        count = int((joint_in & (frac >= threshold))[chain].sum())
        leaf = int(chain[-1])
        if count > best.get(leaf, (int(now[chain].sum()), None, None))[0]:
            best[leaf] = (count, chain, trial)
    out = joints.copy()
    for _, chain, trial in best.values():
        out[chain] = trial[chain]
    return out, len(best)


INSIDE_THRESHOLD = 0.75  # a joint is embedded when it is inside and at least this share of its bone is
CLAIM_LENGTH_RATIO = 1.6  # a limb is laid along a path at most this much longer or shorter than itself


def claim_free_tips(
    joints: np.ndarray,
    parents: np.ndarray,
    V,
    F,
    tree_medial: cKDTree,
    *,
    step: float,
    threshold: float,
    tips: np.ndarray,
    shared: dict | None = None,
) -> tuple[np.ndarray, int]:
    """One limb per tip: a limb whose leaf ends nearest a tip that another limb's leaf is nearer to, while tips
    no leaf is nearest to are left, is laid along the target's medial graph from its branch joint to the free tips
    nearest its leaf (``_medial_paths``), where that embeds at least as many of its joints and the path is within
    ``CLAIM_LENGTH_RATIO`` of the limb's length. Nearest leaves claim first.

    Seen on a real gallop embedded into a lying cat: three limbs ran through the chest to one front paw, two paws
    and the tail had none, and the chest tore when the three swung.

    joints (J, 3), parents (J,); tree_medial: k-d tree of the target's medial samples; tips (n, 3)
    returns : joints (J, 3) and how many limbs were laid again
    """
    chains = limb_chains(parents)
    if tips.shape[0] == 0 or len(chains) < 2:
        return joints, 0
    distance = np.array([np.linalg.norm(tips - joints[c[-1]], axis=1) for c in chains])  # (limbs, tips)
    nearest = distance.argmin(axis=1)
    owner: dict[int, int] = {}
    for limb in np.argsort(distance.min(axis=1), kind="stable"):
        owner.setdefault(int(nearest[limb]), int(limb))
    free = [k for k in range(tips.shape[0]) if k not in owner]
    losers = [limb for limb in np.argsort(distance.min(axis=1), kind="stable") if owner[int(nearest[limb])] != limb]
    if not free or not losers:
        return joints, 0
    graph = medial_graph(V, F, tree_medial.data, shared=shared)
    out, moved = joints.copy(), 0
    for limb in losers:
        chain = chains[limb]
        points = out[np.concatenate([[parents[chain[0]]], chain])]
        length = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
        best, best_count = None, int(_embedded_joints(out, parents, V, F, step, threshold)[chain].sum())
        for placed in _medial_paths(chain, out, parents, tips[free], graph, tree_medial):
            path = float(np.linalg.norm(np.diff(np.vstack([points[:1], placed]), axis=0), axis=1).sum())
            if not 1.0 / CLAIM_LENGTH_RATIO <= path / max(length, 1e-12) <= CLAIM_LENGTH_RATIO:
                continue
            trial = out.copy()
            trial[chain] = placed
            count = int(_embedded_joints(trial, parents, V, F, step, threshold)[chain].sum())
            if count >= best_count:
                best, best_count = trial, count
        if best is not None:
            out, moved = best, moved + 1
            free.pop(int(np.argmin(np.linalg.norm(tips[free] - out[chain[-1]], axis=1))))
            if not free:
                break
    return out, moved


def embed_skeleton(
    target: AlignedTarget,
    rest_joint_positions: np.ndarray,
    joint_parents: np.ndarray,
    *,
    sweeps: int = 8,
    refine: bool | None = None,
    max_step_scale: float = 1.15,
    scale_bounds: tuple[float, float] = (0.4, 2.5),
    inside_threshold: float = INSIDE_THRESHOLD,
    anchor_weight: float = 2.0,
    articulation_weight: float = 0.1,
    repair_rounds: int = 6,
    snap: bool = True,
) -> Embedding:
    """Embed the source skeleton into the aligned target.

    rest_joint_positions : (J, 3) source rest skeleton, metres, source frame
    joint_parents        : (J,) root first
    refine               : run the articulated ICP (None: unless the skeleton already sits inside unscaled)
    repair_rounds        : rounds of moving bad joints to the medial axis (0 for a quick trial embedding)
    snap                 : first move limbs with joints outside whole to where more of them embed (``snap_limbs``)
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
    anchor_joint, anchor_point = np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    tips = np.zeros((0, 3))  # found only when the skeleton is refined (the limb check needs them too)
    # subtree steps: every inner joint (not the root: the whole-skeleton step moves it), root outward. Turning
    # each chain below the root on its own was tried and fitted worse (more freedom, worse local minima).
    steps = [j for j in range(1, J) if desc[j].size > 1]
    if refine and M.shape[0] >= 4:
        tips = _target_tips(target, parents)
        anchor_joint, anchor_point = _assign_anchors(tips, joints, parents, diag)
        # only leaves that stick out of the target need pulling to a tip; a leaf already inside keeps to the
        # medial samples around it (a tip can be a wrong one: an ear rather than the snout)
        out_leaf = ~inside(V, F, joints[anchor_joint]) if anchor_joint.size else np.zeros(0, dtype=bool)
        anchor_joint, anchor_point = anchor_joint[out_leaf], anchor_point[out_leaf]
        for _ in range(sweeps):
            # (1) the whole articulated skeleton: one trimmed symmetric similarity step (+ tip anchors)
            pts, owner, _ = bone_samples(joints, parents, step=step)
            d1, i1 = tree_m.query(pts)
            d2, i2 = cKDTree(pts).query(M)
            d = np.concatenate([d1, d2])
            keep = d <= 3.0 * max(float(np.median(d)), 1e-9)
            a = np.vstack([np.vstack([pts, pts[i2]])[keep], joints[anchor_joint]])
            b = np.vstack([np.vstack([M[i1], M])[keep], anchor_point])
            w = np.concatenate(
                [np.ones(int(keep.sum())), np.full(anchor_joint.size, anchor_weight * keep.sum() / max(J, 1))]
            )
            g_s, g_R, g_t = _umeyama(a, b, rotate=True, weights=w)
            g_s = float(np.clip(g_s, 1.0 / max_step_scale, max_step_scale))
            g_s = float(np.clip(cumulative[0] * g_s, *scale_bounds) / cumulative[0])
            cumulative *= g_s
            wn = w / w.sum()
            joints = wn @ b + g_s * (joints - wn @ a) @ g_R.T
            # (2) every subtree about its joint
            for c in steps:
                sub = desc[c][desc[c] != c]  # joints below c
                pivot = joints[c]
                pts, owner, _ = bone_samples(joints, parents, step=step)
                in_sub = np.isin(owner, sub)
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
                anchored = np.isin(anchor_joint, sub)
                if np.any(anchored):
                    a = np.vstack([a, joints[anchor_joint[anchored]] - pivot])
                    b = np.vstack([b, anchor_point[anchored] - pivot])
                    w = np.concatenate(
                        [w, np.full(int(anchored.sum()), anchor_weight * w.sum() / max(sub.size, 1))]
                    )
                R, k = _rotation_scale_about(a, b, w)
                k = float(np.clip(k, 1.0 / max_step_scale, max_step_scale))
                k = float(np.clip(cumulative[c] * k, *scale_bounds) / cumulative[c])
                cumulative[desc[c]] *= k
                joints[sub] = pivot + k * (joints[sub] - pivot) @ R.T
    snapped = 0
    if snap:
        joints, snapped = snap_limbs(
            joints, parents, V, F, tree_m, step=step, threshold=inside_threshold, tips=tips,
            shared=target.medial.shared,
        )  # fmt: skip
    # last resort: joints outside the volume, or whose bones leave it, go to the nearest medial sample when
    # that keeps more of their bones inside (trial moves are tested in one batch: one winding-number call)
    pts, owner, _ = bone_samples(joints, parents, step=step)
    ins = inside(V, F, pts)
    moved = np.zeros(J, dtype=bool)
    frac = _fraction_by_owner(ins, owner, J)
    children_of = [np.nonzero(parents == j)[0] for j in range(J)]
    touching = [np.concatenate([[j] if j > 0 else [], children_of[j]]).astype(np.int64) for j in range(J)]
    for _ in range(repair_rounds):  # a repair can expose the next one down the chain
        together = [  # each joint with its helpers, the children at its point (where they are now)
            np.concatenate([[j], [c for c in children_of[j] if np.linalg.norm(joints[c] - joints[j]) < step]])
            .astype(np.int64)
            for j in range(J)
        ]  # fmt: skip
        outside_now = ~ins[:J]  # bone_samples lists the joints first
        bad = [j for j in range(J) if outside_now[j] or (touching[j].size and frac[touching[j]].min() < 0.9)]
        if not bad:
            break
        # trial move per bad joint: to the nearest medial sample; all trials tested in one batch
        nearest = M[tree_m.query(joints[bad])[1]]
        trials = []
        for j, q in zip(bad, nearest, strict=True):
            # pulling the joint in along its bone (subtree following) was tried as well: it did not repair a
            # cow's tail root and broke biped shoulders; not used. Its helper joints (children at the same
            # point: the pivots of a branching joint's other bones) go with it, or their bones stay outside.
            trial = joints.copy()
            trial[together[j]] += q - joints[j]
            trials.append((j, trial))
        best: dict[int, tuple[float, np.ndarray]] = {}
        tested = _test_trials([t for _, t in trials], parents, V, F, step)
        for (j, trial), (joint_in, tf) in zip(trials, tested, strict=True):
            score = float(tf[touching[j]].mean()) + (1.0 if joint_in[j] else 0.0)
            if score > best.get(j, (-np.inf, None))[0] + 1e-9:
                best[j] = (score, trial)
        stale = np.zeros(J, dtype=bool)  # below an applied trial, other trials were scored on old joints
        for j in bad:  # root first: apply the best trial of each joint if it beats the current placement
            if stale[j]:
                continue
            score_now = float(frac[touching[j]].mean()) + (0.0 if outside_now[j] else 1.0)
            if j in best and best[j][0] > score_now + 1e-9:
                stale[desc[j]] = True
                changed = np.nonzero(np.any(best[j][1] != joints, axis=1))[0]
                joints[changed] = best[j][1][changed]
                moved[j] = True
            elif outside_now[j]:  # outside, nothing better: the nearest medial sample at least puts it inside
                joints[j] = nearest[bad.index(j)]
                moved[j] = True
        pts, owner, _ = bone_samples(joints, parents, step=step)
        ins = inside(V, F, pts)
        frac = _fraction_by_owner(ins, owner, J)
    ok_joint = ins[:J]
    embedded = ok_joint & (frac >= inside_threshold)
    unhosted = _limbs_without_a_tip(tips, joints, parents, diag)
    fit_cost = _fit_cost(pts, ins, M)
    bend = _articulation(s * (src - root) + root, joints, parents)
    report = {
        "fit_cost": fit_cost,
        "articulation_rad": bend,
        "total_cost": fit_cost + articulation_weight * bend,
        "anchored_leaves": int(anchor_joint.size),
        "refined": bool(refine),
        "moved_to_medial": int(moved.sum()),
        "limbs_snapped": int(snapped),
        "not_embedded": [int(j) for j in np.nonzero(~embedded)[0]],
        "limbs_without_a_tip": [[int(j) for j in c] for c in unhosted],
        "min_bone_inside_fraction": float(frac.min()),
    }
    log.info(
        "embedding: %d/%d joints embedded (%d pulled to the medial axis)",
        int(embedded.sum()),
        J,
        int(moved.sum()),
    )
    return Embedding(
        rest_joint_positions=joints,
        embedded=embedded,
        bone_inside_fraction=frac,
        moved_to_medial=moved,
        size_ratio=float(s * cumulative[0]),
        report=report,
    )
