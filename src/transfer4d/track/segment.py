"""Object segmentation of depth frames: mask or depth range, floor removal, largest component, erosion.

All functions are pure and vectorised over pixels (scipy.ndimage for labelling and erosion).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy import ndimage

from transfer4d.camera import backproject_image
from transfer4d.errors import InputError, ShapeError

log = logging.getLogger(__name__)

__all__ = [
    "auto_depth_range",
    "depth_continuous_components",
    "largest_component",
    "remove_floor_plane",
    "segment_frame",
]

_FOUR = ndimage.generate_binary_structure(2, 1)


def _check_depth(depth_m: np.ndarray) -> np.ndarray:
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise ShapeError(f"depth must be (H, W), got {depth.shape}")
    return depth


def largest_component(mask: np.ndarray, *, fraction: float = 1.0) -> np.ndarray:
    """Largest 4-connected component of a boolean image (and any others at least ``fraction`` of its size).

    mask     : (H, W) bool
    fraction : keep components with ≥ fraction × the largest one's pixel count (1.0 = only the largest)
    returns  : (H, W) bool (all False if ``mask`` is empty)
    """
    mask = np.asarray(mask, dtype=bool)
    labels, n = ndimage.label(mask, structure=_FOUR)
    if n <= 1:
        return mask.copy()
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    sizes[0] = 0
    if fraction >= 1.0:
        return labels == int(np.argmax(sizes))
    keep = sizes >= fraction * sizes.max()
    keep[0] = False
    return keep[labels]


def depth_continuous_components(depth_m: np.ndarray, valid: np.ndarray, *, max_step_m: float) -> np.ndarray:
    """Label pixels into components connected by 4-neighbour steps with |Δz| < ``max_step_m``.

    depth_m : (H, W) metres
    valid   : (H, W) bool — pixels taking part
    returns : (H, W) int64 labels, 0 = not valid, 1..n components
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    depth = _check_depth(depth_m)
    H, W = depth.shape
    idx = np.arange(H * W).reshape(H, W)
    rows, cols = [], []
    for a, b in (
        ((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
        ((slice(0, -1), slice(None)), (slice(1, None), slice(None))),
    ):
        ok = valid[a] & valid[b] & (np.abs(depth[a] - depth[b]) < max_step_m)
        rows.append(idx[a][ok])
        cols.append(idx[b][ok])
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    graph = coo_matrix((np.ones(r.size, dtype=np.int8), (r, c)), shape=(H * W, H * W))
    _, lab = connected_components(graph, directed=False)
    lab = lab.reshape(H, W).astype(np.int64)
    out = np.zeros((H, W), dtype=np.int64)
    if valid.any():
        _, dense = np.unique(lab[valid], return_inverse=True)
        out[valid] = dense + 1
    return out


def auto_depth_range(
    depth_m: np.ndarray, *, margin_m: float = 0.05, max_step_m: float = 0.05
) -> tuple[float, float]:
    """Depth range of the object in a frame: the largest depth-continuous component, widened by ``margin_m``.

    depth_m : (H, W) metres, 0 = no reading
    returns : (near_m, far_m)
    """
    depth = _check_depth(depth_m)
    valid = depth > 0
    if not valid.any():
        raise InputError("source frame has no depth readings; cannot segment the object")
    labels = depth_continuous_components(depth, valid, max_step_m=max_step_m)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    comp = labels == int(np.argmax(sizes))
    z = depth[comp]
    return float(z.min() - margin_m), float(z.max() + margin_m)


def remove_floor_plane(
    points: np.ndarray,
    mask: np.ndarray,
    *,
    threshold_m: float = 0.02,
    min_fraction: float = 0.2,
    iterations: int = 200,
    seed: int = 0,
) -> np.ndarray:
    """Remove a dominant plane (RANSAC) from a mask if it holds at least ``min_fraction`` of the pixels.

    The plane must also be seen roughly edge-on or below the object: any dominant plane is removed, which is
    what a floor in a depth range is. Returns the mask unchanged when no plane is dominant.

    points  : (H, W, 3) camera-frame points (metres)
    mask    : (H, W) bool
    returns : (H, W) bool
    """
    mask = np.asarray(mask, dtype=bool)
    P = points[mask]
    n = P.shape[0]
    if n < 100:
        return mask.copy()
    rng = np.random.default_rng(seed)
    sample = P[rng.choice(n, size=min(n, 20000), replace=False)]
    tri = sample[rng.integers(0, sample.shape[0], size=(iterations, 3))]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    good = length > 1e-12
    if not good.any():
        return mask.copy()
    normal = normal[good] / length[good, None]
    offset = np.einsum("ki,ki->k", normal, tri[good, 0])
    # inlier counts of every hypothesis on the sample, in one matrix product (iterations × samples)
    counts = (np.abs(sample @ normal.T - offset[None, :]) < threshold_m).sum(axis=0)
    best = int(np.argmax(counts))
    if counts[best] < min_fraction * sample.shape[0]:
        return mask.copy()
    # refine the plane by least squares on its inliers
    inl = np.abs(P @ normal[best] - offset[best]) < threshold_m
    centre = P[inl].mean(axis=0)
    _, _, vt = np.linalg.svd(P[inl] - centre, full_matrices=False)
    nrm = vt[2]
    dist = np.abs((points - centre) @ nrm)
    out = mask & ~(dist < threshold_m)
    log.info("floor plane removed: %d of %d pixels", int(mask.sum() - out.sum()), int(mask.sum()))
    return out


def segment_frame(
    depth_m: np.ndarray,
    K: np.ndarray,
    *,
    mask: np.ndarray | None = None,
    near_m: float | None = None,
    far_m: float | None = None,
    remove_floor: bool = False,
    erode_px: int = 1,
    component_fraction: float = 1.0,
    region: np.ndarray | None = None,
    grow_region: np.ndarray | None = None,
) -> np.ndarray:
    """Object mask of one depth frame.

    Order: valid depth ∧ (``mask`` if given, else near ≤ z ≤ far), ∧ ``region`` if given, optional floor
    plane removal (RANSAC), the largest 4-connected component (plus any others of at least
    ``component_fraction`` of its size), then erosion of the border by
    ``erode_px`` pixels (removes flying pixels at depth edges).

    depth_m : (H, W) metres, 0 = no reading
    K       : (3, 3) intrinsics (used for floor removal)
    mask    : (H, W) bool object mask, or None
    near_m, far_m : depth range in metres (used when ``mask`` is None; auto from this frame when None)
    region  : (H, W) bool, optional image region the object must lie in (e.g. around the tracked object)
    grow_region : (H, W) bool, optional wider region (containing ``region``): with it, ``region`` only seeds
              the object — every 4-connected piece of the depth-range mask inside ``grow_region`` that
              overlaps ``region`` is kept whole, so an object that moved beyond the predicted region
              (frames far apart) is not cut at the region's border
    returns : (H, W) bool
    """
    depth = _check_depth(depth_m)
    valid = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != depth.shape:
            raise ShapeError(f"mask must be {depth.shape}, got {mask.shape}")
        m = valid & mask
    else:
        if near_m is None or far_m is None:
            auto_near, auto_far = auto_depth_range(depth)
            near_m = auto_near if near_m is None else near_m
            far_m = auto_far if far_m is None else far_m
        if not far_m > near_m:
            raise InputError(f"depth range is empty: near {near_m} m ≥ far {far_m} m")
        m = valid & (depth >= near_m) & (depth <= far_m)
    if region is not None and grow_region is not None:
        m &= np.asarray(grow_region, dtype=bool)
        labels, n = ndimage.label(m, structure=_FOUR)
        keep = np.zeros(n + 1, dtype=bool)
        keep[np.unique(labels[m & np.asarray(region, dtype=bool)])] = True
        keep[0] = False
        m = keep[labels]
    elif region is not None:
        m &= np.asarray(region, dtype=bool)
    if remove_floor:
        m = remove_floor_plane(backproject_image(depth, K), m)
    m = largest_component(m, fraction=component_fraction)
    if erode_px > 0:
        m = ndimage.binary_erosion(m, structure=_FOUR, iterations=int(erode_px))
    return m
