"""Bone-heat skin weights (Baran & Popović 2007, "Automatic rigging and animation of 3D characters").

For each bone b solve ``(−Δ + H) w_b = H p_b`` on the target surface, with Δ the cotangent Laplace–Beltrami
operator ``M⁻¹ L`` (libigl ``cotmatrix`` L, Voronoi ``massmatrix`` M), ``H_vv = c / d(v)²`` for the distance
d(v) to the nearest bone *visible* from v (the segment from v to the bone's closest point does not cross the
surface; embree rays), and ``p_b(v) = 1`` when b is that bone. A vertex tries its bones nearest first, by the
mean of its own distance and its medial point's (``medial_rank``; Pinocchio uses the vertex's alone), so skin
beside a limb's first bone, which runs through the body, goes to the bone at the centre of its part.
Multiplied by M the system is symmetric positive definite: ``(−L + M H) W = M H P`` — one sparse Cholesky
factorisation (cholespy), one back-substitution for all bones at once.

Weights belong to joints: bone parent→child moves with the parent joint's transform, so a joint's weight is
the sum over its child bones; leaf joints get no weight. Vertices that see no bone get heat only by
diffusion; a connected component in which no vertex sees a bone (a loose piece) uses its nearest bones
instead, and any row still without weight gets its nearest bone — both are counted in the result, never silent."""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from transfer4d.errors import ShapeError
from transfer4d.transfer.medial import cached_per_mesh, first_hit_distance, ray_intersector

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BoneHeatResult:
    """Skin weights and what the fallbacks had to do.

    weights             : (V, J) float64 — in [0, 1], rows sum to 1, zero columns for leaf joints
    nearest_bone        : (V,) int64 — child joint of the nearest visible bone (−1 where none was visible)
    invisible_vertices  : vertices that saw no bone (heat reaches them by diffusion only)
    fallback_components : connected components in which no vertex saw a bone (nearest bone used instead)
    fallback_vertices   : vertices whose weights came from a fallback (component or zero-heat rows)
    """

    weights: np.ndarray
    nearest_bone: np.ndarray
    invisible_vertices: int
    fallback_components: int
    fallback_vertices: int


def point_segment_distances(points: np.ndarray, seg_a: np.ndarray, seg_b: np.ndarray) -> tuple:
    """Distances from every point to every segment.

    points : (V, 3), seg_a / seg_b : (B, 3)
    returns: dist (V, B), closest (V, B, 3)
    """
    dist, _, closest = _segment_distances(points, seg_a, seg_b)
    return dist, closest


def _segment_distances(points: np.ndarray, seg_a: np.ndarray, seg_b: np.ndarray) -> tuple:
    """dist (V, B), t (V, B) — the closest point of segment b to point v is seg_a[b] + t (seg_b − seg_a)[b] —
    and those closest points (V, B, 3). Every element depends on its point and segment alone, so a column
    computed with other segments beside it is the same to the bit."""
    d = seg_b - seg_a  # (B, 3)
    dd = np.maximum((d * d).sum(1), 1e-300)
    t = np.clip(((points[:, None, :] - seg_a[None]) * d[None]).sum(-1) / dd[None], 0.0, 1.0)
    closest = seg_a[None] + t[..., None] * d[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1), t, closest


# Per mesh (by content, the last few): its Laplacian and, per bone (by its two end points), the distance of every
# vertex to it, where on it the closest point is, and whether the vertex sees that point (−1: not yet tested). The
# transfer weights the same target again after every fold trial (up to 8 times), mostly with bones it has seen:
# the results are the same to the bit, and a repeat on a 42k-vertex target takes half the time.
MEDIAL_RANK = 0.5  # measured on 12 real pairs: 0 → 0.5 lowered the stretch on 9, raised it on 1 (docs/benchmarks.md)
_MESH_CACHE: OrderedDict = OrderedDict()
_MESH_CACHE_SIZE = 2
_BONE_CACHE_BYTES = 150e6  # per mesh: 25 bytes per vertex and bone (≈ 140 bones of a 42k-vertex target)


def _mesh_cache(V: np.ndarray, F: np.ndarray) -> dict:
    return cached_per_mesh(_MESH_CACHE, _MESH_CACHE_SIZE, V, F, lambda: {"bones": OrderedDict()})


