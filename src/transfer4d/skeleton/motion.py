"""Skeletal motion: per-joint local rotations and joint positions from the SSDR bone transforms.

Skinning bones are tree edges (parent joint → child joint). In the ``MotionSkeleton`` convention (see
``transfer4d.records``) a joint's rotation moves all of its children, so
- a joint with one child bone carries that bone's rotation;
- a joint with several child bones carries the rotation of the bone with the most skin weight, and each other
  child bone gets a *helper joint* at the same rest position (zero offset, named ``<joint>.<k>``) carrying it;
- leaves carry no bone (local rotation identity).

SSDR transforms are free rigid motions, so joints computed from two adjacent bones disagree slightly. To get a
motion that is exactly consistent with the tree, rotations are refitted top-down with the joint as pivot: with
the joint's position p_t fixed by forward kinematics of its parent, R_t = argmin Σ_v W(v, b) ‖R (x_v − p) −
(y_v^t − p_t)‖² (orthogonal Procrustes about the pivot, batched over frames). The root position per frame is the
SSDR-predicted position of the rest root, averaged over the bones incident to it. The source frame is the rest
pose: rotations identity and root at rest there, exactly.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from transfer4d.kinematics import forward_kinematics, local_from_world_rotations
from transfer4d.records import MotionSkeleton
from transfer4d.skeleton.tree import JointTree

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SkeletalMotion:
    """Motion skeleton plus the bone ↔ joint bookkeeping.

    skeleton            : ``MotionSkeleton`` (J joints, helper joints included)
    bone_joint          : (B,) int64 — motion-skeleton joint carrying each skinning bone
    tree_joint          : (J,) int64 — joint-tree joint of each motion-skeleton joint (helpers: their tree joint)
    is_helper           : (J,) bool — zero-offset helper joints
    joint_skin_weights  : (V, J) float64 — skin weights over motion-skeleton joints
    """

    skeleton: MotionSkeleton
    bone_joint: np.ndarray
    tree_joint: np.ndarray
    is_helper: np.ndarray
    joint_skin_weights: np.ndarray


def _procrustes_about_pivot(X: np.ndarray, Y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rotations (T, 3, 3) with Y[t] ≈ R[t] X. X (n, 3) pivot-relative rest, Y (T, n, 3), w (n,)."""
    H = np.einsum("na,tnb->tab", X * w[:, None], Y)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    d = np.where(d == 0, 1.0, d)
    D = np.broadcast_to(np.eye(3), H.shape).copy()
    D[:, 2, 2] = d
    return np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)


