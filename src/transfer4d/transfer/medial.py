"""Inside tests, ray casting and approximate medial samples of a closed triangle mesh.

Everything here works on a cleaned, outward-oriented mesh (see ``prepare.py``).
"""

from __future__ import annotations

import functools
import logging
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)


# Winding-number hierarchies of the last few meshes, by content: the embedding tests points against the same
# target (one per orientation candidate) ~50 times, and building the hierarchy is most of a small query's cost
# (15 of 16 ms for 300 points on a 7k-vertex cat).
_WINDING_CACHE: OrderedDict = OrderedDict()
_WINDING_CACHE_SIZE = 8


def cached_per_mesh(cache: OrderedDict, size: int, V: np.ndarray, F: np.ndarray, make):
    """``cache``'s entry for the content of the mesh (V, F) (its shapes and 128-bit hashes of its arrays), made by
    ``make()`` the first time; only the ``size`` most recently used meshes are kept."""
    import hashlib

    key = (V.shape, F.shape, hashlib.blake2b(V.tobytes(), digest_size=16).digest(),
           hashlib.blake2b(F.tobytes(), digest_size=16).digest())  # fmt: skip
    entry = cache.get(key)
    if entry is None:
        entry = cache[key] = make()
        while len(cache) > size:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return entry


def _winding_hierarchy(V: np.ndarray, F: np.ndarray):
    """libigl's fast-winding-number hierarchy of (V, F), built once per mesh content (None: this libigl has
    no cached hierarchy; ``inside`` then calls the one-shot function)."""
    import igl

    if not hasattr(igl, "FastWindingNumberBVH"):
        return None

    def build():
        bvh = igl.FastWindingNumberBVH()
        bvh.init(V, F, 2)  # expansion order 2: what fast_winding_number(V, F, Q) uses
        return bvh

    return cached_per_mesh(_WINDING_CACHE, _WINDING_CACHE_SIZE, V, F, build)


def inside(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalised winding number test (libigl fast winding number; robust to small holes).

    vertices : (V, 3), faces : (F, 3), points : (n, 3)
    returns  : (n,) bool, winding number > 0.5
    """
    import igl

    P = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if P.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces, dtype=np.int64)
    bvh = _winding_hierarchy(V, F)
    w = igl.fast_winding_number(V, F, P) if bvh is None else bvh.winding_number(P, 2.0)  # accuracy β = 2 as there
    return np.asarray(w) > 0.5


def ray_intersector(vertices: np.ndarray, faces: np.ndarray):
    """An embree ray intersector for the mesh (trimesh + embreex)."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    mesh = trimesh.Trimesh(
        np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), process=False
    )
    return RayMeshIntersector(mesh)


