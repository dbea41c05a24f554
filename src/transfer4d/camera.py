"""Pinhole camera: back-projection and projection (OpenCV frame: x right, y down, z forward; metres).

``K`` is the 3×3 intrinsic matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]; pixel ``u = (x, y)`` = (column, row),
with integer pixel centres (the pixel at column c, row r is sampled at u = (c, r)).
"""

from __future__ import annotations

import numpy as np

from transfer4d.errors import ShapeError


def _check_k(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ShapeError(f"K must be (3, 3), got {K.shape}")
    return K


def backproject_image(depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Back-project every pixel of a depth image: p = D(u)·K⁻¹[u_x, u_y, 1].

    depth_m : (H, W) depth along z in metres (0 = no reading)
    K       : (3, 3) intrinsics
    returns : (H, W, 3) float64 points in the camera frame; pixels without depth give (0, 0, 0)
    """
    K = _check_k(K)
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise ShapeError(f"depth must be (H, W), got {depth.shape}")
    H, W = depth.shape
    cols = np.arange(W, dtype=np.float64)
    rows = np.arange(H, dtype=np.float64)
    x = (cols[None, :] - K[0, 2] - K[0, 1] * (rows[:, None] - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (rows[:, None] - K[1, 2]) / K[1, 1]
    points = np.empty((H, W, 3), dtype=np.float64)
    points[..., 0] = x * depth
    points[..., 1] = y * depth
    points[..., 2] = depth
    return points


def backproject_pixels(rows: np.ndarray, cols: np.ndarray, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Back-project selected pixels.

    rows, cols : (n,) pixel row / column (integer or sub-pixel)
    depth_m    : (n,) depth in metres
    returns    : (n, 3) float64 camera-frame points
    """
    K = _check_k(K)
    rows = np.asarray(rows, dtype=np.float64)
    cols = np.asarray(cols, dtype=np.float64)
    depth = np.asarray(depth_m, dtype=np.float64)
    pix = np.stack([cols, rows, np.ones_like(cols)], axis=-1)
    rays = pix @ np.linalg.inv(K).T
    return rays * depth[:, None]


def project(points: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project camera-frame points to pixels (the one pinhole projection; lens distortion: ``io.registration``).

    points  : (n, 3) metres, z > 0 in front of the camera
    returns : uv (n, 2) float64 as (x = column, y = row), and z (n,) depth in metres; a point at or behind the
              camera (z ≤ 0) lands on the principal point, so callers test ``z > 0`` rather than meet inf/NaN
    """
    K = _check_k(K)
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ShapeError(f"points must be (n, 3), got {points.shape}")
    z = points[:, 2]
    inv_z = np.divide(1.0, z, out=np.zeros_like(z), where=z > 0)
    uv = np.empty((points.shape[0], 2))
    uv[:, 0] = (K[0, 0] * points[:, 0] + K[0, 1] * points[:, 1]) * inv_z + K[0, 2]
    uv[:, 1] = (K[1, 0] * points[:, 0] + K[1, 1] * points[:, 1]) * inv_z + K[1, 2]
    return uv, z
