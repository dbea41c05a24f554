"""Implicit creature surface: smooth union of scaled round cones, meshed by marching cubes.

Field: ``f(p) = smin_k(... smin_k(d_0(p), d_1(p)) ..., d_P(p))`` with the polynomial smooth minimum
``smin_k(a, b) = min(a, b) − k/4 · max(k − |a − b|, 0)² / k²`` (exactly ``min`` once ``|a − b| ≥ k``),
negative inside. Every ``d_i`` is 1-Lipschitz up to its taper (``1 + |rb − ra| / |b − a|``) and so is the fold.

Evaluation only near the surface: the grid is cut into blocks of ``BLOCK³`` points; ``f`` at the block centres
decides, by the Lipschitz bound, which blocks can hold the surface; those blocks are evaluated point by point,
and only with the primitives that come within ``clamp`` of the block (the others are clamped to ``clamp``,
which leaves the zero set unchanged because ``clamp`` exceeds every blend radius several times). Blocks that
cannot hold the surface are filled with ``±clamp``.

Vertex count: marching cubes puts about one vertex per grid edge crossing the surface, i.e. ``V ≈ 1.5 · area /
h²`` for grid spacing ``h`` (1.5 = mean of ``|n_x| + |n_y| + |n_z|`` over directions). A coarse pass measures
the area, ``h = sqrt(1.5 · area / target)``, and one correction pass runs when the count misses the target by
more than 8 %.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from skimage.measure import marching_cubes

log = logging.getLogger(__name__)

BLOCK = 4
AREA_TO_VERTICES = 1.5


def smin(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum with blend radius ``k`` (metres); arrays broadcast."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - 0.25 * k * h * h


def primitive_distance(points: np.ndarray, prims: dict, i: int, *, with_radius: bool = False):
    """Approximate signed distance (metres) from ``points`` (..., 3) to primitive ``i``; optionally the local radius.

    prims : dict of arrays from ``Blueprint.arrays()`` (a, b (P, 3); ra, rb (P,); scale (P, 3))
    returns d (...,) [and the primitive's radius at the closest axis point, metres, (...,)]
    """
    s = prims["scale"][i]
    q = points / s
    a = prims["a"][i] / s
    ab = prims["b"][i] / s - a
    L2 = float(ab @ ab)
    if L2 > 1e-18:
        t = np.clip(((q - a) @ ab) / L2, 0.0, 1.0)
    else:
        t = np.zeros(q.shape[:-1])
    closest = a + t[..., None] * ab
    r = prims["ra"][i] + t * (prims["rb"][i] - prims["ra"][i])
    smallest = float(s.min())
    diff = q - closest
    d = (np.sqrt(np.einsum("...i,...i->...", diff, diff)) - r) * smallest
    if with_radius:
        return d, r * smallest
    return d


def lipschitz(prims: dict) -> np.ndarray:
    """Per-primitive Lipschitz bound of ``primitive_distance`` (P,)."""
    s = prims["scale"]
    length = np.linalg.norm((prims["b"] - prims["a"]) / s, axis=1)
    slope = np.abs(prims["rb"] - prims["ra"]) / np.maximum(length, 1e-12)
    return 1.0 + np.where(length > 1e-12, slope, 0.0)


def _bounds(prims: dict, pad: float) -> tuple[np.ndarray, np.ndarray]:
    reach = np.maximum(prims["ra"], prims["rb"])[:, None] * prims["scale"]
    lo = np.minimum(prims["a"], prims["b"]) - reach
    hi = np.maximum(prims["a"], prims["b"]) + reach
    return lo.min(axis=0) - pad, hi.max(axis=0) + pad


def sample_field(prims: dict, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Field on a regular grid, exact near the surface, ±clamp elsewhere.

    returns values (nx, ny, nz) float32 metres, origin (3,) metres (position of grid index 0, 0, 0)
    """
    h = float(spacing)
    P = len(prims["ra"])
    lip = lipschitz(prims)
    lip_max = float(lip.max())
    half_diag = np.sqrt(3.0) * 0.5 * (BLOCK - 1) * h
    clamp = 3.0 * float(prims["blend"].max()) + 4.0 * lip_max * half_diag + 4.0 * h
    lo, hi = _bounds(prims, pad=2.0 * h + float(prims["blend"].max()))
    nb = np.ceil((hi - lo) / (h * BLOCK)).astype(np.int64) + 1
    n = nb * BLOCK
    origin = lo
    # block centres
    bi = np.stack(np.meshgrid(*[np.arange(k) for k in nb], indexing="ij"), axis=-1).reshape(-1, 3)
    centres = origin + (bi * BLOCK + 0.5 * (BLOCK - 1)) * h
    Dc = np.empty((centres.shape[0], P))
    for i in range(P):
        Dc[:, i] = primitive_distance(centres, prims, i)
    fc = Dc[:, 0].copy()
    for i in range(1, P):
        fc = smin(fc, Dc[:, i], prims["blend"][i])
    active = np.abs(fc) < lip_max * half_diag + 2.0 * h
    act_idx = np.flatnonzero(active)
    relevant = (Dc[act_idx] - lip[None, :] * half_diag) < clamp  # (Na, P)
    # points of the active blocks: (Na, B³, 3)
    local = np.stack(np.meshgrid(*[np.arange(BLOCK)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    pts = origin + ((bi[act_idx] * BLOCK)[:, None, :] + local[None, :, :]) * h
    fa = np.full(pts.shape[:2], clamp)
    for i in range(P):
        rows = np.flatnonzero(relevant[:, i])
        if rows.size == 0:
            continue
        d = np.minimum(primitive_distance(pts[rows], prims, i), clamp)
        fa[rows] = smin(fa[rows], d, prims["blend"][i])
    # float32 grid (marching cubes input): halves the memory of the largest array; values near 0 keep ~1e-9 m
    blocks = np.empty((centres.shape[0], BLOCK**3), dtype=np.float32)
    blocks[:] = np.where(fc > 0, clamp, -clamp).astype(np.float32)[:, None]
    blocks[act_idx] = fa
    values = blocks.reshape(*nb, BLOCK, BLOCK, BLOCK).transpose(0, 3, 1, 4, 2, 5).reshape(*n)
    values[values == 0.0] = 1e-9  # no grid value exactly on the level set (degenerate triangles)
    log.debug("field: grid %s, %d of %d blocks near the surface", tuple(n), act_idx.size, centres.shape[0])
    return values, origin


def _largest_component(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    V = vertices.shape[0]
    rows = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    cols = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    graph = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(V, V))
    count, labels = connected_components(graph, directed=False)
    if count > 1:
        used = np.zeros(V, dtype=bool)
        used[faces.ravel()] = True
        sizes = np.bincount(labels[used], minlength=count)
        keep_label = int(np.argmax(sizes))
        keep_v = labels == keep_label
        log.debug("surface: %d components, keeping %d of %d vertices", count, int(sizes.max()), V)
        remap = -np.ones(V, dtype=np.int64)
        remap[keep_v] = np.arange(int(keep_v.sum()))
        faces = remap[faces[keep_v[faces[:, 0]]]]
        vertices = vertices[keep_v]
    return vertices, faces


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed enclosed volume (m³); positive for outward-oriented closed meshes."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


def mesh_at_spacing(prims: dict, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Marching-cubes mesh of the field at grid spacing ``spacing`` (metres).

    Keeps the largest component and orients faces outward.

    returns vertices (V, 3) float64 metres, faces (F, 3) int64
    """
    values, origin = sample_field(prims, spacing)
    verts, faces, _, _ = marching_cubes(values, 0.0, spacing=(spacing,) * 3)
    verts = verts.astype(np.float64) + origin
    faces = faces.astype(np.int64)
    verts, faces = _largest_component(verts, faces)
    if signed_volume(verts, faces) < 0:
        faces = faces[:, ::-1].copy()
    return verts, faces


def mesh_with_vertex_count(prims: dict, target: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Mesh with about ``target`` vertices (see module docstring).

    returns vertices (V, 3), faces (F, 3), grid spacing (metres)
    """
    lo, hi = _bounds(prims, pad=0.0)
    coarse = float(np.linalg.norm(hi - lo)) / 100.0
    v0, f0 = mesh_at_spacing(prims, coarse)
    spacing = np.sqrt(AREA_TO_VERTICES * surface_area(v0, f0) / target)
    verts, faces = mesh_at_spacing(prims, spacing)
    if abs(verts.shape[0] / target - 1.0) > 0.08:
        spacing *= np.sqrt(verts.shape[0] / target)
        verts, faces = mesh_at_spacing(prims, spacing)
    return verts, faces, float(spacing)
