"""Forward kinematics, linear blend skinning and rotation helpers (vectorised over frames and joints).

Transform convention: see ``transfer4d.records`` (axis-aligned rest frames at rest joint positions).
"""

from __future__ import annotations

import numpy as np

from transfer4d.errors import ShapeError


def forward_kinematics(
    joint_parents: np.ndarray,
    rest_joint_positions: np.ndarray,
    local_rotations: np.ndarray,
    root_translations: np.ndarray,
) -> np.ndarray:
    """World joint transforms.

    joint_parents        : (J,) int, −1 for the root, parents before children
    rest_joint_positions : (J, 3) metres
    local_rotations      : (T, J, 3, 3)
    root_translations    : (T, 3) — root joint position per frame
    returns              : (T, J, 4, 4) float64 world transforms M[t, j]
    """
    parents = np.asarray(joint_parents, dtype=np.int64)
    rest = np.asarray(rest_joint_positions, dtype=np.float64)
    rot = np.asarray(local_rotations, dtype=np.float64)
    root_t = np.asarray(root_translations, dtype=np.float64)
    T, J = rot.shape[:2]
    if rest.shape != (J, 3) or parents.shape != (J,) or root_t.shape != (T, 3):
        raise ShapeError(
            f"forward_kinematics: parents {parents.shape}, rest {rest.shape}, rotations {rot.shape}, "
            f"root {root_t.shape} do not agree on J={J}, T={T}"
        )
    world = np.zeros((T, J, 4, 4))
    world[:, :, 3, 3] = 1.0
    # Joints are in topological order, so one pass over joints (J ≈ 20–60) vectorised over frames suffices.
    for j in range(J):
        p = parents[j]
        if p < 0:
            world[:, j, :3, :3] = rot[:, j]
            world[:, j, :3, 3] = root_t
        else:
            offset = rest[j] - rest[p]
            world[:, j, :3, :3] = world[:, p, :3, :3] @ rot[:, j]
            world[:, j, :3, 3] = world[:, p, :3, 3] + world[:, p, :3, :3] @ offset
    return world


def skinning_matrices(world_transforms: np.ndarray, rest_joint_positions: np.ndarray) -> np.ndarray:
    """Per-joint transforms taking rest-pose points to frame t: M[t, j] @ translate(−rest_j).

    world_transforms     : (T, J, 4, 4)
    rest_joint_positions : (J, 3)
    returns              : (T, J, 4, 4)
    """
    rest = np.asarray(rest_joint_positions, dtype=np.float64)
    S = np.array(world_transforms, dtype=np.float64, copy=True)
    S[..., :3, 3] -= np.einsum("tjab,jb->tja", S[..., :3, :3], rest)
    return S


