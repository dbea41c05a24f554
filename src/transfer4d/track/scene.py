"""The scene around the object, for captures without masks from a still camera: background depth, floor and walls.

A real recording shows the animal in a room. Three things tell the animal from the room, and each is used:

- **Planes.** The floor and the walls are large planes that run out of the image. They are found by RANSAC on the
  background depth (below), the floor first (a plane facing the camera's up, −y, within ``FLOOR_TILT_DEG``), then
  vertical planes (normal within ``WALL_TILT_DEG`` of horizontal); a plane counts only if it fills a band along
  some image border (``BORDER_BAND``), because a floor or a wall runs out of view, and only if next to nothing is
  seen behind it (``BEHIND_SHARE``): nothing shows through a wall, while the plane touching an animal's flank has
  the rest of the animal behind it, and a box's face the wall behind the box.
  Pixels within the depth noise of a scene plane (and, for the floor, below it) are scene.
- **Background depth.** The camera is still, so per pixel the farthest depth seen over the sequence (a high
  percentile, robust to noise and to the animal passing) is the room. Pixels clearly in front of it are *moving*;
  they say which object is the subject, not where it ends (an animal standing still for a while is part of
  that background, so its extent comes from connectivity, ``segment.select_object``). A recording of the empty scene
  (``--background``) is better: pixels in front of it are the foreground outright.
- **Which object** (``segment.select_object``): the depth-continuous components of what is left; the one under
  ``--pick``, else the one with the most moving pixels (a bystander moves less than the animal), those that reach
  several image sides counting a quarter (furniture in a corner does; an animal close enough to fill the view
  still wins); with no motion, the largest by the same count.

Depth noise grows with the square of depth (structured light, time of flight), so every tolerance is
``base + DEPTH_NOISE_QUAD · z²``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from transfer4d.camera import backproject_image
from transfer4d.errors import InputError

log = logging.getLogger(__name__)

__all__ = [
    "Plane",
    "SceneModel",
    "build_scene",
    "depth_tolerance",
    "find_planes",
    "sensor_window",
    "sequence_background",
    "side_bands",
]

DEPTH_NOISE_QUAD = 0.003  # m of tolerance per m² of depth
FLOOR_TILT_DEG = 45.0  # a floor's normal is within this of the camera's up (cameras look down at animals)
WALL_TILT_DEG = 25.0  # a wall's normal is within this of horizontal (perpendicular to the floor's normal)
BORDER_BAND = 0.03  # a scene plane fills at least BORDER_FILL of the outer 3% of the image along some side
BORDER_FILL = 0.15
BEHIND_SHARE = 0.05  # a scene plane has at most this share of its inlier count seen behind it
PLANE_SIGMAS = 3.5  # a point within this many of a plane's measured noise σ is on it
MIN_PLANE_TOLERANCE_M = 0.01
BACKGROUND_PERCENTILE = 90.0
BACKGROUND_MAX_FRAMES = 32


def depth_tolerance(z: np.ndarray, base_m: float) -> np.ndarray:
    """Depth-dependent tolerance (metres): ``base_m + DEPTH_NOISE_QUAD · z²`` for depth z (metres)."""
    return base_m + DEPTH_NOISE_QUAD * np.square(z)


@dataclass(frozen=True)
class Plane:
    """A scene plane: points p with ``normal · p = offset_m``; ``normal`` (3,) unit, pointing to the camera's side
    (the camera, at the origin, has signed distance −offset_m > 0). ``kind`` "floor" or "wall"; ``pixels``: its
    inlier count in the background depth image; ``noise_quad``: its own depth noise, σ(z) = noise_quad · z²
    (metres), measured on its inliers."""

    normal: np.ndarray
    offset_m: float
    kind: str
    pixels: int
    noise_quad: float = DEPTH_NOISE_QUAD

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(...,) metres, positive on the camera's side, for points (..., 3)."""
        return points @ self.normal - self.offset_m

    def tolerance(self, z: np.ndarray, base_m: float) -> np.ndarray:
        """Metres within which a point at depth z (metres) is on this plane: PLANE_SIGMAS × the plane's measured
        noise, at least ``MIN_PLANE_TOLERANCE_M``, at most ``depth_tolerance(z, base_m)``: a quiet sensor cuts
        only a thin band off an animal's feet, a noisy one (or a wall that is not quite flat) a wider one."""
        measured = np.maximum(MIN_PLANE_TOLERANCE_M, PLANE_SIGMAS * self.noise_quad * np.square(z))
        return np.minimum(measured, depth_tolerance(z, base_m))

    def summary(self) -> dict:
        return {
            "kind": self.kind,
            "normal": [round(float(v), 4) for v in self.normal],
            "distance_m": round(float(-self.offset_m), 4),
            "pixels": int(self.pixels),
            "noise_at_2m_mm": round(1000.0 * self.noise_quad * 4.0, 1),
        }


