"""Skeletal motion refined as one least-squares fit over the whole tree, alternating with the skin weights.

``skeletal_motion`` fits each joint's rotation top-down about the pivot that its parent's forward kinematics
gives. That is greedy: an error high in a chain moves every pivot below it, and a bone whose pivot has drifted
further than its own length is fitted to vertices on the wrong side of it, so it flips (real gallop seen from the
front: trunk and leg bones 150–180° off their SSDR rotation, skeletal reconstruction 47× plain SSDR's).

Here, per frame, the local rotations of every joint that carries a bone and the root translation minimise

    E = Σ_v ‖Σ_j w_vj (G_j (x_v − r_j) + p_j) − y_v‖²  +  Σ_j β_j ‖log(G_j G0_jᵀ)‖²

over a stratified vertex sample (Levenberg–Marquardt, per frame, all frames at once): G_j, p_j world rotation and
position of joint j by forward kinematics, r_j its rest position. A world-frame rotation increment δ_k at joint k
moves a point P skinned to a descendant by δ_k × (P − p_k), so the Gauss–Newton normal equations need only the
per-vertex sums q_vk = Σ_{j ⊆ k} w_vj (P_vj − p_k) and are assembled with one batched matrix product.

The prior pulls each bone's world rotation towards G0: the SSDR bone's direction reached by the smallest turn from
where its parent carries it (``motion._swing_only``), i.e. no twist of its own. It is weak (β_j = ``prior`` × the
bone's sample vertices × its length²), so the data decide wherever they see a rotation; a twist they cannot see
stays at zero (a thin, half-seen trunk spun a target's chest otherwise).

Then the joint rest positions are moved to where the bones turn (``fit_joint_positions``: with the rotations
fixed, forward kinematics is linear in them), the skin weights are refitted to the skeleton's own transforms
(``ssdr.solve_weights``, the same constrained per-vertex solve as SSDR, candidates from the mesh and the tree), and
the pose is fitted again: skinning decomposition with the skeleton as a hard constraint, as in Le & Deng 2014
("Robust and accurate skeletal rigging from mesh sequences").

Measured (README): it halves the skeletal reconstruction error of a real gallop but stretches transferred targets
more on the quick suite, so the stage runs it only when asked (``SkeletonSettings.pose_fit_rounds``).
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial.transform import Rotation

from transfer4d.kinematics import (
    axis_angle_to_matrix,
    bbox_diagonal,
    descendant_matrix,
    forward_kinematics,
    nearest_rotation,
    skew,
    skinning_matrices,
)
from transfer4d.records import MotionSkeleton
from transfer4d.skeleton.ssdr import bone_candidates, dense_weights, solve_weights

log = logging.getLogger(__name__)


def _sample(dominant: np.ndarray, size: int, seed: int) -> np.ndarray:
    """Vertex indices: every group (dominant joint) represented, about ``size`` in all."""
    rng = np.random.default_rng(seed)
    groups = np.unique(dominant)
    per = max(size // max(len(groups), 1), 1)
    out = []
    for g in groups:
        members = np.flatnonzero(dominant == g)
        out.append(members if len(members) <= per else rng.choice(members, per, replace=False))
    return np.sort(np.concatenate(out))


def _skew_cross_hessian(q: np.ndarray) -> np.ndarray:
    """Σ_v [q_vk]×ᵀ [q_vl]× for q (T, n, K, 3) → (T, 3K, 3K), by one batched product.

    [a]×ᵀ[b]× = (a·b) I − b aᵀ, so block (k, l) = tr(M_kl) I − M_klᵀ with M_kl = Σ_v q_k q_lᵀ.
    """
    T, n, K, _ = q.shape
    Q = q.reshape(T, n, 3 * K)
    M = np.matmul(np.swapaxes(Q, 1, 2), Q).reshape(T, K, 3, K, 3)
    trace = np.einsum("tkala->tkl", M)
    H = trace[:, :, None, :, None] * np.eye(3)[None, None, :, None, :] - np.transpose(M, (0, 1, 4, 3, 2))
    return H.reshape(T, 3 * K, 3 * K)


class _PoseProblem:
    """The per-frame least squares of the module docstring on a fixed sample and fixed weights."""

    def __init__(self, skeleton, params, idx, w, x, y, prior_rotations, prior_weights):
        self.parents = np.asarray(skeleton.joint_parents, dtype=np.int64)
        self.rest = np.asarray(skeleton.rest_joint_positions, dtype=np.float64)
        self.params = params  # (K,) joints whose rotation is free
        self.idx, self.w, self.x, self.y = idx, w, x, y  # (n, I), (n, I), (n, 3), (T, n, 3)
        D = descendant_matrix(self.parents)
        self.coef = w[:, :, None] * D[params][:, idx].transpose(1, 2, 0)  # (n, I, K)
        self.coef_t = np.ascontiguousarray(np.swapaxes(self.coef, 1, 2))  # (n, K, I) for batched products
        self.ancestor = D[params][:, params].T.astype(np.float64)  # (K, K): [j, k] = k at or above j
        self.G0 = prior_rotations  # (T, K, 3, 3)
        self.beta = prior_weights  # (K,)
        self.param_parent = self.parents[params]

    def frames(self, selection) -> _PoseProblem:
        """The same problem on a subset of frames."""
        sub = object.__new__(_PoseProblem)
        sub.__dict__.update(self.__dict__)
        sub.y, sub.G0 = self.y[selection], self.G0[selection]
        return sub

    def evaluate(self, local, root):
        """Residuals (T, n, 3), prior angles (T, K, 3), world transforms, per-joint points (T, n, I, 3)."""
        world = forward_kinematics(self.parents, self.rest, local, root)
        G, p = world[..., :3, :3], world[..., :3, 3]
        offsets = self.x[:, None, :] - self.rest[self.idx]  # (n, I, 3)
        points = np.einsum("tniab,nib->tnia", G[:, self.idx], offsets) + p[:, self.idx]
        residual = np.einsum("ni,tnia->tna", self.w, points) - self.y
        rel = G[:, self.params] @ np.swapaxes(self.G0, -1, -2)
        phi = Rotation.from_matrix(rel.reshape(-1, 3, 3)).as_rotvec().reshape(rel.shape[:2] + (3,))
        return residual, phi, world, points

    def cost(self, residual, phi):
        return (residual**2).sum(axis=(1, 2)) + np.einsum("k,tka->t", self.beta, phi**2)

    def normal_equations(self, residual, phi, world, points):
        """Gauss–Newton H (T, 3K+3, 3K+3) and gradient g (T, 3K+3); the last three unknowns: root shift."""
        T, n = residual.shape[:2]
        K = len(self.params)
        p_k = world[:, self.params][..., :3, 3]  # (T, K, 3)
        n_points = np.ascontiguousarray(points.transpose(1, 2, 0, 3)).reshape(n, -1, T * 3)  # (n, I, T·3)
        summed = np.matmul(self.coef_t, n_points).reshape(n, K, T, 3).transpose(2, 0, 1, 3)
        q = summed - self.coef.sum(axis=1)[None, :, :, None] * p_k[:, None]
        H = np.zeros((T, 3 * K + 3, 3 * K + 3))
        H[:, : 3 * K, : 3 * K] = _skew_cross_hessian(q)
        cross = skew(q.sum(axis=1))  # Σ_v [q_vk]× (T, K, 3, 3): rotation k × root shift
        H[:, : 3 * K, 3 * K :] = cross.reshape(T, 3 * K, 3)
        H[:, 3 * K :, : 3 * K] = np.swapaxes(cross.reshape(T, 3 * K, 3), 1, 2)
        H[:, 3 * K :, 3 * K :] = n * np.eye(3)
        g = np.zeros((T, 3 * K + 3))
        g[:, : 3 * K] = np.cross(q, residual[:, :, None, :]).sum(axis=1).reshape(T, 3 * K)
        g[:, 3 * K :] = residual.sum(axis=1)
        # Prior: ∂ log(G_j G0_jᵀ) / ∂δ_k ≈ I for every free k at or above j.
        A = self.ancestor
        H[:, : 3 * K, : 3 * K] += np.kron(A.T @ (self.beta[:, None] * A), np.eye(3))[None]
        g[:, : 3 * K] += np.einsum("jk,j,tja->tka", A, self.beta, phi).reshape(T, 3 * K)
        return H, g

    def apply(self, local, root, world, step):
        """New local rotations and root after world increments δ_k (T, K, 3) and a root shift (T, 3)."""
        K = len(self.params)
        delta = step[:, : 3 * K].reshape(-1, K, 3)
        out = local.copy()
        turn = axis_angle_to_matrix(delta)  # (T, K, 3, 3)
        for i, k in enumerate(self.params):
            par = self.param_parent[i]
            if par < 0:
                out[:, k] = turn[:, i] @ local[:, k]
            else:
                Gp = world[:, par, :3, :3]
                out[:, k] = np.swapaxes(Gp, 1, 2) @ turn[:, i] @ Gp @ local[:, k]
        # Rounding in these products grows from frame to frame along the sweep: project back onto rotations.
        out[:, self.params] = nearest_rotation(out[:, self.params])
        return out, root + step[:, 3 * K :]


def _sweep(problem: _PoseProblem, local, root, *, iterations: int, fixed_frame: int):
    """LM frame by frame outwards from the fixed frame, each frame started from the better (lower cost) of its
    own start and its fitted neighbour towards the fixed frame: consecutive frames differ little, so a pose
    that a distant start would leave in a wrong valley is reached by continuation."""
    local, root = local.copy(), root.copy()
    T = local.shape[0]
    for d in range(1, T):
        sel = np.array([t for t in (fixed_frame - d, fixed_frame + d) if 0 <= t < T])
        if sel.size == 0:
            break
        prev = np.where(sel < fixed_frame, sel + 1, sel - 1)
        sub = problem.frames(sel)
        own = sub.cost(*sub.evaluate(local[sel], root[sel])[:2])
        carried = sub.cost(*sub.evaluate(local[prev], root[prev])[:2])
        take = carried < own
        start_local = np.where(take[:, None, None, None], local[prev], local[sel])
        start_root = np.where(take[:, None], root[prev], root[sel])
        local[sel], root[sel] = _levenberg_marquardt(sub, start_local, start_root, iterations=iterations)
    return local, root


def _levenberg_marquardt(problem: _PoseProblem, local, root, *, iterations: int, fixed_frame: int | None = None):
    """Per-frame LM on ``problem`` (every frame at once); the fixed frame (the rest pose) is not moved."""
    residual, phi, world, points = problem.evaluate(local, root)
    cost = problem.cost(residual, phi)
    T = local.shape[0]
    lam = np.full(T, 1e-4)
    for _ in range(iterations):
        H, g = problem.normal_equations(residual, phi, world, points)
        diag = np.einsum("tii->ti", H)
        damped = H + (lam[:, None] * np.maximum(diag, 1e-12))[:, :, None] * np.eye(H.shape[1])[None]
        step = -np.linalg.solve(damped, g[..., None])[..., 0]
        if fixed_frame is not None:
            step[fixed_frame] = 0.0
        new_local, new_root = problem.apply(local, root, world, step)
        r2, phi2, world2, points2 = problem.evaluate(new_local, new_root)
        cost2 = problem.cost(r2, phi2)
        better = cost2 < cost
        if fixed_frame is not None:
            better[fixed_frame] = False
        local = np.where(better[:, None, None, None], new_local, local)
        root = np.where(better[:, None], new_root, root)
        residual = np.where(better[:, None, None], r2, residual)
        phi = np.where(better[:, None, None], phi2, phi)
        world = np.where(better[:, None, None, None], world2, world)
        points = np.where(better[:, None, None, None], points2, points)
        cost = np.where(better, cost2, cost)
        lam = np.where(better, lam * 0.3, lam * 10.0)
    return local, root


def refit_weights(
    skeleton: MotionSkeleton,
    carriers: np.ndarray,
    weights: np.ndarray,
    rest_vertices: np.ndarray,
    trajectory: np.ndarray,
    faces: np.ndarray,
    *,
    max_influences: int = 4,
    smoothness: float = 1e-4,
) -> np.ndarray:
    """Skin weights (V, J) refitted to the skeleton's own transforms (over the joints in ``carriers``).

    Candidates of a vertex: the carrier of its largest weight, the carriers whose vertices touch it on the mesh,
    and the carriers next to it in the tree (as in SSDR). Smoothness: the same Laplacian prior as SSDR's.
    """
    from transfer4d.skeleton.ssdr import _neighbour_mean_operator

    X = np.asarray(rest_vertices, dtype=np.float64)
    Y = np.asarray(trajectory, dtype=np.float64)
    T, V = Y.shape[:2]
    parents = np.asarray(skeleton.joint_parents)
    slot = -np.ones(len(parents), dtype=np.int64)
    slot[carriers] = np.arange(len(carriers))
    owner = np.array([_carrier_at_or_above(j, parents, slot) for j in range(len(parents))])
    labels = owner[np.argmax(weights, axis=1)]
    C = len(carriers)
    adjacency = np.zeros((C, C), dtype=bool)
    for j, p in enumerate(parents):
        if p >= 0 and slot[j] >= 0 and owner[p] >= 0:
            adjacency[slot[j], owner[p]] = adjacency[owner[p], slot[j]] = True
    candidates = bone_candidates(faces, labels, C, extra_adjacency=adjacency, count=6)
    candidates[:, 0] = np.arange(C)
    candidates = candidates[labels]
    world = forward_kinematics(parents, skeleton.rest_joint_positions, skeleton.local_rotations,
                               skeleton.root_translations)  # fmt: skip
    S = skinning_matrices(world, skeleton.rest_joint_positions)[:, carriers]
    centre = X.mean(axis=0)
    Sc = np.concatenate([S[..., :3, :3], (S[..., :3, 3] + S[..., :3, :3] @ centre - centre)[..., None]], axis=-1)
    Xc, Yc = X - centre, Y - centre
    lam = smoothness * T * bbox_diagonal(X) ** 2
    current = np.zeros((V, C))
    np.add.at(current.T, owner, np.asarray(weights).T)
    prior = np.take_along_axis(_neighbour_mean_operator(faces, V) @ current, np.maximum(candidates, 0), axis=1)
    idx, w = solve_weights(Xc, Yc, Sc, candidates, max_influences=max_influences, prior=prior, smoothness=lam)
    out = np.zeros((V, len(parents)))
    out[:, carriers] = dense_weights(idx, w, C)
    return out


def _carrier_at_or_above(j: int, parents: np.ndarray, slot: np.ndarray) -> int:
    while j >= 0 and slot[j] < 0:
        j = parents[j]
    return int(slot[j]) if j >= 0 else 0


def fit_pose(
    skeleton: MotionSkeleton,
    weights: np.ndarray,
    carriers: np.ndarray,
    prior_rotations: np.ndarray,
    rest_vertices: np.ndarray,
    trajectory: np.ndarray,
    *,
    fixed_frame: int,
    iterations: int = 8,
    prior: float = 0.02,
    sample_vertices: int = 1500,
    seed: int = 0,
    sweep: bool = True,
) -> MotionSkeleton:
    """The skeleton's motion (local rotations of ``carriers``, root translation) refitted by LM, frame by frame
    outwards from the fixed frame (``sweep``) or every frame at once from its current pose.

    weights         : (V, J) skin weights over the skeleton's joints (rows sum to 1)
    carriers        : (K,) joints whose rotation is free (those that carry a bone); the others keep theirs
    prior_rotations : (T, K, 3, 3) the world rotations the prior pulls towards (module docstring)
    """
    X = np.asarray(rest_vertices, dtype=np.float64)
    Y = np.asarray(trajectory, dtype=np.float64)
    W = np.asarray(weights, dtype=np.float64)
    influences = min(4, W.shape[1])
    idx = np.argsort(-W, axis=1)[:, :influences]
    w = np.take_along_axis(W, idx, axis=1)
    w /= np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    dominant = idx[:, 0]
    sample = _sample(dominant, sample_vertices, seed)
    rest = np.asarray(skeleton.rest_joint_positions)
    lengths = np.array([_bone_length(skeleton, k) for k in carriers])
    counts = np.array([(dominant[sample] == k).sum() for k in carriers], dtype=np.float64)
    problem = _PoseProblem(
        skeleton, np.asarray(carriers), idx[sample], w[sample], X[sample], Y[:, sample], prior_rotations,
        prior * np.maximum(counts, 1.0) * np.maximum(lengths, 1e-3 * bbox_diagonal(rest)) ** 2,
    )  # fmt: skip
    local, root = (_sweep if sweep else _levenberg_marquardt)(
        problem, np.array(skeleton.local_rotations, dtype=np.float64),
        np.array(skeleton.root_translations, dtype=np.float64), iterations=iterations, fixed_frame=fixed_frame,
    )  # fmt: skip
    world = forward_kinematics(skeleton.joint_parents, rest, local, root)
    return MotionSkeleton(
        joint_names=skeleton.joint_names, joint_parents=skeleton.joint_parents, rest_joint_positions=rest,
        local_rotations=local, root_translations=root, joint_positions=world[:, :, :3, 3].copy(),
    )  # fmt: skip


def _bone_length(skeleton: MotionSkeleton, joint: int) -> float:
    """Mean distance from a joint to its children at rest (0 for a leaf)."""
    rest = np.asarray(skeleton.rest_joint_positions)
    children = np.flatnonzero(np.asarray(skeleton.joint_parents) == joint)
    return float(np.linalg.norm(rest[children] - rest[joint], axis=1).mean()) if children.size else 0.0


def swing_prior(motion, tree, bone_transforms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Carriers (K,) and their prior world rotations (T, K, 3, 3): each bone's SSDR direction reached by the
    smallest turn from where its parent carries it (the root carrier takes its SSDR rotation whole).

    motion          : ``SkeletalMotion`` (its ``bone_joint`` and ``tree_joint`` link bones to joints)
    bone_transforms : (T, B, 4, 4) SSDR transforms
    """
    from transfer4d.skeleton.motion import _swing_only

    ms = motion.skeleton
    parents = np.asarray(ms.joint_parents)
    rest = np.asarray(ms.rest_joint_positions)
    T, J = ms.local_rotations.shape[:2]
    carried = -np.ones(J, dtype=np.int64)
    carried[motion.bone_joint] = np.arange(len(motion.bone_joint))
    G = np.broadcast_to(np.eye(3), (T, J, 3, 3)).copy()
    for j in range(J):
        p = parents[j]
        parent_world = G[:, p] if p >= 0 else np.broadcast_to(np.eye(3), (T, 3, 3))
        b = carried[j]
        if b < 0:
            G[:, j] = parent_world
            continue
        R = bone_transforms[:, b, :3, :3]
        end = int(tree.bone_joints[b, 1])
        children = [c for c in np.flatnonzero(parents == j) if motion.tree_joint[c] == end and not motion.is_helper[c]]
        if p < 0 or not children:
            G[:, j] = R
            continue
        offset = rest[children[0]] - rest[j]
        G[:, j] = _swing_only(parent_world, offset, np.einsum("tab,b->ta", R, offset))
    carriers = np.flatnonzero(carried >= 0)
    return carriers, G[:, carriers]


