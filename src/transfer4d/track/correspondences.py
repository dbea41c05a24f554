"""The pairs of the Gauss–Newton data term: each term's correspondences between the deformed source and a frame.

Every function returns ``Pairs``: (vid (C,) source vertex, p (C, 3) target point, n (C, 3) normal of the plane
part (zero: point-to-point only), cw (C,) weight (λ and 1/count included), pw (C,) relative point-to-point
weight), the arrays the data kernel (``kernels.accumulate_data``) and the energy take. Metres throughout.

- ``forward_pairs``: sampled source points → nearest (k-d tree) or projected target point;
- ``backward_pairs``: sampled target points → nearest deformed source sample;
- ``silhouette_pairs`` / ``coverage_pairs``: image-plane pulls of points off the mask / onto uncovered mask pixels;
- ``match_pairs``: fixed matches (image flow, shape features) as point-to-point pulls with IRLS weights of their
  ``match_residuals``.
The sampling, its random state and the per-frame caches stay in ``solver.GraphRegistration``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from transfer4d.track.deformation_graph import deform_points, deform_points_and_normals
from transfer4d.track.gn_settings import GNSettings
from transfer4d.track.kernels import image_plane_pull, pixels
from transfer4d.track.target import TargetFrame

__all__ = [
    "Pairs",
    "SkinnedSource",
    "backward_pairs",
    "coverage_pairs",
    "forward_pairs",
    "match_pairs",
    "match_residuals",
    "nearest_mask_pixel",
    "no_pairs",
    "silhouette_pairs",
]

Pairs = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def no_pairs() -> Pairs:
    return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0)


@dataclass(frozen=True)
class SkinnedSource:
    """The source mesh bound to its deformation graph (contiguous float64 / int64 arrays).

    vertices (V, 3) and normals (V, 3) at the source frame; nodes (V, 4) node ids (−1 unused) and weights (V, 4);
    node_positions (N, 3)
    """

    vertices: np.ndarray
    normals: np.ndarray
    nodes: np.ndarray
    weights: np.ndarray
    node_positions: np.ndarray

    def deform(self, vid: np.ndarray, R: np.ndarray, T: np.ndarray) -> np.ndarray:
        """(len(vid), 3) vertices ``vid`` moved by the node transforms R (N, 3, 3), T (N, 3)."""
        return deform_points(self.vertices[vid], self.nodes[vid], self.weights[vid], self.node_positions, R, T)

    def deform_all(self, R: np.ndarray, T: np.ndarray) -> np.ndarray:
        """(V, 3) every vertex moved by the node transforms."""
        return deform_points(self.vertices, self.nodes, self.weights, self.node_positions, R, T)

    def deform_with_normals(self, vid: np.ndarray, R: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vertices ``vid`` and their normals moved by the node transforms."""
        return deform_points_and_normals(
            self.vertices[vid], self.normals[vid], self.nodes[vid], self.weights[vid], self.node_positions, R, T
        )


def _cos_max(s: GNSettings) -> float:
    return np.cos(np.deg2rad(s.max_normal_angle_deg))


def forward_pairs(source: SkinnedSource, target: TargetFrame, R, T, vid: np.ndarray, s: GNSettings):
    """Source samples ``vid`` → target, with the rejection tests; returns (Pairs, their deformed points (n, 3))."""
    vs, ns = source.deform_with_normals(vid, R, T)
    if s.association == "nearest":
        d, ti = target.tree.query(vs, k=1, distance_upper_bound=s.max_distance_m)
        ok = np.isfinite(d)
        ti = np.where(ok, ti, 0)
    else:
        uv = vs @ target.K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            col = np.rint(uv[:, 0] / uv[:, 2])
            row = np.rint(uv[:, 1] / uv[:, 2])
        H, W = target.valid.shape
        inside = (uv[:, 2] > 0) & (col >= 0) & (col < W) & (row >= 0) & (row < H)
        rr = np.where(inside, row, 0).astype(np.int64)
        cc = np.where(inside, col, 0).astype(np.int64)
        ti = target.pixel_index[rr, cc]
        ok = inside & (ti >= 0)
        ti = np.where(ok, ti, 0)
        ok &= np.linalg.norm(target.points[ti] - vs, axis=1) < s.max_distance_m
    ok &= np.einsum("ij,ij->i", ns, target.normals[ti]) > _cos_max(s)
    f_vid, f_p, f_n = vid[ok], target.points[ti[ok]], target.normals[ti[ok]]
    f_w = np.full(f_vid.size, s.lambda_data / max(vid.size, 1))
    f_pw = np.full(f_vid.size, s.lambda_point)
    return (f_vid, f_p, f_n, f_w, f_pw), vs


