"""Correspondences that do not depend on the previous pose being close: dense image flow between frames.

Nearest-point and projective association pair each model point with whatever target surface lies near its
*predicted* place; when a leg moves 10 cm between frames, that is the other leg or the body. Image flow between
the previous frame and this one finds where the surface went from the images alone (coarse to fine, so large
displacements are found), independently of the tracker's state:

1. both frames become 8-bit images (``frame_image``): the registered colour where the capture has it, else a
   shading of the depth (Lambertian, light at the camera: limbs, folds and silhouettes give the flow its
   gradients; it is not fixed to the surface, so a part that turns in place is better seen on colour);
2. DIS flow (OpenCV, Kroeger et al. 2016) forward and backward; a pixel whose round trip misses by more than
   ``fb_max_px`` is dropped (occlusions, wrong matches);
3. model vertices visible in the previous frame (their projection lands on depth within ``visible_m``) follow the
   flow from their exact projection: one match each, the point on the flow's sub-pixel ray at the depth of the
   target pixel it lands on;
4. a match whose displacement differs from the median displacement of its neighbouring matches by more than
   ``consistency_m`` is dropped (a match that disagrees with the locally smooth motion is an error, not a
   measurement to be averaged in);
5. on colour, a second flow starts from the *model*: rendered at the frame's predicted pose, each vertex with the
   grey it had when it entered the model (``model_image``). Frame-to-frame matches inherit the previous frame's
   error and pass it on, so a slow drift builds up (1 mm a frame on a textured ball turning in place); the
   rendered model is the same texture every frame, so its matches measure the predicted pose's whole error.
   But a part the model has wrong is rendered where it is not and follows whatever colour is found there, so a
   model match is used only where the frame-to-frame match of the same vertex confirms it (within
   ``consistency_m``; ``confirmed_matches``), the frame-to-frame match elsewhere.

The solver (``GraphRegistration``) adds the kept matches as a point-to-point term with robust (IRLS) weights, in
the same Gauss–Newton energy as the data and ARAP terms, and drops matches that the fitted motion cannot explain.
The track loop leaves a frame's frame-to-frame matches out where its predicted pose already agrees with them
(``gate_m``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from transfer4d.errors import InputError
from transfer4d.track.target import TargetFrame

__all__ = [
    "FlowSettings",
    "Matches",
    "confirmed_matches",
    "flow_matches",
    "frame_image",
    "model_image",
    "vertex_grey",
]


@dataclass(frozen=True)
class FlowSettings:
    """Options of the flow correspondences.

    preset        : DIS preset, "ultrafast", "fast" or "medium" (slower, finer)
    color_descent_iterations : DIS gradient-descent iterations per patch and scale on colour images (the medium
                    preset has 25, which a shading of the depth keeps). A galloping foot moves 40–70 px a frame:
                    with 25 the backward flow often stops short and the round trip drops the foot's matches (on
                    the real gallop, 0% of them on a 73 px step, 75% with 50). Colour is fixed to the surface;
                    a shading of the depth is not, and more iterations there follow its changes (the real suite,
                    depth only: track_err_rel 0.0098 → 0.0122 at every second frame)
    fb_max_px     : forward–backward round-trip error above which a pixel's flow is dropped (pixels)
    visible_m     : a model vertex is visible in the previous frame where its depth is within this of the
                    observed depth at its pixel (metres)
    consistency_m : a match is dropped where its displacement differs from the median of its ``neighbours``
                    nearest matches by more than this (metres)
    neighbours    : matches in the local median of the consistency test
    max_matches   : at most this many matches per frame (a random subset, seeded)
    margin_px     : the flow is computed on the bounding box of both masks grown by this margin
    gate_m        : a frame uses its frame-to-frame matches only where some (the 90th percentile) lie farther
                    than this from where the predicted pose puts their vertices (metres; 0 = always): on gentle
                    motion the prediction already agrees, and the matches, a pixel or two off, would only add
                    their noise. Not applied with the "model" reference on colour: those matches carry no drift,
                    and a frame left without them starts the next one off (measured: error up and down by 5–20 mm
                    frame to frame on a turning ball)
    reference     : on a capture with colour, "model": a second flow starts from the model at the frame's
                    predicted pose, rendered with the colour each vertex had when it entered the model
                    (``model_image``); its matches carry no drift from frame to frame, and replace the
                    frame-to-frame ones where those confirm them (``confirmed_matches``); "previous": the
                    frame-to-frame flow alone (each frame's error adds to the last). Without colour the
                    frame-to-frame flow alone (a shading of the depth is not fixed to the surface)
    """

    preset: str = "medium"
    color_descent_iterations: int = 50
    fb_max_px: float = 1.0
    visible_m: float = 0.02
    consistency_m: float = 0.03
    neighbours: int = 12
    max_matches: int = 2000
    margin_px: int = 16
    gate_m: float = 0.02
    reference: str = "model"

    def __post_init__(self):
        if self.reference not in ("model", "previous"):
            raise InputError(f"flow reference must be 'model' or 'previous', got {self.reference!r}")
        if self.color_descent_iterations < 1:
            raise InputError(f"flow color_descent_iterations must be ≥ 1, got {self.color_descent_iterations}")


@dataclass(frozen=True)
class Matches:
    """Fixed correspondences of one frame: model vertex ``vertex_ids[i]`` should move to ``points[i]``.

    vertex_ids : (M,) int64 — source-mesh vertex indices
    points     : (M, 3) float64 — target points, metres, camera frame
    considered : how many visible vertices had a flow vector before the checks (for the metrics)
    """

    vertex_ids: np.ndarray
    points: np.ndarray
    considered: int = 0

    @property
    def count(self) -> int:
        return int(self.vertex_ids.shape[0])

    @staticmethod
    def empty() -> Matches:
        return Matches(np.zeros(0, dtype=np.int64), np.zeros((0, 3)), 0)


def frame_image(target: TargetFrame, color: np.ndarray | None = None) -> np.ndarray:
    """The 8-bit image the flow runs on, 0 outside the frame's object points.

    target : the frame's TargetFrame (points, normals, pixel map)
    color  : (H, W, 3) uint8 registered colour of the frame: its grey values; None: a shading of the depth
             (cosine between the surface normal and the camera ray, contrast-stretched over the object)
    returns : (H, W) uint8
    """
    valid = target.valid
    image = np.zeros(valid.shape, dtype=np.uint8)
    if target.num_points == 0:
        return image
    if color is not None:
        c = np.asarray(color, dtype=np.float32)[valid]
        grey = c[:, 0] * 0.299 + c[:, 1] * 0.587 + c[:, 2] * 0.114
        image[valid] = np.clip(np.rint(grey), 1, 255).astype(np.uint8)
        return image
    p = target.points
    shade = -np.einsum("ij,ij->i", target.normals, p) / np.maximum(np.linalg.norm(p, axis=1), 1e-12)
    # contrast stretch over the object: a smooth body facing the camera is otherwise almost uniformly bright
    lo, hi = np.percentile(shade, [1.0, 99.0])
    stretched = np.clip((shade - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    image[valid] = np.rint(16 + 239 * stretched).astype(np.uint8)
    return image


def vertex_grey(image: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(V,) uint8 grey value of ``image`` (H, W) uint8 at each vertex's pixel (V, 2) (row, column); 0 (no colour)
    where the pixel is −1."""
    pixels = np.asarray(pixels, dtype=np.int64)
    ok = (pixels >= 0).all(axis=1)
    grey = np.zeros(pixels.shape[0], dtype=np.uint8)
    grey[ok] = image[pixels[ok, 0], pixels[ok, 1]]
    return grey


def model_image(
    vertices: np.ndarray, faces: np.ndarray, grey: np.ndarray, K: np.ndarray, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model rendered as the camera would see it: depth (H, W) metres, mask (H, W) bool, image (H, W) uint8.

    vertices : (V, 3) the model at some pose (metres, camera frame); faces (F, 3)
    grey     : (V,) uint8 colour of each vertex, 0 = none (faces touching such a vertex are left out of the mask)
    """
    from transfer4d.render.rasterize import rasterize

    V = np.asarray(vertices, dtype=np.float64)
    raster = rasterize(V, faces, K, shape[0], shape[1])
    mask = raster.mask
    corner = np.asarray(grey, dtype=np.float64)[np.asarray(faces)[raster.face_id[mask]]]  # (P, 3)
    coloured = (corner > 0).all(axis=1)
    mask[mask] = coloured
    image = np.zeros(shape, dtype=np.uint8)
    value = np.einsum("pk,pk->p", raster.bary[mask], corner[coloured])
    image[mask] = np.clip(np.rint(value), 1, 255).astype(np.uint8)
    depth = np.where(mask, raster.depth_m, 0.0)
    return depth, mask, image


def _dis(preset: str, descent_iterations: int | None = None):
    import cv2

    presets = {
        "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
        "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
        "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
    }
    if preset not in presets:
        raise InputError(f"flow preset must be one of {', '.join(presets)}, got {preset!r}")
    dis = cv2.DISOpticalFlow_create(presets[preset])
    if descent_iterations is not None:
        dis.setGradientDescentIterations(int(descent_iterations))
    return dis


def _bbox(masks, margin: int, shape) -> tuple[slice, slice] | None:
    any_mask = np.logical_or.reduce(masks)
    rows, cols = np.flatnonzero(any_mask.any(axis=1)), np.flatnonzero(any_mask.any(axis=0))
    if rows.size == 0:
        return None
    H, W = shape
    return (
        slice(max(rows[0] - margin, 0), min(rows[-1] + 1 + margin, H)),
        slice(max(cols[0] - margin, 0), min(cols[-1] + 1 + margin, W)),
    )


def image_flow(
    image_a: np.ndarray,
    image_b: np.ndarray,
    preset: str = "medium",
    *,
    min_size_px: int = 512,
    descent_iterations: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """DIS flow a → b and b → a of two (H, W) uint8 images: two (H, W, 2) float32 arrays of (dx, dy) pixels.

    The longer side is zero-padded to at least ``min_size_px``: DIS sizes its pyramid by the image's longer
    side, and a small crop would get too few levels to find displacements of more than a few patch widths
    (padding one side only costs less than padding both). ``descent_iterations``: DIS gradient-descent
    iterations (None: the preset's)."""
    h, w = image_a.shape
    grow = max(min_size_px - max(h, w), 0)
    pad = ((0, 0), (0, grow)) if w >= h else ((0, grow), (0, 0))
    a, b = np.pad(image_a, pad), np.pad(image_b, pad)
    dis = _dis(preset, descent_iterations)
    forward = dis.calc(a, b, None)[:h, :w]
    backward = dis.calc(b, a, None)[:h, :w]
    return forward, backward


def flow_matches(
    previous_points: np.ndarray,
    previous_depth_m: np.ndarray,
    previous_mask: np.ndarray,
    previous_image: np.ndarray,
    target: TargetFrame,
    image: np.ndarray,
    *,
    settings: FlowSettings = FlowSettings(),
    seed: int = 0,
    only: np.ndarray | None = None,
    color: bool = False,
) -> Matches:
    """Matches from the model in the previous frame to this frame's points, by image flow.

    previous_points  : (V, 3) the model's vertices as tracked in the previous frame (metres)
    previous_depth_m : (H, W) the previous frame's depth; previous_mask (H, W) bool its object mask
    previous_image, image : (H, W) uint8 ``frame_image`` of the previous frame and of this one
    target           : this frame's TargetFrame (its points, pixel index and mask)
    only             : (M,) int vertex ids: match only these (None: every visible vertex)
    color            : the images are the capture's colour (or the model rendered with it), not a shading of
                       the depth: the flow runs ``settings.color_descent_iterations``
    returns          : Matches (at most ``settings.max_matches``)
    """
    K = target.K
    H, W = target.mask.shape
    box = _bbox((previous_mask, target.mask), settings.margin_px, (H, W))
    if box is None or target.num_points == 0:
        return Matches.empty()
    iterations = settings.color_descent_iterations if color else None
    forward, backward = image_flow(previous_image[box], image[box], settings.preset, descent_iterations=iterations)
    r0, c0 = box[0].start, box[1].start
    h, w = forward.shape[:2]
    # visible model vertices: projection onto a previous-frame pixel whose depth agrees
    x = np.asarray(previous_points, dtype=np.float64)
    z = x[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K[0, 0] * x[:, 0] / z + K[0, 1] * x[:, 1] / z + K[0, 2] - c0  # sub-pixel, in the box
        v = K[1, 1] * x[:, 1] / z + K[1, 2] - r0
    col, row = np.rint(u), np.rint(v)
    inside = (z > 0) & (row >= 0) & (row < h) & (col >= 0) & (col < w)
    if only is not None:
        wanted = np.zeros(x.shape[0], dtype=bool)
        wanted[only] = True
        inside &= wanted
    vid = np.flatnonzero(inside)
    r, c = row[vid].astype(np.int64), col[vid].astype(np.int64)
    observed = previous_depth_m[box][r, c]
    seen = previous_mask[box][r, c] & (np.abs(observed - z[vid]) < settings.visible_m)
    vid, r, c = vid[seen], r[seen], c[seen]
    considered = int(vid.size)
    # follow the flow from the vertex's exact projection; keep round trips that come back
    f = forward[r, c].astype(np.float64)
    u2, v2 = u[vid] + f[:, 0], v[vid] + f[:, 1]
    r2, c2 = np.rint(v2).astype(np.int64), np.rint(u2).astype(np.int64)
    ok = (r2 >= 0) & (r2 < h) & (c2 >= 0) & (c2 < w)
    vid, f, u2, v2, r2, c2 = vid[ok], f[ok], u2[ok], v2[ok], r2[ok], c2[ok]
    round_trip = np.linalg.norm(f + backward[r2, c2], axis=1)
    index = target.pixel_index[box][r2, c2]
    ok = (round_trip < settings.fb_max_px) & (index >= 0)
    vid, index, u2, v2 = vid[ok], index[ok], u2[ok], v2[ok]
    if vid.size == 0:
        return Matches(np.zeros(0, dtype=np.int64), np.zeros((0, 3)), considered)
    rng = np.random.default_rng(seed)
    # the consistency test on a random subset (3× the budget) is as selective and keeps its k-d tree small
    vid, index, u2, v2 = _subset(rng, 3 * settings.max_matches, vid, index, u2, v2)
    # the target point on the flow's sub-pixel ray at the nearest pixel's depth: rounding to pixel centres
    # would cost up to half a pixel (several mm at a few metres) in every match
    depth = target.points[index, 2]
    yn = (v2 + r0 - K[1, 2]) / K[1, 1]
    xn = (u2 + c0 - K[0, 2] - K[0, 1] * yn) / K[0, 0]
    points = np.stack([xn * depth, yn * depth, depth], axis=1)
    keep = _locally_consistent(x[vid], points - x[vid], settings)
    vid, points = _subset(rng, settings.max_matches, vid[keep], points[keep])
    return Matches(vid.astype(np.int64), points, considered)


def confirmed_matches(model: Matches, local: Matches, tol_m: float) -> tuple[Matches, int]:
    """The model's matches where the frame-to-frame ones confirm them, the frame-to-frame ones elsewhere.

    model : matches from the rendered model (``model_image``): free of drift, but a part the model has wrong is
            rendered where it is not, and follows the colours found there
    local : matches from the previous frame's image to this one: real images both, but each frame's error adds
            to the last
    tol_m : a vertex takes its model match if its local match lies within this (metres), else its local match;
            a model match without a local one is dropped
    returns : the matches, and how many of them are the model's
    """
    vertices = int(max(model.vertex_ids.max(initial=-1), local.vertex_ids.max(initial=-1))) + 1
    model_point = np.full((vertices, 3), np.nan)
    model_point[model.vertex_ids] = model.points
    gap = np.linalg.norm(model_point[local.vertex_ids] - local.points, axis=1)  # nan: no model match
    confirmed = gap < tol_m
    points = np.where(confirmed[:, None], model_point[local.vertex_ids], local.points)
    return Matches(local.vertex_ids, points, local.considered), int(confirmed.sum())


def _subset(rng, count: int, *arrays):
    """The same random subset (sorted, at most ``count`` rows) of equally long arrays."""
    n = arrays[0].shape[0]
    if n <= count:
        return arrays
    pick = np.sort(rng.choice(n, count, replace=False))
    return tuple(a[pick] for a in arrays)


def _locally_consistent(positions: np.ndarray, displacement: np.ndarray, settings: FlowSettings) -> np.ndarray:
    """(M,) bool: displacement within ``consistency_m`` of the median displacement of the nearest matches."""
    M = positions.shape[0]
    k = min(settings.neighbours + 1, M)
    if k < 3:
        return np.ones(M, dtype=bool)
    _, nn = cKDTree(positions).query(positions, k=k)
    local = np.median(displacement[nn[:, 1:]], axis=1)  # (M, 3), the match itself left out
    return np.linalg.norm(displacement - local, axis=1) < settings.consistency_m
