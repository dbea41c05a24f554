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
from transfer4d.track.settings import AUTO_SOURCE_GRID, AUTO_SOURCE_MARGIN, TrackSettings

log = logging.getLogger(__name__)

__all__ = [
    "resolve_source_frame",
    "scene_of",
    "segment_sequence",
    "segment_source",
    "segment_tracked",
    "silhouette_medoid_scores",
]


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
    """The source frame of ``settings``: its index, or for ``"auto"`` the medoid of the object's silhouettes,
    unless frame 0 is about as good.

    The medoid is the frame whose silhouette, moved so that its centroid is at the image centre, overlaps those
    of the other frames most (mean IoU, ``silhouette_medoid_scores``): the pose nearest to every other pose, so
    that each frame's fit starts from a shape like its own. A first frame in an odd pose (a head turned aside
    before eleven frames facing the camera, a walk into view) would otherwise be the model every frame is
    fitted from: on the real suite with colour the medoid took the median tracking error from 0.0107 to 0.0062
    at the file's rate and from 0.0240 to 0.0082 with every second frame dropped (the largest silhouette, tried
    first, did worse; docs/benchmarks.md). Silhouettes are not rescaled: a frame where the object is small (far)
    is also a poorer source.

    Frame 0 is kept unless the medoid's score beats frame 0's by ``AUTO_SOURCE_MARGIN`` (0.01 mean IoU; the
    real suite's medoids beat frame 0 by 0.025–0.38). In a steady walk or nod every frame scores within 0.01 and
    the medoid is a matter of noise, and it may be a poorer model than the first (the 120-frame synthetic bear
    walk from its medoid, frame 55: track_err_rel 0.0146 against 0.0041 from frame 0, the error in the legs).
    Frame 0 is also the pose a user starts in, which the transfer maps onto the target's own.

    Silhouettes are ``segment_source`` with that frame as the source (its mask where the capture has one, else
    the object found in the scene; ~55 ms a frame at 640×576, after the scene's 0.6 s). With more than
    ``AUTO_SOURCE_GRID`` frames only a regular grid of at most that many (frame 0 among them) is segmented and
    compared, then the frames half a grid step either side of the best are tried against the grid's
    silhouettes, then a quarter, … down to 1 (≤ 30 + 2·log2(T / 30) frames segmented). Ties go to the earliest
    frame; a frame that cannot be segmented (no depth) counts as empty and is never chosen over one that can.
    With ``settings.pick`` the source frame is 0: the pixel was read off that frame, and under it in another
    frame may lie something else.

    returns : int in [0, T)
    """
    T = capture.num_frames
    if settings.source_frame != "auto":
        if not 0 <= settings.source_frame < T:
            raise InputError(f"--source-frame {settings.source_frame} is out of range: the capture has {T} frames")
        return int(settings.source_frame)
    if settings.pick is not None:
        # a picked pixel was read off one frame, the first: another frame may have other things under it
        log.info("source frame auto: frame 0, where --pick names a pixel (--source-frame N to pick in another)")
        return 0
    t0 = time.perf_counter()
    scene = scene if scene is not None else scene_of(capture, settings)
    silhouettes: dict[int, np.ndarray] = {}

    def silhouette(t: int) -> np.ndarray:
        if t not in silhouettes:
            try:
                silhouettes[t] = segment_source(capture, replace(settings, source_frame=t), scene).mask
            except InputError:
                silhouettes[t] = np.zeros(capture.image_size, dtype=bool)
        return silhouettes[t]

    step = -(-T // AUTO_SOURCE_GRID)  # ceil
    grid = list(range(0, T, step))
    reference = [silhouette(t) for t in grid]
    scores = dict(zip(grid, silhouette_medoid_scores(reference, reference), strict=True))

    def best_of(frames) -> int:
        return max(frames, key=lambda t: (scores[t], -t))

    best = best_of(grid)
    half = step
    while half > 1:
        half = (half + 1) // 2
        around = [t for t in (best - half, best + half) if 0 <= t < T and t not in scores]
        if around:
            found = silhouette_medoid_scores([silhouette(t) for t in around], reference)
            scores.update(zip(around, found, strict=True))
        best = best_of([t for t in (best - half, best, best + half) if t in scores])
    medoid = best
    if scores[0] >= scores[medoid] - AUTO_SOURCE_MARGIN:
        best = 0  # all but alike: the first frame, not a noisy pick among near-equals
    log.info(
        "source frame auto: frame %d (mean silhouette IoU with the other frames %.3f; medoid frame %d at %.3f; "
        "%d of %d frames segmented in %.2f s)",
        best,
        scores[best],
        medoid,
        scores[medoid],
        len(silhouettes),
        T,
        time.perf_counter() - t0,
    )
    return best


def silhouette_medoid_scores(candidates: list[np.ndarray], reference: list[np.ndarray]) -> np.ndarray:
    """(C,) mean IoU of each candidate silhouette with the reference silhouettes, both centred (translation
    does not count); a candidate's own entry among the references is left out. An empty silhouette scores −1.

    candidates, reference : lists of (H, W) bool masks of one image size
    """
    A, own_a = _centred(candidates)
    B, _ = _centred(reference)
    inter = A @ B.T
    union = A.sum(axis=1)[:, None] + B.sum(axis=1)[None, :] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1.0), 0.0)
    same = np.array([[a is b for b in reference] for a in candidates], dtype=bool)
    counted = (~same).sum(axis=1)
    scores = np.where(same, 0.0, iou).sum(axis=1) / np.maximum(counted, 1)
    return np.where(own_a, scores, -1.0)


def _centred(masks: list[np.ndarray], max_pixels: int = 1 << 17) -> tuple[np.ndarray, np.ndarray]:
    """Masks moved so their centroid is at the image centre (nothing wraps round), subsampled to at most
    ``max_pixels`` each, as rows of a float32 matrix; and which masks are not empty."""
    H, W = masks[0].shape
    stride = max(int(np.ceil(np.sqrt(H * W / max_pixels))), 1)
    h, w = -(-H // stride), -(-W // stride)
    out = np.zeros((len(masks), h, w), dtype=np.float32)
    nonempty = np.zeros(len(masks), dtype=bool)
    for k, mask in enumerate(masks):
        rows, cols = np.nonzero(mask[::stride, ::stride])
        if rows.size == 0:
            continue
        nonempty[k] = True
        r = rows + int(round(h / 2 - rows.mean()))
        c = cols + int(round(w / 2 - cols.mean()))
        keep = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        out[k, r[keep], c[keep]] = 1.0
    return out.reshape(len(masks), -1), nonempty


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
