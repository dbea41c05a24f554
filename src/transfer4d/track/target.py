"""A depth frame prepared as a registration target: points, normals, a k-d tree and the projective maps."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from transfer4d.camera import backproject_image
from transfer4d.errors import ShapeError

if TYPE_CHECKING:
    from transfer4d.track.flow import Matches

__all__ = ["TargetFrame", "normal_map"]


def normal_map(
    points: np.ndarray, valid: np.ndarray, *, max_step_m: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of a point map from central (one-sided at borders) differences, towards the camera.

    points  : (H, W, 3) camera-frame points (metres)
    valid   : (H, W) bool
    max_step_m : neighbour differences longer than this (depth edges) invalidate the normal
    returns : normals (H, W, 3) float64 (0 where invalid) and ok (H, W) bool
    """
    P = np.pad(points, ((1, 1), (1, 1), (0, 0)))
    M = np.pad(valid, 1)
    lim = max_step_m**2

    def diff(fwd, bwd, m_fwd, m_bwd):
        # central difference where both neighbours are valid and close, else one-sided, else invalid
        d_f = fwd - points
        d_b = points - bwd
        ok_f = valid & m_fwd & (np.einsum("ijk,ijk->ij", d_f, d_f) < lim)
        ok_b = valid & m_bwd & (np.einsum("ijk,ijk->ij", d_b, d_b) < lim)
        d = np.where((ok_f & ok_b)[..., None], d_f + d_b, np.where(ok_f[..., None], d_f, d_b))
        return d, ok_f | ok_b

    dx, ok_x = diff(P[1:-1, 2:], P[1:-1, :-2], M[1:-1, 2:], M[1:-1, :-2])
    dy, ok_y = diff(P[2:, 1:-1], P[:-2, 1:-1], M[2:, 1:-1], M[:-2, 1:-1])
    ok = valid & ok_x & ok_y
    n = np.cross(dy, dx)  # y × x = −z: towards the camera for a fronto-parallel surface
    length = np.linalg.norm(n, axis=-1)
    ok &= length > 1e-12
    n = np.divide(n, length[..., None], out=np.zeros_like(n), where=ok[..., None])
    flip = np.einsum("ijk,ijk->ij", n, points) > 0
    n[flip] *= -1.0
    return n, ok


@dataclass
class TargetFrame:
    """Registration target built from one depth frame and its object mask.

    points       : (M, 3) float64 — object points with valid normals (metres, camera frame)
    normals      : (M, 3) float64 — unit, towards the camera
    tree         : cKDTree over ``points``
    valid        : (H, W) bool — pixels of ``points``
    pixel_index  : (H, W) int64 — row of ``points`` for each valid pixel, −1 elsewhere
    mask         : (H, W) bool — the object mask (silhouette)
    K            : (3, 3)
    matches      : fixed model → target matches from a global source (``track.flow.Matches``), or None
    """

    points: np.ndarray
    normals: np.ndarray
    tree: cKDTree
    valid: np.ndarray
    pixel_index: np.ndarray
    mask: np.ndarray
    K: np.ndarray
    matches: Matches | None = None

    @classmethod
    def from_depth(cls, depth_m: np.ndarray, mask: np.ndarray, K: np.ndarray, *, max_step_m: float = 0.05):
        """Build from a depth image (H, W) metres and a mask (H, W) bool (work is done on the mask's bounding
        box only)."""
        depth = np.asarray(depth_m, dtype=np.float64)
        mask = np.asarray(mask, dtype=bool)
        if depth.shape != mask.shape or depth.ndim != 2:
            raise ShapeError(f"depth and mask must both be (H, W), got {depth.shape} and {mask.shape}")
        m = mask & np.isfinite(depth) & (depth > 0)
        index = np.full(m.shape, -1, dtype=np.int64)
        valid = np.zeros(m.shape, dtype=bool)
        K = np.asarray(K, dtype=np.float64)
        rows = np.flatnonzero(m.any(axis=1))
        cols = np.flatnonzero(m.any(axis=0))
        if rows.size == 0:
            return cls(
                points=np.zeros((0, 3)),
                normals=np.zeros((0, 3)),
                tree=None,
                valid=valid,
                pixel_index=index,
                mask=m,
                K=K,
            )
        r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        crop = (slice(r0, r1), slice(c0, c1))
        K_crop = K.copy()
        K_crop[0, 2] -= c0
        K_crop[1, 2] -= r0
        mc = m[crop]
        P = backproject_image(np.where(mc, depth[crop], 0.0), K_crop)
        N, ok = normal_map(P, mc, max_step_m=max_step_m)
        valid[crop] = ok
        index[valid] = np.arange(int(ok.sum()))
        pts = P[ok]
        return cls(
            points=pts,
            normals=N[ok],
            tree=cKDTree(pts, balanced_tree=False, compact_nodes=False) if pts.shape[0] else None,
            valid=valid,
            pixel_index=index,
            mask=m,
            K=K,
        )

    @property
    def num_points(self) -> int:
        return self.points.shape[0]
