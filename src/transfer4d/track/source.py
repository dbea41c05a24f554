"""Which frame becomes the source mesh, and the object mask of every frame: given, or found in the scene (the
source frame: ``segment.select_object`` on ``scene.SceneModel``'s foreground), or around the object as tracked
in the neighbouring frame (``segment_tracked``)."""

from __future__ import annotations

import logging
import time
from dataclasses import replace

import numpy as np

from transfer4d.camera import backproject_pixels, project
from transfer4d.errors import InputError
from transfer4d.records import Capture
from transfer4d.track.scene import SceneModel, build_scene, depth_tolerance
from transfer4d.track.segment import (
    ObjectChoice,
    OtherObjects,
    depth_window,
    other_object_pixels,
    segment_frame,
    select_object,
)
from transfer4d.track.settings import AUTO_SOURCE_GRID, TrackSettings

log = logging.getLogger(__name__)

__all__ = ["resolve_source_frame", "scene_of", "segment_sequence", "segment_source", "segment_tracked"]


def scene_of(capture: Capture, settings: TrackSettings) -> SceneModel | None:
    """The capture's scene model (``track.scene``), or None when every frame has its mask (nothing to find)."""
    if capture.masks is not None and capture.mask_present.all():
        return None
    return build_scene(
        capture.depth_m,
        capture.K,
        remove_planes=settings.remove_planes,
        background_m=capture.background_m,
        background_source=capture.background_source or None,
        seed=settings.seed,
    )


def _has_mask(capture: Capture, t: int) -> bool:
    return capture.masks is not None and bool(capture.mask_present[t])


def _masked(capture: Capture, t: int, settings: TrackSettings) -> ObjectChoice:
    mask = segment_frame(capture.depth_m[t], mask=capture.masks[t], erode_px=settings.erode_px)
    return ObjectChoice(mask=mask, report={"rule": "mask", "pixels": int(mask.sum())})


def _in_scene(capture: Capture, t: int, settings: TrackSettings, scene: SceneModel) -> ObjectChoice:
    depth = capture.depth_m[t]
    return select_object(
        depth,
        scene.foreground(depth, capture.K),
        scene.moving(depth),
        pick=settings.pick,
        near_m=settings.near_m,
        far_m=settings.far_m,
        erode_px=settings.erode_px,
        max_step_m=settings.max_edge_m,
    )


def segment_source(capture: Capture, settings: TrackSettings, scene: SceneModel | None = None) -> ObjectChoice:
    """The object of the source frame: its mask where the capture has one, else found in the scene (``scene``:
    ``scene_of(capture, settings)``, built here when None)."""
    s = settings.source_frame
    if s == "auto":
        s = resolve_source_frame(capture, settings, scene)
    if _has_mask(capture, s):
        return _masked(capture, s, settings)
    return _in_scene(capture, s, settings, scene if scene is not None else scene_of(capture, settings))


def segment_sequence(
    capture: Capture, settings: TrackSettings, scene: SceneModel | None = None, progress=None
) -> tuple[np.ndarray, list[dict]]:
    """Object masks of every frame without tracking (``t4d info --segment``): the source frame's as the tracker
    finds it, then outwards frame by frame as the tracker segments a frame (``segment_tracked``), with the
    neighbouring frame's object pixels standing in for the tracked vertices there.

    returns : masks (T, H, W) bool, and one report per frame (the source frame's ``ObjectChoice.report``; for the
              others ``rule`` "mask", "previous frame" or "none" and their ``pixels``)
    """
    T = capture.num_frames
    scene = scene if scene is not None else scene_of(capture, settings)
    s = resolve_source_frame(capture, settings, scene)
    source = segment_source(capture, replace(settings, source_frame=s), scene)
    masks = np.zeros((T,) + capture.image_size, dtype=bool)
    masks[s] = source.mask
    reports: list[dict] = [{} for _ in range(T)]
    reports[s] = source.report
    order = [(t, t - 1) for t in range(s + 1, T)] + [(t, t + 1) for t in range(s - 1, -1, -1)]
    if progress is not None:
        progress(1, T)
    for done, (t, prev) in enumerate(order, start=2):
        if _has_mask(capture, t):
            choice = _masked(capture, t, settings)
            masks[t], reports[t] = choice.mask, choice.report
        elif not masks[prev].any():
            reports[t] = {"rule": "none", "pixels": 0}
        else:
            rows, cols = np.nonzero(masks[prev])
            points = backproject_pixels(rows, cols, capture.depth_m[prev][rows, cols], capture.K)
            masks[t] = segment_tracked(capture, t, points, settings, scene, source.others)
            reports[t] = {"rule": "previous frame" if masks[t].any() else "none", "pixels": int(masks[t].sum())}
        if progress is not None:
            progress(done, T)
    return masks, reports


def resolve_source_frame(capture: Capture, settings: TrackSettings, scene: SceneModel | None = None) -> int:
    """The source frame of ``settings``: its index, or for ``"auto"`` the frame whose object silhouette is largest.

    A frame's silhouette is ``segment_source`` with that frame as the source (its mask where the capture has
    one, else the object found in the scene; ~55 ms a frame at 640×576, after the scene's 0.6 s), counted in
    pixels. With more than ``AUTO_SOURCE_GRID`` frames only a regular grid of at most that many frames is
    segmented, then the best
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
    scene = scene if scene is not None else scene_of(capture, settings)

    def size(t: int) -> int:
        if t not in sizes:
            try:
                choice = segment_source(capture, replace(settings, source_frame=t), scene)
                sizes[t] = int(np.count_nonzero(choice.mask))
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


def segment_tracked(
    capture: Capture,
    t: int,
    previous_vertices: np.ndarray,
    settings: TrackSettings,
    scene: SceneModel | None = None,
    others: OtherObjects | None = None,
) -> np.ndarray:
    """Mask of frame t: its own mask if present, else the scene's foreground within the depth range and image
    region around the tracked object, less the pieces that are the source frame's ``others`` again (where one
    was, at its depth, and not where the tracked object is predicted: ``segment.other_object_pixels``)."""
    if _has_mask(capture, t):
        return _masked(capture, t, settings).mask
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
    depth = capture.depth_m[t]
    far = max(far, near + 1e-3)
    foreground = None if scene is None else scene.foreground(depth, capture.K)
    if others is not None:
        candidate = (depth >= near) & (depth <= far) & (grow if grow is not None else region)
        if foreground is not None:
            candidate &= foreground
        cols, rows = np.round(uv).astype(int).T
        lo, hi = depth_window(rows, cols, z.astype(np.float32), (H, W), pad)
        margin = settings.range_margin_m
        supported = (depth >= lo - margin) & (depth <= hi + margin)
        # an other object is where it was to within the depth noise (it may sway): the animal can pass close by
        noise = 2.0 * depth_tolerance(depth, scene.tolerance_m if scene is not None else 0.02)
        drop = other_object_pixels(
            depth, candidate, others, supported, margin_m=noise, max_step_m=settings.max_edge_m
        )
        foreground = ~drop if foreground is None else foreground & ~drop
    return segment_frame(
        depth,
        near_m=near,
        far_m=far,
        foreground=foreground,
        erode_px=settings.erode_px,
        region=region,
        grow_region=grow,
        component_fraction=0.05,
    )
