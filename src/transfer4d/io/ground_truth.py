"""``gt.npz``: ground truth of a synthetic capture (see ``records.GroundTruth``; keys documented in
docs/conventions.md). Written compressed; bulk arrays as float32 / int32 so any tool can read them."""

from __future__ import annotations

import json
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from transfer4d.artefacts import load_npz, save_npz
from transfer4d.errors import ArtefactError, InputError
from transfer4d.kinematics import rebase_motion
from transfer4d.records import FrameSubset, GroundTruth, MotionSkeleton

GT_FILENAME = "gt.npz"
_SKELETON_KEYS = (
    "joint_parents",
    "rest_joint_positions",
    "joint_positions",
    "joint_transforms",
    "local_rotations",
    "root_translations",
    "skin_weights",
)
_PIXEL_KEYS = ("pixel_face", "pixel_bary")


def save_ground_truth(path: str | Path, gt: GroundTruth) -> Path:
    arrays: dict[str, np.ndarray] = {
        "faces": gt.faces.astype(np.int32),
        "vertices": gt.vertices.astype(np.float32),
        "rest_vertices": gt.rest_vertices.astype(np.float32),
        "metadata_json": np.array(json.dumps(gt.metadata)),
    }
    if isinstance(gt.pixel_face, FrameSubset):
        raise ValueError("cannot save a ground truth whose pixel arrays hold only some frames")
    if gt.pixel_face is not None:
        arrays["pixel_face"] = gt.pixel_face.astype(np.int32)
        arrays["pixel_bary"] = gt.pixel_bary.astype(np.float32)
    if gt.has_skeleton:
        arrays["joint_names"] = np.array(gt.joint_names, dtype=np.str_)
        for key in _SKELETON_KEYS:
            arrays[key] = getattr(gt, key).astype(np.int32 if key == "joint_parents" else np.float32)
    if "camera_from_creature" in gt.metadata:
        arrays["camera_from_creature"] = np.asarray(gt.metadata["camera_from_creature"], dtype=np.float64)
    return save_npz(path, arrays)


def load_ground_truth(path: str | Path, *, pixel_frames: Sequence[int] | None = None) -> GroundTruth:
    """Load ``gt.npz``; float arrays come back float64 (pixel arrays stay compact: int32 / float32).

    pixel_frames : None reads the per-pixel truth of every frame (pixel_face (T, H, W), pixel_bary
                   (T, H, W, 3)); a sequence of frame indices reads only those frames, streamed from the
                   archive frame by frame (the full arrays never exist in memory), into ``records.FrameSubset``
                   arrays of the same (T, ...) shape whose other frames raise ``FrameNotLoadedError``.
                   Everything else is read in full.
    """
    path = Path(path)
    data = load_npz(path, required=("faces", "vertices"), skip=_PIXEL_KEYS if pixel_frames is not None else ())
    if pixel_frames is not None:
        frames = sorted({int(t) for t in pixel_frames})
        with zipfile.ZipFile(path) as archive:
            if "pixel_face.npy" in archive.namelist():
                for key in _PIXEL_KEYS:
                    data[key] = _read_frames(archive, key, frames, path)
    f64 = {k: np.asarray(v, dtype=np.float64) for k, v in data.items() if k in _SKELETON_KEYS}
    metadata = json.loads(str(data["metadata_json"])) if "metadata_json" in data else {}
    metadata["path"] = str(path)
    has_skeleton = "joint_parents" in data
    for key, values in (("vertices", data["vertices"]), *f64.items()):
        values = np.asarray(values)
        if not np.issubdtype(values.dtype, np.number) or not np.isfinite(values).all():
            raise ArtefactError(f"{path}: {key} holds non-finite or non-numeric values")
    vertices = data["vertices"].astype(np.float64)
    faces = np.asarray(data["faces"])
    if not np.issubdtype(faces.dtype, np.integer) or (
        faces.size and (faces.min() < 0 or faces.max() >= (vertices.shape[1] if vertices.ndim == 3 else 0))
    ):
        raise ArtefactError(f"{path}: faces are not whole numbers indexing the mesh's vertices")
    try:
        return _ground_truth(data, f64, vertices, metadata, has_skeleton)
    except ValueError as exc:  # ShapeError: arrays that do not fit together
        raise ArtefactError(f"{path}: inconsistent ground-truth arrays ({exc})") from None


def _ground_truth(data: dict, f64: dict, vertices: np.ndarray, metadata: dict, has_skeleton: bool) -> GroundTruth:
    return GroundTruth(
        faces=data["faces"].astype(np.int64),
        vertices=vertices,
        rest_vertices=data["rest_vertices"].astype(np.float64) if "rest_vertices" in data else vertices[0],
        pixel_face=data.get("pixel_face"),
        pixel_bary=data.get("pixel_bary"),
        joint_names=tuple(str(n) for n in data["joint_names"]) if has_skeleton else None,
        joint_parents=f64["joint_parents"].astype(np.int64) if has_skeleton else None,
        rest_joint_positions=f64.get("rest_joint_positions"),
        joint_positions=f64.get("joint_positions"),
        joint_transforms=f64.get("joint_transforms"),
        local_rotations=f64.get("local_rotations"),
        root_translations=f64.get("root_translations"),
        skin_weights=f64.get("skin_weights"),
        metadata=metadata,
    )


