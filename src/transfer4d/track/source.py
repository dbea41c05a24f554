"""Which frame becomes the source mesh, and the object mask of every frame (given, or found around the object as
tracked in the neighbouring frame)."""

from __future__ import annotations

import logging
import time
from dataclasses import replace

import numpy as np

from transfer4d.errors import InputError
from transfer4d.records import Capture
from transfer4d.track.frame_fit import project
from transfer4d.track.segment import segment_frame
from transfer4d.track.settings import AUTO_SOURCE_GRID, TrackSettings

log = logging.getLogger(__name__)

__all__ = ["resolve_source_frame", "segment_source", "segment_tracked"]


def segment_source(capture: Capture, settings: TrackSettings) -> np.ndarray:
    """(H, W) bool object mask of the source frame (capture mask where present, else depth range)."""
    s = settings.source_frame
    if s == "auto":
        s = resolve_source_frame(capture, settings)
    mask = None
    if capture.masks is not None and capture.mask_present[s]:
        mask = capture.masks[s]
    return segment_frame(
        capture.depth_m[s],
        capture.K,
        mask=mask,
        near_m=settings.near_m,
        far_m=settings.far_m,
        remove_floor=settings.remove_floor and mask is None,
        erode_px=settings.erode_px,
    )


def resolve_source_frame(capture: Capture, settings: TrackSettings) -> int:
    """The source frame of ``settings``: its index, or for ``"auto"`` the frame whose object silhouette is largest.

    A frame's silhouette is ``segment_source`` with that frame as the source (its mask where the capture has
    one, else the depth range search; ~40 ms a frame at 640×576), counted in pixels. With more than
    ``AUTO_SOURCE_GRID`` frames only a regular grid of at most that many frames is segmented, then the best
    grid frame is refined by bisection (the frames half a grid step either side of the best so far, then a
    quarter, … down to 1): exact for ≤ ``AUTO_SOURCE_GRID`` frames, otherwise the largest silhouette near the
    grid's best (≤ 30 + 2·log2(T / 30) frames segmented). Ties go to the earliest frame; a frame that cannot be
    segmented (no depth) counts as empty.

    returns : int in [0, T)
    """
    T = capture.num_frames
    if settings.source_frame != "auto":
        if not 0 <= settings.source_frame < T:
            raise InputError(f"--source-frame {settings.source_frame} is out of range: the capture has {T} frames")
        return int(settings.source_frame)
    t0 = time.perf_counter()
    sizes: dict[int, int] = {}

    def size(t: int) -> int:
        if t not in sizes:
            try:
                sizes[t] = int(np.count_nonzero(segment_source(capture, replace(settings, source_frame=t))))
            except InputError:
                sizes[t] = 0
        return sizes[t]

    step = -(-T // AUTO_SOURCE_GRID)  # ceil
    for t in range(0, T, step):
        size(t)

    def best_of(frames) -> int:
        return max(frames, key=lambda t: (sizes[t], -t))

    best = best_of(sizes)
    half = step
    while half > 1:
        half = (half + 1) // 2
        around = [t for t in (best - half, best, best + half) if 0 <= t < T]
        for t in around:
            size(t)
        best = best_of(around)
    log.info(
        "source frame auto: frame %d (%d object pixels; %d of %d frames segmented in %.2f s)",
        best,
        sizes[best],
        len(sizes),
        T,
        time.perf_counter() - t0,
    )
    return best


def segment_tracked(capture: Capture, t: int, previous_vertices: np.ndarray, settings: TrackSettings):
    """Mask of frame t: its own mask if present, else depth range + image region around the tracked object."""
    if capture.masks is not None and capture.mask_present[t]:
        return segment_frame(capture.depth_m[t], capture.K, mask=capture.masks[t], erode_px=settings.erode_px)
    z = previous_vertices[:, 2]
    near = float(z.min() - settings.range_margin_m)
    far = float(z.max() + settings.range_margin_m)
    if settings.near_m is not None:
        near = max(near, settings.near_m)
    if settings.far_m is not None:
        far = min(far, settings.far_m)
    H, W = capture.image_size
    uv, _ = project(previous_vertices, capture.K)
    pad = settings.region_margin_px
    c0, r0 = np.floor(uv.min(axis=0)).astype(int) - pad
    c1, r1 = np.ceil(uv.max(axis=0)).astype(int) + pad
    region = np.zeros((H, W), dtype=bool)
    region[max(r0, 0) : max(r1 + 1, 0), max(c0, 0) : max(c1 + 1, 0)] = True
    grow = None
    if settings.region_grow > 0:
        g = max(pad, int(np.ceil(settings.region_grow * max(r1 - r0, c1 - c0))))
        grow = np.zeros((H, W), dtype=bool)
        grow[max(r0 - g, 0) : max(r1 + g + 1, 0), max(c0 - g, 0) : max(c1 + g + 1, 0)] = True
    return segment_frame(
        capture.depth_m[t],
        capture.K,
        near_m=near,
        far_m=max(far, near + 1e-3),
        remove_floor=settings.remove_floor,
        erode_px=settings.erode_px,
        region=region,
        grow_region=grow,
        component_fraction=0.05,
    )
