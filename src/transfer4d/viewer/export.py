"""Artefacts → compact binary data for the viewer page (``OUT/viewer/data.js``).

The viewer never calls an algorithm: it reads what the stages wrote (``capture.json`` → the capture's depth
frames, ``track.npz``, ``skeleton.npz``, ``result.glb``, ``*_metrics.json``) and packs it small:

- every position is converted from the camera frame (x right, y down, z forward) to the glTF frame
  (``C = diag(1, −1, −1)``, as ``transfer4d.io.gltf`` does), so the object stands upright in three.js
  (+Y up) and lines up with ``result.glb``;
- point clouds and the tracked mesh are int16-quantised relative to one scene box (three.js reads them as
  *normalised* Int16 attributes in [−1, 1] and the box's centre/half-extent become the object transform);
  point clouds are subsampled (at most ``max_points`` per frame, a fixed pixel priority so the sample does not
  shimmer between frames) and cropped to the tracked object's neighbourhood;
- the tracked mesh is decimated on its pixel grid when it has more than ``max_mesh_vertices`` vertices;
- the data file is one classic script, ``window.T4D_DATA = {meta, blobs}``, blobs base64-encoded, so the
  page also works from ``file://`` (where Chromium blocks ``fetch`` and ES-module imports).

Any artefact may be missing; ``meta["missing"]`` says what, and the page shows the rest.
"""

from __future__ import annotations

import base64
import json
import logging
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from transfer4d.errors import InputError, ShapeError
from transfer4d.io.gltf import GLTF_FROM_CAMERA

log = logging.getLogger(__name__)

_FLIP = np.diag(GLTF_FROM_CAMERA)  # camera frame → glTF / three.js frame (``transfer4d.io.gltf``)
DEFAULT_MAX_POINTS = 30_000
DEFAULT_MAX_MESH_VERTICES = 30_000
DEFAULT_FPS = 30.0
DATA_FORMAT_VERSION = 1
METRIC_FILES = ("track_metrics.json", "skeleton_metrics.json", "transfer_metrics.json")


@dataclass
class ViewerData:
    """What the page gets: JSON-able ``meta`` and named binary ``blobs`` (raw little-endian bytes)."""

    meta: dict = field(default_factory=dict)
    blobs: dict[str, bytes] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------- quantisation