@dataclass(frozen=True)
class SceneModel:
    """What the room looks like from a still camera.

    background_m : (H, W) float32 metres — per-pixel background depth (0 = never seen)
    given        : True if ``background_m`` is a recording of the empty scene (pixels in front of it are
                   foreground), False if it is estimated from the sequence itself (it only tells what moves)
    planes       : scene planes (floor, walls) to remove
    tolerance_m  : base depth tolerance (see ``depth_tolerance``)
    source       : where the background came from ("sequence" or the file)
    """

    background_m: np.ndarray
    given: bool
    planes: tuple[Plane, ...]
    tolerance_m: float
    source: str

    def plane_pixels(self, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
        """(H, W) bool: valid pixels within the depth noise of a scene plane (or below the floor)."""
        valid = depth_m > 0
        out = np.zeros(depth_m.shape, dtype=bool)
        if not self.planes or not valid.any():
            return out
        points = backproject_image(depth_m, K)[valid]
        hit = np.zeros(points.shape[0], dtype=bool)
        for plane in self.planes:
            s = plane.signed_distance(points)
            tol = plane.tolerance(points[:, 2], self.tolerance_m)
            # nothing is seen below a floor (only noise and reflections); a wall may end, so only its surface goes
            hit |= (s < tol) if plane.kind == "floor" else (np.abs(s) < tol)
        out[valid] = hit
        return out

    def foreground(self, depth_m: np.ndarray, K: np.ndarray) -> np.ndarray:
        """(H, W) bool: valid pixels that are not room: off the scene planes, or on one but clearly in front of the
        background there (a foot on the floor: along a ray that meets the floor at a slant, a point a centimetre
        above it hides floor several centimetres farther); with a given background, in front of it."""
        in_front = self._in_front(depth_m)
        fg = (depth_m > 0) & (~self.plane_pixels(depth_m, K) | in_front)
        if self.given:
            fg &= in_front | (self.background_m <= 0)
        return fg

    def moving(self, depth_m: np.ndarray) -> np.ndarray:
        """(H, W) bool: valid pixels clearly in front of the background (twice the depth tolerance)."""
        return (depth_m > 0) & (self._in_front(depth_m) | (self.background_m <= 0))

    def _in_front(self, depth_m: np.ndarray) -> np.ndarray:
        bg = self.background_m
        return (bg > 0) & (depth_m < bg - 2.0 * depth_tolerance(bg, self.tolerance_m))

    def summary(self) -> dict:
        return {"background": self.source, "planes": [p.summary() for p in self.planes]}


def sequence_background(
    depth_m: np.ndarray, *, percentile: float = BACKGROUND_PERCENTILE, max_frames: int = BACKGROUND_MAX_FRAMES
) -> np.ndarray:
    """Per-pixel background depth of a still camera's sequence: a high percentile of each pixel's valid depths.

    depth_m : (T, H, W) metres, 0 = no reading; at most ``max_frames`` evenly spaced frames are used
    returns : (H, W) float32 metres, 0 where no frame has a reading
    """
    T = depth_m.shape[0]
    frames = np.unique(np.linspace(0, T - 1, min(T, max_frames)).round().astype(int))
    stack = np.asarray(depth_m[frames], dtype=np.float32)
    stack = np.where(stack > 0, stack, np.nan)
    stack.sort(axis=0)  # NaN (no reading) sorts last
    count = np.isfinite(stack).sum(axis=0)
    # the percentile's rank among each pixel's valid readings (nearest rank)
    rank = np.clip(np.round((count - 1) * percentile / 100.0).astype(int), 0, None)
    out = np.take_along_axis(stack, rank[None], axis=0)[0]
    out[count == 0] = 0.0
    return out.astype(np.float32)


def sensor_window(valid: np.ndarray) -> tuple[slice, slice]:
    """The image window the sensor covers: rows and columns where at least half the pixels have a reading.

    Real depth images often have an unread margin (16 px on one side of a registered structured-light frame): the
    image sides that objects "reach" are this window's.
    """
    rows = np.flatnonzero(valid.mean(axis=1) >= 0.5)
    cols = np.flatnonzero(valid.mean(axis=0) >= 0.5)
    if rows.size == 0 or cols.size == 0:
        return slice(0, valid.shape[0]), slice(0, valid.shape[1])
    return slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)


