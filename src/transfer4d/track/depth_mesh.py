"""Incomplete source mesh from one depth frame: one vertex per valid masked pixel, a grid triangulation.

A 2×2 pixel block (r, c), (r, c+1), (r+1, c), (r+1, c+1) gives its two triangles when all four pixels are
valid and all five edges (four sides and the diagonal (r, c+1)–(r+1, c)) are shorter than ``max_edge_m``;
connected pieces with fewer than ``min_component_vertices`` vertices are dropped, and so are pixels that end
up in no triangle. Triangles are wound so that their normals point towards the camera.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from transfer4d.camera import backproject_image
from transfer4d.errors import InputError, ShapeError

log = logging.getLogger(__name__)

__all__ = ["DepthMesh", "build_depth_mesh", "vertex_normals"]


@dataclass(frozen=True)
class DepthMesh:
    """Triangulated depth frame.

    vertices     : (V, 3) float64 — metres, camera frame
    faces        : (F, 3) int64 — normals (right-hand rule) point towards the camera
    normals      : (V, 3) float64 — unit area-weighted vertex normals, towards the camera (n · v < 0)
    vertex_pixel : (V, 2) int64 — (row, column) of each vertex's pixel
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    vertex_pixel: np.ndarray

    @property
    def num_vertices(self) -> int:
        return self.vertices.shape[0]


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (following the face winding).

    vertices : (V, 3) float64
    faces    : (F, 3) int64
    returns  : (V, 3) float64 unit normals (zero for vertices in no face)
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    tri = V[F]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 × area
    n = np.stack(
        [np.bincount(F.ravel(), weights=np.repeat(fn[:, d], 3), minlength=V.shape[0]) for d in range(3)],
        axis=1,
    )
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def build_depth_mesh(
    depth_m: np.ndarray,
    mask: np.ndarray,
    K: np.ndarray,
    *,
    max_edge_m: float = 0.05,
    min_component_vertices: int = 50,
    min_component_fraction: float = 0.0,
) -> DepthMesh:
    """Triangulate the masked pixels of a depth image.

    Parameters
    ----------
    depth_m : (H, W) depth along z in metres, 0 = no reading
    mask    : (H, W) bool — object pixels
    K       : (3, 3) intrinsics
    max_edge_m : longest allowed triangle edge in metres (cuts depth discontinuities)
    min_component_vertices : connected pieces with fewer vertices are dropped
    min_component_fraction : and so are pieces with less than this share of all the pieces' vertices: a small
                             piece gets a few deformation nodes of its own, held to the body only by the graph's
                             bridges, and with little data it drifts (a real elephant's trunk tip, 158 vertices,
                             went 1.5 m astray, before there were bridges, and was 39% of the skeleton's error)

    Returns
    -------
    DepthMesh (see its docstring). Raises InputError when nothing is left.
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    if depth.ndim != 2 or mask.shape != depth.shape:
        raise ShapeError(f"depth (H, W) and mask (H, W) must agree, got {depth.shape} and {mask.shape}")
    if not max_edge_m > 0:
        raise InputError(f"max_edge_m must be > 0, got {max_edge_m}")
    H, W = depth.shape
    valid = mask & np.isfinite(depth) & (depth > 0)
    P = backproject_image(np.where(valid, depth, 0.0), K)
    idx = np.arange(H * W).reshape(H, W)

    a, b = (slice(0, -1), slice(0, -1)), (slice(0, -1), slice(1, None))  # p00, p01
    c, d = (slice(1, None), slice(0, -1)), (slice(1, None), slice(1, None))  # p10, p11
    ok = valid[a] & valid[b] & valid[c] & valid[d]
    lim2 = max_edge_m**2
    for u, v in ((a, b), (a, c), (b, d), (c, d), (b, c)):
        ok &= np.einsum("ijk,ijk->ij", P[u] - P[v], P[u] - P[v]) < lim2
    i00, i01, i10, i11 = idx[a][ok], idx[b][ok], idx[c][ok], idx[d][ok]
    faces_px = np.concatenate([np.stack([i00, i10, i01], 1), np.stack([i01, i10, i11], 1)], axis=0)
    if faces_px.shape[0] == 0:
        raise InputError("depth mesh is empty: no 2×2 block of valid object pixels with short edges")

    # connected components of the pixel graph spanned by the faces
    n_px = H * W
    e = np.concatenate([faces_px[:, [0, 1]], faces_px[:, [1, 2]], faces_px[:, [2, 0]]])
    graph = coo_matrix((np.ones(e.shape[0], dtype=np.int8), (e[:, 0], e[:, 1])), shape=(n_px, n_px))
    _, labels = connected_components(graph, directed=False)
    used = np.zeros(n_px, dtype=bool)
    used[faces_px.ravel()] = True
    sizes = np.bincount(labels[used], minlength=labels.max() + 1)
    smallest = max(min_component_vertices, min_component_fraction * int(used.sum()))
    keep_px = used & (sizes[labels] >= smallest)
    if not keep_px.any():
        raise InputError(
            f"depth mesh is empty: every connected piece has fewer than {smallest:.0f} vertices"
        )
    faces_px = faces_px[keep_px[faces_px[:, 0]]]
    pixel_ids = np.flatnonzero(keep_px)
    remap = np.full(n_px, -1, dtype=np.int64)
    remap[pixel_ids] = np.arange(pixel_ids.size)
    faces = remap[faces_px]
    vertices = P.reshape(-1, 3)[pixel_ids]
    normals = vertex_normals(vertices, faces)
    flip = np.einsum("ij,ij->i", normals, vertices) > 0
    normals[flip] *= -1.0
    vertex_pixel = np.stack(np.divmod(pixel_ids, W), axis=1).astype(np.int64)
    n_dropped = int(used.sum() - pixel_ids.size)
    log.debug(
        "depth mesh: %d vertices, %d faces (%d vertices in small pieces dropped)",
        pixel_ids.size,
        faces.shape[0],
        n_dropped,
    )
    return DepthMesh(vertices=vertices, faces=faces, normals=normals, vertex_pixel=vertex_pixel)