def linear_blend_skinning(
    rest_vertices: np.ndarray, skin_weights: np.ndarray, skinning: np.ndarray, *, chunk_frames: int = 16
) -> np.ndarray:
    """Deform rest vertices: v_t = Σ_j w_vj S[t, j] v.

    rest_vertices : (V, 3)
    skin_weights  : (V, J) rows sum to 1 (dense array; typically ≤ 4 non-zeros per row)
    skinning      : (T, J, 4, 4) from ``skinning_matrices``
    returns       : (T, V, 3) float64
    """
    from scipy import sparse

    V = np.asarray(rest_vertices, dtype=np.float64)
    S = np.asarray(skinning, dtype=np.float64)
    T, J = S.shape[:2]
    if skin_weights.shape != (V.shape[0], J):
        raise ShapeError(f"skin_weights must be (V={V.shape[0]}, J={J}), got {skin_weights.shape}")
    # Blend the 3×4 matrices per vertex with the sparse weights (≤ 4 per row), a few frames at a time so the
    # (V, frames × 12) intermediate stays small at 100k vertices.
    W = sparse.csr_matrix(np.asarray(skin_weights, dtype=np.float64))
    rows = S[:, :, :3, :].transpose(1, 0, 2, 3).reshape(J, T * 12)
    out = np.empty((T, V.shape[0], 3))
    for start in range(0, T, chunk_frames):
        stop = min(start + chunk_frames, T)
        blended = (W @ rows[:, start * 12 : stop * 12]).reshape(V.shape[0], stop - start, 3, 4)
        out[start:stop] = (np.einsum("vtab,vb->tva", blended[..., :3], V) + blended[..., 3].transpose(1, 0, 2))
    return out


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices [v]× (with [v]× a = v × a) for v (..., 3) → (..., 3, 3)."""
    v = np.asarray(v, dtype=np.float64)
    zero = np.zeros(v.shape[:-1])
    return np.stack(
        [zero, -v[..., 2], v[..., 1], v[..., 2], zero, -v[..., 0], -v[..., 1], v[..., 0], zero], axis=-1
    ).reshape(*v.shape[:-1], 3, 3)


def descendant_matrix(joint_parents: np.ndarray) -> np.ndarray:
    """(J, J) bool: row k marks joint k and every joint below it (parents before children)."""
    parents = np.asarray(joint_parents, dtype=np.int64)
    member = np.eye(parents.shape[0], dtype=bool)
    for j in range(parents.shape[0] - 1, 0, -1):
        if parents[j] >= 0:
            member[parents[j]] |= member[j]
    return member


def axis_angle_to_matrix(axis_angle: np.ndarray) -> np.ndarray:
    """Rodrigues. axis_angle (..., 3) radians → (..., 3, 3)."""
    aa = np.asarray(axis_angle, dtype=np.float64)
    theta = np.linalg.norm(aa, axis=-1, keepdims=True)
    safe = np.where(theta > 1e-12, theta, 1.0)
    Kx = skew(aa / safe)
    s = np.sin(theta)[..., None]
    c = np.cos(theta)[..., None]
    eye = np.broadcast_to(np.eye(3), Kx.shape)
    return eye + s * Kx + (1 - c) * (Kx @ Kx)


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation nearest to each 3×3 matrix M (Frobenius norm; polar decomposition with det +1), batched.

    The Kabsch / Procrustes step of every rigid fit: with H = Σ w a bᵀ, ``nearest_rotation(Hᵀ)`` is the R that best
    maps the a onto the b (b ≈ R a).

    M       : (..., 3, 3)
    returns : (..., 3, 3) rotations
    """
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.broadcast_to(np.eye(3), U.shape).copy()
    D[..., 2, 2] = np.where(d == 0, 1.0, d)  # a reflection becomes the nearest proper rotation
    return U @ D @ Vt


def bbox_diagonal(points: np.ndarray) -> float:
    """Bounding-box diagonal (metres) of points (..., 3): the scale every relative error is divided by."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))


def kabsch(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Best rigid motion (R, t) with target ≈ R @ source + t, batched.

    source, target : (..., n, 3)
    weights        : (..., n) non-negative, or None
    returns        : R (..., 3, 3) with det +1, t (..., 3)
    """
    P = np.asarray(source, dtype=np.float64)
    Q = np.asarray(target, dtype=np.float64)
    w = np.ones(P.shape[:-1]) if weights is None else np.asarray(weights, dtype=np.float64)
    wsum = np.maximum(w.sum(axis=-1, keepdims=True), 1e-300)
    p_bar = (w[..., None] * P).sum(axis=-2) / wsum
    q_bar = (w[..., None] * Q).sum(axis=-2) / wsum
    H = np.einsum("...n,...na,...nb->...ab", w, P - p_bar[..., None, :], Q - q_bar[..., None, :])
    R = nearest_rotation(H.swapaxes(-1, -2))
    t = q_bar - np.einsum("...ab,...b->...a", R, p_bar)
    return R, t


def world_rotations_from_local(joint_parents: np.ndarray, local_rotations: np.ndarray) -> np.ndarray:
    """(T, J, 3, 3) world joint rotations G[t, j] = G[t, parent] @ L[t, j]."""
    parents = np.asarray(joint_parents, dtype=np.int64)
    L = np.asarray(local_rotations, dtype=np.float64)
    G = np.empty_like(L)
    for j, p in enumerate(parents):
        G[:, j] = L[:, j] if p < 0 else G[:, p] @ L[:, j]
    return G


