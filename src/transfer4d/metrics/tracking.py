"""Tracking metrics — pure functions on arrays.

- silhouette IoU between a rendered and an input mask;
- DIC, the depth inverse cost: mean over the union of both silhouettes of (1/D − 1/D̂)², background counted as
  infinite depth (1/D = 0). Units: 1/m² (inverse depth in 1/m, squared);
- tracking error against ground truth: each tracked source vertex has a pixel of the source frame, hence a
  point on the complete GT mesh (face + barycentrics under that pixel); its true position at frame t is the
  same face and barycentrics on ``gt.vertices[t]``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from transfer4d.camera import project
from transfer4d.errors import ShapeError

__all__ = [
    "depth_inverse_cost",
    "mask_iou",
    "render_sequence_masks",
    "silhouette_iou",
    "silhouette_metrics",
    "tracking_error",
    "true_trajectory",
]


def silhouette_iou(rendered_mask: np.ndarray, input_mask: np.ndarray) -> float:
    """Intersection over union of two (H, W) bool masks; 1.0 when both are empty."""
    a = np.asarray(rendered_mask, dtype=bool)
    b = np.asarray(input_mask, dtype=bool)
    if a.shape != b.shape:
        raise ShapeError(f"masks must have the same shape, got {a.shape} and {b.shape}")
    union = np.count_nonzero(a | b)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(a & b) / union)


def mask_iou(mask: np.ndarray, truth: np.ndarray, *, band_px: int = 2) -> float:
    """IoU of a segmentation ``mask`` against the ``truth`` (H, W) bool, pixels within ``band_px`` of the true
    boundary excluded (the tracker erodes masks by a pixel and sensors lose edge pixels: neither is a
    segmentation error); 1.0 when both are empty there."""
    from scipy import ndimage

    truth = np.asarray(truth, dtype=bool)
    band = ndimage.binary_dilation(truth, iterations=band_px) & ~ndimage.binary_erosion(truth, iterations=band_px)
    return silhouette_iou(np.asarray(mask, dtype=bool) & ~band, truth & ~band)


def depth_inverse_cost(
    rendered_depth_m: np.ndarray,
    input_depth_m: np.ndarray,
    rendered_mask: np.ndarray | None = None,
    input_mask: np.ndarray | None = None,
) -> float:
    """DIC in 1/m²: mean over the union of both silhouettes of (1/D − 1/D̂)², with 1/D = 0 off a silhouette.

    rendered_depth_m, input_depth_m : (H, W) metres (0 = none)
    rendered_mask, input_mask       : (H, W) bool silhouettes (default: depth > 0)
    returns : float (0.0 when both silhouettes are empty)
    """
    d1 = np.asarray(rendered_depth_m, dtype=np.float64)
    d2 = np.asarray(input_depth_m, dtype=np.float64)
    if d1.shape != d2.shape:
        raise ShapeError(f"depth images must have the same shape, got {d1.shape} and {d2.shape}")
    m1 = d1 > 0 if rendered_mask is None else np.asarray(rendered_mask, dtype=bool) & (d1 > 0)
    m2 = d2 > 0 if input_mask is None else np.asarray(input_mask, dtype=bool) & (d2 > 0)
    union = m1 | m2
    if not union.any():
        return 0.0
    inv1 = np.divide(1.0, d1, out=np.zeros_like(d1), where=m1)
    inv2 = np.divide(1.0, d2, out=np.zeros_like(d2), where=m2)
    return float(np.mean((inv1[union] - inv2[union]) ** 2))


def true_trajectory(
    vertex_pixel: np.ndarray,
    pixel_face: np.ndarray,
    pixel_bary: np.ndarray,
    faces: np.ndarray,
    vertices_TV3: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """True positions of source-frame pixels through a GT mesh sequence.

    vertex_pixel : (n, 2) int (row, column) in the source frame; a row with a negative entry (a vertex that did
                   not come from the source frame, e.g. added by fusion) has no truth
    pixel_face   : (H, W) int — GT face under each pixel of the source frame, −1 = none
    pixel_bary   : (H, W, 3) — barycentrics in that face
    faces        : (F, 3) GT faces
    vertices_TV3 : (T, Vgt, 3) GT vertices per frame
    returns      : trajectory (T, n, 3) float64 (NaN where no face or no pixel) and has_truth (n,) bool
    """
    px = np.asarray(vertex_pixel, dtype=np.int64)
    in_frame = (px >= 0).all(axis=1)  # −1 would wrap to the last row / column
    px = np.where(in_frame[:, None], px, 0)
    face = np.asarray(pixel_face)[px[:, 0], px[:, 1]].astype(np.int64)
    bary = np.asarray(pixel_bary)[px[:, 0], px[:, 1]].astype(np.float64)  # pick, then widen: (n, 3) only
    ok = in_frame & (face >= 0)
    V = np.asarray(vertices_TV3, dtype=np.float64)
    tri = np.asarray(faces, dtype=np.int64)[np.where(ok, face, 0)]  # (n, 3)
    traj = np.empty((V.shape[0], px.shape[0], 3))
    for t in range(V.shape[0]):  # per frame keeps memory at (n, 3, 3), not (T, n, 3, 3)
        traj[t] = np.einsum("nk,nka->na", bary, V[t][tri])
    traj[:, ~ok] = np.nan
    return traj, ok


def tracking_error(
    trajectory: np.ndarray, true_traj: np.ndarray, *, bbox_diag_m: float | None = None
) -> dict:
    """Distance between tracked and true positions over all vertices (with truth) and frames.

    trajectory, true_traj : (T, n, 3) metres; NaN rows in ``true_traj`` are ignored
    bbox_diag_m           : GT bounding-box diagonal for the relative error (None: from ``true_traj``)
    returns : dict track_err_mean_m, track_err_median_m, track_err_rel, bbox_diag_m, per_frame (T,) list
    """
    a = np.asarray(trajectory)
    b = np.asarray(true_traj)
    if a.shape != b.shape:
        raise ShapeError(f"trajectories must have the same shape, got {a.shape} and {b.shape}")
    d = np.empty(a.shape[:-1])  # (T, n); frame by frame: no (T, n, 3) difference array
    for t in range(a.shape[0]):
        d[t] = np.linalg.norm(a[t].astype(np.float64) - b[t], axis=-1)
    ok = np.isfinite(d)
    if bbox_diag_m is None:
        pts = b[np.isfinite(b).all(-1)]
        bbox_diag_m = float(np.linalg.norm(pts.max(0) - pts.min(0))) if pts.size else float("nan")
    if not ok.any():
        return {
            "track_err_mean_m": float("nan"),
            "track_err_median_m": float("nan"),
            "track_err_rel": float("nan"),
            "bbox_diag_m": bbox_diag_m,
            "per_frame": [],
        }
    mean = float(d[ok].mean())
    per_frame = [float(row[m].mean()) if m.any() else float("nan") for row, m in zip(d, ok, strict=True)]
    return {
        "track_err_mean_m": mean,
        "track_err_median_m": float(np.median(d[ok])),
        "track_err_rel": mean / bbox_diag_m if bbox_diag_m and bbox_diag_m > 0 else float("nan"),
        "bbox_diag_m": float(bbox_diag_m),
        "per_frame": per_frame,
    }


def render_sequence_masks(
    trajectory: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    height: int,
    width: int,
    *,
    splat_vertices: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render a tracked mesh at every frame (z-buffer of its triangles).

    A depth mesh's boundary vertices sit exactly on pixel centres, which an exact rasteriser covers or misses
    by rounding; with ``splat_vertices`` every vertex also marks the pixel it projects to (depth = its z where
    no triangle was rendered), so the rendered silhouette of an untouched source mesh equals its pixels.

    trajectory : (T, V, 3) vertex positions per frame, metres
    faces      : (F, 3)
    returns    : depth (T, H, W) float32 metres (0 = none) and mask (T, H, W) bool
    """
    from transfer4d.render.rasterize import rasterize

    traj = np.asarray(trajectory, dtype=np.float64)
    T = traj.shape[0]
    depth = np.zeros((T, height, width), dtype=np.float32)
    mask = np.zeros((T, height, width), dtype=bool)
    for t in range(T):  # frame by frame: no (T, H, W, 3) barycentric buffer
        raster = rasterize(traj[t], faces, K, height, width)
        depth[t] = raster.depth_m
        mask[t] = raster.face_id >= 0
        if progress is not None:
            progress(t + 1, T)
    if splat_vertices:
        for t in range(T):
            uv, z = project(traj[t], K)
            col = np.rint(uv[:, 0]).astype(np.int64, copy=False)
            row = np.rint(uv[:, 1]).astype(np.int64, copy=False)
            ok = (z > 0) & (col >= 0) & (col < width) & (row >= 0) & (row < height)
            row, col, z = row[ok], col[ok], z[ok]
            empty = ~mask[t, row, col]
            zbuf = np.full((height, width), np.inf)
            np.minimum.at(zbuf, (row[empty], col[empty]), z[empty])
            fill = np.isfinite(zbuf)
            depth[t][fill] = zbuf[fill]
            mask[t] |= fill
    return depth, mask


def silhouette_metrics(
    rendered_depth: np.ndarray, rendered_mask: np.ndarray, input_depth: np.ndarray, input_mask: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame IoU and DIC (1/m²) of (T, H, W) rendered vs input depth and masks. Returns (T,), (T,)."""
    T = rendered_mask.shape[0]
    iou = np.array([silhouette_iou(rendered_mask[t], input_mask[t]) for t in range(T)])
    dic = np.array(
        [
            depth_inverse_cost(rendered_depth[t], input_depth[t], rendered_mask[t], input_mask[t])
            for t in range(T)
        ]
    )
    return iou, dic