def refine_motion(motion, tree, bone_transforms, rest_vertices, trajectory, faces, *, source_frame: int,
                  rounds: int = 2, iterations: int = 8, prior: float = 0.02, seed: int = 0,
                  move_joints: bool = True, max_move_factor: float = 0.5):
    """``SkeletalMotion`` with its pose fitted over the whole tree, its joints moved where the bones turn
    (``move_joints``) and its skin weights refitted, ``rounds`` times (module docstring), starting from the top-down
    fit ``motion``; the prior rotations come from the SSDR ``bone_transforms`` (``swing_prior``). A joint moves at
    most ``max_move_factor`` × its shortest incident bone from where the skeleton placed it."""
    from transfer4d.skeleton.motion import SkeletalMotion

    ms = motion.skeleton
    carriers, G0 = swing_prior(motion, tree, bone_transforms)
    weights = motion.joint_skin_weights
    max_move = max_move_factor * _shortest_incident_bone(ms)
    placed = np.asarray(ms.rest_joint_positions)
    for round_index in range(rounds):  # continuation first; later rounds start from a close pose
        ms = fit_pose(ms, weights, carriers, G0, rest_vertices, trajectory, fixed_frame=source_frame,
                      iterations=iterations, prior=prior, seed=seed, sweep=round_index == 0)  # fmt: skip
        if move_joints:
            ms = fit_joint_positions(ms, weights, rest_vertices, trajectory, fixed_frame=source_frame,
                                     max_move=max_move, anchor=placed, seed=seed)  # fmt: skip
        weights = refit_weights(ms, carriers, weights, rest_vertices, trajectory, faces)
    return SkeletalMotion(skeleton=ms, bone_joint=motion.bone_joint, tree_joint=motion.tree_joint,
                          is_helper=motion.is_helper, joint_skin_weights=weights)  # fmt: skip


