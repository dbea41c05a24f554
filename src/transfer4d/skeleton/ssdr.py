"""Smooth skinning decomposition with rigid bones (SSDR, Le & Deng 2012), vectorised numpy.

Model: AM_v^t = Σ_b W(v, b) (R_b^t x_v + T_b^t), W ≥ 0, rows sum to 1, ≤ ``max_influences`` non-zeros per row.
Alternates
- **bone transforms** (Gauss–Seidel over bones): with the other bones fixed, bone b's transform is a weighted
  Kabsch fit of x_v to r_v / W(v, b) with weights W(v, b)², batched over frames;
- **weights** (independent per vertex): min ‖A_v w − y_v‖² + λ ‖w − w̄_v‖² s.t. w ≥ 0, Σ w = 1 over the
vertex's
  candidate bones, where w̄_v is the mean weight of its mesh neighbours (Laplacian smoothness). The normal matrix
  A_vᵀA_v needs only per-bone-pair sums Σ_t S_kᵀ S_l (4×4), so it costs O(V·C²) after an O(B²T) precompute; the
  constrained solve is a batched active-set on the small KKT systems.

Why not py-dem-bones (Dem Bones)? Its API works when seeded with one-hot labels (see the test), but at 70k vertices
× 120 frames × 20 bones ten iterations take ≈ 14 s on 2 cores — the whole stage budget. Here transforms are fitted
on a stratified vertex sample and the weights solved for every vertex, which keeps bear-scale inputs to a few
seconds. ``dem_bones_ssdr`` wraps Dem Bones for cross-checks.

Coordinates are centred on the rest centroid internally (camera-frame offsets of metres would swamp the normal
equations); returned transforms are in the caller's frame.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numba import njit

from transfer4d.errors import ShapeError
from transfer4d.kinematics import bbox_diagonal, nearest_rotation

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SSDRResult:
    """Skinning decomposition.

    weights    : (V, B) float64 — ≥ 0, rows sum to 1, ≤ max_influences non-zeros per row
    transforms : (T, B, 4, 4) float64 — rigid, rest-pose point → frame t (camera frame)
    rmse_m     : RMS over vertices and frames of ‖trajectory − AM‖, metres
    """

    weights: np.ndarray
    transforms: np.ndarray
    rmse_m: float


# ----------------------------------------------------------------------------------------------- helpers
def _homogeneous(X: np.ndarray) -> np.ndarray:
    return np.concatenate([X, np.ones((len(X), 1))], axis=1)


def _rigid_from_covariance(H: np.ndarray, xb: np.ndarray, yb: np.ndarray) -> np.ndarray:
    """Kabsch: 3×4 [R | t] per frame from the cross-covariance H (T, 3, 3) = Σ w (x − x̄) yᵀ and the weighted
    means x̄ (3,), ȳ (T, 3), with det R = +1 → (T, 3, 4)."""
    R = nearest_rotation(np.swapaxes(H, -1, -2))
    t = yb - R @ xb
    return np.concatenate([R, t[:, :, None]], axis=2)


def _weighted_kabsch(X: np.ndarray, Y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rigid 3×4 [R | t] per frame with Y ≈ R X + t. X (n, 3), Y (n, T, 3) vertex-major, w (n,) → (T, 3,
    4)."""
    n, T, _ = Y.shape
    ws = max(float(w.sum()), 1e-300)
    xb = w @ X / ws
    Yf = Y.reshape(n, T * 3)
    yb = (w @ Yf).reshape(T, 3) / ws
    # Σ w (x − x̄) yᵀ = Σ w (x − x̄)(y − ȳ)ᵀ, one GEMM for all frames.
    H = (((X - xb) * w[:, None]).T @ Yf).reshape(3, T, 3).transpose(1, 0, 2)
    return _rigid_from_covariance(H, xb, yb)