def first_hit_distance(intersector, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Distance along unit ``directions`` to the first surface hit (inf where the ray escapes).

    origins, directions : (n, 3)
    returns             : (n,) float64 metres
    """
    n = origins.shape[0]
    dist = np.full(n, np.inf)
    if n == 0:
        return dist
    locations, index_ray, _ = intersector.intersects_location(origins, directions, multiple_hits=False)
    if len(index_ray):
        d = np.einsum("ij,ij->i", locations - origins[index_ray], directions[index_ray])
        dist[index_ray] = d
    return dist


@dataclass(frozen=True)
class MedialSamples:
    """Approximate medial axis samples (midpoints of inward rays from the surface).

    points : (n, 3) float64 — metres, inside the mesh
    radii  : (n,) float64 — local half thickness, metres
    shared : what is computed once for these samples and every rigid copy of them with the same mesh (the
             orientation candidates of one target share it: ``embed.medial_graph`` keeps its graph there)
    """

    points: np.ndarray
    radii: np.ndarray
    shared: dict = field(default_factory=dict, compare=False, repr=False)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) of an outward-oriented mesh."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    normals = np.zeros_like(V)
    for k in range(3):
        np.add.at(normals, F[:, k], fn)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(length > 0, length, 1.0)


def medial_samples(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    intersector=None,
    max_points: int = 3000,
    seed: int = 0,
) -> MedialSamples:
    """Cast a ray inward from every vertex; the midpoint to the first hit approximates a medial point.

    Points are thinned on a voxel grid to at most about ``max_points``; points outside the mesh (rays that
    left through a crack) are dropped.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    rng = np.random.default_rng(seed)
    if V.shape[0] > 4 * max_points:
        idx = rng.choice(V.shape[0], 4 * max_points, replace=False)
    else:
        idx = np.arange(V.shape[0])
    normals = vertex_normals(V, F)[idx]
    ok = np.linalg.norm(normals, axis=1) > 0.5
    idx, normals = idx[ok], normals[ok]
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    eps = 1e-5 * diag
    intersector = intersector if intersector is not None else ray_intersector(V, F)
    origins = V[idx] - eps * normals
    dist = first_hit_distance(intersector, origins, -normals)
    good = np.isfinite(dist) & (dist > 10 * eps)
    points = origins[good] - 0.5 * dist[good, None] * normals[good]
    radii = 0.5 * dist[good]
    keep = inside(V, F, points)
    points, radii = points[keep], radii[keep]
    if points.shape[0] > max_points:
        # voxel thinning: keep the sample of largest radius per cell (most central)
        cell = diag / np.cbrt(max_points) / 2.0
        keys = np.floor((points - points.min(0)) / cell).astype(np.int64)
        order = np.argsort(-radii, kind="stable")
        _, first = np.unique(keys[order], axis=0, return_index=True)
        sel = order[first]
        points, radii = points[sel], radii[sel]
    log.debug("medial samples: %d points", points.shape[0])
    return MedialSamples(points=points, radii=radii)


def extremities(
    vertices: np.ndarray,
    faces: np.ndarray,
    medial: MedialSamples,
    *,
    min_persistence: float = 0.01,
    max_tips: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Tips of the shape's protrusions (feet, hands, head, tail) with their prominence.

    f = geodesic distance (Dijkstra on the edge graph) from the surface point nearest to the thickest medial
    sample. Tips are the local maxima of f whose 0-dimensional persistence (height above the saddle
    where their
    region joins a higher one) is at least ``min_persistence`` × max f; only the ``max_tips`` most persistent
    are kept (a skeleton with n leaves asks for n), so small bumps (ears, a hump) drop out. Each tip
    is replaced by the nearest medial sample, so it lies inside the shape.

    The tips are found once per mesh and kept in ``medial.shared``: its rigid copies (the orientation candidates
    of a target) have the same geodesics, so each copy only takes the same medial samples in its own frame.

    returns : anchor points (n, 3) float64 and their persistence (n,) in metres, most persistent first
    """
    key = ("extremities", float(min_persistence))
    if key not in medial.shared:
        medial.shared[key] = _extremity_samples(vertices, faces, medial, min_persistence)
    idx, pers = medial.shared[key]
    return medial.points[idx[:max_tips]], pers[:max_tips]


def _extremity_samples(vertices, faces, medial: MedialSamples, min_persistence: float):
    """(medial sample index (n,) int64, persistence (n,) metres) of every tip of ``extremities``, most
    persistent first."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    G = sp.coo_matrix((w, (E[:, 0], E[:, 1])), shape=(V.shape[0], V.shape[0])).tocsr()
    G = G.maximum(G.T).tocsr()
    centre = medial.points[np.argmax(medial.radii)]
    start = int(cKDTree(V).query(centre)[1])
    f = dijkstra(G, directed=False, indices=start)
    f = np.where(np.isfinite(f), f, -1.0)
    fmax = float(f.max())
    if fmax <= 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    tips, pers = _persistent_maxima(f, G.indptr, G.indices)
    keep = pers >= min_persistence * fmax
    tips, pers = tips[keep], pers[keep]
    order = np.argsort(-pers, kind="stable")
    tips, pers = tips[order], pers[order]
    _, idx = cKDTree(medial.points).query(V[tips]) if tips.size else (None, np.zeros(0, dtype=np.int64))
    return np.asarray(idx, dtype=np.int64), pers


@functools.cache
def _persistence_kernel():
    """The union-find sweep of ``_persistent_maxima``, compiled (or loaded from numba's cache) once per process:
    defined inside the function it was loaded again on every call, 60 ms each (6 calls per transfer)."""
    from numba import njit

    @njit(cache=True)
    def run(f, indptr, indices):
        n = f.shape[0]
        order = np.argsort(-f)
        parent = -np.ones(n, dtype=np.int64)  # union-find over processed vertices; -1 = not yet processed
        birth_vertex = np.zeros(n, dtype=np.int64)
        death = np.full(n, -np.inf)

        def find(x):
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        for v in order:
            parent[v] = v
            birth_vertex[v] = v
            for k in range(indptr[v], indptr[v + 1]):
                u = indices[k]
                if parent[u] < 0:
                    continue
                ru, rv = find(u), find(v)
                if ru == rv:
                    continue
                # the younger component (lower birth) dies at f[v]
                bu, bv = birth_vertex[ru], birth_vertex[rv]
                if f[bu] >= f[bv]:
                    old, young = ru, rv
                else:
                    old, young = rv, ru
                if birth_vertex[young] != v:
                    death[birth_vertex[young]] = f[v]
                parent[young] = old
        return death

    return run


def _persistent_maxima(
    f: np.ndarray, indptr: np.ndarray, indices: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """0-dim persistence of the superlevel sets of f on a graph (CSR adjacency): maxima (n,),
    persistence (n,)."""
    run = _persistence_kernel()
    death = run(f, indptr.astype(np.int64), indices.astype(np.int64))
    births = np.nonzero(np.isfinite(death))[0]
    top = int(np.argmax(f))
    tips = np.concatenate([[top], births[births != top]])
    pers = np.concatenate([[f[top] - f.min()], f[births[births != top]] - death[births[births != top]]])
    return tips.astype(np.int64), pers