def skeletal_motion(
    tree: JointTree,
    weights: np.ndarray,
    bone_transforms: np.ndarray,
    rest_vertices: np.ndarray,
    trajectory: np.ndarray,
    *,
    source_frame: int = 0,
    min_weight: float = 0.2,
) -> SkeletalMotion:
    """Motion skeleton consistent with the tree (see module docstring).

    tree            : ``JointTree`` (bone b = tree joint b+1's parent bone)
    weights         : (V, B) SSDR skin weights
    bone_transforms : (T, B, 4, 4) SSDR rigid transforms (rest → frame t)
    rest_vertices   : (V, 3) source-frame vertices
    trajectory      : (T, V, 3)
    min_weight      : vertices with W(v, b) below this do not take part in bone b's pivot fit
    """
    W = np.asarray(weights, dtype=np.float64)
    M = np.asarray(bone_transforms, dtype=np.float64)
    X = np.asarray(rest_vertices, dtype=np.float64)
    Y = np.asarray(trajectory, dtype=np.float64)
    T, B = M.shape[:2]
    Jt = len(tree.joint_parents)
    tparents = tree.joint_parents
    child_bones = [[] for _ in range(Jt)]
    for b, (pj, _cj) in enumerate(tree.bone_joints):
        child_bones[pj].append(b)
    mass = W.sum(axis=0)
    # Build the motion-skeleton joint list (depth-first keeps parents before children).
    names, parents, rest, tree_joint, helper, carried = [], [], [], [], [], []
    bone_joint = -np.ones(B, dtype=np.int64)
    ms_of_tree = -np.ones(Jt, dtype=np.int64)
    stack = [(0, -1)]
    children_of_tree = [[] for _ in range(Jt)]
    for j in range(1, Jt):
        children_of_tree[tparents[j]].append(j)
    while stack:
        tj, ms_parent = stack.pop()
        me = len(names)
        ms_of_tree[tj] = me
        names.append("root" if tj == 0 else f"joint_{tj:02d}")
        parents.append(ms_parent)
        rest.append(tree.joint_positions[tj])
        tree_joint.append(tj)
        helper.append(False)
        bones = sorted(child_bones[tj], key=lambda b: -mass[b])
        carried.append(bones[0] if bones else -1)
        if bones:
            bone_joint[bones[0]] = me
        parent_for_bone = {bones[0]: me} if bones else {}
        for k, b in enumerate(bones[1:], start=1):
            h = len(names)
            names.append(f"{names[me]}.{k}")
            parents.append(me)
            rest.append(tree.joint_positions[tj])
            tree_joint.append(tj)
            helper.append(True)
            carried.append(b)
            bone_joint[b] = h
            parent_for_bone[b] = h
        for b in reversed(bones):
            stack.append((int(tree.bone_joints[b, 1]), parent_for_bone[b]))
    J = len(names)
    parents = np.asarray(parents, dtype=np.int64)
    rest = np.asarray(rest, dtype=np.float64)
    carried = np.asarray(carried, dtype=np.int64)
    # Root position per frame: SSDR prediction of the rest root by the bones touching the root.
    root_rest = tree.joint_positions[0]
    touching = [b for b in range(B) if tree.bone_joints[b, 0] == 0 or tree.bone_joints[b, 1] == 0]
    wt = mass[touching] / max(mass[touching].sum(), 1e-12)
    root_pos = np.einsum("b,tbij,j->ti", wt, M[:, touching, :3, :], np.r_[root_rest, 1.0])
    root_pos[source_frame] = root_rest
    # Top-down pivot refit of world rotations.
    G = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
    pos = np.zeros((T, J, 3))
    for j in range(J):
        p = parents[j]
        if p < 0:
            pos[:, j] = root_pos
        else:
            pos[:, j] = pos[:, p] + np.einsum("tab,b->ta", G[:, p], rest[j] - rest[p])
        b = carried[j]
        if b < 0:
            G[:, j] = G[:, p] if p >= 0 else G[:, j]
            continue
        vs = np.flatnonzero(W[:, b] >= min_weight)
        if len(vs) < 3:
            G[:, j] = M[:, b, :3, :3]
            continue
        G[:, j] = _procrustes_about_pivot(X[vs] - rest[j], Y[:, vs] - pos[:, j][:, None, :], W[vs, b])
    G[source_frame] = np.eye(3)
    local = local_from_world_rotations(parents, G)
    local[source_frame] = np.eye(3)
    world = forward_kinematics(parents, rest, local, root_pos)
    skeleton = MotionSkeleton(
        joint_names=tuple(names),
        joint_parents=parents,
        rest_joint_positions=rest,
        local_rotations=local,
        root_translations=root_pos,
        joint_positions=world[:, :, :3, 3].copy(),
    )
    Wj = np.zeros((W.shape[0], J))
    Wj[:, bone_joint] = W
    log.info("motion skeleton: %d joints (%d helpers), %d bones", J, int(np.sum(helper)), B)
    return SkeletalMotion(
        skeleton=skeleton,
        bone_joint=bone_joint,
        tree_joint=np.asarray(tree_joint, dtype=np.int64),
        is_helper=np.asarray(helper, dtype=bool),
        joint_skin_weights=Wj,
    )
