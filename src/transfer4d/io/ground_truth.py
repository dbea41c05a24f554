"""``gt.npz``: ground truth of a synthetic capture (see ``records.GroundTruth``; keys documented in
docs/conventions.md). Written compressed; bulk arrays as float32 / int32 so any tool can read them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from transfer4d.artefacts import load_npz, save_npz
from transfer4d.errors import InputError
from transfer4d.kinematics import rebase_motion
from transfer4d.records import GroundTruth, MotionSkeleton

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


def save_ground_truth(path: str | Path, gt: GroundTruth) -> Path:
    arrays: dict[str, np.ndarray] = {
        "faces": gt.faces.astype(np.int32),
        "vertices": gt.vertices.astype(np.float32),
        "rest_vertices": gt.rest_vertices.astype(np.float32),
        "metadata_json": np.array(json.dumps(gt.metadata)),
    }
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


def load_ground_truth(path: str | Path) -> GroundTruth:
    """Load ``gt.npz``; float arrays come back float64 (pixel arrays stay compact: int32 / float32)."""
    data = load_npz(path, required=("faces", "vertices"))
    f64 = {k: np.asarray(v, dtype=np.float64) for k, v in data.items() if k in _SKELETON_KEYS}
    metadata = json.loads(str(data["metadata_json"])) if "metadata_json" in data else {}
    metadata["path"] = str(path)
    has_skeleton = "joint_parents" in data
    vertices = data["vertices"].astype(np.float64)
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


def find_ground_truth(capture_path: str | Path) -> GroundTruth | None:
    """The ``gt.npz`` beside a capture (inside a capture folder, or next to a depth stack), if any."""
    capture_path = Path(capture_path)
    folder = capture_path if capture_path.is_dir() else capture_path.parent
    gt_path = folder / GT_FILENAME
    return load_ground_truth(gt_path) if gt_path.is_file() else None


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
        summary["mesh_vertices"] = (
            int(data["rest_vertices"].shape[0]) if "rest_vertices" in data.files else None
        )
        summary["joints"] = int(data["joint_names"].shape[0]) if "joint_names" in data.files else 0
    return summary
