"""Retargeting: drive the embedded target skeleton with the source motion, then skin the target mesh.

Two modes (``retarget_motion(mode=...)``):

- ``"delta"`` (default): the target's world bone rotations are the source's rotations *from its rest pose*
  (joint frames are axis-aligned at rest, so these are the source's own world rotations): the target keeps its
  own rest shape and at the source's rest frame it equals its bind pose exactly (up to the root motion). Why the
  default: the target's rest pose is the artist's, and a bone direction the embedding got slightly wrong only
  shifts where a motion starts from, instead of re-posing the mesh from frame 0 (the absolute copy below turned
  a head or tail of a real target through up to ``max_correction_deg`` before any motion, folding the skin).
- ``"absolute"``: per joint j the rest alignment ``A_j`` takes the target's rest bone frame to the source's:
  start from the parent's alignment, then apply the smallest rotation bringing the (aligned) target bone
  direction onto the source bone direction (one child), or the best rotation for all child directions (several
  children, Kabsch); the twist therefore comes from the parent's frame. At frame t the target's world rotation
  is ``G_src[t, j] @ A_j``: every single-child bone points where the source's bone points at t — the source's
  pose is copied, the target's rest pose is lost. Useful when the two rest poses differ in pose, not anatomy
  (a T-pose target driven by an A-pose capture).

Local rotations follow from the world ones; the root translation is the source's displacement scaled by the
size ratio."""

from __future__ import annotations

import numpy as np

from transfer4d.errors import ShapeError
from transfer4d.kinematics import (
    forward_kinematics,
    local_from_world_rotations,
    nearest_rotation,
    skinning_matrices,
    world_rotations_from_local,
)
from transfer4d.records import MotionSkeleton

RETARGET_MODES = ("delta", "absolute")


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking direction a to direction b (3,) → (3, 3), det +1 (antiparallel handled)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a = a / max(np.linalg.norm(a), 1e-300)
    b = b / max(np.linalg.norm(b), 1e-300)
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1.0 + 1e-10:
        # 180°: rotate about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def _angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def rest_alignment(
    joint_parents: np.ndarray,
    source_rest: np.ndarray,
    target_rest: np.ndarray,
    *,
    max_correction_deg: float | None = 50.0,
) -> np.ndarray:
    """Per-joint rotations A (J, 3, 3) taking the target's rest bone frames onto the source's.

    joint_parents      : (J,)
    source_rest        : (J, 3) source rest joints
    target_rest        : (J, 3) embedded target rest joints (same frame)
    max_correction_deg : a joint whose correction (after its parent's) would exceed this keeps its
                         parent's alignment: so large a difference is taken for anatomy (a cow's hanging tail
                         against a bear's level one), not pose, and the source's rotations are copied there.
                         None = always correct.
    """
    limit = np.inf if max_correction_deg is None else np.radians(max_correction_deg)
    parents = np.asarray(joint_parents, dtype=np.int64)
    J = parents.shape[0]
    A = np.tile(np.eye(3), (J, 1, 1))
    for j in range(J):
        base = A[parents[j]] if parents[j] >= 0 else np.eye(3)
        kids = np.nonzero(parents == j)[0]
        if kids.size == 0:
            A[j] = base
            continue
        dt = (target_rest[kids] - target_rest[j]) @ base.T
        ds = source_rest[kids] - source_rest[j]
        nt = np.linalg.norm(dt, axis=1)
        ns = np.linalg.norm(ds, axis=1)
        good = (nt > 1e-9) & (ns > 1e-9)
        if not np.any(good):
            A[j] = base
            continue
        dt, ds = dt[good] / nt[good, None], ds[good] / ns[good, None]
        if dt.shape[0] == 1:
            R = rotation_between(dt[0], ds[0])
            A[j] = (R if _angle(R) <= limit else np.eye(3)) @ base
            continue
        H = dt.T @ ds
        S = np.linalg.svd(H, compute_uv=False)
        if S[1] < 1e-6 * max(S[0], 1e-300):  # all child directions parallel: no twist information
            R = rotation_between(dt.mean(0), ds.mean(0))
        else:
            R = nearest_rotation(H.T)
        A[j] = (R if _angle(R) <= limit else np.eye(3)) @ base
    return A


