"""Inside tests, ray casting and approximate medial samples of a closed triangle mesh.

Everything here works on a cleaned, outward-oriented mesh (see ``prepare.py``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


def inside(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalised winding number test (libigl fast winding number; robust to small holes).

    vertices : (V, 3), faces : (F, 3), points : (n, 3)
    returns  : (n,) bool, winding number > 0.5
    """
    import igl

    P = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if P.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    w = igl.fast_winding_number(
        np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64), P
    )
    return np.asarray(w) > 0.5


def ray_intersector(vertices: np.ndarray, faces: np.ndarray):
    """An embree ray intersector for the mesh (trimesh + embreex)."""
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), process=False)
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
    """

    points: np.ndarray
    radii: np.ndarray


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