def local_from_world_rotations(joint_parents: np.ndarray, world_rotations: np.ndarray) -> np.ndarray:
    """Inverse of ``world_rotations_from_local``: L[t, j] = G[t, parent]ᵀ @ G[t, j]."""
    parents = np.asarray(joint_parents, dtype=np.int64)
    G = np.asarray(world_rotations, dtype=np.float64)
    L = G.copy()
    child = parents >= 0
    L[:, child] = np.swapaxes(G[:, parents[child]], -1, -2) @ G[:, child]
    return L


def rebase_motion(
    joint_parents: np.ndarray, joint_positions: np.ndarray, local_rotations: np.ndarray, frame: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Re-express a motion so that frame ``frame`` becomes the rest pose (identity rotations there).

    The world motion is unchanged: world rotations become G'[t] = G[t] @ G[frame]ᵀ, which keeps
    every rest-frame-relative transform M[t] @ inv(M[frame]) the same.

    joint_positions : (T, J, 3) world joint positions
    local_rotations : (T, J, 3, 3) in the original rest convention
    returns         : rest_joint_positions (J, 3), local_rotations' (T, J, 3, 3), root_translations (T, 3)
    """
    G = world_rotations_from_local(joint_parents, local_rotations)
    G_rebased = G @ np.swapaxes(G[frame], -1, -2)[None]
    return (
        np.array(joint_positions[frame], dtype=np.float64),
        local_from_world_rotations(joint_parents, G_rebased),
        np.array(joint_positions[:, 0], dtype=np.float64),
    )


def merge_joints(skeleton, keep: np.ndarray):
    """The skeleton without the joints not in ``keep``, each folded into its nearest kept ancestor.

    skeleton : ``records.MotionSkeleton``
    keep     : (J,) bool; the root is always kept
    returns  : (MotionSkeleton over the kept joints in their order, (J_kept,) original indices). Kept joints keep
               their world rotations at every frame; a kept joint below a removed one hangs from the kept
               ancestor, so the removed joint's own turning is no longer applied to it (its motion is folded into
               the ancestor's), and its world position follows from forward kinematics.
    """
    from transfer4d.records import MotionSkeleton

    parents = np.asarray(skeleton.joint_parents, dtype=np.int64)
    keep = np.asarray(keep, dtype=bool).copy()
    keep[0] = True
    kept = np.flatnonzero(keep)
    new_index = -np.ones(parents.shape[0], dtype=np.int64)
    new_index[kept] = np.arange(kept.size)
    new_parents = -np.ones(kept.size, dtype=np.int64)
    for n, j in enumerate(kept[1:], start=1):
        a = parents[j]
        while not keep[a]:
            a = parents[a]
        new_parents[n] = new_index[a]
    world = world_rotations_from_local(parents, skeleton.local_rotations)[:, kept]
    local = local_from_world_rotations(new_parents, world)
    rest = np.asarray(skeleton.rest_joint_positions, dtype=np.float64)[kept]
    root = np.asarray(skeleton.root_translations, dtype=np.float64)
    positions = forward_kinematics(new_parents, rest, local, root)[..., :3, 3]
    merged = MotionSkeleton(
        joint_names=tuple(skeleton.joint_names[j] for j in kept),
        joint_parents=new_parents,
        rest_joint_positions=rest,
        local_rotations=local,
        root_translations=root.copy(),
        joint_positions=positions,
    )
    return merged, kept


def limb_chains(joint_parents: np.ndarray) -> list[np.ndarray]:
    """For each leaf, the chain of joints from just below its nearest branching ancestor down to the leaf.

    joint_parents : (J,) parent index, −1 for the root (parents precede children)
    A chain that climbs to the root without meeting a branch is the whole body, not a limb: left out.
    returns : (L,) joint ids per limb, branch end first
    """
    parents = np.asarray(joint_parents, dtype=np.int64)
    n_children = np.bincount(parents[parents >= 0], minlength=parents.shape[0])
    limbs = []
    for leaf in np.flatnonzero(n_children == 0):
        chain = [int(leaf)]
        while parents[chain[-1]] >= 0 and n_children[parents[chain[-1]]] == 1:
            chain.append(int(parents[chain[-1]]))
        if parents[chain[-1]] >= 0:
            limbs.append(np.asarray(chain[::-1], dtype=np.int64))
    return limbs
