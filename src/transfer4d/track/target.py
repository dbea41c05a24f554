"""A depth frame prepared as a registration target: points, normals, a k-d tree and the projective maps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from transfer4d.camera import backproject_image
from transfer4d.errors import ShapeError

__all__ = ["TargetFrame", "normal_map"]


def normal_map(points: np.ndarray, valid: np.ndarray, *, max_step_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals of a point map from central differences, oriented towards the camera.

    points  : (H, W, 3) camera-frame points (metres)
    valid   : (H, W) bool
    max_step_m : neighbour differences longer than this (depth edges) invalidate the normal
    returns : normals (H, W, 3) float64 (0 where invalid) and ok (H, W) bool
    """
    H, W = valid.shape
    P = np.pad(points, ((1, 1), (1, 1), (0, 0)))
    M = np.pad(valid, 1)
    dx = P[1:-1, 2:] - P[1:-1, :-2]
    dy = P[2:, 1:-1] - P[:-2, 1:-1]
    ok = valid & M[1:-1, 2:] & M[1:-1, :-2] & M[2:, 1:-1] & M[:-2, 1:-1]
    lim = (2 * max_step_m) ** 2
    ok &= (np.einsum("ijk,ijk->ij", dx, dx) < lim) & (np.einsum("ijk,ijk->ij", dy, dy) < lim)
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
    point_map    : (H, W, 3) float64 — back-projected image (for projective association)
    normal_map   : (H, W, 3) float64
    valid        : (H, W) bool — pixels of ``points``
    pixel_index  : (H, W) int64 — row of ``points`` for each valid pixel, −1 elsewhere
    mask         : (H, W) bool — the object mask (silhouette)
    K            : (3, 3)
    """

    points: np.ndarray
    normals: np.ndarray
    tree: cKDTree
    point_map: np.ndarray
    normal_map: np.ndarray
    valid: np.ndarray
    pixel_index: np.ndarray
    mask: np.ndarray
    K: np.ndarray

    @classmethod
    def from_depth(cls, depth_m: np.ndarray, mask: np.ndarray, K: np.ndarray, *, max_step_m: float = 0.05):
        """Build from a depth image (H, W) metres and a mask (H, W) bool."""
        depth = np.asarray(depth_m, dtype=np.float64)
        mask = np.asarray(mask, dtype=bool)
        if depth.shape != mask.shape or depth.ndim != 2:
            raise ShapeError(f"depth and mask must both be (H, W), got {depth.shape} and {mask.shape}")
        m = mask & np.isfinite(depth) & (depth > 0)
        P = backproject_image(np.where(m, depth, 0.0), K)
        N, ok = normal_map(P, m, max_step_m=max_step_m)
        index = np.full(m.shape, -1, dtype=np.int64)
        index[ok] = np.arange(int(ok.sum()))
        pts = P[ok]
        return cls(
            points=pts,
            normals=N[ok],
            tree=cKDTree(pts) if pts.shape[0] else None,
            point_map=P,
            normal_map=N,
            valid=ok,
            pixel_index=index,
            mask=m,
            K=np.asarray(K, dtype=np.float64),
        )

    @property
    def num_points(self) -> int:
        return self.points.shape[0]