def label_transforms(rest: np.ndarray, trajectory: np.ndarray, labels: np.ndarray, num_bones: int) -> np.ndarray:
    """One Kabsch fit per label and frame. rest (V, 3), trajectory (V, T, 3) vertex-major, labels (V,)
    → (T, B, 3, 4)."""
    T = trajectory.shape[1]
    S = np.zeros((T, num_bones, 3, 4))
    S[:, :, :, :3] = np.eye(3)
    for b in range(num_bones):
        vs = np.flatnonzero(labels == b)
        if len(vs) >= 3:
            S[:, b] = _weighted_kabsch(rest[vs], trajectory[vs], np.ones(len(vs)))
        elif len(vs):
            S[:, b, :, 3] = trajectory[vs].mean(axis=0) - rest[vs].mean(axis=0)
    return S


def predict(rest: np.ndarray, idx: np.ndarray, w: np.ndarray, S: np.ndarray) -> np.ndarray:
    """AM for sparse weights. rest (V, 3), idx/w (V, K), S (T, B, 3, 4) → (T, V, 3)."""
    return _predict_dense(rest, dense_weights(idx, w, S.shape[1]), S)


def _predict_dense(rest: np.ndarray, W: np.ndarray, S: np.ndarray, *, vertex_major: bool = False) -> np.ndarray:
    """AM (T, V, 3) — or (V, T, 3) with ``vertex_major`` — from dense weights W (V, B) and S (T, B, 3, 4):
    blend the 3×4 matrices (one GEMM), then apply them."""
    T, B = S.shape[:2]
    V = len(rest)
    blended = (W @ S.transpose(1, 0, 2, 3).reshape(B, T * 12)).reshape(V, T, 3, 4)
    out = blended[..., 3] + blended[..., 0] * rest[:, None, 0:1]
    out += blended[..., 1] * rest[:, None, 1:2]
    out += blended[..., 2] * rest[:, None, 2:3]
    return out if vertex_major else out.transpose(1, 0, 2)


def bone_candidates(
    faces: np.ndarray, labels: np.ndarray, num_bones: int, *, extra_adjacency: np.ndarray | None, count: int
) -> np.ndarray:
    """(B, count) candidate bones per label (itself first, then neighbours by shared mesh edges; −1
    padded)."""
    F = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    la, lb = labels[e[:, 0]], labels[e[:, 1]]
    cross = la != lb
    A = sp.coo_matrix((np.ones(int(cross.sum())), (la[cross], lb[cross])), shape=(num_bones, num_bones)).toarray()
    A = A + A.T
    if extra_adjacency is not None:
        A = A + np.asarray(extra_adjacency, dtype=np.float64) * (A.max() + 1.0)
    np.fill_diagonal(A, np.inf)
    order = np.argsort(-A, axis=1, kind="stable")[:, :count]
    valid = np.take_along_axis(A, order, axis=1) > 0
    return np.where(valid, order, -1)


def _neighbour_mean_operator(faces: np.ndarray, num_vertices: int) -> sp.csr_matrix:
    F = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(num_vertices, num_vertices)).tocsr()
    A = ((A + A.T) > 0).astype(np.float64)
    deg = np.asarray(A.sum(axis=1)).ravel()
    return sp.diags(1.0 / np.maximum(deg, 1.0)) @ A