def scene_box(points: Iterable[np.ndarray], *, pad: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box around several point sets, padded by ``pad`` × its diagonal (at least 1 mm).

    points  : iterable of (..., 3) arrays, metres (empty arrays are ignored; non-finite points are skipped)
    returns : lo (3,), hi (3,) float64 metres; the box ±1 m around 0 if there is no point at all
    """
    los, his = [], []
    for p in points:
        p = np.asarray(p).reshape(-1, 3)
        if not len(p):
            continue
        lo, hi = p.min(axis=0), p.max(axis=0)
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            p = p[np.isfinite(p).all(axis=1)]
            if not len(p):
                continue
            lo, hi = p.min(axis=0), p.max(axis=0)
        los.append(lo.astype(np.float64))
        his.append(hi.astype(np.float64))
    if not los:
        return -np.ones(3), np.ones(3)
    lo, hi = np.min(los, axis=0), np.max(his, axis=0)
    margin = max(pad * float(np.linalg.norm(hi - lo)), 1e-3)
    return lo - margin, hi + margin


def to_view(points: np.ndarray) -> np.ndarray:
    """Camera frame → view (glTF) frame: p' = C p with C = diag(1, −1, −1). (..., 3) → (..., 3) float64."""
    return np.asarray(points, dtype=np.float64) * _FLIP


def _view_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(2, 3) corners in the view frame of a camera-frame box (the flip swaps lo and hi on y and z)."""
    return to_view(np.stack([lo, hi]))


def quantize(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Quantise positions to int16 relative to a box: q = round((p − centre) / half · 32767).

    points : (..., 3) metres; values outside the box are clipped to it, NaN becomes the centre
    lo, hi : (3,) box corners, metres
    returns: (..., 3) int16; ``dequantize`` inverts it to within half a step (half / 32767 / 2)
    """
    centre, half = _centre_half(lo, hi)
    q = np.rint((np.asarray(points, dtype=np.float64) - centre) / half * 32767.0)
    q = np.nan_to_num(q, nan=0.0)  # a lost point (NaN) goes to the box centre rather than to garbage
    return np.clip(q, -32767, 32767).astype(np.int16)


def dequantize(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Inverse of ``quantize`` (what three.js computes from a normalised Int16 attribute and the transform).

    q       : (..., 3) int16
    returns : (..., 3) float64 metres
    """
    centre, half = _centre_half(lo, hi)
    return np.asarray(q, dtype=np.float64) / 32767.0 * half + centre


def _centre_half(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    return (lo + hi) / 2.0, np.maximum((hi - lo) / 2.0, 1e-6)


# --------------------------------------------------------------------------------------------- point clouds
def sample_point_clouds(
    depth_m: np.ndarray,
    K: np.ndarray,
    *,
    max_points: int = DEFAULT_MAX_POINTS,
    crop: tuple[np.ndarray, np.ndarray] | None = None,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project every depth frame and keep at most ``max_points`` points per frame.

    depth_m    : (T, H, W) metres, 0 = no reading
    K          : (3, 3) intrinsics
    max_points : cap per frame; the kept pixels are those of lowest fixed random priority (the same for all
                 frames, so a static surface keeps the same sample and the cloud does not shimmer)
    crop       : optional (lo, hi) box in the **camera** frame, metres; points outside are dropped first
    returns    : points (N, 3) float32 camera-frame metres, all frames concatenated; counts (T,) int64 points
                 kept per frame; candidates (T,) int64 valid (in-crop) pixels per frame before the cap
    """
    from transfer4d.camera import backproject_image

    depth = np.asarray(depth_m)
    if depth.ndim != 3:
        raise ShapeError(f"depth_m must be (T, H, W), got {depth.shape}")
    T, H, W = depth.shape
    rays = backproject_image(np.ones((H, W)), K).reshape(-1, 3).astype(np.float32)  # pixel → point at 1 m
    priority = np.random.default_rng(seed).permutation(H * W).astype(np.int64)
    chunks, counts, candidates = [], np.zeros(T, dtype=np.int64), np.zeros(T, dtype=np.int64)
    for t in range(T):  # frames, not pixels: each frame is vectorised
        flat = depth[t].reshape(-1)
        valid = flat > 0
        if crop is not None:
            valid &= (flat >= crop[0][2]) & (flat <= crop[1][2])
        idx = np.flatnonzero(valid)
        pts = rays[idx] * flat[idx, None]
        if crop is not None and len(idx):
            inside = np.all((pts >= crop[0]) & (pts <= crop[1]), axis=1)
            idx, pts = idx[inside], pts[inside]
        candidates[t] = len(idx)
        if len(idx) > max_points:
            pick = np.argpartition(priority[idx], max_points - 1)[:max_points]
            pts = pts[np.sort(pick)]
        chunks.append(pts.astype(np.float32))
        counts[t] = len(pts)
    points = np.concatenate(chunks) if chunks else np.zeros((0, 3), np.float32)
    return points, counts, candidates


# --------------------------------------------------------------------------------------------- mesh
def decimate_grid_mesh(
    vertices: np.ndarray, faces: np.ndarray, vertex_pixel: np.ndarray | None, *, max_vertices: int
) -> tuple[np.ndarray, np.ndarray]:
    """Coarsen a depth-image mesh (one vertex per pixel) to at most ``max_vertices`` vertices.

    Keeps the vertices whose pixel row and column are multiples of a stride s and re-triangulates the coarse
    grid: two triangles per s×s block whose 4 corners exist and whose 5 edges are all shorter than 1.5 s × the
    longest edge of the original grid mesh (so holes and depth jumps stay open).

    Vertices without a pixel (a negative row or column: not from the source frame, e.g. added by fusion) are off
    the grid, so they are never placed by their (wrapped) pixel: all of them are kept, with the original faces
    whose three corners are all kept (the added surface stays whole; its faces to grid vertices the stride drops
    are dropped too, so a seam up to one coarse cell wide can open where it meets the grid). They count against
    ``max_vertices``; when they alone fill it (or no vertex has a pixel), the mesh is returned as is.

    vertices     : (V, 3) metres (source frame)
    faces        : (F, 3) int
    vertex_pixel : (V, 2) int (row, column), negative = no pixel; or None (then the mesh is returned as is)
    returns      : keep (V',) int64 increasing indices into ``vertices``; faces (F', 3) int64 into ``keep``
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    V = len(vertices)
    if V <= max_vertices or vertex_pixel is None or len(faces) == 0:
        return np.arange(V, dtype=np.int64), faces
    pix = np.asarray(vertex_pixel, dtype=np.int64)
    if pix.shape != (V, 2):
        raise ShapeError(f"vertex_pixel must be (V={V}, 2), got {pix.shape}")
    on_grid = (pix >= 0).all(axis=1)
    off_grid = np.flatnonzero(~on_grid)
    budget = max_vertices - len(off_grid)
    if budget < 1 or len(off_grid) == V:
        log.debug("decimate: %d of %d vertices have no pixel; mesh kept as is", len(off_grid), V)
        return np.arange(V, dtype=np.int64), faces
    grid_faces = faces[on_grid[faces].all(axis=1)]
    ref = grid_faces if len(grid_faces) else faces
    e = vertices[ref] - vertices[np.roll(ref, 1, axis=1)]
    max_edge = float(np.sqrt((e**2).sum(-1)).max())
    s = max(2, math.ceil(math.sqrt(V / max_vertices)))
    while True:
        keep = np.flatnonzero(on_grid & (pix[:, 0] % s == 0) & (pix[:, 1] % s == 0))
        if len(keep) <= budget:
            break
        s += 1
    new_faces = _coarse_grid_faces(vertices[keep], pix[keep] // s, 1.5 * s * max_edge)
    if len(off_grid) == 0:
        return keep, new_faces
    kept = np.union1d(keep, off_grid)
    slot = np.full(V, -1, dtype=np.int64)
    slot[kept] = np.arange(len(kept))
    added = faces[~on_grid[faces].all(axis=1) & (slot[faces] >= 0).all(axis=1)]  # faces touching added vertices
    return kept, np.concatenate([slot[keep[new_faces]], slot[added]]).reshape(-1, 3)


def _coarse_grid_faces(p: np.ndarray, cells: np.ndarray, limit: float) -> np.ndarray:
    """Two triangles (F, 3) int64 into ``p`` per block of 4 existing corners whose 5 edges are < ``limit``.

    p     : (n, 3) kept vertices
    cells : (n, 2) int coarse-grid (row, column) of each
    """
    if len(p) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    rows, cols = cells[:, 0] - cells[:, 0].min(), cells[:, 1] - cells[:, 1].min()
    grid = np.full((rows.max() + 2, cols.max() + 2), -1, dtype=np.int64)
    grid[rows, cols] = np.arange(len(p))
    a, b, c, d = grid[:-1, :-1], grid[:-1, 1:], grid[1:, :-1], grid[1:, 1:]
    ok = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    a, b, c, d = a[ok], b[ok], c[ok], d[ok]
    short = np.ones(len(a), dtype=bool)  # coarse diagonals are s × the original ones: the limit leaves a margin
    for i, j in ((a, b), (a, c), (b, d), (c, d), (b, c)):
        short &= np.linalg.norm(p[i] - p[j], axis=1) < limit
    a, b, c, d = a[short], b[short], c[short], d[short]
    return np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])


# --------------------------------------------------------------------------------------------- metrics
def per_frame_series(metrics: dict, *, frames: int | None = None, prefix: str = "") -> dict[str, list]:
    """Find per-frame numeric arrays anywhere in a metrics dict.

    metrics : parsed ``*_metrics.json``
    frames  : if given, only lists of exactly this length count; else any numeric list of length ≥ 2
    returns : {dotted key: list of float or None (NaN, inf and null become None)}
    """
    found: dict[str, list] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            found.update(per_frame_series(value, frames=frames, prefix=f"{name}."))
        elif isinstance(value, list) and value and all(_is_number_or_null(x) for x in value):
            if any(x is not None for x in value) and (len(value) == frames if frames else len(value) >= 2):
                found[name] = [_finite_or_none(x) for x in value]
    return found


def scalar_metrics(metrics: dict, *, prefix: str = "") -> dict[str, float | str]:
    """Flat {dotted key: number or short string} of a metrics dict's scalars (lists left out)."""
    out: dict[str, float | str] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(scalar_metrics(value, prefix=f"{name}."))
        elif isinstance(value, bool):
            out[name] = str(value).lower()
        elif isinstance(value, int | float):
            out[name] = _finite_or_none(value)
        elif isinstance(value, str) and len(value) <= 80:
            out[name] = value
    return out


def _is_number_or_null(x) -> bool:
    return x is None or (isinstance(x, int | float) and not isinstance(x, bool))


def _finite_or_none(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# --------------------------------------------------------------------------------------------- export
def export_viewer_data(
    out_dir: str | os.PathLike,
    *,
    max_points: int = DEFAULT_MAX_POINTS,
    max_mesh_vertices: int = DEFAULT_MAX_MESH_VERTICES,
) -> ViewerData:
    """Read every artefact present in ``out_dir`` and pack it for the page.

    out_dir           : a run's output folder (any artefact may be missing)
    max_points        : point-cloud cap per frame
    max_mesh_vertices : tracked-mesh cap (decimated on its pixel grid above it)
    returns           : ``ViewerData``; ``meta["missing"]`` lists human-readable notes on what is absent
    """
    out = Path(out_dir)
    if not out.is_dir():
        raise InputError(f"{out}: no such output folder")
    data = ViewerData()
    meta = data.meta
    meta.update(version=DATA_FORMAT_VERSION, title=out.resolve().name, fps=DEFAULT_FPS, missing=[], frames=0)
    missing: list[str] = meta["missing"]
    track, skeleton, capture = _read_track(out, missing), _read_skeleton(out, missing), _read_capture(out, missing)
    if track is not None:
        meta["fps"] = track.fps
    mesh = _decimated_mesh(track, max_mesh_vertices) if track is not None else None
    joints = skeleton.joint_positions if skeleton is not None else None
    traj = mesh[0] if mesh is not None else None

    # the scene box (camera frame), and the crop of the point clouds around the tracked object
    crop = object_box = None
    if traj is not None or joints is not None:
        object_box = lo_c, hi_c = scene_box([a for a in (traj, joints) if a is not None], pad=0.0)
        margin = max(0.25 * float(np.linalg.norm(hi_c - lo_c)), 0.1)
        crop = (lo_c - margin, hi_c + margin)
    clouds = sample_point_clouds(capture.depth_m, capture.K, max_points=max_points, crop=crop) if capture else None
    points = clouds[0] if clouds is not None else None
    boxes = [scene_box([a], pad=0.0) for a in (traj, joints, points) if a is not None and a.size]
    lo, hi = scene_box([_view_corners(*b) for b in boxes])
    meta["box"] = {"lo": lo.tolist(), "hi": hi.tolist()}
    # the grid goes under the object's lowest point over the sequence (its feet; view y = −camera y)
    meta["floor_y"] = float(-object_box[1][1]) if object_box is not None else float(lo[1])

    frame_counts = []
    if clouds is not None:
        frame_counts.append(capture.num_frames)
        _pack_points(data, capture, clouds, lo, hi, max_points)
    if mesh is not None:
        frame_counts.append(traj.shape[0])
        _pack_mesh(data, track, mesh, lo, hi)
    if skeleton is not None:
        frame_counts.append(joints.shape[0])
        data.blobs["joint_positions"] = to_view(joints).astype(np.float32).tobytes()
        data.blobs["joint_parents"] = skeleton.joint_parents.astype(np.int32).tobytes()
        meta["skeleton"] = {"frames": joints.shape[0], "joints": len(skeleton.joint_parents),
                            "names": list(skeleton.joint_names)}  # fmt: skip
    _pack_glb(data, out / "result.glb")
    meta["frames"] = max(frame_counts) if frame_counts else 0
    meta["series"], meta["scalars"] = _metrics(out, meta["frames"], missing)
    meta["has"] = {
        "points": "points" in data.blobs,
        "mesh": "mesh_positions" in data.blobs,
        "skeleton": "joint_positions" in data.blobs,
        "glb": "glb" in data.blobs,
    }
    return data


def _read_track(out: Path, missing: list[str]):
    """The tracked source mesh (``records.Track``, trajectory kept float32 as stored: it can be large), or None."""
    from transfer4d.track.track import load_track

    try:
        return load_track(out / "track.npz", trajectory_dtype=np.float32)
    except InputError as exc:
        missing.append(f"track.npz: {_why(exc)} — run `t4d track` (tracked source mesh)")
        return None


def _read_skeleton(out: Path, missing: list[str]):
    """The motion skeleton (``records.MotionSkeleton``), or None."""
    from transfer4d.skeleton.skeleton import load_motion_skeleton

    try:
        return load_motion_skeleton(out / "skeleton.npz")
    except InputError as exc:
        missing.append(f"skeleton.npz: {_why(exc)} — run `t4d skeleton` (motion skeleton)")
        return None


def _read_capture(out: Path, missing: list[str]):
    """The input depth frames, as the stages read them (``OUT/capture.json`` says from where), or None."""
    from transfer4d.artefacts import read_json, recorded_capture_path
    from transfer4d.io.capture import read_capture

    if not (out / "capture.json").is_file():
        missing.append("capture.json: not found (input depth frames; every stage writes it)")
        return None
    try:
        info = read_json(out / "capture.json")
        kwargs = {k: info[k] for k in ("intrinsics", "depth_scale") if info.get(k) is not None}
        return read_capture(recorded_capture_path(out), **kwargs)
    except (InputError, KeyError, TypeError) as exc:
        missing.append(f"capture: {exc} (input depth frames)")
        return None


def _decimated_mesh(track, max_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(trajectory (T, V', 3) of the kept vertices, faces (F', 3) over them, kept vertex ids (V',)): decimated on
    the pixel grid first, so the box, the crop and the data only touch what is shown."""
    keep, faces = decimate_grid_mesh(track.vertices, track.faces, track.vertex_pixel, max_vertices=max_vertices)
    return track.trajectory[:, keep], faces, keep


def _pack_points(data: ViewerData, capture, clouds, lo, hi, max_points: int) -> None:
    points, counts, candidates = clouds
    H, W = capture.image_size
    data.meta["capture_info"] = {"frames": capture.num_frames, "width": W, "height": H,
                                 "fx": float(capture.K[0, 0]), "max_points": max_points}  # fmt: skip
    if points.shape[0] == 0:
        data.meta["missing"].append("capture: no depth reading near the tracked object in any frame")
        return
    data.blobs["points"] = quantize(to_view(points), lo, hi).tobytes()
    data.blobs["point_offsets"] = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.uint32).tobytes()
    data.blobs["point_counts"] = counts.astype(np.uint32).tobytes()
    z = points[:, 2]
    z_lo, z_hi = np.percentile(z, [1, 99])
    stride = math.sqrt(max(1.0, candidates.sum() / max(1, counts.sum())))  # pixels between kept points
    data.meta["points"] = {
        "frames": len(counts),
        "total": int(counts.sum()),
        "max_per_frame": int(counts.max()),
        "mean_per_frame": float(np.mean(counts)),
        "depth_range_m": [float(z_lo), float(max(z_hi, z_lo + 1e-3))],
        # a bit less than the spacing of the kept points, so the tracked mesh shows between them
        "point_size_m": float(np.median(z) / capture.K[0, 0] * stride * 0.8),
    }


def tracking_rank(frames: np.ndarray, num_frames: int, source_frame: int) -> np.ndarray:
    """Where each frame (any int array) comes in the tracking order: the source frame 0, then the frames in the
    order the track loop fits them (``track._frame_order``: forwards, then backwards)."""
    from transfer4d.track.track import _frame_order

    order = [source_frame] + [t for t, _ in _frame_order(num_frames, source_frame)]
    rank = np.empty(num_frames, dtype=np.int64)
    rank[order] = np.arange(num_frames)
    return rank[np.asarray(frames, dtype=np.int64)]


def growth_order(faces: np.ndarray, first_seen: np.ndarray, num_frames: int, source_frame: int):
    """Faces in the order the model grew, and how many of them the model had at each frame.

    faces      : (F, 3) int; first_seen (V,) int — the frame each vertex entered the model
    returns    : order (F,) int64 (a stable sort of the faces by when their last corner entered, in tracking
                 order) and counts (T,) int64: the faces of the model as it was when frame t was tracked
    """
    face_rank = tracking_rank(first_seen, num_frames, source_frame)[np.asarray(faces, dtype=np.int64)].max(axis=1)
    order = np.argsort(face_rank, kind="stable")
    frame_rank = tracking_rank(np.arange(num_frames), num_frames, source_frame)
    counts = np.searchsorted(face_rank[order], frame_rank, side="right")
    return order, counts.astype(np.int64)


def _pack_mesh(data: ViewerData, track, mesh, lo, hi) -> None:
    traj, faces, keep = mesh
    first_seen = np.asarray(track.first_seen)[keep]
    added = first_seen != track.source_frame
    if added.any():  # a grown model: faces in the order it grew, the page draws the first counts[t] of them
        order, counts = growth_order(faces, first_seen, traj.shape[0], int(track.source_frame))
        faces = faces[order]
        data.blobs["mesh_face_counts"] = counts.astype(np.uint32).tobytes()
        data.blobs["mesh_added"] = added.astype(np.uint8).tobytes()
    data.blobs["mesh_positions"] = quantize(to_view(traj), lo, hi).tobytes()
    data.blobs["mesh_faces"] = faces.astype(np.uint32).tobytes()
    data.meta["mesh"] = {
        "frames": traj.shape[0],
        "vertices": len(keep),
        "faces": len(faces),
        "source_vertices": int(track.vertices.shape[0]),
        "source_faces": len(track.faces),
        "source_frame": int(track.source_frame),
        "added_vertices": int(added.sum()),
    }


def _pack_glb(data: ViewerData, glb: Path) -> None:
    """The result (glTF, already +Y up), as it is."""
    if not glb.is_file():
        data.meta["missing"].append("result.glb: not found — run `t4d transfer` (animated target mesh)")
        return
    raw = glb.read_bytes()
    if raw[:4] != b"glTF":
        data.meta["missing"].append("result.glb: not a binary glTF file")
        return
    data.blobs["glb"] = raw
    data.meta["glb"] = {"file": glb.name, "bytes": len(raw)}


def _metrics(out: Path, frames: int, missing: list[str]) -> tuple[dict, dict]:
    """(per-frame series by "stage: key", scalar metrics by stage) of the stages' metrics files."""
    from transfer4d.artefacts import read_json

    series, scalars = {}, {}
    for name in METRIC_FILES:
        path = out / name
        if not path.is_file():
            continue
        try:
            metrics = read_json(path)
        except InputError as exc:
            missing.append(f"{name}: {_why(exc)}")
            continue
        if not isinstance(metrics, dict):
            continue
        stage = name.removesuffix("_metrics.json")
        for key, values in per_frame_series(metrics, frames=frames or None).items():
            series[f"{stage}: {key}"] = values
        scalars[stage] = scalar_metrics(metrics)
    if not (out / "track_metrics.json").is_file():
        missing.append("track_metrics.json: not found (per-frame metric plots)")
    return series, scalars


def _why(exc: Exception) -> str:
    """The part of an error message after the file name (messages read '<file>: <what is wrong>')."""
    text = str(exc)
    return text.split(": ", 1)[1] if ": " in text else text


def data_script(data: ViewerData) -> str:
    """The classic-script text of ``data.js``: ``window.T4D_DATA = {"meta": …, "blobs": {name: base64}};``."""
    payload = {
        "meta": data.meta,
        "blobs": {k: base64.b64encode(v).decode("ascii") for k, v in data.blobs.items()},
    }
    text = json.dumps(payload, separators=(",", ":"), allow_nan=False, default=_finite_or_none)
    return f"window.T4D_DATA = {text};\n"


def parse_data_script(text: str) -> ViewerData:
    """Inverse of ``data_script`` (for tests and tools)."""
    head = "window.T4D_DATA = "
    if not text.startswith(head):
        raise ValueError("not a T4D data script")
    payload = json.loads(text[len(head) :].rstrip().rstrip(";"))
    return ViewerData(meta=payload["meta"], blobs={k: base64.b64decode(v) for k, v in payload["blobs"].items()})
