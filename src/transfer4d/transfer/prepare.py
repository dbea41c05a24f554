"""Target preparation: clean a user's mesh and bring it into the source skeleton's frame.

Two steps, both pure functions:

``prepare_target``
    merge duplicate vertices, drop degenerate faces and tiny (or all but the largest) components, fill holes,
    orient outward, fix gross unit mismatches; keeps ``prepared_of_original`` so that every vertex of the file
    can be found again (metrics compare in the file's vertex order).
``align_target_candidates`` / ``align_target``
    rigid orientation alignment of the target to the source skeleton: candidate rotations (the 24 axis-aligned
    ones and 24 from principal axes, or only those that map ``up`` to the source's up, or exactly ``rotate``),
    each refined by a similarity ICP of the skeleton's bone samples against the target's medial samples. The
    target keeps its size; the skeleton's fitted scale (the size ratio) comes with it.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from transfer4d.errors import InputError
from transfer4d.kinematics import nearest_rotation
from transfer4d.transfer.medial import MedialSamples, inside, medial_samples, ray_intersector

log = logging.getLogger(__name__)

# Camera frame is y down: an upright camera sees "up" as −y.
SOURCE_UP = np.array([0.0, -1.0, 0.0])


@dataclass(frozen=True)
class PreparedTarget:
    """A cleaned, closed-as-possible, outward-oriented target mesh.

    vertices             : (V, 3) float64 — metres (file units × ``unit_scale``), still in the file's axes
    faces                : (F, 3) int64
    prepared_of_original : (V_file,) int64 — prepared vertex of each file vertex, −1 where it was dropped
    unit_scale           : factor applied to the file's coordinates
    report               : what was done (counts), for logs and metrics
    """

    vertices: np.ndarray
    faces: np.ndarray
    prepared_of_original: np.ndarray
    unit_scale: float = 1.0
    report: dict = field(default_factory=dict)


@dataclass(frozen=True)
class AlignedTarget:
    """The prepared target moved rigidly into the source frame, with the skeleton's fitted scale.

    vertices       : (V, 3) float64 — metres, source (camera) frame
    faces          : (F, 3) int64
    source_from_file : (4, 4) — similarity taking file coordinates to ``vertices`` (unit scale × rotation)
    size_ratio     : target size / source size (the fitted skeleton scale)
    root_position  : (3,) — the source root's rest position; the skeleton is scaled about it
    score          : alignment cost of the chosen candidate (lower is better)
    medial         : medial samples of the target in the source frame
    """

    vertices: np.ndarray
    faces: np.ndarray
    source_from_file: np.ndarray
    size_ratio: float
    root_position: np.ndarray
    score: float
    medial: MedialSamples
    report: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------------
# cleaning


def _boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Closed loops of boundary edges (edges used by one face), each oriented as in its face."""
    E = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(E, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = E[counts[inv.ravel()] == 1]
    if boundary.shape[0] == 0:
        return []
    nxt: dict[int, int] = {}
    for a, b in boundary.tolist():
        if a in nxt:  # non-manifold boundary vertex: cannot chain reliably
            return []
        nxt[a] = b
    loops, seen = [], set()
    for start in list(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        if v == start and len(loop) >= 3:
            loops.append(np.array(loop, dtype=np.int64))
    return loops


def _signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    return float(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0)


def prepare_target(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    name: str = "target",
    keep_largest: bool = False,
    min_component_fraction: float = 0.01,
    fill_holes: bool = True,
    unit_scale: float | None = None,
    source_size_m: float | None = None,
) -> PreparedTarget:
    """Clean a target mesh.

    vertices, faces        : (V, 3), (F, 3) as read from the file
    name                   : the file name, for error messages
    keep_largest           : keep only the largest connected component
    min_component_fraction : otherwise drop components with less than this fraction of the surface area
    unit_scale             : multiply coordinates by this; None = 1, unless ``source_size_m`` is given and the
                             mesh is more than 5× larger or smaller than it: then a common unit factor (mm,
                             cm, inch, dm, ft) within 2× of the size match, else the size match itself
    source_size_m          : bounding-box diagonal of the source shape, metres (for the unit check)
    raises                 : InputError naming ``name`` for empty meshes or meshes without an inside
    """
    V0 = np.asarray(vertices, dtype=np.float64)
    F0 = np.asarray(faces, dtype=np.int64)
    if V0.ndim != 2 or V0.shape[1] != 3 or V0.shape[0] == 0:
        raise InputError(f"{name}: the mesh has no vertices")
    if F0.ndim != 2 or F0.shape[1] != 3 or F0.shape[0] == 0:
        raise InputError(f"{name}: the mesh has no triangles")
    report: dict = {"file_vertices": int(V0.shape[0]), "file_faces": int(F0.shape[0])}
    diag = float(np.linalg.norm(V0.max(0) - V0.min(0)))
    if not np.isfinite(diag) or diag <= 0:
        raise InputError(f"{name}: all vertices coincide; the mesh has no extent")

    # 1. merge duplicate vertices (within 1e-7 of the diagonal)
    q = np.round((V0 - V0.min(0)) / (1e-7 * diag)).astype(np.int64)
    _, first, inverse = np.unique(q, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    V = V0[first]
    F = inverse[F0]
    report["merged_vertices"] = int(V0.shape[0] - V.shape[0])
    # 2. degenerate and duplicate faces
    ok = (F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 2] != F[:, 0])
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    ok &= area2 > 1e-14 * diag * diag
    F = F[ok]
    _, uniq = np.unique(np.sort(F, axis=1), axis=0, return_index=True)
    report["dropped_faces"] = int(F0.shape[0] - len(uniq))
    F = F[np.sort(uniq)]
    if F.shape[0] == 0:
        raise InputError(f"{name}: every face is degenerate; no surface is left")
    # 3. components
    nV = V.shape[0]
    adj = sp.coo_matrix(
        (np.ones(F.shape[0] * 3), (F.ravel(), np.roll(F, 1, axis=1).ravel())), shape=(nV, nV)
    ).tocsr()
    n_comp, label = connected_components(adj, directed=False)
    area = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1) / 2
    comp_area = np.bincount(label[F[:, 0]], weights=area, minlength=n_comp)
    if keep_largest:
        keep_comp = np.zeros(n_comp, dtype=bool)
        keep_comp[np.argmax(comp_area)] = True
    else:
        keep_comp = comp_area >= min_component_fraction * comp_area.sum()
    has_faces = np.bincount(label[F[:, 0]], minlength=n_comp) > 0  # unreferenced vertices are no component
    report["components"] = int(has_faces.sum())
    report["dropped_components"] = int((has_faces & ~keep_comp).sum())
    F = F[keep_comp[label[F[:, 0]]]]
    used = np.zeros(nV, dtype=bool)
    used[F.ravel()] = True
    new_index = np.cumsum(used) - 1
    V = V[used]
    F = new_index[F]
    prepared_of_original = np.where(used[inverse], new_index[inverse], -1).astype(np.int64)
    report["dropped_vertices"] = int((prepared_of_original < 0).sum())
    # 4. hole filling: one centroid vertex and a fan per boundary loop
    holes = 0
    if fill_holes:
        loops = _boundary_loops(F)
        new_v, new_f = [], []
        for loop in loops:
            c = V.shape[0] + len(new_v)
            new_v.append(V[loop].mean(0))
            a, b = loop, np.roll(loop, -1)
            new_f.append(np.stack([b, a, np.full_like(a, c)], axis=1))
        if loops:
            V = np.vstack([V, np.array(new_v)])
            F = np.vstack([F, *new_f])
        holes = len(loops)
    report["holes_filled"] = holes
    # 5. orientation: outward normals (positive volume)
    vol = _signed_volume(V, F)
    bbox_vol = float(np.prod(np.maximum(V.max(0) - V.min(0), 1e-12)))
    if abs(vol) < 1e-4 * bbox_vol:
        raise InputError(
            f"{name}: the mesh encloses no volume (open sheet or inconsistent faces); "
            "no inside can be defined"
        )
    if vol < 0:
        F = F[:, ::-1].copy()
    report["flipped_faces"] = bool(vol < 0)
    # 6. units
    if unit_scale is None:
        unit_scale = 1.0
        if source_size_m is not None:
            size = float(np.linalg.norm(V.max(0) - V.min(0)))
            ratio = size / source_size_m
            if ratio > 5.0 or ratio < 0.2:
                unit_scale = source_size_m / size
                # a common unit (mm, cm, inch, dm, km-ish exports) within 2× of the size match is the likelier
                # truth: the target keeps its real proportions to the source
                units = np.array([1e-3, 1e-2, 0.0254, 0.1, 0.3048, 10.0, 100.0, 1000.0])
                near = units[np.argmin(np.abs(np.log(units / unit_scale)))]
                if abs(np.log(near / unit_scale)) < np.log(2.0):
                    unit_scale = float(near)
                log.warning(
                    "%s: size %.3g is %.3g× the source's; scaled by %.4g", name, size, ratio, unit_scale
                )
    V = V * unit_scale
    report["unit_scale"] = float(unit_scale)
    report["vertices"] = int(V.shape[0])
    report["faces"] = int(F.shape[0])
    log.info(
        "%s: %d vertices (%d merged), %d components dropped, %d holes filled",
        name,
        V.shape[0],
        report["merged_vertices"],
        report["dropped_components"],
        holes,
    )
    return PreparedTarget(
        vertices=V,
        faces=F,
        prepared_of_original=prepared_of_original,
        unit_scale=float(unit_scale),
        report=report,
    )


# ----------------------------------------------------------------------------------------------------
# orientation


_AXES = {"x": 0, "y": 1, "z": 2}


def parse_axis(text: str) -> np.ndarray:
    """'+y', '-z', 'y' → unit vector (3,). Raises InputError."""
    m = re.fullmatch(r"\s*([+-]?)([xyzXYZ])\s*", text or "")
    if not m:
        raise InputError(f"--up: expected an axis such as +y, -z or x, got {text!r}")
    v = np.zeros(3)
    v[_AXES[m.group(2).lower()]] = -1.0 if m.group(1) == "-" else 1.0
    return v


def parse_rotation(text: str) -> np.ndarray:
    """'x90', 'y-90', 'x90,z180' (degrees, applied left to right about fixed axes) → (3, 3). Raises
    InputError."""
    from scipy.spatial.transform import Rotation

    parts = re.findall(r"([xyzXYZ])\s*:?\s*([+-]?\d+(?:\.\d*)?)", text or "")
    rest = re.sub(r"([xyzXYZ])\s*:?\s*([+-]?\d+(?:\.\d*)?)|[\s,;]", "", text or "")
    if not parts or rest:
        raise InputError(f"--rotate: expected rotations such as y90 or x-90,z180 (degrees), got {text!r}")
    R = np.eye(3)
    for axis, deg in parts:
        R = Rotation.from_euler(axis.lower(), float(deg), degrees=True).as_matrix() @ R
    return R


def _angle_deg(R: np.ndarray) -> float:
    """Rotation angle of R (3, 3) in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def _proper_signed_permutations() -> np.ndarray:
    """The 24 rotations that map coordinate axes onto coordinate axes, (24, 3, 3)."""
    import itertools

    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            P = np.zeros((3, 3))
            P[np.arange(3), perm] = signs
            if np.linalg.det(P) > 0:
                out.append(P)
    return np.array(out)


def bone_samples(rest_joint_positions: np.ndarray, joint_parents: np.ndarray, *, step: float) -> tuple:
    """Points along every bone (and the joints), about ``step`` apart.

    returns : points (n, 3), owner (n,) int — the child joint of the bone each point is on (joint id
              for joints),
              fraction (n,) — position along the bone from parent (0) to child (1)
    """
    P = np.asarray(rest_joint_positions, dtype=np.float64)
    parents = np.asarray(joint_parents, dtype=np.int64)
    J = P.shape[0]
    # vectorised over bones (the embedding calls this ~1,700 times per target): bone c gets the points
    # P[p] + (i / k) (P[c] − P[p]), i = 1 … k − 1, k = ⌈length / step⌉, bones in joint order
    children = np.arange(1, J)
    k = np.maximum(np.ceil(np.linalg.norm(P[children] - P[parents[children]], axis=1) / step), 1).astype(np.int64)
    owner = np.repeat(children, k - 1)
    starts = np.cumsum(k - 1) - (k - 1)
    i = np.arange(owner.size) - np.repeat(starts, k - 1) + 1
    frac = i / np.repeat(k, k - 1)
    base = P[parents[owner]]
    pts = base + frac[:, None] * (P[owner] - base)
    return (
        np.vstack([P, pts]),
        np.concatenate([np.arange(J), owner]),
        np.concatenate([np.ones(J), frac]),
    )


def _umeyama(
    src: np.ndarray, dst: np.ndarray, *, rotate: bool, weights: np.ndarray | None = None
) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity dst ≈ s R src + t (R = I when ``rotate`` is False), optionally weighted (n,)."""
    w = np.ones(src.shape[0]) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / max(w.sum(), 1e-300)
    mu_s, mu_d = w @ src, w @ dst
    A, B = src - mu_s, dst - mu_d
    var = float((w * (A * A).sum(1)).sum())
    if rotate:
        M = (w[:, None] * B).T @ A
        R = nearest_rotation(M)
        s = float(np.trace(R.T @ M)) / max(var, 1e-300)  # = Σ singular values, the last signed by det
    else:
        R = np.eye(3)
        s = float((w * (A * B).sum(1)).sum()) / max(var, 1e-300)
    t = mu_d - s * R @ mu_s
    return s, R, t


def fit_similarity(
    skeleton_points: np.ndarray,
    medial_points: np.ndarray,
    *,
    scale: float,
    translation: np.ndarray,
    iterations: int,
    rotate: bool = True,
    scale_bounds: tuple[float, float] = (0.3, 3.0),
) -> tuple[float, np.ndarray, np.ndarray, float]:
    """Symmetric ICP of skeleton samples onto medial samples: medial ≈ s R skeleton + t.

    returns : s, R (3, 3), t (3,), mean symmetric nearest-neighbour distance (metres)
    """
    S, M = skeleton_points, medial_points
    tree_m = cKDTree(M)
    s, R, t = scale, np.eye(3), np.asarray(translation, dtype=np.float64)
    lo, hi = scale_bounds[0] * scale, scale_bounds[1] * scale
    cost = np.inf
    for _ in range(iterations):
        Y = s * S @ R.T + t
        d1, i1 = tree_m.query(Y)
        d2, i2 = cKDTree(Y).query(M)
        cost = float(d1.mean() + d2.mean()) / 2
        s, R, t = _umeyama(np.vstack([S, S[i2]]), np.vstack([M[i1], M]), rotate=rotate)
        if not lo <= s <= hi:
            s = float(np.clip(s, lo, hi))
            src = np.vstack([S, S[i2]]) @ R.T * s
            t = np.vstack([M[i1], M]).mean(0) - src.mean(0)
    Y = s * S @ R.T + t
    d1, _ = tree_m.query(Y)
    d2, _ = cKDTree(Y).query(M)
    cost = float(d1.mean() + d2.mean()) / 2
    return s, R, t, cost


UP_TOLERANCE = float(np.cos(np.radians(35.0)))  # with --up, the target's up stays within 35° of the source's


def align_target(
    prepared: PreparedTarget,
    rest_joint_positions: np.ndarray,
    joint_parents: np.ndarray,
    *,
    rotate: np.ndarray | None = None,
    up: np.ndarray | None = None,
    name: str = "target",
    seed: int = 0,
) -> AlignedTarget:
    """Rotate and translate the target into the source frame (size kept); fit the skeleton's scale.

    rest_joint_positions : (J, 3) source skeleton, metres, camera frame
    rotate               : (3, 3) explicit file→source rotation (no search), or None
    up                   : (3,) the file's up axis; candidates then map it to the source's up (−y), or None
    raises               : InputError if no inside can be found (no medial samples)
    """
    return align_target_candidates(
        prepared, rest_joint_positions, joint_parents, rotate=rotate, up=up, name=name, seed=seed, top_k=1
    )[0]


def align_target_candidates(
    prepared: PreparedTarget,
    rest_joint_positions: np.ndarray,
    joint_parents: np.ndarray,
    *,
    rotate: np.ndarray | None = None,
    up: np.ndarray | None = None,
    name: str = "target",
    seed: int = 0,
    top_k: int = 4,
    in_place_known: bool = False,
) -> list[AlignedTarget]:
    """The ``top_k`` best alignments (best first) — the caller may pick among them after embedding, since a
    rigid fit cannot tell orientations apart well when the target is posed differently. One result when the
    skeleton already sits inside the target unmoved, when ``rotate`` is given, or with ``in_place_known`` (the target is
    known to be in the source frame at the source's scale: the capture's own mesh, so identity is the answer
    even where a partial view's skeleton lies partly outside it)."""
    V, F = prepared.vertices, prepared.faces
    joints = np.asarray(rest_joint_positions, dtype=np.float64)
    parents = np.asarray(joint_parents, dtype=np.int64)
    intersector = ray_intersector(V, F)
    medial = medial_samples(V, F, intersector=intersector, seed=seed)
    if medial.points.shape[0] < 4:
        raise InputError(f"{name}: could not find the inside of the mesh (no inward ray hit the surface)")
    src_diag = float(np.linalg.norm(joints.max(0) - joints.min(0)))
    step = max(src_diag, 1e-6) / 60.0
    S, _, _ = bone_samples(joints, parents, step=step)
    root = joints[0]
    M0 = medial.points
    c_t, c_s = M0.mean(0), S.mean(0)

    u = None if up is None else np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    if rotate is not None:
        candidates = np.asarray(rotate, dtype=np.float64)[None]
    else:
        octa = _proper_signed_permutations()
        # principal axes: source skeleton samples vs target medial samples
        _, Es = np.linalg.eigh(np.cov((S - c_s).T))
        _, Et = np.linalg.eigh(np.cov((M0 - c_t).T))
        Es = Es * np.sign(np.linalg.det(Es))
        Et = Et * np.sign(np.linalg.det(Et))
        principal = np.einsum("ab,kbc,dc->kad", Es, octa, Et)
        candidates = np.concatenate([octa, principal])
        if u is not None:
            ok = (candidates @ u) @ SOURCE_UP > 0.9
            candidates = candidates[ok]
            if candidates.shape[0] == 0:
                candidates = octa[(octa @ u) @ SOURCE_UP > 0.9]

    def score_all(Rs, iters, turn=rotate is None):
        """Similarity ICP per candidate rotation, then one batched inside test (one winding-number tree)."""
        fits, tests = [], []
        spread_s = np.sqrt(((S - c_s) ** 2).sum(1).mean())
        for R in Rs:
            M = (M0 - c_t) @ R.T
            size = np.sqrt((M**2).sum(1).mean())
            s0 = size / max(spread_s, 1e-12)
            s, Q, t, cost = fit_similarity(
                S, M, scale=s0, translation=-s0 * c_s, iterations=iters, rotate=turn
            )
            Y = s * S @ Q.T + t
            tests.append(Y @ R + c_t)  # back into the target's own frame
            fits.append((cost / size, s, Q, t))
        ins = inside(V, F, np.vstack(tests)).reshape(len(Rs), -1)
        out = []
        for (cost, s, Q, t), row in zip(fits, ins, strict=True):
            outside = 1.0 - float(row.mean())
            out.append((cost + 0.5 * outside, (s, Q, t, outside)))
        return out

    # Identity first: a target already in the source frame (self-transfer) that holds the skeleton as is
    # (≥ 85% of its joints and bone samples inside) keeps it exactly, no ICP drift; the embedding then only
    # repairs the joints left outside. A skeleton estimated from the partial view sits mostly, not wholly,
    # inside the complete mesh.
    in_place = inside(V, F, S)
    choices = []  # (cost, s, R_final, trans, outside, label)
    keeps_up = u is None or float(u @ SOURCE_UP) > UP_TOLERANCE
    if in_place_known:
        label = "identity (target in the source frame)"
        choices.append((0.0, 1.0, np.eye(3), np.zeros(3), 1.0 - in_place.mean(), label))
    elif rotate is None and keeps_up and in_place.mean() >= 0.85 and inside(V, F, joints).mean() >= 0.85:
        choices.append(
            (0.0, 1.0, np.eye(3), np.zeros(3), 1.0 - in_place.mean(), "identity (skeleton already inside)")
        )
    else:
        quick = score_all(candidates, 4)
        # distinct candidates only: the axis-aligned and principal-axes sets often converge to the same pose
        ranked = np.argsort([q[0] for q in quick])
        order: list[int] = []
        for k in ranked:
            Rk = quick[k][1][1].T @ candidates[k]
            if all(_angle_deg(Rk @ (quick[o][1][1].T @ candidates[o]).T) > 20.0 for o in order):
                order.append(int(k))
            if len(order) >= max(top_k, 4):
                break
        refined = sorted(zip(score_all(candidates[order], 20), order, strict=True), key=lambda r: r[0][0])
        if u is not None:  # the ICP turns freely: one that tipped the target's up away is not an answer
            upright = [r for r in refined if float((r[0][1][1].T @ candidates[r[1]]) @ u @ SOURCE_UP) > UP_TOLERANCE]
            # none left: the same candidates fitted without turning (they all keep the up exactly)
            refined = upright or sorted(
                zip(score_all(candidates[order], 20, turn=False), order, strict=True), key=lambda r: r[0][0]
            )
        for (cost, (s, Q, t, outside)), k in refined[:top_k]:
            # target (file, centred) → R → fitted frame; move so that the skeleton scaled about its root fits:
            # x_src = Qᵀ (R (x − c_t) − t) + (1 − s) root
            R_final = Q.T @ candidates[k]
            trans = -Q.T @ t - R_final @ c_t + (1.0 - s) * root
            choices.append((cost, s, R_final, trans, outside, f"candidate {int(k)} of {len(candidates)}"))
    results = []
    for cost, s, R_final, trans, outside, label in choices:
        source_from_file = np.eye(4)
        source_from_file[:3, :3] = R_final * prepared.unit_scale
        source_from_file[:3, 3] = trans
        report = {
            "orientation": label,
            "size_ratio": float(s),
            "alignment_cost": float(cost),
            "skeleton_outside_fraction": float(outside),
            "rotation": R_final.tolist(),
        }
        results.append(
            AlignedTarget(
                vertices=V @ R_final.T + trans,
                faces=F,
                source_from_file=source_from_file,
                size_ratio=float(s),
                root_position=root.copy(),
                score=float(cost),
                medial=MedialSamples(
                    points=medial.points @ R_final.T + trans, radii=medial.radii, shared=medial.shared
                ),
                report=report,
            )
        )
    log.info(
        "%s: best alignment %s, size ratio %.3f, cost %.4f",
        name,
        results[0].report["orientation"],
        results[0].size_ratio,
        results[0].score,
    )
    return results
