"""Object segmentation of depth frames: mask or depth range, the scene's foreground, largest component, erosion;
and the choice of the object among the scene's components (``select_object``, see ``track.scene``).

All functions are pure and vectorised over pixels (scipy.ndimage for labelling and erosion).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from transfer4d.errors import InputError, ShapeError
from transfer4d.track.scene import sensor_window, side_bands

log = logging.getLogger(__name__)

__all__ = [
    "auto_depth_range",
    "depth_continuous_components",
    "largest_component",
    "ObjectChoice",
    "OtherObjects",
    "depth_window",
    "other_object_pixels",
    "segment_frame",
    "select_object",
]

_FOUR = ndimage.generate_binary_structure(2, 1)
MOTION_SHARE = 0.01  # the subject's moving pixels are at least this share of all the foreground's
BORDER_DISCOUNT = 0.25  # share of its pixels that a component reaching several image sides counts for
OTHER_SHARE = 0.1  # an other object (kept out of later frames) has at least this share of the object's pixels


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


def segment_frame(
    depth_m: np.ndarray,
    *,
    mask: np.ndarray | None = None,
    near_m: float | None = None,
    far_m: float | None = None,
    foreground: np.ndarray | None = None,
    erode_px: int = 1,
    component_fraction: float = 1.0,
    region: np.ndarray | None = None,
    grow_region: np.ndarray | None = None,
) -> np.ndarray:
    """Object mask of one depth frame.

    Order: valid depth ∧ (``mask`` if given, else near ≤ z ≤ far ∧ ``foreground``), ∧ ``region`` if given, the
    largest 4-connected component (plus any others of at least ``component_fraction`` of its size), then
    erosion of the border by ``erode_px`` pixels (removes flying pixels at depth edges).

    depth_m : (H, W) metres, 0 = no reading
    mask    : (H, W) bool object mask, or None
    foreground : (H, W) bool, where the object can be when there is no mask (``SceneModel.foreground``: off the
              floor and walls, in front of a given background), or None (anywhere)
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
        if foreground is not None:
            m &= np.asarray(foreground, dtype=bool)
    if region is not None and grow_region is not None:
        m &= np.asarray(grow_region, dtype=bool)
        labels, n = ndimage.label(m, structure=_FOUR)
        keep = np.zeros(n + 1, dtype=bool)
        keep[np.unique(labels[m & np.asarray(region, dtype=bool)])] = True
        keep[0] = False
        m = keep[labels]
    elif region is not None:
        m &= np.asarray(region, dtype=bool)
    m = largest_component(m, fraction=component_fraction)
    if erode_px > 0:
        m = ndimage.binary_erosion(m, structure=_FOUR, iterations=int(erode_px))
    return m


@dataclass(frozen=True)
class ObjectChoice:
    """The object found in a frame without a mask (``select_object``).

    mask   : (H, W) bool — the object (eroded like ``segment_frame``'s)
    report : what was chosen and why, for ``track_metrics.json`` and ``t4d info``: ``rule`` ("pick", "moving",
             "largest"), the chosen component's ``pixels``, ``depth_range_m``, ``moving_px``, ``border_sides``, and
             the ``rejected`` larger components with their reason
    others : the rejected components (at least the minimum object size), to keep them out of later frames
    """

    mask: np.ndarray
    report: dict
    others: OtherObjects | None = None