def _read_frames(archive: zipfile.ZipFile, key: str, frames: list[int], path: Path) -> FrameSubset:
    """Frames ``frames`` (increasing) of the (T, ...) array ``key`` of an ``.npz``, read sequentially.

    The member is decompressed as a stream: the bytes of frames before the last wanted one are read and
    dropped through a small buffer, and reading stops after the last wanted frame.
    """
    fmt = np.lib.format
    member = f"{key}.npy"
    try:
        with archive.open(member) as fh:
            version = fmt.read_magic(fh)
            if version == (1, 0):
                shape, fortran_order, dtype = fmt.read_array_header_1_0(fh)
            elif version == (2, 0):
                shape, fortran_order, dtype = fmt.read_array_header_2_0(fh)
            else:
                raise ArtefactError(f"{path}: {key}: unsupported .npy format version {version}")
            if fortran_order or dtype.hasobject or len(shape) < 1:
                raise ArtefactError(f"{path}: {key}: expected a C-ordered (T, ...) numeric array")
            T = int(shape[0])
            bad = [t for t in frames if not 0 <= t < T]
            if bad:
                raise InputError(f"{path}: frame {bad[0]} asked for, but the ground truth has {T} frames")
            frame_bytes = dtype.itemsize * int(np.prod(shape[1:], dtype=np.int64))
            out = np.empty((len(frames),) + tuple(shape[1:]), dtype=dtype)
            scratch = memoryview(bytearray(min(max(frame_bytes, 1), 1 << 22)))
            position = 0  # frame the stream is at
            for row, t in enumerate(frames):
                _skip(fh, (t - position) * frame_bytes, scratch, path, key)
                _fill(fh, memoryview(out[row].reshape(-1).view(np.uint8)), path, key)
                position = t + 1
    except KeyError:
        raise ArtefactError(f"{path}: missing key {key}") from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ArtefactError(f"{path}: {key}: not readable ({exc})") from None
    if not out.dtype.isnative:
        out = out.astype(out.dtype.newbyteorder("="))
    return FrameSubset(out, frames, T)


def _fill(fh, buf: memoryview, path: Path, key: str) -> None:
    """Read exactly ``len(buf)`` bytes of ``fh`` into ``buf``."""
    got = 0
    while got < len(buf):
        n = fh.readinto(buf[got:])
        if not n:
            raise ArtefactError(f"{path}: {key}: truncated array data")
        got += n


def _skip(fh, nbytes: int, scratch: memoryview, path: Path, key: str) -> None:
    """Read and drop ``nbytes`` bytes of ``fh`` through ``scratch``."""
    while nbytes > 0:
        _fill(fh, scratch[: min(nbytes, len(scratch))], path, key)
        nbytes -= min(nbytes, len(scratch))


def find_ground_truth(capture_path: str | Path, *, pixel_frames: Sequence[int] | None = None) -> GroundTruth | None:
    """The ``gt.npz`` beside a capture (inside a capture folder, or next to a depth stack), if any.

    pixel_frames : as in ``load_ground_truth`` (None: the per-pixel truth of every frame)
    """
    capture_path = Path(capture_path)
    folder = capture_path if capture_path.is_dir() else capture_path.parent
    gt_path = folder / GT_FILENAME
    return load_ground_truth(gt_path, pixel_frames=pixel_frames) if gt_path.is_file() else None


def motion_skeleton_from_gt(gt: GroundTruth, *, rest_frame: int = 0) -> MotionSkeleton:
    """The ground-truth skeleton and motion, re-based so that ``rest_frame`` is the rest pose."""
    if not gt.has_skeleton:
        source = gt.metadata.get("path", GT_FILENAME)
        raise InputError(f"{source}: this ground truth has no skeleton (rendered from a .anime file?)")
    rest, local, root = rebase_motion(gt.joint_parents, gt.joint_positions, gt.local_rotations, rest_frame)
    return MotionSkeleton(
        joint_names=gt.joint_names,
        joint_parents=gt.joint_parents,
        rest_joint_positions=rest,
        local_rotations=local,
        root_translations=root,
        joint_positions=gt.joint_positions,
    )


def ground_truth_summary(capture_path: str | Path) -> dict | None:
    """Cheap look at the ``gt.npz`` beside a capture (reads only small keys): metadata, vertex and joint counts."""
    capture_path = Path(capture_path)
    gt_path = (capture_path if capture_path.is_dir() else capture_path.parent) / GT_FILENAME
    if not gt_path.is_file():
        return None
    with np.load(gt_path, allow_pickle=False) as data:
        summary = json.loads(str(data["metadata_json"])) if "metadata_json" in data.files else {}
        summary["mesh_vertices"] = int(data["rest_vertices"].shape[0]) if "rest_vertices" in data.files else None
        summary["joints"] = int(data["joint_names"].shape[0]) if "joint_names" in data.files else 0
    return summary
