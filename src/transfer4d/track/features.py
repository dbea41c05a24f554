"""Correspondences from local shape alone: FPFH descriptors, mutual matching and a spectral consistency filter.

Image flow (``track.flow``) follows the surface between consecutive frames; when a frame is far from the previous
one (key poses, a frame rate too low for the motion), nothing that starts from the previous frame is near. Local
shape does not depend on where the surface was: a point's neighbourhood looks the same after a rigid or a gently
non-rigid motion. So a frame the tracker cannot reach from its predicted pose is matched by shape:

1. both clouds (the model's vertices in their rest pose, the source frame's shape, with their normals, and the
   frame's depth points) are thinned on a voxel grid of ``voxel_m`` (``voxel_sample``), so that the two have the
   same density wherever the camera stood, and their normals are re-estimated over two voxels (sensor noise);
2. each thinned point gets a Fast Point Feature Histogram (Rusu et al. 2009, ``fpfh``): for every neighbour
   within ``radius_factor`` × ``voxel_m`` the three Darboux-frame angles of the pair of oriented points, binned
   11 ways each (33 bins), plus the neighbours' own histograms weighted by 1 / distance²;
3. model and frame points whose descriptors are each other's nearest in feature space (the forward–backward
   check of features) and clear Lowe's ratio test become candidate matches (``mutual_matches``);
4. candidates are kept only if their geometry agrees (``spectral_inliers``, Leordeanu & Hebert 2005): two correct
   matches keep the distance between their model points, up to ``tolerance_voxels`` voxels plus ``tolerance_rel``
   of the distance (a limb turning about a joint changes far distances a little); the principal eigenvector of
   the pairwise agreement matrix scores each match by how well it agrees with the largest coherent set, and
   matches are accepted greedily in that order while they disagree with none accepted before;
5. the model is carried onto the kept matches: a robust rigid fit of all of them (``rigid_start``), then the
   deformation graph fitted to the matches and ARAP alone (``GNSettings.data_term`` off), the depth data left
   out because from a far start its nearest points are wrong; a per-node rigid fit of the few matches near each
   node was tried first and threw the vertices between matches 0.4 m off (rotations from a few noisy points,
   carried over a lever arm).

``FrameFitter`` runs this only on frames that need it (a distant or retried frame, or a poor one whose fit lies
off the depth; ``FrameFitter.wants_features``): the matches enter the same Gauss–Newton energy as the flow
matches (``GNSettings.match_weight``, IRLS Geman–McClure weights), from the initialised pose, and the fit competes
with the others on the quick check.

Open3D's FPFH (``open3d.pipelines.registration.compute_fpfh_feature``) computes the same descriptor, but the
package is 0.4–0.9 GB (``shared/design/dependencies.md``) for about fifty lines of vectorised numpy here.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from transfer4d.errors import InputError
from transfer4d.kinematics import kabsch, nearest_rotation

log = logging.getLogger(__name__)

__all__ = [
    "DescribedCloud",
    "FeatureSettings",
    "describe",
    "feature_matches",
    "fpfh",
    "mutual_matches",
    "rigid_start",
    "smoothed_normals",
    "spectral_inliers",
    "voxel_sample",
]

BINS = 11  # per angle (FPFH's 3 × 11 = 33)


@dataclass(frozen=True)
class FeatureSettings:
    """Options of the feature correspondences (``track.features``).

    voxel_m          : both clouds are thinned to one point per voxel of this size (metres)
    normal_voxels    : normals are re-estimated on the thinned points from their neighbours within this × voxel
                       (0: the given normals). Per-pixel normals carry the sensor's noise at full strength: on a
                       real key-pose wolf with Kinect noise, 11% of the candidate matches were right with them,
                       30% with normals over 2 voxels (94% of the kept ones)
    radius_factor    : FPFH neighbourhood radius = this × ``voxel_m``
    max_neighbours   : at most this many neighbours per point in a histogram
    ratio            : Lowe's ratio test: nearest / second-nearest descriptor distance below this
    max_candidates   : at most this many candidates (lowest ratio first) enter the consistency filter
    tolerance_voxels : two matches agree when their model and frame distances differ by less than this × voxel…
    tolerance_rel    : …plus this share of the distance; and matches closer than ``local_voxels`` × voxel keep the
                       angles between their normals (``spectral_inliers``)
    min_support      : a match is kept only if at least this many candidates within ``local_voxels`` agree with it
    min_matches      : fewer kept matches than this: no feature matches for the frame. A consistent cluster of a
                       dozen can be chance on a smooth body: on the synthetic child and beetle turns, fits from
                       12–14 kept matches turned the body 18–88° onto its unseen side and were kept (track error
                       0.045 → 0.079, 0.018 → 0.040); every fit kept on the real suite started from 75 or more
    arap_iterations  : iterations of the matches-and-ARAP fit that carries the model onto the matches before the
                       full fit
    scale_m          : the Geman–McClure scale τ of the matches in that fit (starting from 8 τ)
    seed             : of the random subset of candidates
    """

    voxel_m: float = 0.025
    normal_voxels: float = 2.0
    radius_factor: float = 5.0
    max_neighbours: int = 40
    ratio: float = 0.95
    max_candidates: int = 800
    tolerance_voxels: float = 2.0
    tolerance_rel: float = 0.1
    local_voxels: float = 10.0
    min_support: int = 3
    min_matches: int = 30
    arap_iterations: int = 20
    scale_m: float = 0.1
    seed: int = 0

    def __post_init__(self):
        if not self.voxel_m > 0 or not self.radius_factor > 1:
            raise InputError("feature voxel_m must be > 0 and radius_factor > 1")
        if not 0 < self.ratio <= 1:
            raise InputError(f"feature ratio must be in (0, 1], got {self.ratio}")


def voxel_sample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Indices (n,) of one point per occupied voxel: the point nearest its voxel's mean (sorted).

    points : (M, 3) metres
    """
    P = np.asarray(points, dtype=np.float64)
    if P.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    keys = np.floor(P / voxel_m).astype(np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    counts = np.bincount(inverse)
    means = np.stack([np.bincount(inverse, weights=P[:, k]) for k in range(3)], axis=1) / counts[:, None]
    gap = np.linalg.norm(P - means[inverse], axis=1)
    order = np.lexsort((gap, inverse))
    first = np.r_[True, inverse[order][1:] != inverse[order][:-1]]
    return np.sort(order[first])


def _pair_features(p: np.ndarray, n: np.ndarray, q: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(P, 3) the Darboux-frame features (θ, α, φ) of oriented point pairs (p, n) → (q, m), each (P, 3).

    As in PCL's ``computePairFeatures``: the point whose normal is closer to the line between them is the
    source, so that a pair gives the same features whichever end it is seen from.
    """
    d = q - p
    length = np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    d = d / length
    a1 = np.einsum("ij,ij->i", n, d)
    a2 = np.einsum("ij,ij->i", m, d)
    swap = np.abs(a1) < np.abs(a2)  # acos|a1| > acos|a2|
    u = np.where(swap[:, None], m, n)
    other = np.where(swap[:, None], n, m)
    d = np.where(swap[:, None], -d, d)
    phi = np.where(swap, -a2, a1)
    v = np.cross(d, u)
    v_len = np.linalg.norm(v, axis=1, keepdims=True)
    degenerate = v_len[:, 0] < 1e-12
    v = v / np.maximum(v_len, 1e-12)
    w = np.cross(u, v)
    alpha = np.einsum("ij,ij->i", v, other)
    theta = np.arctan2(np.einsum("ij,ij->i", w, other), np.einsum("ij,ij->i", u, other))
    out = np.stack([theta, alpha, phi], axis=1)
    out[degenerate] = 0.0
    return out


def _bins(features: np.ndarray) -> np.ndarray:
    """(P, 3) bin index per feature: θ over [−π, π], α and φ over [−1, 1], ``BINS`` bins each."""
    lo = np.array([-np.pi, -1.0, -1.0])
    span = np.array([2 * np.pi, 2.0, 2.0])
    return np.clip(np.floor(BINS * (features - lo) / span).astype(np.int64), 0, BINS - 1)


def fpfh(points: np.ndarray, normals: np.ndarray, radius_m: float, *, max_neighbours: int = 40) -> np.ndarray:
    """Fast Point Feature Histograms (M, 33) of oriented points (each 11-bin third sums to 100).

    points, normals : (M, 3) metres and unit normals (consistently oriented, e.g. towards the camera)
    radius_m        : neighbourhood radius
    Points without a neighbour get an all-zero histogram.
    """
    P = np.asarray(points, dtype=np.float64)
    N = np.asarray(normals, dtype=np.float64)
    M = P.shape[0]
    if M < 2:
        return np.zeros((M, 3 * BINS))
    k = min(max_neighbours + 1, M)
    dist, nn = cKDTree(P).query(P, k=k, distance_upper_bound=radius_m)
    dist, nn = dist[:, 1:], nn[:, 1:]  # the point itself first
    valid = np.isfinite(dist) & (dist > 0)
    rows = np.broadcast_to(np.arange(M)[:, None], nn.shape)[valid]
    cols = nn[valid]
    bins = _bins(_pair_features(P[rows], N[rows], P[cols], N[cols])) + np.arange(3) * BINS  # (P, 3)
    count = np.bincount(rows, minlength=M).astype(np.float64)
    increment = (100.0 / np.maximum(count, 1.0))[rows]
    spfh = np.zeros(M * 3 * BINS)
    np.add.at(spfh, (rows[:, None] * 3 * BINS + bins).ravel(), np.repeat(increment, 3))
    spfh = spfh.reshape(M, 3 * BINS)
    weights = csr_matrix((1.0 / dist[valid] ** 2, (rows, cols)), shape=(M, M))
    neighbourhood = np.asarray(weights @ spfh)
    thirds = neighbourhood.reshape(M, 3, BINS)
    sums = thirds.sum(axis=2, keepdims=True)
    thirds = np.divide(100.0 * thirds, sums, out=np.zeros_like(thirds), where=sums > 0)
    return spfh + thirds.reshape(M, 3 * BINS)


def mutual_matches(a: np.ndarray, b: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs (i, j) whose descriptors a[i] (Ma, D) and b[j] (Mb, D) are each other's nearest, with the ratio of
    nearest to second-nearest distance from a[i] below ``ratio``; returns (i, j, that ratio), lowest first."""
    if a.shape[0] == 0 or b.shape[0] < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    d_ab, j_ab = cKDTree(b).query(a, k=2)
    _, i_ba = cKDTree(a).query(b, k=1)
    i = np.arange(a.shape[0])
    r = d_ab[:, 0] / np.maximum(d_ab[:, 1], 1e-12)
    keep = (i_ba[j_ab[:, 0]] == i) & (r < ratio)
    order = np.argsort(r[keep], kind="stable")
    return i[keep][order], j_ab[keep, 0][order], r[keep][order]


def spectral_inliers(
    source: np.ndarray,
    target: np.ndarray,
    *,
    tolerance_m: float,
    tolerance_rel: float,
    source_normals: np.ndarray | None = None,
    target_normals: np.ndarray | None = None,
    local_m: float = 0.0,
    normal_tolerance: float = 0.3,
    min_support: int = 3,
    far_rel: float = 0.3,
) -> np.ndarray:
    """(M,) bool: the candidate matches source[i] → target[i] (each (M, 3)) that agree geometrically.

    Two matches agree when ``|‖s_i − s_j‖ − ‖t_i − t_j‖| < tolerance_m + tolerance_rel ‖s_i − s_j‖``; their
    affinity is a Gaussian of that gap. With normals (M, 3) each, two matches closer than ``local_m`` must also
    keep, within ``normal_tolerance``, the cosine between their normals and the triple product
    (n_i × n_j) · (s_j − s_i) / ‖s_j − s_i‖: distances alone cannot tell a part from its mirror image (the far
    side of a body matched to the near side), and the triple product changes sign under a reflection.
    Spectral matching (Leordeanu & Hebert 2005): the principal eigenvector of the affinity matrix (power
    iteration) ranks the matches by their membership of the largest agreeing set, and they are accepted greedily
    in that order while they agree with every match accepted before within ``local_m`` (0: all of them), and if
    at least ``min_support`` candidates within ``local_m`` agree with them. Farther matches need only keep their
    distance within ``far_rel`` of it: a limb that turned about its joint moved away from the body's far side
    (a 10 cm swing of a limb 25 cm in front of a body: with every pair held to the near tolerance, each limb match
    disagreed with some body match and only 5 of 1193 kept matches were on the limb).
    """
    S = np.asarray(source, dtype=np.float64)
    T = np.asarray(target, dtype=np.float64)
    M = S.shape[0]
    if M < 3:
        return np.zeros(M, dtype=bool)
    ds = cdist(S, S)
    dt = cdist(T, T)
    tol = tolerance_m + tolerance_rel * ds
    gap = np.abs(ds - dt)
    agree = gap < tol
    if source_normals is not None and target_normals is not None and local_m > 0:
        near = ds < local_m
        for P, N, D, sign in ((S, source_normals, ds, 1.0), (T, target_normals, dt, -1.0)):
            cos = N @ N.T
            cross = np.cross(N[:, None], N[None])  # (M, M, 3)
            triple = np.einsum("ijk,ijk->ij", cross, P[None] - P[:, None]) / np.maximum(D, 1e-12)
            if sign > 0:
                cos_s, triple_s = cos, triple
            else:
                agree &= ~near | ((np.abs(cos - cos_s) < normal_tolerance)
                                  & (np.abs(triple - triple_s) < normal_tolerance))
    affinity = np.where(agree, np.exp(-0.5 * (gap / (tol / 2.0)) ** 2), 0.0)
    np.fill_diagonal(affinity, 0.0)
    x = np.ones(M) / np.sqrt(M)
    for _ in range(100):
        y = affinity @ x
        norm = np.linalg.norm(y)
        if norm == 0:
            return np.zeros(M, dtype=bool)
        y /= norm
        if np.abs(y - x).max() < 1e-9:
            x = y
            break
        x = y
    # accepted greedily while they agree with every accepted match within ``local_m`` (farther ones may have moved
    # apart: a limb turning about its joint), and only with ``min_support`` agreeing candidates near them
    near = ds < local_m if local_m > 0 else np.ones((M, M), dtype=bool)
    conflict = np.where(near, ~agree, gap > tolerance_m + far_rel * ds)
    support = (near & agree).sum(axis=1) - 1
    accepted = np.zeros(M, dtype=bool)
    floor = 1e-3 * x.max()
    for i in np.argsort(-x, kind="stable"):  # ≤ max_candidates iterations, each vectorised over the accepted
        if x[i] <= floor:
            break
        if support[i] >= min_support and not conflict[i, accepted].any():
            accepted[i] = True
    return accepted


@dataclass(frozen=True)
class DescribedCloud:
    """A cloud thinned and described (``describe``).

    ids         : (n,) int64 — the thinned points' rows in the full cloud
    points      : (n, 3) metres; normals (n, 3) the smoothed normals; descriptors (n, 33) FPFH
    """

    ids: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    descriptors: np.ndarray


def describe(points: np.ndarray, normals: np.ndarray, settings: FeatureSettings) -> DescribedCloud:
    """Thin a cloud (M, 3) with normals (M, 3) on the voxel grid, smooth its normals over ``normal_voxels``
    voxels and describe it (steps 1–2); points without a neighbour are left out."""
    s = settings
    P = np.asarray(points, dtype=np.float64)
    ids = voxel_sample(P, s.voxel_m)
    thin, n = P[ids], np.asarray(normals, dtype=np.float64)[ids]
    if s.normal_voxels > 0:
        n = smoothed_normals(thin, n, s.normal_voxels * s.voxel_m)
    f = fpfh(thin, n, s.radius_factor * s.voxel_m, max_neighbours=s.max_neighbours)
    ok = f.any(axis=1)
    return DescribedCloud(ids[ok], thin[ok], n[ok], f[ok])


def feature_matches(
    model: DescribedCloud, frame: DescribedCloud, settings: FeatureSettings = FeatureSettings()  # noqa: B008
) -> tuple[np.ndarray, np.ndarray]:
    """Model → frame matches by local shape (module docstring, steps 3–4).

    model : the model described in its rest pose (the source frame's shape: the deformed model at a wrong
            predicted pose is a distorted copy, and matched worse on the real key-pose wolf: 0 of 38 right on
            one frame, 93% of 45 from the rest pose)
    frame : the frame's depth points described
    returns : vertex_ids (K,) int64 into the model, points (K, 3) the frame points they match; empty when fewer
              than ``settings.min_matches`` survive
    """
    s = settings
    a, b, _ = mutual_matches(model.descriptors, frame.descriptors, s.ratio)
    if a.size > s.max_candidates:  # a random subset keeps each part's share (the most distinctive are the body's)
        pick = np.sort(np.random.default_rng(s.seed).choice(a.size, s.max_candidates, replace=False))
        a, b = a[pick], b[pick]
    keep = spectral_inliers(
        model.points[a], frame.points[b],
        tolerance_m=s.tolerance_voxels * s.voxel_m, tolerance_rel=s.tolerance_rel,
        source_normals=model.normals[a], target_normals=frame.normals[b], local_m=s.local_voxels * s.voxel_m,
        min_support=s.min_support,
    )  # fmt: skip
    log.debug("features: %d / %d points, %d candidates, %d kept", model.ids.size, frame.ids.size, a.size,
              int(keep.sum()))  # fmt: skip
    if keep.sum() < s.min_matches:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    return model.ids[a[keep]].astype(np.int64), frame.points[b[keep]]


def rigid_start(
    node_positions: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    model_points: np.ndarray,
    matched_points: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Node transforms (N, 3, 3), (N, 3) moved by the robust rigid fit (Q, d) of the matches.

    node_positions : (N, 3) rest node positions g; rotations, translations (N, 3, 3), (N, 3): the current node
                     maps x ↦ R (x − g) + g + T
    model_points   : (K, 3) matched model points at the current pose; matched_points (K, 3) where they go
    The composition with the current maps is R' = Q R, T' = Q (g + T) + d − g. Two Geman–McClure reweightings on
    the residuals' median scale keep a limb that moved on its own from tilting the body's fit.
    """
    G = np.asarray(node_positions, dtype=np.float64)
    src = np.asarray(model_points, dtype=np.float64)
    dst = np.asarray(matched_points, dtype=np.float64)
    Q, d = kabsch(src, dst)
    for _ in range(2):
        r = np.linalg.norm(src @ Q.T + d - dst, axis=1)
        scale = max(float(np.median(r)), 1e-3)
        Q, d = kabsch(src, dst, 1.0 / (1.0 + (r / scale) ** 2) ** 2)
    R = nearest_rotation(Q[None] @ np.asarray(rotations, dtype=np.float64))
    T = (G + np.asarray(translations, dtype=np.float64)) @ Q.T + d - G
    return R, T


def smoothed_normals(points: np.ndarray, normals: np.ndarray, radius_m: float) -> np.ndarray:
    """(M, 3) unit normals of the least-squares plane through each point's neighbours within ``radius_m``
    (at least the 3 nearest), oriented as the given ``normals`` (M, 3): sensor noise, which per-pixel normals
    carry at full strength, is averaged out at the scale the descriptor looks at."""
    P = np.asarray(points, dtype=np.float64)
    M = P.shape[0]
    k = min(16, M)
    if k < 3:
        return np.asarray(normals, dtype=np.float64)
    dist, nn = cKDTree(P).query(P, k=k)
    w = (dist <= max(radius_m, 0.0)).astype(np.float64)
    w[:, :3] = 1.0
    centred = P[nn] - (w[..., None] * P[nn]).sum(axis=1, keepdims=True) / w.sum(axis=1)[:, None, None]
    C = np.einsum("mk,mka,mkb->mab", w, centred, centred)
    _, vectors = np.linalg.eigh(C)
    n = vectors[:, :, 0]  # the smallest eigenvalue's
    flip = np.einsum("ij,ij->i", n, normals) < 0
    n[flip] *= -1.0
    return n