def retarget_motion(
    source: MotionSkeleton,
    target_rest_joint_positions: np.ndarray,
    *,
    size_ratio: float = 1.0,
    mode: str = "delta",
    max_correction_deg: float | None = 50.0,
) -> MotionSkeleton:
    """The source motion on the target skeleton (rest = ``target_rest_joint_positions``, same frame).

    mode               : "delta" (rotations from the source's rest applied to the target's rest) or
                         "absolute" (the source's bone directions copied); see the module docstring
    max_correction_deg : "absolute" only: see ``rest_alignment``

    returns : MotionSkeleton with the source's names and topology, the target's rest joints, local rotations
              (T, J, 3, 3), root translations scaled by ``size_ratio`` about the rest root, joint
              positions (T, J, 3)
    """
    target_rest = np.asarray(target_rest_joint_positions, dtype=np.float64)
    if target_rest.shape != source.rest_joint_positions.shape:
        raise ShapeError(
            f"target rest joints {target_rest.shape} differ from the source's "
            f"{source.rest_joint_positions.shape}"
        )
    if mode not in RETARGET_MODES:
        raise ValueError(f"retarget mode must be one of {RETARGET_MODES}, got {mode!r}")
    parents = np.asarray(source.joint_parents, dtype=np.int64)
    if mode == "delta":
        local = np.array(source.local_rotations, dtype=np.float64, copy=True)
    else:
        A = rest_alignment(
            parents, source.rest_joint_positions, target_rest, max_correction_deg=max_correction_deg
        )
        G = world_rotations_from_local(parents, source.local_rotations) @ A[None]
        local = local_from_world_rotations(parents, G)
    root = target_rest[0] + size_ratio * (source.root_translations - source.rest_joint_positions[0])
    world = forward_kinematics(parents, target_rest, local, root)
    return MotionSkeleton(
        joint_names=tuple(source.joint_names),
        joint_parents=parents.copy(),
        rest_joint_positions=target_rest.copy(),
        local_rotations=local,
        root_translations=root,
        joint_positions=world[..., :3, 3].copy(),
    )


def deform(motion: MotionSkeleton, rest_vertices: np.ndarray, skin_weights: np.ndarray) -> np.ndarray:
    """Linear blend skinning of the target mesh with its retargeted motion → (T, V, 3) metres.

    Same result as ``kinematics.linear_blend_skinning``; the per-vertex 3×4 blend is one sparse matrix product
    (weights have ≤ 4 non-zeros per row), ~5× faster on a 20k-vertex, 120-frame target.

    rest_vertices : (V, 3), skin_weights : (V, J) rows summing to 1
    """
    import scipy.sparse as sp

    world = forward_kinematics(
        motion.joint_parents, motion.rest_joint_positions, motion.local_rotations, motion.root_translations
    )
    S = skinning_matrices(world, motion.rest_joint_positions)  # (T, J, 4, 4)
    X = np.asarray(rest_vertices, dtype=np.float64)
    W = sp.csr_matrix(np.asarray(skin_weights, dtype=np.float64))
    T, J = S.shape[:2]
    if W.shape != (X.shape[0], J):
        raise ShapeError(f"skin_weights must be (V={X.shape[0]}, J={J}), got {W.shape}")
    blended = np.asarray(W @ S[:, :, :3, :].transpose(1, 0, 2, 3).reshape(J, T * 12)).reshape(-1, T, 3, 4)
    out = np.einsum("vtab,vb->tva", blended[..., :3], X)
    out += blended[..., 3].transpose(1, 0, 2)
    return out