def depth_edges(depth_m: np.ndarray, max_step_m: float, *, width_px: int = 2) -> np.ndarray:
    """(H, W) bool: pixels within ``width_px`` of a depth discontinuity (a 4-neighbour step of ≥ ``max_step_m``, or
    a neighbour without a reading), where sensors flicker between the near and the far surface."""
    valid = depth_m > 0
    edge = np.zeros(depth_m.shape, dtype=bool)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(0, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        jump = (valid[a] != valid[b]) | (valid[a] & valid[b] & (np.abs(depth_m[a] - depth_m[b]) >= max_step_m))
        edge[a] |= jump
        edge[b] |= jump
    return ndimage.binary_dilation(edge, structure=_FOUR, iterations=max(width_px - 1, 0)) if width_px > 1 else edge


def _components(depth: np.ndarray, foreground: np.ndarray, moving: np.ndarray, max_step_m: float):
    """Depth-continuous components of the foreground with their size, depth range, moving pixels (away from depth
    edges, ``depth_edges``: edge flicker is not motion) and how many image sides they reach (a pixel within 3 px of
    the side of the sensor's window, ``scene.sensor_window``)."""
    window = sensor_window(depth > 0)
    labels = depth_continuous_components(depth, foreground, max_step_m=max_step_m)
    n = int(labels.max())
    flat = labels.ravel()
    sizes = np.bincount(flat, minlength=n + 1)
    steady = moving & ~depth_edges(depth, max_step_m)
    moving_px = np.bincount(flat, weights=steady.ravel().astype(np.float64), minlength=n + 1)
    z = depth.ravel()
    zmin = np.full(n + 1, np.inf)
    zmax = np.full(n + 1, -np.inf)
    np.minimum.at(zmin, flat, z)
    np.maximum.at(zmax, flat, z)
    sides = np.zeros(n + 1, dtype=np.int64)
    for band in side_bands(labels, window, 3):
        sides[np.unique(band)] += 1
    stats = [
        {
            "label": label,
            "pixels": int(sizes[label]),
            "depth_range_m": [round(float(zmin[label]), 3), round(float(zmax[label]), 3)],
            "moving_px": int(moving_px[label]),
            "border_sides": int(sides[label]),
        }
        for label in range(1, n + 1)
    ]
    return labels, stats


def _picked_label(labels: np.ndarray, pick: tuple[int, int], radius_px: int = 5) -> int:
    """The component under pixel ``pick`` (row, col), or the nearest one within ``radius_px`` (a click on an edge)."""
    H, W = labels.shape
    row, col = pick
    if not (0 <= row < H and 0 <= col < W):
        raise InputError(f"--pick {row},{col} is outside the {W}×{H} image (ROW,COL, from 0)")
    r0, c0 = max(row - radius_px, 0), max(col - radius_px, 0)
    window = labels[r0 : row + radius_px + 1, c0 : col + radius_px + 1]
    if not (window > 0).any():
        raise InputError(
            f"--pick {row},{col}: no object there in the source frame (no depth, or the floor, a wall or the "
            "background); pick a pixel on the animal"
        )
    rr, cc = np.nonzero(window > 0)
    nearest = np.argmin((rr + r0 - row) ** 2 + (cc + c0 - col) ** 2)
    return int(window[rr[nearest], cc[nearest]])


def _choose(stats: list[dict], min_pixels: int) -> tuple[dict, str, list[dict]]:
    """The subject among the components (see ``track.scene``): the one with the most moving pixels, else (nothing
    moves) the largest; a component that reaches several image sides counts ``BORDER_DISCOUNT`` of its pixels,
    because furniture in a corner does — but an animal close to the camera fills the view and still wins."""
    big = [c for c in stats if c["pixels"] >= min_pixels] or stats

    def weight(c: dict) -> float:
        return BORDER_DISCOUNT if c["border_sides"] > 1 else 1.0

    # motion counts where it is more than noise: 2% of the piece itself and 1% of everything in front of the room
    # (a camera that barely moved relative to the scene gives a few stray pixels, not a subject)
    least = max(30.0, MOTION_SHARE * sum(c["pixels"] for c in big))
    movers = [c for c in big if c["moving_px"] >= max(least, 0.02 * c["pixels"])]
    if movers:
        chosen, rule = max(movers, key=lambda c: (weight(c) * c["moving_px"], c["pixels"])), "moving"
    else:
        chosen, rule = max(big, key=lambda c: weight(c) * c["pixels"]), "largest"
    rejected = []
    for c in sorted(big, key=lambda c: -c["pixels"]):
        if c is chosen:
            continue
        if rule == "moving":
            reason = "moves less" if c in movers else "does not move"
        else:
            reason = "smaller"
        if c["border_sides"] > 1:
            reason += f", reaches {c['border_sides']} image sides"
        rejected.append({**c, "reason": reason})
    return chosen, rule, rejected


def select_object(
    depth_m: np.ndarray,
    foreground: np.ndarray,
    moving: np.ndarray,
    *,
    pick: tuple[int, int] | None = None,
    near_m: float | None = None,
    far_m: float | None = None,
    erode_px: int = 1,
    margin_m: float = 0.05,
    max_step_m: float = 0.05,
    others_radius_px: int = 12,
) -> ObjectChoice:
    """The object in a frame without a mask: one depth-continuous component of the foreground, grown into the
    whole 4-connected blob within its depth range (± ``margin_m``), so that legs in front of the body (a depth step)
    stay with it.

    The component: the one under ``pick`` (row, col), else the rule of ``_choose``. Components of at
    least ``OTHER_SHARE`` of the object's size that it did not take in are its ``others`` (within
    ``others_radius_px``).

    depth_m    : (H, W) metres
    foreground : (H, W) bool — ``SceneModel.foreground`` (∧ near/far when given)
    moving     : (H, W) bool — ``SceneModel.moving``
    near_m, far_m : a depth range given by the user, used instead of the chosen component's
    returns    : ObjectChoice
    """
    depth = _check_depth(depth_m)
    fg = np.asarray(foreground, dtype=bool) & (depth > 0)
    if near_m is not None:
        fg &= depth >= near_m
    if far_m is not None:
        fg &= depth <= far_m
    if not fg.any():
        raise InputError("no object left to segment: every pixel is without depth, outside --near/--far or scene")
    labels, stats = _components(depth, fg, moving, max_step_m)
    min_pixels = max(50, int(5e-4 * depth.size))
    rejected: list[dict] = []
    if pick is not None:
        chosen_labels, rule = [_picked_label(labels, pick)], "pick"
    else:
        chosen, rule, rejected = _choose(stats, min_pixels)
        chosen_labels = [chosen["label"]]
    seed = np.isin(labels, chosen_labels)
    z = depth[seed]
    lo = z.min() - margin_m if near_m is None else near_m
    hi = z.max() + margin_m if far_m is None else far_m
    blobs, _ = ndimage.label(fg & (depth >= lo) & (depth <= hi), structure=_FOUR)
    keep = np.unique(blobs[seed])
    mask = np.isin(blobs, keep[keep > 0])
    chosen_stats = [stats[k - 1] for k in chosen_labels]
    # components that the grown object took in (legs behind a depth step) were not rejected
    inside = set(np.unique(labels[mask]).tolist())
    rejected = [c for c in rejected if c["label"] not in inside]
    other_labels = np.zeros(len(stats) + 1, dtype=bool)
    # an other object is a sizeable piece (a bystander, furniture): small ones are more likely the animal's own
    # (a far leg behind a depth step), which later frames should be free to take in
    big = max(min_pixels, OTHER_SHARE * int(mask.sum()))
    other_labels[[c["label"] for c in stats if c["pixels"] >= big and c["label"] not in inside]] = True
    others = OtherObjects.from_labels(depth, labels, other_labels, others_radius_px) if other_labels.any() else None
    rejected = [{k: v for k, v in c.items() if k != "label"} for c in rejected][:5]
    if erode_px > 0:
        mask = ndimage.binary_erosion(mask, structure=_FOUR, iterations=int(erode_px))
    if not mask.any():
        raise InputError("the object is gone after --erode; use a smaller --erode or check the depth frames")
    report = {
        "rule": rule,
        "pixels": int(mask.sum()),
        "depth_range_m": [round(float(depth[mask].min()), 3), round(float(depth[mask].max()), 3)],
        "moving_px": int(sum(c["moving_px"] for c in chosen_stats)),
        "border_sides": max(c["border_sides"] for c in chosen_stats),
        "components": len(stats),
        "rejected": rejected,
    }
    return ObjectChoice(mask=mask, report=report, others=others)


@dataclass(frozen=True)
class OtherObjects:
    """Objects beside the subject in the source frame (a bystander, furniture): where they were, how deep.

    depth_lo_m, depth_hi_m : (H, W) float32 metres — per pixel, the depth range of the other objects found within
                             ``radius_px`` of it (+inf / −inf where there are none), so that one that sways in
                             place is still covered in later frames
    """

    depth_lo_m: np.ndarray
    depth_hi_m: np.ndarray

    @classmethod
    def from_labels(cls, depth: np.ndarray, labels: np.ndarray, keep: np.ndarray, radius_px: int) -> OtherObjects:
        """From the components ``keep`` (bool per label, 0 = none) of a labelled frame."""
        lo = np.full(depth.shape, np.inf, dtype=np.float32)
        hi = np.full(depth.shape, -np.inf, dtype=np.float32)
        on = keep[labels]
        if on.any():
            n = labels.max() + 1
            zmin = np.full(n, np.inf)
            zmax = np.full(n, -np.inf)
            np.minimum.at(zmin, labels[on], depth[on])
            np.maximum.at(zmax, labels[on], depth[on])
            lo[on], hi[on] = zmin[labels[on]], zmax[labels[on]]
            size = 2 * radius_px + 1
            lo = ndimage.minimum_filter(lo, size=size)
            hi = ndimage.maximum_filter(hi, size=size)
        return cls(depth_lo_m=lo, depth_hi_m=hi)

    def explains(self, depth_m: np.ndarray, margin_m: float | np.ndarray) -> np.ndarray:
        """(H, W) bool: pixels where an other object was, at its depth (± ``margin_m``, metres or per pixel)."""
        return (depth_m >= self.depth_lo_m - margin_m) & (depth_m <= self.depth_hi_m + margin_m)


def depth_window(
    rows: np.ndarray, cols: np.ndarray, z: np.ndarray, shape: tuple[int, int], radius_px: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the depth range of the points (pixel ``rows``, ``cols``, depth ``z`` (n,)) within ``radius_px``
    (a square window): (lo, hi) (H, W) float32, +inf / −inf where there are none."""
    lo = np.full(shape, np.inf, dtype=np.float32)
    hi = np.full(shape, -np.inf, dtype=np.float32)
    inside = (rows >= 0) & (rows < shape[0]) & (cols >= 0) & (cols < shape[1])
    np.minimum.at(lo, (rows[inside], cols[inside]), z[inside])
    np.maximum.at(hi, (rows[inside], cols[inside]), z[inside])
    size = 2 * radius_px + 1
    return ndimage.minimum_filter(lo, size=size), ndimage.maximum_filter(hi, size=size)


def other_object_pixels(
    depth_m: np.ndarray,
    candidate: np.ndarray,
    others: OtherObjects,
    supported: np.ndarray,
    *,
    margin_m: float | np.ndarray,
    max_step_m: float,
) -> np.ndarray:
    """(H, W) bool: the depth-continuous components of ``candidate`` that are an other object again: at least half
    of their pixels where one was (``OtherObjects.explains``) and less than half ``supported`` (where the tracked
    object is predicted to be, at that depth)."""
    explained = others.explains(depth_m, margin_m)
    if not (explained & candidate).any():
        return np.zeros(depth_m.shape, dtype=bool)
    labels = depth_continuous_components(depth_m, candidate, max_step_m=max_step_m)
    flat = labels.ravel()
    n = int(labels.max()) + 1
    size = np.maximum(np.bincount(flat, minlength=n), 1)
    share_other = np.bincount(flat, weights=explained.ravel().astype(np.float64), minlength=n) / size
    share_support = np.bincount(flat, weights=supported.ravel().astype(np.float64), minlength=n) / size
    drop = (share_other >= 0.5) & (share_support < 0.5)
    drop[0] = False
    return drop[labels]