def side_bands(image: np.ndarray, window: tuple[slice, slice], width: int | float) -> tuple[np.ndarray, ...]:
    """The four bands (top, bottom, left, right) of ``image`` along the window's sides; ``width`` in px, or a
    fraction (< 1) of the window's size."""
    sub = image[window]
    H, W = sub.shape[:2]
    bh = max(2, int(round(width * H))) if width < 1 else int(width)
    bw = max(2, int(round(width * W))) if width < 1 else int(width)
    return sub[:bh], sub[-bh:], sub[:, :bw], sub[:, -bw:]


def _border_fill(mask: np.ndarray, window: tuple[slice, slice]) -> float:
    """Largest share of a side band (``BORDER_BAND`` of the window's size) that ``mask`` fills."""
    return max(float(b.mean()) for b in side_bands(mask, window, BORDER_BAND))


def _classify(normal: np.ndarray, floor_up: np.ndarray | None) -> str | None:
    up = np.array([0.0, -1.0, 0.0]) if floor_up is None else floor_up
    c = float(normal @ up)
    if floor_up is None and c >= np.cos(np.radians(FLOOR_TILT_DEG)):
        return "floor"
    if abs(c) <= np.sin(np.radians(WALL_TILT_DEG)):
        return "wall"
    return None


def find_planes(
    background_m: np.ndarray,
    K: np.ndarray,
    *,
    tolerance_m: float = 0.02,
    min_fraction: float = 0.03,
    max_planes: int = 4,
    iterations: int = 300,
    seed: int = 0,
) -> tuple[Plane, ...]:
    """Floor and walls in a background depth image, by sequential RANSAC (hypotheses scored on ≤ 20,000 samples).

    Each round takes the plane with the most inliers (depth tolerance ``depth_tolerance``) among the points not
    yet explained, refits it by least squares and keeps it if it holds ≥ ``min_fraction`` of the valid pixels,
    fills a border band (see module docstring) and is a floor (only the first such, before any wall) or a wall.
    Rejected planes (a table top, a ramp) still leave the pool so that the next round finds another plane.

    background_m : (H, W) metres, 0 = unknown
    returns      : planes, floor first
    """
    valid = background_m > 0
    total = int(valid.sum())
    if total < 200:
        return ()
    points_img = backproject_image(background_m, K)
    rc = np.argwhere(valid)
    points = points_img[valid]
    tol = depth_tolerance(points[:, 2], tolerance_m)
    window = sensor_window(valid)
    rng = np.random.default_rng(seed)
    remaining = np.ones(total, dtype=bool)
    planes: list[Plane] = []
    floor_up = None
    for _ in range(max_planes + 2):
        pool = np.flatnonzero(remaining)
        if pool.size < min_fraction * total:
            break
        sample = pool[rng.choice(pool.size, size=min(pool.size, 20000), replace=False)]
        P, tol_s = points[sample], tol[sample]
        tri = P[rng.integers(0, P.shape[0], size=(iterations, 3))]
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(normal, axis=1)
        good = length > 1e-12
        if not good.any():
            break
        normal = normal[good] / length[good, None]
        offset = np.einsum("ki,ki->k", normal, tri[good, 0])
        # inlier counts of every hypothesis on the sample, in one matrix product (samples × hypotheses)
        counts = (np.abs(P @ normal.T - offset[None, :]) < tol_s[:, None]).sum(axis=0)
        best = int(np.argmax(counts))
        if counts[best] < min_fraction * total * P.shape[0] / pool.size:
            break
        inl = remaining & (np.abs(points @ normal[best] - offset[best]) < tol)
        centre = points[inl].mean(axis=0)
        nrm = np.linalg.svd(points[inl] - centre, full_matrices=False)[2][2]
        off = float(nrm @ centre)
        if off > 0:  # orient towards the camera (the origin on the positive side)
            nrm, off = -nrm, -off
        distance = points @ nrm - off
        inl = remaining & (np.abs(distance) < tol)
        remaining &= ~inl
        kind = _classify(nrm, floor_up)
        image = np.zeros(background_m.shape, dtype=bool)
        image[rc[inl, 0], rc[inl, 1]] = True
        fill = _border_fill(image, window)
        # nothing is seen through a wall or below a floor; the tangent plane of a body has the rest of it behind
        behind = int((distance < -2.0 * tol).sum())
        if (
            kind is None
            or inl.sum() < min_fraction * total
            or fill < BORDER_FILL
            or behind > BEHIND_SHARE * inl.sum()
        ):
            log.debug(
                "plane with %d px (%s, border fill %.2f, %d px behind) is not a floor or a wall",
                inl.sum(),
                kind,
                fill,
                behind,
            )
            continue
        if kind == "floor":
            floor_up = nrm
        # robust σ of the inliers' residuals, as a multiple of z² (MAD; the tolerance band bounds it from above)
        noise_quad = 1.4826 * float(np.median(np.abs(distance[inl]) / np.square(points[inl, 2])))
        planes.append(Plane(normal=nrm, offset_m=off, kind=kind, pixels=int(inl.sum()), noise_quad=noise_quad))
        if len(planes) >= max_planes:
            break
    planes.sort(key=lambda p: p.kind != "floor")
    return tuple(planes)