def _bone_columns(bones: OrderedDict, V: np.ndarray, centres: np.ndarray, seg_a: np.ndarray, seg_b: np.ndarray):
    """Per bone, [dist (V,), t (V,), visible (V,) int8, distance from each vertex's medial point (V,)], from
    ``bones`` (the mesh's cache) where it has them; ``centres`` (V, 3) are the medial points."""
    keys = [a.tobytes() + b.tobytes() for a, b in zip(seg_a, seg_b, strict=True)]
    missing = [i for i, k in enumerate(keys) if k not in bones]
    if missing:
        dist, t, _ = _segment_distances(V, seg_a[missing], seg_b[missing])
        from_centre, _, _ = _segment_distances(centres, seg_a[missing], seg_b[missing])
        for n, i in enumerate(missing):
            bones[keys[i]] = [dist[:, n].copy(), t[:, n].copy(), np.full(V.shape[0], -1, dtype=np.int8),
                              from_centre[:, n].copy()]  # fmt: skip
    columns = []
    for k in keys:
        bones.move_to_end(k)
        columns.append(bones[k])
    while len(bones) > max(int(_BONE_CACHE_BYTES / (25 * max(V.shape[0], 1))), len(keys)):
        bones.popitem(last=False)
    return columns


def _medial_points(V: np.ndarray, F: np.ndarray, intersector, eps: float) -> np.ndarray:
    """(V, 3) the middle of each vertex's inward normal ray up to where it leaves the body (the vertex itself
    where the ray escapes): the centre of the part the vertex is the skin of."""
    from transfer4d.transfer.medial import vertex_normals

    normals = vertex_normals(V, F)
    depth = first_hit_distance(intersector, V - eps * normals, -normals)
    half = np.where(np.isfinite(depth), 0.5 * depth, 0.0)
    return V - normals * half[:, None]


def _factor_and_solve(A: sp.spmatrix, B: np.ndarray) -> np.ndarray:
    """Solve the SPD system A X = B (B (n, k)) with one factorisation (cholespy; scipy splu as fallback)."""
    try:
        from cholespy import CholeskySolverD, MatrixType

        A = sp.coo_matrix(A)
        solver = CholeskySolverD(
            A.shape[0], A.row.astype(np.int32), A.col.astype(np.int32), A.data, MatrixType.COO
        )
        X = np.zeros_like(B, order="C")
        solver.solve(np.ascontiguousarray(B), X)
        return X
    except ImportError:  # pragma: no cover - cholespy is a dependency
        from scipy.sparse.linalg import splu

        return splu(sp.csc_matrix(A)).solve(B)


