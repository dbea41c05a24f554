"""Motion-based bone splitting.

A curve C_ik runs between two functional nodes (leaves or branch nodes). Its residual cost RC(i, k) is the mean
over frames of the summed squared residuals of the best rigid motion (Kabsch) taking the rest positions of the
vertices mapped to nodes i..k to their positions at that frame. The split node r* minimises
RC(i, r−1) + RC(r, k); the curve is split when ε = 1 − (RC(i, r−1) + RC(r, k)) / RC(i, k) > ε_split,
recursively,
at most ``max_splits`` times per curve. Greedy splitting can put the first cut between two true joints (for a
tube with two elbows the best single cut is not at either elbow), so afterwards each cut is moved to its best
position between its neighbouring cuts, and a cut whose two sides together are rigid or whose ε (against the
merged segment) is no longer above ε_split is removed; the two steps repeat until nothing changes.

Speed: a Kabsch residual needs only the moments n, Σx, Σy, Σ|x|², Σ|y|², Σ x yᵀ of the point set, and moments
add over disjoint sets. Per-node moments (per frame) are computed once; prefix sums along a curve give every
sub-curve's moments in O(1), so all candidate splits of a curve are one batched SVD over (splits × frames).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import networkx as nx
import numpy as np
import scipy.sparse as sp

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NodeMoments:
    """Per-node sums over the node's vertices (rest x, frame-t position y).

    count : (N,)        sx : (N, 3)       sxx : (N,)
    sy    : (N, T, 3)   syy : (N, T)      sxy : (N, T, 3, 3) — Σ x yᵀ
    """

    count: np.ndarray
    sx: np.ndarray
    sxx: np.ndarray
    sy: np.ndarray
    syy: np.ndarray
    sxy: np.ndarray


def node_moments(
    rest: np.ndarray, trajectory: np.ndarray, vertex_node: np.ndarray, num_nodes: int
) -> NodeMoments:
    """Moments per node. rest (V, 3), trajectory (T, V, 3), vertex_node (V,) → ``NodeMoments``.

    Positions are centred on the rest centroid first (for numerical accuracy of the moment differences).
    """
    X = np.asarray(rest, dtype=np.float64)
    Y = np.asarray(trajectory, dtype=np.float64)
    T, V, _ = Y.shape
    c = X.mean(axis=0)
    X = X - c
    S = sp.csr_matrix((np.ones(V), (vertex_node, np.arange(V))), shape=(num_nodes, V))
    count = np.asarray(S.sum(axis=1)).ravel()
    sx = S @ X
    sxx = S @ (X * X).sum(axis=1)
    Yv = (Y - c).transpose(1, 0, 2)  # (V, T, 3)
    sy = (S @ Yv.reshape(V, T * 3)).reshape(num_nodes, T, 3)
    syy = S @ (Yv * Yv).sum(axis=2)
    sxy = np.empty((num_nodes, T, 3, 3))
    for a in range(3):
        sxy[:, :, a, :] = (S @ (X[:, a : a + 1] * Yv.reshape(V, T * 3))).reshape(num_nodes, T, 3)
    return NodeMoments(count, sx, sxx, sy, syy, sxy)


def regroup_moments(moments: NodeMoments, new_of_old: np.ndarray, num_nodes: int) -> NodeMoments:
    """Moments of merged nodes: old node n's sums go to node ``new_of_old[n]`` (−1: a node with no vertices,
    nothing to add). Moments add over disjoint vertex sets, so this equals recomputing them."""
    keep = new_of_old >= 0
    parts = []
    for a in (moments.count, moments.sx, moments.sxx, moments.sy, moments.syy, moments.sxy):
        out = np.zeros((num_nodes,) + a.shape[1:])
        np.add.at(out, new_of_old[keep], a[keep])
        parts.append(out)
    return NodeMoments(*parts)


def rigid_cost(n, sx, sxx, sy, syy, sxy) -> np.ndarray:
    """Mean-over-frames Kabsch residual from summed moments. Shapes (...,), (...,3), (...,), (...,T,3),
    (...,T),
    (...,T,3,3) → (...,)."""
    n_safe = np.maximum(n, 1e-12)[..., None]
    H = sxy - sx[..., None, :, None] * sy[..., :, None, :] / n_safe[..., None, None]
    xx = sxx - (sx * sx).sum(-1) / n_safe[..., 0]
    yy = syy - (sy * sy).sum(-1) / n_safe
    sv = np.linalg.svd(H, compute_uv=False)
    d = np.sign(np.linalg.det(H))
    d = np.where(d == 0, 1.0, d)
    res = xx[..., None] + yy - 2.0 * (sv[..., 0] + sv[..., 1] + d * sv[..., 2])
    return np.maximum(res, 0.0).mean(axis=-1)


def _prefix(m: NodeMoments, path: np.ndarray):
    parts = (m.count, m.sx, m.sxx, m.sy, m.syy, m.sxy)
    out = []
    for a in parts:
        sel = a[path]
        z = np.zeros((1,) + sel.shape[1:])
        out.append(np.concatenate([z, np.cumsum(sel, axis=0)]))
    return out


def _segment(prefix, lo: np.ndarray, hi: np.ndarray):
    """Moments of path[lo:hi] (half-open), batched over index arrays."""
    return [p[hi] - p[lo] for p in prefix]


def segment_cost(moments: NodeMoments, nodes: np.ndarray) -> float:
    """RC of the vertex set mapped to ``nodes`` (mean over frames of the summed squared Kabsch residuals,
    m²)."""
    pre = _prefix(moments, np.asarray(nodes, dtype=np.int64))
    return float(rigid_cost(*_segment(pre, np.array([0]), np.array([len(nodes)])))[0])


def split_curve(
    path: np.ndarray,
    moments: NodeMoments,
    *,
    eps_split: float = 0.2,
    max_splits: int = 3,
    min_vertices: int = 4,
    rigid_cost_per_vertex_m2: float = 1e-10,
) -> list[int]:
    """Split positions along one curve.

    path                     : (L,) node ids from one functional node to the other
    moments                  : ``NodeMoments``
    rigid_cost_per_vertex_m2 : a segment whose RC per vertex (m²) is below this is rigid and never split
                               (default: 1e-5 m RMS, i.e. numerically rigid)
    returns                  : sorted indices r into ``path`` (the segment pieces are path[..r−1], path[r..])
    """
    path = np.asarray(path, dtype=np.int64)
    pre = _prefix(moments, path)
    splits: list[int] = []
    queue = [(0, len(path))]  # half-open segments to examine

    def best(lo: int, hi: int):
        if hi - lo < 2:
            return None
        whole = _segment(pre, np.array([lo]), np.array([hi]))
        n_all = whole[0][0]
        rc = float(rigid_cost(*whole)[0])
        if n_all < 2 * min_vertices or rc <= rigid_cost_per_vertex_m2 * n_all or rc <= 0:
            return None
        r = np.arange(lo + 1, hi)
        left = _segment(pre, np.full(len(r), lo), r)
        right = _segment(pre, r, np.full(len(r), hi))
        ok = (left[0] >= min_vertices) & (right[0] >= min_vertices)
        if not np.any(ok):
            return None
        cost = rigid_cost(*left) + rigid_cost(*right)
        cost = np.where(ok, cost, np.inf)
        k = int(np.argmin(cost))
        return 1.0 - cost[k] / rc, int(r[k])

    candidates = []
    for seg in queue:
        b = best(*seg)
        if b is not None:
            candidates.append((b[0], b[1], seg))
    while candidates and len(splits) < max_splits:
        candidates.sort(key=lambda c: -c[0])
        eps, r, (lo, hi) = candidates.pop(0)
        if eps <= eps_split:
            break
        splits.append(r)
        log.debug("split at path index %d of %d (ε = %.3f)", r, len(path), eps)
        for seg in ((lo, r), (r, hi)):
            b = best(*seg)
            if b is not None:
                candidates.append((b[0], b[1], seg))
    return _refine(sorted(splits), pre, len(path), eps_split, min_vertices, rigid_cost_per_vertex_m2)


def _refine(splits: list[int], pre, L: int, eps_split: float, min_vertices: int, rigid: float) -> list[int]:
    """Move each cut to its best place between its neighbours; drop cuts that no longer pay (module
    docstring)."""

    def cost(lo: int, hi: int) -> float:
        return float(rigid_cost(*_segment(pre, np.array([lo]), np.array([hi])))[0])

    for _ in range(2 * len(splits) + 2):
        changed = False
        for k in range(len(splits)):
            lo = splits[k - 1] if k > 0 else 0
            hi = splits[k + 1] if k + 1 < len(splits) else L
            r = np.arange(lo + 1, hi)
            left = _segment(pre, np.full(len(r), lo), r)
            right = _segment(pre, r, np.full(len(r), hi))
            ok = (left[0] >= min_vertices) & (right[0] >= min_vertices)
            if not np.any(ok):
                continue
            c = np.where(ok, rigid_cost(*left) + rigid_cost(*right), np.inf)
            best_r = int(r[np.argmin(c)])
            if best_r != splits[k] and c[np.argmin(c)] < c[splits[k] - lo - 1] - 1e-12:
                splits[k] = best_r
                changed = True
        worst, worst_eps = None, np.inf
        for k in range(len(splits)):
            lo = splits[k - 1] if k > 0 else 0
            hi = splits[k + 1] if k + 1 < len(splits) else L
            merged = cost(lo, hi)
            n = float(pre[0][hi] - pre[0][lo])
            eps = (
                -np.inf if merged <= rigid * n else 1.0 - (cost(lo, splits[k]) + cost(splits[k], hi)) / merged
            )
            if eps < worst_eps:
                worst, worst_eps = k, eps
        if worst is not None and worst_eps <= eps_split:
            splits.pop(worst)
            changed = True
        if not changed:
            break
    return splits


def functional_curves(num_nodes: int, edges: np.ndarray) -> list[np.ndarray]:
    """Curves of a tree between functional nodes (degree ≠ 2), each as an (L,) node path, L ≥ 2."""
    g = nx.Graph()
    g.add_nodes_from(range(num_nodes))
    g.add_edges_from(map(tuple, np.asarray(edges).reshape(-1, 2)))
    deg = dict(g.degree())
    functional = {n for n, d in deg.items() if d != 2}
    if not functional and num_nodes:  # a pure cycle cannot happen in a tree; a lone path has two leaves
        functional = {0}
    curves = []
    seen = set()
    for start in sorted(functional):
        for nb in g.neighbors(start):
            if (start, nb) in seen:
                continue
            path = [start, nb]
            prev, cur = start, nb
            while cur not in functional:
                nxt = [m for m in g.neighbors(cur) if m != prev][0]
                prev, cur = cur, nxt
                path.append(cur)
            seen.add((path[-1], path[-2]))
            seen.add((start, nb))
            curves.append(np.asarray(path, dtype=np.int64))
    return curves
