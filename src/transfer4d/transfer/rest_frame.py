"""Which frame of the source motion is the transfer's rest pose: the pose the target's bind pose stands for.

Delta retargeting (``retarget.py``) applies the source's rotations *from its rest frame* to the target's bind
pose, and the embedding fits the source skeleton *at its rest frame* into the target. The skeleton stage's rest
frame is the track's source frame, chosen for tracking (the silhouette medoid): a mid-stride pose more often
than not. An artist's mesh stands in a neutral pose, so the rest frame is chosen apart from it: ``"auto"`` takes
the **pose medoid**, the frame whose joints, rigidly aligned, are nearest on average to every other frame's (in a
gait, the mid-stance, legs under the body; in a motion that starts from rest and ramps up, its first frames).
"""

from __future__ import annotations

import numpy as np

from transfer4d.errors import InputError
from transfer4d.kinematics import bbox_diagonal, rebase_motion
from transfer4d.records import MotionSkeleton

# Candidates are scored against at most this many frames spread over the motion: the mean distance to 200
# frames ranks frames as the mean to all of them does, at a bounded cost for long captures.
MAX_REFERENCE_FRAMES = 200
# "auto" keeps the skeleton's own rest frame unless the medoid is nearer to the other poses by this share of
# the skeleton's size: the rest frame's joints sit on the medial axis of the mesh they were built on, and a pick
# among near-equal poses is noise.
AUTO_REST_MARGIN = 0.0005


def mean_pose_distances(joint_positions: np.ndarray) -> np.ndarray:
    """Per frame, the mean distance of its pose to the other frames' poses, as a share of the skeleton's size.

    The distance between two poses is the RMS distance of their joints after the best rigid alignment
    (rotation + translation) of one onto the other: the local pose error of the joints, so that where the body
    is and which way it faces do not count, long bones count more than short ones, and a bone's twist (which a
    partial view hardly determines) not at all.

    joint_positions : (T, J, 3) metres
    returns         : (T,) RMS distance / bounding-box diagonal of frame 0's joints, mean over
                      ≤ ``MAX_REFERENCE_FRAMES`` frames spread over the motion
    """
    P = np.asarray(joint_positions, dtype=np.float64)
    T, J = P.shape[:2]
    if J < 2 or T < 2:
        return np.zeros(T)
    X = P - P.mean(axis=1, keepdims=True)
    refs = X[np.unique(np.linspace(0, T - 1, min(T, MAX_REFERENCE_FRAMES)).round().astype(np.int64))]
    norms, ref_norms = (X**2).sum(axis=(1, 2)), (refs**2).sum(axis=(1, 2))
    out = np.empty(T)
    for start in range(0, T, 64):  # (64, ≤200, 3, 3) cross-covariances at a time
        H = np.einsum("ajk,bjl->abkl", X[start : start + 64], refs)
        U, S, Vt = np.linalg.svd(H)
        S[..., 2] *= np.sign(np.linalg.det(U @ Vt))  # a proper rotation: no reflection
        # min over R of |R Xa - Xb|² = |Xa|² + |Xb|² - 2 Σ singular values (Kabsch)
        squared = norms[start : start + 64, None] + ref_norms[None] - 2.0 * S.sum(axis=-1)
        out[start : start + 64] = np.sqrt(np.maximum(squared, 0.0) / J).mean(axis=1)
    return out / max(bbox_diagonal(P[0]), 1e-12)


def pose_medoid_frame(motion: MotionSkeleton, *, prefer: int | None = None) -> int:
    """The frame whose pose is nearest on average to every other (``mean_pose_distances``' argmin); ``prefer``
    (the skeleton's own rest frame) is kept when it is within ``AUTO_REST_MARGIN`` of the best."""
    distances = mean_pose_distances(motion.joint_positions)
    best = int(np.argmin(distances))
    if prefer is not None and distances[prefer] <= distances[best] + AUTO_REST_MARGIN:
        return int(prefer)
    return best


def rebased(motion: MotionSkeleton, frame: int) -> MotionSkeleton:
    """The same motion with ``frame`` as the rest pose (identity rotations there; world motion unchanged)."""
    rest, local, root = rebase_motion(motion.joint_parents, motion.joint_positions, motion.local_rotations, frame)
    return MotionSkeleton(
        joint_names=tuple(motion.joint_names),
        joint_parents=np.asarray(motion.joint_parents, dtype=np.int64).copy(),
        rest_joint_positions=rest,
        local_rotations=local,
        root_translations=root,
        joint_positions=np.array(motion.joint_positions, dtype=np.float64, copy=True),
    )


def resolve_rest_frame(spec: str | int | None, motion: MotionSkeleton, own_rest_frame: int) -> int:
    """The rest frame named by ``--rest-frame``: ``"auto"`` (pose medoid; the default), ``"source"`` (the
    skeleton's own rest frame ``own_rest_frame``) or a frame index; an index outside the motion is an
    ``InputError``."""
    T = motion.local_rotations.shape[0]
    if spec is None or spec == "auto":
        return pose_medoid_frame(motion, prefer=own_rest_frame if 0 <= own_rest_frame < T else None)
    if spec == "source":
        return int(own_rest_frame)
    try:
        frame = int(spec)
    except (TypeError, ValueError):
        raise InputError(f"--rest-frame must be auto, source or a frame number, got {spec!r}") from None
    if not 0 <= frame < T:
        raise InputError(f"--rest-frame {frame} outside 0..{T - 1}")
    return frame


def at_rest_frame(motion: MotionSkeleton, spec: str | int | None, own_rest_frame: int) -> tuple[MotionSkeleton, int]:
    """(``motion`` re-based to the rest frame ``spec`` names (``resolve_rest_frame``), that frame); ``motion``
    itself where that is its own rest frame."""
    frame = resolve_rest_frame(spec, motion, own_rest_frame)
    return (motion if frame == own_rest_frame else rebased(motion, frame)), frame


def load_skeleton_at_rest_frame(out, spec: str | int | None = "auto") -> tuple[MotionSkeleton, int]:
    """``OUT/skeleton.npz`` re-based to the rest frame ``spec`` names, as ``t4d transfer --rest-frame`` does (the
    skeleton's own rest frame is ``OUT/track.npz``'s source frame, else 0), and that frame."""
    from pathlib import Path

    from transfer4d.skeleton.skeleton import load_motion_skeleton
    from transfer4d.track.track import read_track_timing

    out = Path(out)
    skeleton = load_motion_skeleton(out / "skeleton.npz")
    own = read_track_timing(out / "track.npz")[0] if (out / "track.npz").is_file() else 0
    return at_rest_frame(skeleton, spec, own)