# ----------------------------------------------------------------------------------------------- weights
def _kkt_solve(G: np.ndarray, h: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Equality-constrained (Σw = 1) minimiser over ``free`` entries; others 0. Batched (n, C)."""
    n, C = h.shape
    M = np.zeros((n, C + 1, C + 1))
    f2 = free[:, :, None] & free[:, None, :]
    M[:, :C, :C] = np.where(f2, G, 0.0) + np.eye(C)[None] * (~free)[:, :, None]
    M[:, :C, C] = free
    M[:, C, :C] = free
    rhs = np.concatenate([np.where(free, h, 0.0), np.ones((n, 1))], axis=1)
    sol = np.linalg.solve(M, rhs[..., None])[..., 0]
    return np.where(free, sol[:, :C], 0.0)


def _active_set_qp(G: np.ndarray, h: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Batched min wᵀGw − 2hᵀw, w ≥ 0, Σw = 1 over ``free`` entries. G (n, C, C), h (n, C), free (n, C) bool.

    Active set by elimination: solve on the free set, drop each row's most negative weight, repeat (only the
    rows that still have a negative weight are re-solved).
    """
    n, C = h.shape
    free = free.copy()
    w = _kkt_solve(G, h, free)
    rows = np.arange(n)
    for _ in range(C):
        neg = free[rows] & (w[rows] < -1e-12)
        has = neg.any(axis=1)
        if not has.any():
            break
        rows, neg = rows[has], neg[has]
        worst = np.argmin(np.where(neg, w[rows], np.inf), axis=1)
        free[rows, worst] = False
        w[rows] = _kkt_solve(G[rows], h[rows], free[rows])
    w = np.maximum(w, 0.0)
    s = w.sum(axis=1, keepdims=True)
    return np.where(s > 0, w / np.maximum(s, 1e-300), free / np.maximum(free.sum(axis=1, keepdims=True), 1))


def solve_weights(
    rest: np.ndarray,
    trajectory: np.ndarray,
    S: np.ndarray,
    candidates: np.ndarray,
    *,
    max_influences: int = 4,
    prior: np.ndarray | None = None,
    smoothness: float = 0.0,
    chunk: int = 8192,
    return_residual: bool = False,
):
    """Per-vertex constrained weights given bone transforms.

    rest       : (V, 3) centred rest positions
    trajectory : (T, V, 3) centred positions
    S          : (T, B, 3, 4) bone transforms
    candidates : (V, C) candidate bones per vertex (−1 = none); column 0 must be valid
    prior      : (V, C) smoothness targets w̄ (neighbour means) or None
    smoothness : λ (m² per unit weight², summed over frames)
    returns    : idx (V, K), w (V, K) with K = max_influences (unused slots: idx = column-0 bone, w = 0);
                 with ``return_residual`` also the summed squared residual Σ_v Σ_t ‖AM_v^t − y_v^t‖² (m²),
                 from the normal equations (wᵀGw − 2hᵀw + Σ|y|²), without reconstructing AM
    """
    T, B = S.shape[:2]
    residual = 0.0
    V, C = candidates.shape
    Q = np.einsum("tbij,tcik->bcjk", S, S)  # (B, B, 4, 4): Σ_t S_bᵀ S_c
    Sflat = S.transpose(0, 2, 1, 3).reshape(T * 3, B * 4)  # rows (t, i), cols (b, j)
    idx_out = np.zeros((V, max_influences), dtype=np.int64)
    w_out = np.zeros((V, max_influences))
    for lo in range(0, V, chunk):
        hi = min(V, lo + chunk)
        cand = candidates[lo:hi]
        valid = cand >= 0
        c0 = np.where(valid, cand, cand[:, :1])
        Xh = _homogeneous(rest[lo:hi])
        Qv = Q[c0[:, :, None], c0[:, None, :]].reshape(hi - lo, C * C, 16)  # (n, C·C, 4·4)
        outer = (Xh[:, :, None] * Xh[:, None, :]).reshape(hi - lo, 16, 1)
        G = np.matmul(Qv, outer).reshape(hi - lo, C, C)  # x̃ᵀ Q_kl x̃
        Yc = trajectory[:, lo:hi].transpose(1, 0, 2).reshape(hi - lo, T * 3)
        Z = (Yc @ Sflat).reshape(hi - lo, B, 4)
        h0 = (np.take_along_axis(Z, c0[:, :, None], axis=1) * Xh[:, None, :]).sum(-1)
        G0 = G
        scale = np.maximum(np.einsum("nkk->n", G) / C, 1e-12)
        G = G + (smoothness + 1e-9 * scale)[:, None, None] * np.eye(C)[None]
        h = h0 + smoothness * prior[lo:hi] if prior is not None and smoothness > 0 else h0
        w = _active_set_qp(G, h, valid)
        if C > max_influences:
            keep = np.argsort(-w, axis=1)[:, :max_influences]
            free = np.zeros_like(valid)
            np.put_along_axis(free, keep, True, axis=1)
            free &= valid
            w = _active_set_qp(G, h, free)
        order = np.argsort(-w, axis=1)[:, :max_influences]
        k = order.shape[1]
        idx_out[lo:hi, :k] = np.take_along_axis(c0, order, axis=1)
        idx_out[lo:hi, k:] = c0[:, :1]
        w_out[lo:hi, :k] = np.take_along_axis(w, order, axis=1)
        if return_residual:
            quad = np.einsum("nk,nkl,nl->n", w, G0, w) - 2.0 * (h0 * w).sum(axis=1)
            residual += float(np.maximum(quad + (Yc * Yc).sum(axis=1), 0.0).sum())
    if return_residual:
        return idx_out, w_out, residual
    return idx_out, w_out


def dense_weights(idx: np.ndarray, w: np.ndarray, num_bones: int) -> np.ndarray:
    """(V, K) sparse weights → (V, B) dense."""
    W = np.zeros((idx.shape[0], num_bones))
    np.add.at(W, (np.repeat(np.arange(idx.shape[0]), idx.shape[1]), idx.ravel()), w.ravel())
    return W


# ----------------------------------------------------------------------------------------------- transforms
@njit(cache=True)
def _predict_sparse(rest, idx, w, S, out):
    """AM vertex-major into out (n, T, 3): Σ_k w_vk S_{idx_vk}^t x̃_v. rest (n, 3), idx/w (n, K), S (T, B, 3, 4)."""
    n, K = idx.shape
    T = S.shape[0]
    for v in range(n):
        x0, x1, x2 = rest[v, 0], rest[v, 1], rest[v, 2]
        for t in range(T):
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            for k in range(K):
                wk = w[v, k]
                if wk == 0.0:
                    continue
                M = S[t, idx[v, k]]
                a0 += wk * (M[0, 0] * x0 + M[0, 1] * x1 + M[0, 2] * x2 + M[0, 3])
                a1 += wk * (M[1, 0] * x0 + M[1, 1] * x1 + M[1, 2] * x2 + M[1, 3])
                a2 += wk * (M[2, 0] * x0 + M[2, 1] * x1 + M[2, 2] * x2 + M[2, 3])
            out[v, t, 0] = a0
            out[v, t, 1] = a1
            out[v, t, 2] = a2


@njit(cache=True)
def _bone_moments(verts, wts, rest, Y, AM, Sb):
    """Moments of bone b's weighted Kabsch problem, without gathering its vertices.

    The fit is of x_v to r_v / W_v with weights W_v², where r_v = y_v − AM_v + W_v S_b x̃_v is the residual
    with bone b's own part added back. Returns Σ W², Σ W² x (3,), Σ W r (T, 3), Σ W x rᵀ (T, 3, 3).
    verts/wts (n,) the bone's vertices and weights W_v; rest (V, 3); Y, AM (V, T, 3); Sb (T, 3, 4).
    """
    T = Y.shape[1]
    sw2 = 0.0
    sx = np.zeros(3)
    sy = np.zeros((T, 3))
    sxy = np.zeros((T, 3, 3))
    for i in range(verts.shape[0]):
        v = verts[i]
        W = wts[i]
        x0, x1, x2 = rest[v, 0], rest[v, 1], rest[v, 2]
        sw2 += W * W
        sx[0] += W * W * x0
        sx[1] += W * W * x1
        sx[2] += W * W * x2
        for t in range(T):
            M = Sb[t]
            for a in range(3):
                own = M[a, 0] * x0 + M[a, 1] * x1 + M[a, 2] * x2 + M[a, 3]
                r = Y[v, t, a] - AM[v, t, a] + W * own
                sy[t, a] += W * r
                sxy[t, 0, a] += W * x0 * r
                sxy[t, 1, a] += W * x1 * r
                sxy[t, 2, a] += W * x2 * r
    return sw2, sx, sy, sxy


@njit(cache=True)
def _bone_update(verts, wts, rest, AM, S_old, S_new):
    """AM_v += W_v (S_new − S_old) x̃_v for the bone's vertices."""
    T = AM.shape[1]
    for i in range(verts.shape[0]):
        v = verts[i]
        W = wts[i]
        x0, x1, x2 = rest[v, 0], rest[v, 1], rest[v, 2]
        for t in range(T):
            for a in range(3):
                d0 = S_new[t, a, 0] - S_old[t, a, 0]
                d1 = S_new[t, a, 1] - S_old[t, a, 1]
                d2 = S_new[t, a, 2] - S_old[t, a, 2]
                d3 = S_new[t, a, 3] - S_old[t, a, 3]
                AM[v, t, a] += W * (d0 * x0 + d1 * x1 + d2 * x2 + d3)


def _kabsch_from_moments(sw2: float, sx: np.ndarray, sy: np.ndarray, sxy: np.ndarray) -> np.ndarray:
    """Rigid 3×4 per frame from weighted moments (see ``_bone_moments``) → (T, 3, 4)."""
    ws = max(sw2, 1e-300)
    xb = sx / ws
    yb = sy / ws  # (T, 3)
    H = sxy - xb[None, :, None] * sy[:, None, :]  # Σ W (x − x̄) rᵀ
    return _rigid_from_covariance(H, xb, yb)


def update_transforms(rest: np.ndarray, trajectory: np.ndarray, idx: np.ndarray, w: np.ndarray, S: np.ndarray):
    """One Gauss–Seidel sweep over bones (see module docstring).

    rest (V, 3), trajectory (V, T, 3) vertex-major, idx/w (V, K), S (T, B, 3, 4) → new S (T, B, 3, 4).
    Bone b's fit sees the residual of the current model with its own part added back; the model AM is
    updated after each bone (numba kernels over the bone's vertices, no gathered copies).
    """
    S = np.ascontiguousarray(S, dtype=np.float64).copy()
    rest = np.ascontiguousarray(rest, dtype=np.float64)
    Y = np.ascontiguousarray(trajectory, dtype=np.float64)
    B = S.shape[1]
    W = dense_weights(idx, w, B)
    AM = np.empty_like(Y)
    _predict_sparse(rest, np.ascontiguousarray(idx, dtype=np.int64), np.ascontiguousarray(w, dtype=np.float64), S, AM)
    for b in range(B):
        vs = np.flatnonzero(W[:, b] > 1e-3)
        if len(vs) < 3:
            continue
        wts = W[vs, b]
        old = np.ascontiguousarray(S[:, b])
        new = _kabsch_from_moments(*_bone_moments(vs, wts, rest, Y, AM, old))
        S[:, b] = new
        _bone_update(vs, wts, rest, AM, old, np.ascontiguousarray(new))
    return S


def _stratified_sample(labels: np.ndarray, num_bones: int, size: int, seed: int) -> np.ndarray:
    V = len(labels)
    if V <= size:
        return np.arange(V)
    rng = np.random.default_rng(seed)
    pick = rng.random(V) < size / V
    for b in range(num_bones):  # keep at least a few hundred vertices of every bone
        vs = np.flatnonzero(labels == b)
        if len(vs):
            pick[rng.choice(vs, size=min(len(vs), 200), replace=False)] = True
    return np.flatnonzero(pick)


# ----------------------------------------------------------------------------------------------- driver
def ssdr(
    rest_vertices: np.ndarray,
    trajectory: np.ndarray,
    faces: np.ndarray,
    labels: np.ndarray,
    *,
    num_bones: int | None = None,
    bone_adjacency: np.ndarray | None = None,
    iterations: int = 10,
    max_influences: int = 4,
    num_candidates: int = 6,
    smoothness: float = 1e-4,
    max_sample_vertices: int = 5000,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> SSDRResult:
    """SSDR seeded by hard bone labels.

    rest_vertices  : (V, 3) float64 — rest pose (the source frame), metres
    trajectory     : (T, V, 3) float64 — target positions
    faces          : (F, 3) int64 — mesh (vertex neighbourhoods for smoothness and candidate bones)
    labels         : (V,) int64 — initial bone of each vertex (0..B−1)
    bone_adjacency : (B, B) bool or None — bones that may share vertices (e.g. sharing a joint)
    smoothness     : Laplacian weight λ relative to T · diag², where diag is the rest bounding-box diagonal
    returns        : ``SSDRResult``
    """
    X0 = np.asarray(rest_vertices, dtype=np.float64)
    Y0 = np.asarray(trajectory, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    if Y0.ndim != 3 or Y0.shape[1:] != X0.shape or labels.shape != (X0.shape[0],):
        raise ShapeError(f"ssdr: rest {X0.shape}, trajectory {Y0.shape}, labels {labels.shape} disagree")
    B = int(labels.max()) + 1 if num_bones is None else int(num_bones)
    T, V, _ = Y0.shape
    centre = X0.mean(axis=0)
    X = X0 - centre
    Y = Y0 - centre
    diag = bbox_diagonal(X)
    lam = smoothness * T * diag**2
    cand_of_bone = bone_candidates(faces, labels, B, extra_adjacency=bone_adjacency, count=num_candidates)
    cand_of_bone[:, 0] = np.arange(B)
    candidates = cand_of_bone[labels]
    mean_op = _neighbour_mean_operator(faces, V)
    sample = _stratified_sample(labels, B, max_sample_vertices, seed)
    Xs, Ys = X[sample], Y[:, sample]
    Ys_vt = np.ascontiguousarray(Ys.transpose(1, 0, 2))
    S = label_transforms(Xs, Ys_vt, labels[sample], B)
    idx = np.zeros((V, max_influences), dtype=np.int64)
    idx[:, 0] = labels
    w = np.zeros((V, max_influences))
    w[:, 0] = 1.0
    total = iterations + 1
    sampled = len(sample) < V
    for it in range(iterations):
        prior_s, lam_s = None, 0.0
        if not sampled:  # Laplacian prior from the neighbours' current weights (stale when sampling: skip)
            prior_s = np.take_along_axis(mean_op @ dense_weights(idx, w, B), np.maximum(candidates, 0), axis=1)
            lam_s = lam
        idx_s, w_s = solve_weights(
            Xs, Ys, S, candidates[sample], max_influences=max_influences, prior=prior_s, smoothness=lam_s
        )
        idx[sample], w[sample] = idx_s, w_s
        S = update_transforms(Xs, Ys_vt, idx_s, w_s, S)
        if progress is not None:
            progress(it + 1, total)
    if sampled:  # every vertex once without the prior, so that the prior below is not stale
        idx, w = solve_weights(X, Y, S, candidates, max_influences=max_influences)
    prior = np.take_along_axis(mean_op @ dense_weights(idx, w, B), np.maximum(candidates, 0), axis=1)
    idx, w, sq = solve_weights(
        X, Y, S, candidates, max_influences=max_influences, prior=prior, smoothness=lam, return_residual=True
    )
    if progress is not None:
        progress(total, total)
    rmse = float(np.sqrt(sq / (T * V)))
    # Back to the caller's frame: x ↦ R (x − c) + t + c.
    M = np.zeros((T, B, 4, 4))
    M[..., :3, :3] = S[..., :3]
    M[..., :3, 3] = S[..., 3] + centre - np.einsum("tbij,j->tbi", S[..., :3], centre)
    M[..., 3, 3] = 1.0
    log.info("SSDR: %d bones, %d iterations, rmse %.5f m", B, iterations, rmse)
    return SSDRResult(weights=dense_weights(idx, w, B), transforms=M, rmse_m=rmse)


def motion_cluster_labels(rest: np.ndarray, trajectory: np.ndarray, num_bones: int, *, seed: int = 0) -> np.ndarray:
    """Skeleton-free initial labels for the plain-SSDR baseline: k-means on rest positions and displacements.

    rest (V, 3), trajectory (T, V, 3) → (V,) labels in 0..num_bones−1.
    """
    from scipy.cluster.vq import kmeans2

    T = trajectory.shape[0]
    frames = np.linspace(0, T - 1, min(T, 10)).round().astype(int)
    feat = np.concatenate([rest, (trajectory[frames] - rest[None]).transpose(1, 0, 2).reshape(len(rest), -1)], axis=1)
    feat = (feat - feat.mean(axis=0)) / max(float(feat.std()), 1e-12)
    rng = np.random.default_rng(seed)
    sub = rng.choice(len(rest), size=min(len(rest), 20000), replace=False)
    centroids, _ = kmeans2(feat[sub], num_bones, minit="++", seed=seed, iter=20)
    d = ((feat[:, None, :] - centroids[None]) ** 2).sum(-1) if len(rest) * num_bones < 5e6 else None
    if d is None:
        labels = np.empty(len(rest), dtype=np.int64)
        for lo in range(0, len(rest), 20000):
            hi = min(len(rest), lo + 20000)
            labels[lo:hi] = np.argmin(((feat[lo:hi, None, :] - centroids[None]) ** 2).sum(-1), axis=1)
        return labels
    return np.argmin(d, axis=1).astype(np.int64)


def reconstruct(rest_vertices: np.ndarray, weights: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """AM (T, V, 3) from dense weights (V, B) and transforms (T, B, 4, 4) (frame by frame, low memory)."""
    X = np.asarray(rest_vertices, dtype=np.float64)
    W = np.asarray(weights, dtype=np.float64)
    M = np.asarray(transforms, dtype=np.float64)
    Xh = _homogeneous(X)
    out = np.empty((M.shape[0], len(X), 3))
    for t in range(M.shape[0]):
        blended = (W @ M[t, :, :3, :].reshape(M.shape[1], 12)).reshape(len(X), 3, 4)
        out[t] = np.einsum("vab,vb->va", blended, Xh)
    return out


def dem_bones_ssdr(
    rest_vertices: np.ndarray,
    trajectory: np.ndarray,
    faces: np.ndarray,
    labels: np.ndarray,
    *,
    iterations: int = 20,
    max_influences: int = 4,
) -> SSDRResult:
    """Dem Bones (py-dem-bones) seeded with one-hot labels; same result type as ``ssdr``."""
    import py_dem_bones as pdb

    X = np.asarray(rest_vertices, dtype=np.float64)
    Y = np.asarray(trajectory, dtype=np.float64)
    T, V, _ = Y.shape
    B = int(labels.max()) + 1
    db = pdb.DemBones()
    db.nIters = iterations
    db.nInitIters = 10
    db.nTransIters = 5
    db.nWeightsIters = 3
    db.nnz = max_influences
    db.weightsSmooth = 1e-4
    db.nV, db.nB, db.nF, db.nS = V, B, T, 1
    db.fStart = np.array([0, T])  # nS + 1 entries: a 1-entry array crashes the C++ side
    db.subjectID = np.zeros(T, dtype=int)
    db.u = X.T.copy()
    db.v = Y.transpose(0, 2, 1).reshape(3 * T, V).copy()
    db.fv = [list(map(int, f)) for f in np.asarray(faces)]
    w0 = np.zeros((B, V))
    w0[labels, np.arange(V)] = 1.0
    db.set_weights(w0)
    db.compute()
    W = np.asarray(db.get_weights()).T
    m = np.asarray(db.m)  # (4T, 4B): block (t, b) is the 4×4 transform
    M = m.reshape(T, 4, B, 4).transpose(0, 2, 1, 3).copy()
    rmse = float(np.sqrt(((reconstruct(X, W, M) - Y) ** 2).sum(-1).mean()))
    return SSDRResult(weights=W, transforms=M, rmse_m=rmse)