def backward_pairs(source: SkinnedSource, target: TargetFrame, R, T, tid: np.ndarray, pool: np.ndarray, s: GNSettings):
    """Target samples ``tid`` → the nearest of the deformed source samples ``pool``."""
    vp, npool = source.deform_with_normals(pool, R, T)
    d, si = cKDTree(vp).query(target.points[tid], k=1, distance_upper_bound=s.max_distance_m)
    okb = np.isfinite(d)
    si = np.where(okb, si, 0)
    okb &= np.einsum("ij,ij->i", npool[si], target.normals[tid]) > _cos_max(s)
    b_vid, b_p, b_n = pool[si[okb]], target.points[tid[okb]], target.normals[tid[okb]]
    b_w = np.full(b_vid.size, s.lambda_data * s.backward_weight / max(tid.size, 1))
    b_pw = np.full(b_vid.size, s.backward_point)
    return b_vid, b_p, b_n, b_w, b_pw


def match_residuals(source: SkinnedSource, matches, R, T) -> np.ndarray:
    """(M,) distance of each match's vertex, deformed by (R, T), from its target point (metres)."""
    return np.linalg.norm(source.deform(matches.vertex_ids, R, T) - matches.points, axis=1)


def match_pairs(source: SkinnedSource, matches, R, T, s: GNSettings, tau_m: float):
    """Fixed matches → point-to-point pulls (zero normal: no plane part), each times a Geman–McClure IRLS weight
    1 / (1 + (r/τ)²)² of its residual r at scale ``tau_m``."""
    vid = matches.vertex_ids
    r = match_residuals(source, matches, R, T)
    gm = 1.0 / (1.0 + (r / tau_m) ** 2) ** 2
    w = s.lambda_data * s.match_weight / s.points * gm
    return vid, matches.points, np.zeros((vid.size, 3)), w, np.ones(vid.size)


def nearest_mask_pixel(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) row and column of the nearest pixel of ``mask`` (H, W) bool to every pixel."""
    _, (rows, cols) = ndimage.distance_transform_edt(~mask, return_indices=True)
    return rows, cols


def silhouette_pairs(target: TargetFrame, vid: np.ndarray, vs: np.ndarray, nearest, s: GNSettings):
    """Sampled points ``vid`` (deformed: ``vs``) projecting outside the mask → pulls towards the nearest mask pixel
    (``nearest``: ``nearest_mask_pixel(target.mask)``), in the image plane at the point's depth."""
    H, W = target.mask.shape
    row, col, z = pixels(vs, target.K)
    rr = np.clip(row, 0, H - 1)
    cc = np.clip(col, 0, W - 1)
    outside = (z > 0) & ~(target.mask[rr, cc] & (rr == row) & (cc == col))
    near_r, near_c = nearest
    i = np.flatnonzero(outside)
    p, n, ok = image_plane_pull(vs[i], near_r[rr[i], cc[i]], near_c[rr[i], cc[i]], target.K)
    w = np.full(int(ok.sum()), s.lambda_data * s.silhouette_weight / max(vid.size, 1))
    return vid[i[ok]], p[ok], n[ok], w, np.zeros(w.size)


def coverage_pairs(source: SkinnedSource, target: TargetFrame, R, T, s: GNSettings, rng: np.random.Generator):
    """Mask pixels that no projected vertex covers (up to ``s.points`` of them, drawn with ``rng``) → pulls on the
    nearest projected vertex, in the image plane at its depth."""
    H, W = target.mask.shape
    v = source.deform_all(R, T)
    row, col, z = pixels(v, target.K)
    on = (z > 0) & (row >= 0) & (row < H) & (col >= 0) & (col < W)
    if not on.any():
        return no_pairs()
    # work on the bounding box of the mask and the projected vertices (one pixel margin)
    mr, mc = np.nonzero(target.mask)
    r0 = max(min(int(mr.min()), int(row[on].min())) - 1, 0)
    c0 = max(min(int(mc.min()), int(col[on].min())) - 1, 0)
    r1 = min(max(int(mr.max()), int(row[on].max())) + 2, H)
    c1 = min(max(int(mc.max()), int(col[on].max())) + 2, W)
    vertex_at = np.full((r1 - r0, c1 - c0), -1, dtype=np.int64)
    idx = np.flatnonzero(on)
    vertex_at[row[idx] - r0, col[idx] - c0] = idx
    splat = vertex_at >= 0
    # a stretched mesh leaves one-pixel gaps between its projected vertices: they count as covered
    covered = ndimage.binary_closing(splat, structure=np.ones((3, 3), dtype=bool))
    pr, pc = np.nonzero(target.mask[r0:r1, c0:c1] & ~covered)
    if pr.size == 0:
        return no_pairs()
    if pr.size > s.points:
        pick = rng.choice(pr.size, size=s.points, replace=False)
        pr, pc = pr[pick], pc[pick]
    _, (nr, nc) = ndimage.distance_transform_edt(~splat, return_indices=True)
    vi = vertex_at[nr[pr, pc], nc[pr, pc]]
    p, n, ok = image_plane_pull(v[vi], pr + r0, pc + c0, target.K)
    w = np.full(int(ok.sum()), s.lambda_data * s.coverage_weight / s.points)
    return vi[ok], p[ok], n[ok], w, np.zeros(w.size)
