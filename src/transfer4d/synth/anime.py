"""DeformingThings4D ``.anime`` files and their rendering to a capture with ground truth.

Format (little-endian): int32 nf, nv, nt; float32 first-frame vertices (nv, 3); int32 faces (nt, 3);
float32 offsets (nf − 1, nv, 3) — vertices at frame t ≥ 1 are first-frame vertices + offsets[t − 1].
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from transfer4d.errors import InputError
from transfer4d.records import Capture, GroundTruth
from transfer4d.synth.capture import (
    DEFAULT_ELEVATION_DEG,
    DEFAULT_YAW_DEG,
    _capture_from,
    _with_pixels,
    camera_matrix,
    place_in_camera,
    render_sequence,
    scenery_in_camera,
    to_camera_frame,
)

_AXES = {"x": 0, "y": 1, "z": 2}


def read_anime(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (T, V, 3) float64 in the file's units, faces (F, 3) int64). ``InputError`` if malformed."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    if len(data) < 12:
        raise InputError(f"{path}: too short for an .anime header (12 bytes)")
    nf, nv, nt = (int(x) for x in np.frombuffer(data, dtype="<i4", count=3))
    if nf < 1 or nv < 3 or nt < 1:
        raise InputError(f"{path}: invalid .anime header (frames={nf}, vertices={nv}, triangles={nt})")
    expected = 12 + 4 * (nv * 3 + nt * 3 + (nf - 1) * nv * 3)
    if len(data) != expected:
        raise InputError(f"{path}: size {len(data)} bytes, expected {expected} for nf={nf}, nv={nv}, nt={nt}")
    offset = 12
    first = np.frombuffer(data, dtype="<f4", count=nv * 3, offset=offset).reshape(nv, 3)
    offset += nv * 12
    faces = np.frombuffer(data, dtype="<i4", count=nt * 3, offset=offset).reshape(nt, 3).astype(np.int64)
    offset += nt * 12
    offsets = np.frombuffer(data, dtype="<f4", count=(nf - 1) * nv * 3, offset=offset).reshape(nf - 1, nv, 3)
    if faces.min() < 0 or faces.max() >= nv:
        raise InputError(f"{path}: face indices outside 0..{nv - 1}")
    vertices = np.concatenate([first[None], first[None] + offsets]).astype(np.float64)
    if not np.isfinite(vertices).all():
        bad = int(np.flatnonzero(~np.isfinite(vertices).all(axis=(1, 2)))[0])
        raise InputError(f"{path}: non-finite vertex coordinates (NaN or infinity), first in frame {bad}")
    return vertices, faces


def write_anime(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write (T, V, 3) vertices and (F, 3) faces as ``.anime``."""
    vertices = np.asarray(vertices, dtype=np.float32)
    header = np.array([vertices.shape[0], vertices.shape[1], len(faces)], dtype="<i4")
    with open(path, "wb") as fh:
        fh.write(header.tobytes())
        fh.write(vertices[0].astype("<f4").tobytes())
        fh.write(np.asarray(faces, dtype="<i4").tobytes())
        fh.write((vertices[1:] - vertices[0]).astype("<f4").tobytes())


def creature_from_file_axes(up: str) -> np.ndarray:
    """(3, 3) rotation from the file's axes to the creature frame (+y up): rows are forward, up, right."""
    up = up.lower().lstrip("+")
    sign = -1.0 if up.startswith("-") else 1.0
    axis = up.lstrip("-")
    if axis not in _AXES:
        raise InputError(f"--up must be one of x, y, z, -x, -y, -z; got {up!r}")
    u = np.zeros(3)
    u[_AXES[axis]] = sign
    f = np.zeros(3)
    f[0 if axis != "x" else 2] = 1.0
    return np.stack([f, u, np.cross(f, u)])


def render_anime_capture(
    path: str | Path,
    *,
    up: str = "y",
    yaw_deg: float = DEFAULT_YAW_DEG,
    elevation_deg: float = DEFAULT_ELEVATION_DEG,
    distance_m: float | None = None,
    scale: float = 1.0,
    image_size: tuple[int, int] = (576, 640),
    noise: str = "none",
    seed: int = 0,
    masks: bool = False,
    max_frames: int | None = None,
    frame_step: int = 1,
    floor: bool = False,
    room: bool = False,
    bystander: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Capture, GroundTruth]:
    """Render an ``.anime`` sequence to a depth capture with mesh and pixel ground truth (no skeleton).

    frame_step : keep every ``frame_step``-th frame of the file (then the first ``max_frames`` of those)
    floor, room, bystander : background geometry (``capture.scenery_in_camera``; the floor at the sequence's lowest
              point, 30 fps for the bystander's sway)
    """
    if not scale > 0:
        raise InputError(f"--scale must be positive, got {scale}")
    if frame_step < 1:
        raise InputError(f"--step must be ≥ 1, got {frame_step}")
    vertices, faces = read_anime(path)
    vertices = vertices[::frame_step]
    if max_frames is not None:
        vertices = vertices[:max_frames]
    creature_pts = vertices @ (creature_from_file_axes(up).T * scale)
    K = camera_matrix(image_size)
    camera_from_creature = place_in_camera(
        creature_pts, K, image_size, yaw_deg=yaw_deg, elevation_deg=elevation_deg, distance_m=distance_m
    )
    cam_vertices = to_camera_frame(camera_from_creature, creature_pts)
    metadata = {
        "source": "anime",
        "path": str(path),
        "up": up,
        "yaw_deg": yaw_deg,
        "elevation_deg": elevation_deg,
        "scale": scale,
        "noise": noise,
        "seed": seed,
        "frames": int(vertices.shape[0]),
        "frame_step": int(frame_step),
        "floor": floor,
        "room": room,
        "bystander": bystander,
        "camera_from_creature": camera_from_creature.tolist(),
        "image_size": list(image_size),
        "K": K.tolist(),
    }
    gt = GroundTruth(faces=faces, vertices=cam_vertices, rest_vertices=cam_vertices[0], metadata=metadata)
    scenery = scenery_in_camera(camera_from_creature, creature_pts, floor=floor, room=room, bystander=bystander)
    rendered = render_sequence(
        cam_vertices, faces, K, image_size, noise=noise, seed=seed, scenery=scenery, progress=progress
    )
    return _capture_from(rendered, K, masks, source=str(path)), _with_pixels(gt, rendered)