def _position_operators(parents: np.ndarray, G: np.ndarray) -> np.ndarray:
    """(T, J, 3, 3J) L with p_j − G_j r_j = L_j · vec(r) + u_t for every joint (rest positions r (J, 3), root shift
    u_t = root_t − r_0): forward kinematics is linear in the rest positions once the rotations are fixed."""
    T, J = G.shape[:2]
    pos = np.zeros((T, J, 3, 3 * J))  # p_j − u_t as a linear map of vec(r)
    pos[:, 0, :, 0:3] = np.eye(3)
    for j in range(1, J):
        p = parents[j]
        pos[:, j] = pos[:, p]
        pos[:, j, :, 3 * j : 3 * j + 3] += G[:, p]
        pos[:, j, :, 3 * p : 3 * p + 3] -= G[:, p]
    L = pos.copy()
    for j in range(J):
        L[:, j, :, 3 * j : 3 * j + 3] -= G[:, j]
    return L


def fit_joint_positions(
    skeleton: MotionSkeleton,
    weights: np.ndarray,
    rest_vertices: np.ndarray,
    trajectory: np.ndarray,
    *,
    fixed_frame: int,
    min_angle_rad: float = 0.05,
    max_move: np.ndarray | None = None,
    anchor: np.ndarray | None = None,
    sample_vertices: int = 1500,
    seed: int = 0,
) -> MotionSkeleton:
    """Rest joint positions and root translations by linear least squares, rotations fixed.

    With the rotations fixed, every skinned vertex is linear in the rest joint positions and the root shifts, so
    the positions the motion says (the rotation centres between the bones) come from one small solve (3J
    unknowns after eliminating the per-frame root shift), regularised by μ_j ‖r_j − r_j⁰‖² with μ_j = θ₀² × the
    joint's skin weight over all frames, so a joint whose bones barely turn stays where it was placed
    (``anchor`` (J, 3), default the current positions). A joint further than ``max_move[j]`` (m) from its anchor
    keeps its current position.
    """
    X = np.asarray(rest_vertices, dtype=np.float64)
    Y = np.asarray(trajectory, dtype=np.float64)
    W = np.asarray(weights, dtype=np.float64)
    parents = np.asarray(skeleton.joint_parents)
    r0 = np.asarray(skeleton.rest_joint_positions, dtype=np.float64)
    a0 = r0 if anchor is None else np.asarray(anchor, dtype=np.float64)
    T, J = skeleton.local_rotations.shape[:2]
    sample = _sample(np.argmax(W, axis=1), sample_vertices, seed)
    Ws, Xs, Ys = W[sample], X[sample], Y[:, sample]
    n = len(sample)
    world = forward_kinematics(parents, r0, skeleton.local_rotations, skeleton.root_translations)
    G = world[..., :3, :3]
    L = _position_operators(parents, G).reshape(T, 3 * J, 3 * J)
    WtW = np.kron(Ws.T @ Ws, np.eye(3))  # (3J, 3J)
    colsum = np.kron(Ws.sum(axis=0)[:, None], np.eye(3))  # (3J, 3)
    rotated = np.einsum("vj,tjab,vb->tva", Ws, G, Xs)  # Σ_j w_vj G_j x_v
    Z = Ys - rotated  # (T, n, 3): what the positions and the root shift must explain
    frames = np.flatnonzero(np.arange(T) != fixed_frame)
    H = np.zeros((3 * J, 3 * J))
    g = np.zeros(3 * J)
    for t in frames:  # Schur complement of the root shift u_t (Hessian n·I) per frame
        Lt = L[t]
        Htr = Lt.T @ colsum  # (3J, 3)
        zsum = Z[t].sum(axis=0)
        H += Lt.T @ WtW @ Lt - Htr @ Htr.T / n
        g += Lt.T @ (Ws.T @ Z[t]).ravel() - Htr @ zsum / n
    mu = np.repeat(min_angle_rad**2 * len(frames) * np.maximum(Ws.sum(axis=0), 1.0), 3)
    r = np.linalg.solve(H + np.diag(mu), g + mu * a0.ravel()).reshape(J, 3)
    if max_move is not None:
        far = np.linalg.norm(r - a0, axis=1) > max_move
        r[far] = r0[far]
    u = np.zeros((T, 3))
    for t in frames:
        u[t] = (Z[t].sum(axis=0) - colsum.T @ (L[t] @ r.ravel())) / n
    root = r[0] + u
    new = forward_kinematics(parents, r, skeleton.local_rotations, root)
    return MotionSkeleton(
        joint_names=skeleton.joint_names, joint_parents=parents, rest_joint_positions=r,
        local_rotations=skeleton.local_rotations, root_translations=root, joint_positions=new[:, :, :3, 3].copy(),
    )  # fmt: skip


def _shortest_incident_bone(skeleton: MotionSkeleton) -> np.ndarray:
    """(J,) length of the shortest rest bone at each joint (to its parent or a child; helpers at zero length
    from their parent are skipped)."""
    rest = np.asarray(skeleton.rest_joint_positions)
    parents = np.asarray(skeleton.joint_parents)
    out = np.full(len(parents), np.inf)
    for j, p in enumerate(parents):
        if p < 0:
            continue
        length = float(np.linalg.norm(rest[j] - rest[p]))
        if length > 1e-6:
            out[j] = min(out[j], length)
            out[p] = min(out[p], length)
    return np.where(np.isfinite(out), out, 0.0)
