"""Skeletal motion: per-joint local rotations and joint positions from the SSDR bone transforms.

Skinning bones are tree edges (parent joint → child joint). In the ``MotionSkeleton`` convention (see
``transfer4d.records``) a joint's rotation moves all of its children, so
- a joint with one child bone carries that bone's rotation;
- the root carries its heaviest child bone (most skin weight); a non-root joint with several child bones
  carries none (it follows its parent bone, local rotation identity);
- every other child bone of a branching joint gets a *helper joint* (named ``<joint>.<k>``, child of that
  joint) carrying it, placed at the bone's own pivot: the rotation centre between it and the bone it hangs
  from (legs leave a body at different points even where the curve skeleton has one branch node);
- leaves carry no bone (local rotation identity).

Joint rest positions: a joint between bones a and c moves with both, so where the bones really turn about each
other it is the point p minimising Σ_t ‖(R_a^t − R_c^t) p + (t_a^t − t_c^t)‖² (a 3×3 linear least squares,
over every pair of bones meeting at the joint), regularised by μ ‖p − p_placed‖² with μ = T · θ₀² per pair
(θ₀ = ``min_angle_rad``), so joints that barely bend — and leaves — keep their placed (medial) position; a
motion estimate further than half the shortest incident bone from the placed joint is rejected.

SSDR transforms are free rigid motions, so joints computed from two adjacent bones disagree slightly. To get a
motion that is exactly consistent with the tree, rotations are refitted top-down with the joint as pivot: with
the joint's position p_t fixed by forward kinematics of its parent, R_t = argmin Σ_v W(v, b) ‖R (x_v − p) −
(y_v^t − p_t)‖² (orthogonal Procrustes about the pivot, batched over frames). The bone's end joint enters the
fit as one more point, aimed at its SSDR-predicted position, with ``anchor_weight`` × the weight of all the
bone's vertices together; it limits drift down long chains (hexapod/turn: skeletal RMS 6.7 → 4.2 mm; the
deepest leg bones still reach ≈ 2 cm, see the report). Two points across the bone, aimed where the same bone
would be turned with no twist of its own (the smallest rotation from where its parent carries it onto its end
joint's anchor), with ``rest_prior`` × the vertices' weight, keep a twist the data cannot see at zero: a thin,
half-seen trunk got 90–170° local spins from noise, harmless on the source, and they spun a target's chest. The
root position per frame is the SSDR-predicted
position of the rest root, averaged over the bones incident to it. The source frame is the rest pose:
rotations identity and root at rest there, exactly.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass

import numpy as np

from transfer4d.kinematics import forward_kinematics, local_from_world_rotations, nearest_rotation, skew
from transfer4d.records import MotionSkeleton
from transfer4d.skeleton.tree import JointTree

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SkeletalMotion:
    """Motion skeleton plus the bone ↔ joint bookkeeping.

    skeleton            : ``MotionSkeleton`` (J joints, helper joints included)
    bone_joint          : (B,) int64 — motion-skeleton joint carrying each skinning bone
    tree_joint          : (J,) int64 — joint-tree joint of each motion-skeleton joint (helpers: their branch)
    is_helper           : (J,) bool — helper joints added for the extra child bones of branching joints
    joint_skin_weights  : (V, J) float64 — skin weights over motion-skeleton joints
    unsupported         : (J,) bool — joints carrying a bone too light to fix a rotation (``min_bone_weight``):
                          they follow their parent (local rotation identity at every frame)
    """

    skeleton: MotionSkeleton
    bone_joint: np.ndarray
    tree_joint: np.ndarray
    is_helper: np.ndarray
    joint_skin_weights: np.ndarray
    unsupported: np.ndarray | None = None


def _procrustes_about_pivot(X: np.ndarray, Y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rotations (T, 3, 3) with Y[t] ≈ R[t] X. X (n, 3) pivot-relative rest, Y (T, n, 3), w (n,)."""
    H = np.einsum("na,tnb->tab", X * w[:, None], Y)
    return nearest_rotation(np.swapaxes(H, -1, -2))