def build_scene(
    depth_m: np.ndarray,
    K: np.ndarray,
    *,
    remove_planes: bool = True,
    background_m: np.ndarray | None = None,
    background_source: str | None = None,
    tolerance_m: float = 0.02,
    seed: int = 0,
) -> SceneModel:
    """The scene model of a capture.

    depth_m       : (T, H, W) metres
    background_m  : (H, W) metres, a recording of the empty scene (``io.capture.read_background``), or None
                    (estimated from ``depth_m``)
    remove_planes : find floor and walls (False: none)
    """
    given = background_m is not None
    if given:
        if background_m.shape != depth_m.shape[1:]:
            raise InputError(
                f"{background_source}: background size {background_m.shape[1]}×{background_m.shape[0]} differs "
                f"from the capture's {depth_m.shape[2]}×{depth_m.shape[1]}"
            )
        background = np.asarray(background_m, dtype=np.float32)
    else:
        background = sequence_background(depth_m)
    planes = find_planes(background, K, tolerance_m=tolerance_m, seed=seed) if remove_planes else ()
    if planes:
        log.info("scene planes: %s", ", ".join(f"{p.kind} at {-p.offset_m:.2f} m ({p.pixels} px)" for p in planes))
    return SceneModel(
        background_m=background,
        given=given,
        planes=planes,
        tolerance_m=tolerance_m,
        source=background_source if given else "sequence",
    )