def bone_heat_weights(
    vertices: np.ndarray,
    faces: np.ndarray,
    rest_joint_positions: np.ndarray,
    joint_parents: np.ndarray,
    *,
    heat_constant: float = 1.0,
    visibility_rounds: int = 4,
    intersector=None,
    medial_rank: float = MEDIAL_RANK,
) -> BoneHeatResult:
    """Bone-heat weights on a target mesh for a skeleton embedded in it.

    vertices             : (V, 3) metres
    faces                : (F, 3) int64
    rest_joint_positions : (J, 3) embedded joints, metres, same frame
    joint_parents        : (J,) root first
    heat_constant        : c in H_vv = c / d²  (Pinocchio uses 1)
    visibility_rounds    : how many nearest bones to try per vertex before declaring it invisible
    medial_rank          : m: a vertex tries its bones in the order of (1 − m) × its distance to them + m × their
                           distance from its medial point (``_medial_points``); 0 = by its own distance (Pinocchio)
    """
    import igl

    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    P = np.asarray(rest_joint_positions, dtype=np.float64)
    parents = np.asarray(joint_parents, dtype=np.int64)
    J = P.shape[0]
    if P.shape != (J, 3) or parents.shape != (J,) or J < 2:
        raise ShapeError(f"need (J≥2, 3) joints and (J,) parents, got {P.shape} and {parents.shape}")
    nV = V.shape[0]
    children = np.arange(1, J)
    owner = parents[children]  # joint that moves each bone
    cache = _mesh_cache(V, F)
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    eps = 1e-5 * diag
    if "medial_points" not in cache:
        intersector = intersector if intersector is not None else ray_intersector(V, F)
        cache["medial_points"] = _medial_points(V, F, intersector, eps)
    seg_a, seg_b = P[owner], P[children]
    columns = _bone_columns(cache["bones"], V, cache["medial_points"], seg_a, seg_b)
    dist = np.stack([c[0] for c in columns], axis=1)
    along = np.stack([c[1] for c in columns], axis=1)

    # nearest visible bone: try the k-th nearest bone for the vertices still unresolved, k = 0, 1, ... Ranked
    # partly from the vertex's medial point: chest skin beside a leg's first bone (which runs through the chest
    # from the shoulder) is nearer that bone than the spine, but its centre is nearer the spine.
    rank = dist if medial_rank == 0 else (1.0 - medial_rank) * dist + medial_rank * np.stack(
        [c[3] for c in columns], axis=1
    )
    order = np.argsort(rank, axis=1)
    nearest = np.full(nV, -1, dtype=np.int64)
    pending = np.arange(nV)
    for k in range(min(visibility_rounds, children.size)):
        if pending.size == 0:
            break
        b = order[pending, k]
        seen = np.empty(pending.size, dtype=np.int8)
        for i in np.unique(b):
            sel = b == i
            seen[sel] = columns[i][2][pending[sel]]
        unknown = np.flatnonzero(seen < 0)
        if unknown.size:  # a ray from each vertex to its bone's closest point, where not cast before
            pu, bu = pending[unknown], b[unknown]
            q = seg_a[bu] + along[pu, bu][:, None] * (seg_b[bu] - seg_a[bu])
            vec = q - V[pu]
            length = np.linalg.norm(vec, axis=1)
            direction = vec / np.maximum(length, 1e-300)[:, None]
            origins = V[pu] + eps * direction
            if intersector is None:
                intersector = ray_intersector(V, F)
            hit = first_hit_distance(intersector, origins, direction)
            seen[unknown] = hit >= (length - eps) * (1.0 - 1e-6)
            for i in np.unique(bu):
                sel = bu == i
                columns[i][2][pu[sel]] = seen[unknown][sel]
        visible = seen == 1
        nearest[pending[visible]] = b[visible]
        pending = pending[~visible]
    invisible = nearest < 0

    # components where no vertex sees a bone (loose pieces outside the skeleton): use the nearest bone there
    adj = sp.coo_matrix((np.ones(F.size), (F.ravel(), np.roll(F, 1, axis=1).ravel())), shape=(nV, nV))
    n_comp, label = connected_components(adj, directed=False)
    seen = np.bincount(label[~invisible], minlength=n_comp) > 0
    blind = ~seen[label]
    nearest[blind] = order[blind, 0]
    fallback_components = int((~seen).sum())
    heated = nearest >= 0

    d = dist[np.arange(nV), np.maximum(nearest, 0)]
    H = np.where(heated, heat_constant / np.maximum(d, eps) ** 2, 0.0)
    if "laplacian" not in cache:
        M = igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI)
        m = np.asarray(M.diagonal()).ravel()
        cache["laplacian"] = igl.cotmatrix(V, F), np.where(m > 0, m, np.median(m[m > 0]) if np.any(m > 0) else 1.0)
    L, m = cache["laplacian"]
    reg = 1e-9 / max(diag, 1e-12) ** 2  # keeps isolated, unheated pieces solvable (they get w = 0)
    A = (-L + sp.diags(m * (H + reg))).tocsc()
    rhs = np.zeros((nV, children.size))
    rhs[np.nonzero(heated)[0], nearest[heated]] = (m * H)[heated]
    Wb = _factor_and_solve(A, rhs)
    Wb = np.clip(Wb, 0.0, 1.0)

    W = np.zeros((nV, J))
    np.add.at(W.T, owner, Wb.T)
    total = W.sum(1)
    zero = total < 1e-8
    if np.any(zero):
        W[zero] = 0.0
        W[zero, owner[order[zero, 0]]] = 1.0
        total = W.sum(1)
    W /= total[:, None]
    fallback_vertices = int(blind.sum() + (zero & ~blind).sum())
    if fallback_vertices:
        log.warning(
            "bone heat: %d vertices had no influence (%d components saw no bone); used the nearest bone",
            fallback_vertices,
            fallback_components,
        )
    nearest_child = np.where(nearest >= 0, children[np.maximum(nearest, 0)], -1)
    return BoneHeatResult(
        weights=W,
        nearest_bone=nearest_child,
        invisible_vertices=int(invisible.sum()),
        fallback_components=fallback_components,
        fallback_vertices=fallback_vertices,
    )


def limit_influences(weights: np.ndarray, max_influences: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Keep the largest ``max_influences`` weights per vertex and renormalise.

    weights : (V, J)
    returns : joints (V, k) int64 (unused slots 0), weights (V, k) float64 (descending, rows sum to 1)
    """
    W = np.asarray(weights, dtype=np.float64)
    k = min(max_influences, W.shape[1])
    idx = np.argsort(-W, axis=1, kind="stable")[:, :k]
    w = np.take_along_axis(W, idx, axis=1)
    w = np.where(w > 0, w, 0.0)
    total = w.sum(1, keepdims=True)
    w = np.where(total > 0, w / np.where(total > 0, total, 1.0), 0.0)
    idx = np.where(w > 0, idx, 0)
    if max_influences > k:
        idx = np.pad(idx, ((0, 0), (0, max_influences - k)))
        w = np.pad(w, ((0, 0), (0, max_influences - k)))
    return idx.astype(np.int64), w


def dense_from_influences(joints: np.ndarray, weights: np.ndarray, num_joints: int) -> np.ndarray:
    """(V, k) joint indices + weights → dense (V, J)."""
    W = np.zeros((joints.shape[0], num_joints))
    np.add.at(W, (np.repeat(np.arange(joints.shape[0]), joints.shape[1]), joints.ravel()), weights.ravel())
    return W