def _pivot(M: np.ndarray, pairs: list[tuple[int, int]], p0: np.ndarray, min_angle_rad: float) -> np.ndarray:
    """argmin_p Σ_pairs Σ_t ‖(R_a − R_c) p + (t_a − t_c)‖² + μ ‖p − p0‖², μ = T · |pairs| · θ₀²."""
    T = M.shape[0]
    A = np.zeros((3, 3))
    rhs = np.zeros(3)
    for a, c in pairs:
        D = M[:, a, :3, :3] - M[:, c, :3, :3]  # (T, 3, 3)
        d = M[:, a, :3, 3] - M[:, c, :3, 3]
        A += np.einsum("tka,tkb->ab", D, D)
        rhs -= np.einsum("tka,tk->a", D, d)
    mu = T * len(pairs) * min_angle_rad**2
    return np.linalg.solve(A + mu * np.eye(3), rhs + mu * p0)


def _perpendiculars(direction: np.ndarray) -> np.ndarray:
    """(2, 3) unit vectors perpendicular to ``direction`` (3,) and to each other."""
    d = direction / max(float(np.linalg.norm(direction)), 1e-12)
    helper = np.eye(3)[int(np.argmin(np.abs(d)))]
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(d, u)])


def _swing_only(parent_world: np.ndarray, rest_offset: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(T, 3, 3) world rotations of a bone that turn it from where its parent carries it onto the observed
    direction by the smallest rotation: no twist of its own (parent_world (T, 3, 3), rest_offset (3,),
    observed (T, 3))."""
    a = parent_world @ (rest_offset / max(float(np.linalg.norm(rest_offset)), 1e-12))
    b = observed / np.maximum(np.linalg.norm(observed, axis=1, keepdims=True), 1e-12)
    c = np.einsum("ti,ti->t", a, b)
    K = skew(np.cross(a, b))
    factor = np.where(1.0 + c > 1e-6, 1.0 / np.maximum(1.0 + c, 1e-6), 0.0)  # a 180° turn: no swing prior
    R = np.eye(3) + np.where((1.0 + c > 1e-6)[:, None, None], K, 0.0) + (K @ K) * factor[:, None, None]
    return R @ parent_world


def refine_joint_positions(
    tree: JointTree,
    bone_transforms: np.ndarray,
    bone_mass: np.ndarray,
    *,
    min_angle_rad: float = 0.05,
    min_bone_mass: float = 20.0,
) -> np.ndarray:
    """Joint rest positions (J, 3) from the relative motion of the bones meeting there (module docstring).

    tree            : ``JointTree`` with placed joint positions
    bone_transforms : (T, B, 4, 4) rest → frame t
    bone_mass       : (B,) total skin weight of each bone (bones below ``min_bone_mass`` are not trusted)
    """
    M = np.asarray(bone_transforms, dtype=np.float64)
    P0 = tree.joint_positions
    J = len(P0)
    incident = [[] for _ in range(J)]
    for b, (pj, cj) in enumerate(tree.bone_joints):
        incident[pj].append(b)
        incident[cj].append(b)
    out = P0.copy()
    lengths = np.linalg.norm(P0[tree.bone_joints[:, 1]] - P0[tree.bone_joints[:, 0]], axis=1)
    for j in range(J):
        bones = [b for b in incident[j] if bone_mass[b] >= min_bone_mass]
        if len(bones) < 2:
            continue
        p = _pivot(M, [(bones[0], c) for c in bones[1:]], P0[j], min_angle_rad)
        if np.linalg.norm(p - P0[j]) <= 0.5 * lengths[incident[j]].min():
            out[j] = p
    return out


def skeletal_motion(
    tree: JointTree,
    weights: np.ndarray,
    bone_transforms: np.ndarray,
    rest_vertices: np.ndarray,
    trajectory: np.ndarray,
    *,
    source_frame: int = 0,
    min_weight: float = 0.2,
    refine_joints: bool = True,
    anchor_weight: float = 5.0,
    rest_prior: float = 0.02,
    min_bone_weight: float = 0.0,
) -> SkeletalMotion:
    """Motion skeleton consistent with the tree (see module docstring).

    tree            : ``JointTree`` (bone b = tree joint b+1's parent bone)
    weights         : (V, B) SSDR skin weights
    bone_transforms : (T, B, 4, 4) SSDR rigid transforms (rest → frame t)
    rest_vertices   : (V, 3) source-frame vertices
    trajectory      : (T, V, 3)
    min_weight      : vertices with W(v, b) below this do not take part in bone b's pivot fit
    refine_joints   : move joint rest positions to the bones' relative rotation centres (module docstring)
    anchor_weight   : weight of a bone's end-joint anchor in its pivot fit, relative to all its vertices
    rest_prior      : weight of the no-own-twist points in that fit, relative to all its vertices
    min_bone_weight : a bone whose vertices carry less skin weight than this in all has no rotation of its own
                      (its joint follows its parent, ``unsupported`` in the result): a few dozen vertices do not
                      fix a rotation, and such bones turned 65–155° from one frame to the next on real captures
    """
    W = np.asarray(weights, dtype=np.float64)
    M = np.asarray(bone_transforms, dtype=np.float64)
    X = np.asarray(rest_vertices, dtype=np.float64)
    Y = np.asarray(trajectory, dtype=np.float64)
    T, B = M.shape[:2]
    Jt = len(tree.joint_parents)
    child_bones = [[] for _ in range(Jt)]
    for b, (pj, _cj) in enumerate(tree.bone_joints):
        child_bones[pj].append(b)
    mass = W.sum(axis=0)
    joint_rest = refine_joint_positions(tree, M, mass) if refine_joints else tree.joint_positions
    lengths = np.linalg.norm(
        tree.joint_positions[tree.bone_joints[:, 1]] - tree.joint_positions[tree.bone_joints[:, 0]], axis=1
    )

    def bone_pivot(a: int, c: int, p0: np.ndarray) -> np.ndarray:
        """Rest pivot of child bone c on bone a: their rotation centre, or p0 if untrusted / too far."""
        if not refine_joints or mass[a] < 20.0 or mass[c] < 20.0:
            return p0
        p = _pivot(M, [(a, c)], p0, 0.05)
        return p if np.linalg.norm(p - p0) <= 0.5 * min(lengths[a], lengths[c]) else p0

    # Build the motion-skeleton joint list in depth-first order (the order a BVH file has, so that writing and
    # reading skeleton.bvh keeps joint indices). A joint with one child bone carries it; the root carries its
    # heaviest child bone; every other child bone of a branching joint gets a helper joint at its own pivot
    # (rotation centre relative to the bone it hangs from), and a non-root branching joint itself follows its
    # parent bone (identity local rotation).
    names, parents, rest, tree_joint, helper, carried = [], [], [], [], [], []
    bone_joint = -np.ones(B, dtype=np.int64)

    def add(name: str, parent: int, tj: int, position: np.ndarray, is_helper: bool, bone: int) -> int:
        names.append(name)
        parents.append(parent)
        rest.append(position)
        tree_joint.append(tj)
        helper.append(is_helper)
        carried.append(bone)
        if bone >= 0:
            bone_joint[bone] = len(names) - 1
        return len(names) - 1

    def visit(tj: int, ms_parent: int) -> None:
        bones = sorted(child_bones[tj], key=lambda b: -mass[b])
        name = "root" if tj == 0 else f"joint_{tj:02d}"
        if tj == 0 or len(bones) <= 1:
            own = bones[0] if bones else -1
            me = add(name, ms_parent, tj, joint_rest[tj], False, own)
            if own >= 0:
                visit(int(tree.bone_joints[own, 1]), me)
            hang_from, others = own, bones[1:]
        else:
            me = add(name, ms_parent, tj, joint_rest[tj], False, -1)
            hang_from, others = tj - 1, bones  # bone tj − 1 ends at tree joint tj
        for k, b in enumerate(others, start=1):
            h = add(f"{name}.{k}", me, tj, bone_pivot(hang_from, b, joint_rest[tj]), True, b)
            visit(int(tree.bone_joints[b, 1]), h)

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 4 * Jt + 100))
    visit(0, -1)
    J = len(names)
    parents = np.asarray(parents, dtype=np.int64)
    rest = np.asarray(rest, dtype=np.float64)
    carried = np.asarray(carried, dtype=np.int64)
    unsupported = (carried >= 0) & (mass[np.maximum(carried, 0)] < min_bone_weight)
    unsupported[0] = False  # the root keeps its bone's rotation: it has no parent to follow
    # Root position per frame: SSDR prediction of the rest root by the bones touching the root.
    root_rest = joint_rest[0]
    touching = [b for b in range(B) if tree.bone_joints[b, 0] == 0 or tree.bone_joints[b, 1] == 0]
    wt = mass[touching] / max(mass[touching].sum(), 1e-12)
    root_pos = np.einsum("b,tbij,j->ti", wt, M[:, touching, :3, :], np.r_[root_rest, 1.0])
    root_pos[source_frame] = root_rest
    # SSDR-predicted position of every tree joint (mass-weighted over the trusted bones meeting there): the
    # anchors that keep forward kinematics from drifting down long chains.
    incident = [[] for _ in range(Jt)]
    for b, (pj, cj) in enumerate(tree.bone_joints):
        incident[pj].append(b)
        incident[cj].append(b)
    anchor = np.zeros((Jt, T, 3))
    for tj in range(Jt):
        bones = [b for b in incident[tj] if mass[b] >= 20.0] or incident[tj]
        wb = np.maximum(mass[bones], 1e-9)
        wb = wb / wb.sum()
        anchor[tj] = np.einsum("b,tbij,j->ti", wb, M[:, bones, :3, :], np.r_[joint_rest[tj], 1.0])
    # Top-down pivot refit of world rotations: the bone's vertices, its end joint's anchor and, lightly, three
    # axis points turned by the SSDR rotation (fixes the twist when a bone has few vertices).
    G = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
    pos = np.zeros((T, J, 3))
    for j in range(J):
        p = parents[j]
        if p < 0:
            pos[:, j] = root_pos
        else:
            pos[:, j] = pos[:, p] + np.einsum("tab,b->ta", G[:, p], rest[j] - rest[p])
        b = carried[j]
        if b < 0 or unsupported[j]:
            G[:, j] = G[:, p] if p >= 0 else G[:, j]
            continue
        vs = np.flatnonzero(W[:, b] >= min_weight)
        end = int(tree.bone_joints[b, 1])
        offset = joint_rest[end] - rest[j]
        length = max(float(np.linalg.norm(offset)), 1e-6)
        wsum = max(float(W[vs, b].sum()), 1.0)
        parent_world = G[:, p] if p >= 0 else np.broadcast_to(np.eye(3), (T, 3, 3))
        swing = _swing_only(parent_world, offset, anchor[end] - pos[:, j])
        across = length * _perpendiculars(offset)  # (2, 3)
        src = [X[vs] - rest[j], offset[None], length * np.eye(3), across]
        dst = [
            Y[:, vs] - pos[:, j][:, None, :],
            (anchor[end] - pos[:, j])[:, None, :],
            length * np.swapaxes(M[:, b, :3, :3], -1, -2),  # rows: R e_k
            np.einsum("tab,kb->tka", swing, across),  # the same bone, untwisted
        ]
        wts = [W[vs, b], np.array([anchor_weight * wsum]), np.full(3, 0.01 * wsum), np.full(2, rest_prior * wsum)]
        G[:, j] = _procrustes_about_pivot(
            np.concatenate(src), np.concatenate(dst, axis=1), np.concatenate(wts)
        )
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
        unsupported=unsupported,
    )
