"""Exact z-buffer rasteriser of triangle meshes for a pinhole depth camera.

Camera conventions are those of :mod:`transfer4d.camera`: OpenCV frame (x right, y down, z forward, metres),
``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, and the pixel at row ``r``, column ``c`` is sampled at its
centre ``u = (c, r)``, i.e. it sees the ray ``d = K⁻¹ [c, r, 1] = (x, y, 1)``.

Method (per triangle, compiled with numba):

1. project the three vertices to get a pixel bounding box (clamped to the image, widened by 1e-6 px so that
   rounding never drops a pixel the exact test below accepts);
2. for every pixel centre in the box, evaluate the three *edge functions*
   ``e_i = d · c_i`` with ``c_0 = v1 × v2``, ``c_1 = v2 × v0``, ``c_2 = v0 × v1``. ``e_i / (z_j z_k)`` is the
   usual screen-space edge function of the projected triangle (times a constant), so the sign test is the
   standard inside test, but evaluated on the same ray that :func:`transfer4d.camera.backproject_image` uses;
3. the pixel is covered when all ``e_i`` have the sign of ``det = v0 · (v1 × v2)`` (or are 0 — edges are
   inclusive so that a closed mesh has no cracks); both windings are accepted (no back-face culling);
4. the perspective-correct barycentrics are ``b_i = e_i / Σ e_j`` (this *is* 1/z interpolation of the screen
   barycentrics: ``b_i ∝ λ_i / z_i``) and the depth is the exact ray–plane intersection
   ``z = det / Σ e_j``, so that ``z · d = b0 v0 + b1 v1 + b2 v2`` (to rounding);
5. depth test ``z < zbuf``; faces are visited in index order, so among surfaces at exactly equal depth the
   lowest face index wins (deterministic). Barycentrics and depth are computed for the winning face only, in
   a final resolve pass.

Triangles with any vertex nearer than ``z_near_m`` (or behind the camera), with non-finite vertices, or whose
plane passes through the camera centre (seen edge-on) are skipped entirely — no near-plane clipping, which is
fine for objects in front of the camera as in all our uses.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
from numba import njit, prange

from transfer4d.errors import InputError, ShapeError

log = logging.getLogger(__name__)

__all__ = ["Raster", "face_normals_at_pixels", "rasterize", "rasterize_sequence"]


@dataclass(frozen=True)
class Raster:
    """One rendered frame.

    depth_m : (H, W) float64 — z-depth in metres of the nearest surface; 0.0 where no surface
    face_id : (H, W) int32 — index (into ``faces``) of the triangle seen at the pixel; -1 = background
    bary    : (H, W, 3) float64 — perspective-correct barycentrics (b0, b1, b2) of the 3-D hit point on that
              triangle: ``hit = b0 v0 + b1 v1 + b2 v2``; each ≥ 0, summing to 1; 0 on background
    """

    depth_m: np.ndarray
    face_id: np.ndarray
    bary: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool — pixels that see a surface."""
        return self.face_id >= 0


# --------------------------------------------------------------------------------------------- kernels

_BBOX_EPS_PX = 1e-6


@njit(cache=True, nogil=True)
def _zbuffer(V, F, fx, skew, cx, fy, cy, z_near, zbuf, fid):
    """Pass 1: fill ``zbuf`` (H, W) float64 (init +inf) and ``fid`` (H, W) int32 (init -1)."""
    H, W = zbuf.shape
    n_faces = F.shape[0]
    for f in range(n_faces):
        i0 = F[f, 0]
        i1 = F[f, 1]
        i2 = F[f, 2]
        ax = V[i0, 0]
        ay = V[i0, 1]
        az = V[i0, 2]
        bx = V[i1, 0]
        by = V[i1, 1]
        bz = V[i1, 2]
        qx = V[i2, 0]
        qy = V[i2, 1]
        qz = V[i2, 2]
        # NaN fails every comparison, so this also rejects non-finite depths
        if not (az >= z_near and bz >= z_near and qz >= z_near):
            continue
        if not (math.isfinite(az) and math.isfinite(bz) and math.isfinite(qz)):
            continue
        # c0 = v1 x v2, c1 = v2 x v0, c2 = v0 x v1
        c0x = by * qz - bz * qy
        c0y = bz * qx - bx * qz
        c0z = bx * qy - by * qx
        c1x = qy * az - qz * ay
        c1y = qz * ax - qx * az
        c1z = qx * ay - qy * ax
        c2x = ay * bz - az * by
        c2y = az * bx - ax * bz
        c2z = ax * by - ay * bx
        det = ax * c0x + ay * c0y + az * c0z
        if not (det != 0.0 and math.isfinite(det)):
            continue
        if det < 0.0:  # other winding: flip so that inside means e_i >= 0
            c0x, c0y, c0z = -c0x, -c0y, -c0z
            c1x, c1y, c1z = -c1x, -c1y, -c1z
            c2x, c2y, c2z = -c2x, -c2y, -c2z
            det = -det
        # pixel bounding box of the projection
        ua = fx * (ax / az) + skew * (ay / az) + cx
        ub = fx * (bx / bz) + skew * (by / bz) + cx
        uq = fx * (qx / qz) + skew * (qy / qz) + cx
        va = fy * (ay / az) + cy
        vb = fy * (by / bz) + cy
        vq = fy * (qy / qz) + cy
        umin = min(ua, ub, uq) - _BBOX_EPS_PX
        umax = max(ua, ub, uq) + _BBOX_EPS_PX
        vmin = min(va, vb, vq) - _BBOX_EPS_PX
        vmax = max(va, vb, vq) + _BBOX_EPS_PX
        if not (umax >= 0.0 and vmax >= 0.0 and umin <= W - 1.0 and vmin <= H - 1.0):
            continue
        c_lo = int(math.ceil(max(umin, 0.0)))
        c_hi = int(math.floor(min(umax, W - 1.0)))
        r_lo = int(math.ceil(max(vmin, 0.0)))
        r_hi = int(math.floor(min(vmax, H - 1.0)))
        for r in range(r_lo, r_hi + 1):
            ry = r - cy
            y = ry / fy
            sk = skew * ry / fy
            # row-constant parts of the edge functions
            k0 = y * c0y + c0z
            k1 = y * c1y + c1z
            k2 = y * c2y + c2z
            for c in range(c_lo, c_hi + 1):
                x = (c - cx - sk) / fx  # same expression as camera.backproject_image
                e0 = x * c0x + k0
                if e0 < 0.0:
                    continue
                e1 = x * c1x + k1
                if e1 < 0.0:
                    continue
                e2 = x * c2x + k2
                if e2 < 0.0:
                    continue
                den = e0 + e1 + e2
                if den <= 0.0:
                    continue
                z = det / den
                if z < zbuf[r, c]:
                    zbuf[r, c] = z
                    fid[r, c] = f


@njit(cache=True, nogil=True)
def _resolve(V, F, fx, skew, cx, fy, cy, fid, depth, bary):
    """Pass 2: depth and barycentrics of the winning face at every covered pixel (0 on background).

    ``depth`` / ``bary`` may be float64 or float32 (numba specialises); the arithmetic is float64 either way.
    """
    H, W = fid.shape
    for r in range(H):
        ry = r - cy
        y = ry / fy
        sk = skew * ry / fy
        for c in range(W):
            f = fid[r, c]
            if f < 0:
                depth[r, c] = 0.0
                bary[r, c, 0] = 0.0
                bary[r, c, 1] = 0.0
                bary[r, c, 2] = 0.0
                continue
            x = (c - cx - sk) / fx
            i0 = F[f, 0]
            i1 = F[f, 1]
            i2 = F[f, 2]
            ax = V[i0, 0]
            ay = V[i0, 1]
            az = V[i0, 2]
            bx = V[i1, 0]
            by = V[i1, 1]
            bz = V[i1, 2]
            qx = V[i2, 0]
            qy = V[i2, 1]
            qz = V[i2, 2]
            e0 = x * (by * qz - bz * qy) + y * (bz * qx - bx * qz) + (bx * qy - by * qx)
            e1 = x * (qy * az - qz * ay) + y * (qz * ax - qx * az) + (qx * ay - qy * ax)
            e2 = x * (ay * bz - az * by) + y * (az * bx - ax * bz) + (ax * by - ay * bx)
            den = e0 + e1 + e2
            b0 = e0 / den
            b1 = e1 / den
            b2 = e2 / den
            # inclusive edges: clamp the rounding-level negatives of pixels lying exactly on an edge
            b0 = max(b0, 0.0)
            b1 = max(b1, 0.0)
            b2 = max(b2, 0.0)
            s = b0 + b1 + b2
            b0 /= s
            b1 /= s
            b2 /= s
            # z of the hit point b0 v0 + b1 v1 + b2 v2 (= det / den up to rounding), in the affine form that
            # is exact for a fronto-parallel triangle (equal z: the differences vanish)
            depth[r, c] = az + b1 * (bz - az) + b2 * (qz - az)
            bary[r, c, 0] = b0
            bary[r, c, 1] = b1
            bary[r, c, 2] = b2


@njit(cache=True, nogil=True)
def _render_one(V, F, fx, skew, cx, fy, cy, z_near, fid, depth, bary):
    H, W = fid.shape
    zbuf = np.full((H, W), np.inf)
    fid[:, :] = -1
    _zbuffer(V, F, fx, skew, cx, fy, cy, z_near, zbuf, fid)
    _resolve(V, F, fx, skew, cx, fy, cy, fid, depth, bary)


@njit(cache=True, parallel=True)
def _render_many(V_T, F, fx, skew, cx, fy, cy, z_near, fid_T, depth_T, bary_T):
    for t in prange(V_T.shape[0]):
        _render_one(V_T[t], F, fx, skew, cx, fy, cy, z_near, fid_T[t], depth_T[t], bary_T[t])


# ------------------------------------------------------------------------------------------ public API


def _check_inputs(vertices, faces, K, height, width, z_near_m, *, sequence: bool):
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    want = "(T, V, 3)" if sequence else "(V, 3)"
    if vertices.ndim != (3 if sequence else 2) or vertices.shape[-1] != 3:
        raise ShapeError(f"vertices must be {want}, got {vertices.shape}")
    faces_in = np.asarray(faces)
    if faces_in.ndim != 2 or faces_in.shape[1] != 3:
        raise ShapeError(f"faces must be (F, 3), got {faces_in.shape}")
    if faces_in.size and not np.issubdtype(faces_in.dtype, np.integer):
        raise InputError(f"faces: indices must be integers, got dtype {faces_in.dtype}")
    faces = np.ascontiguousarray(faces_in, dtype=np.int64)
    n_vertices = vertices.shape[-2]
    if faces.size and (faces.min() < 0 or faces.max() >= n_vertices):
        raise InputError(
            f"faces: vertex indices must lie in [0, {n_vertices}), got [{faces.min()}, {faces.max()}]"
        )
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ShapeError(f"K must be (3, 3), got {K.shape}")
    if not (K[0, 0] > 0 and K[1, 1] > 0) or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise InputError(f"K: must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]], fx, fy > 0; got {K.tolist()}")
    if int(height) != height or int(width) != width or height < 1 or width < 1:
        raise InputError(f"image size must be positive integers, got height={height}, width={width}")
    if not z_near_m > 0:
        raise InputError(f"z_near_m must be > 0, got {z_near_m}")
    intr = (float(K[0, 0]), float(K[0, 1]), float(K[0, 2]), float(K[1, 1]), float(K[1, 2]))
    return vertices, faces, intr, int(height), int(width), float(z_near_m)


def rasterize(
    vertices: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    height: int,
    width: int,
    *,
    z_near_m: float = 1e-3,
) -> Raster:
    """Render depth, triangle id and barycentrics of a triangle mesh (exact z-buffer, pixel centres).

    Parameters
    ----------
    vertices : (V, 3) float — camera-frame positions in metres (x right, y down, z forward)
    faces    : (F, 3) int — vertex indices; either winding (no back-face culling)
    K        : (3, 3) float — intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]] (pixels)
    height, width : image size in pixels
    z_near_m : triangles with any vertex at z < z_near_m (metres) are skipped whole (no clipping)

    Returns
    -------
    Raster with depth_m (H, W) float64 metres (0 = background), face_id (H, W) int32 (-1 = background) and
    bary (H, W, 3) float64, such that ``camera.backproject_image(depth_m, K)[r, c]`` equals
    ``bary[r, c] @ vertices[faces[face_id[r, c]]]`` to rounding.
    """
    V, F, (fx, skew, cx, fy, cy), H, W, z_near = _check_inputs(
        vertices, faces, K, height, width, z_near_m, sequence=False
    )
    fid = np.empty((H, W), dtype=np.int32)
    depth = np.empty((H, W), dtype=np.float64)
    bary = np.empty((H, W, 3), dtype=np.float64)
    _render_one(V, F, fx, skew, cx, fy, cy, z_near, fid, depth, bary)
    return Raster(depth_m=depth, face_id=fid, bary=bary)


def rasterize_sequence(
    vertices_TV3: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    height: int,
    width: int,
    *,
    z_near_m: float = 1e-3,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render every frame of a vertex animation (frames in parallel over numba threads).

    Call it from one Python thread at a time (numba's default "workqueue" threading layer is not re-entrant).

    Parameters
    ----------
    vertices_TV3 : (T, V, 3) float — camera-frame positions per frame, metres
    faces        : (F, 3) int — shared connectivity
    K, height, width, z_near_m : as in :func:`rasterize`
    progress     : optional ``(done, total)`` callback, called after each chunk of frames

    Returns
    -------
    depth_m (T, H, W) float32 metres (0 = background), face_id (T, H, W) int32 (-1 = background),
    bary (T, H, W, 3) float32 — the per-frame :class:`Raster` fields, in storage precision.
    """
    V_T, F, (fx, skew, cx, fy, cy), H, W, z_near = _check_inputs(
        vertices_TV3, faces, K, height, width, z_near_m, sequence=True
    )
    T = V_T.shape[0]
    depth_out = np.empty((T, H, W), dtype=np.float32)
    fid_out = np.empty((T, H, W), dtype=np.int32)
    bary_out = np.empty((T, H, W, 3), dtype=np.float32)
    # the kernels compute in float64 and store float32; chunks of frames give regular progress calls
    chunk = max(1, 2 * numba.get_num_threads())
    for t0 in range(0, T, chunk):
        t1 = min(T, t0 + chunk)
        sl = slice(t0, t1)
        _render_many(V_T[sl], F, fx, skew, cx, fy, cy, z_near, fid_out[sl], depth_out[sl], bary_out[sl])
        if progress is not None:
            progress(t1, T)
    return depth_out, fid_out, bary_out


def face_normals_at_pixels(
    vertices: np.ndarray, faces: np.ndarray, raster: Raster, *, toward_camera: bool = False
) -> np.ndarray:
    """Unit normal of the triangle seen at each pixel.

    Parameters
    ----------
    vertices : (V, 3) float — the vertices that were rasterised (camera frame, metres)
    faces    : (F, 3) int — the faces that were rasterised
    raster   : the :class:`Raster` of that mesh
    toward_camera : if True, flip each normal to point at the camera (``n · hit < 0``); otherwise the
        normal follows the winding, ``n ∝ (v1 - v0) × (v2 - v0)``

    Returns
    -------
    (H, W, 3) float64 unit normals in the camera frame; 0 on background (and for degenerate faces)
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise ShapeError(f"vertices must be (V, 3), got {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3:
        raise ShapeError(f"faces must be (F, 3), got {F.shape}")
    fid = raster.face_id
    if fid.size and fid.max() >= F.shape[0]:
        raise ShapeError(f"raster.face_id refers to face {fid.max()} but faces has {F.shape[0]} rows")
    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, length, out=np.zeros_like(n), where=length > 0)
    mask = fid >= 0
    out = np.zeros(fid.shape + (3,), dtype=np.float64)
    seen = n[fid[mask]]
    if toward_camera:
        hit = np.einsum("ni,nij->nj", raster.bary[mask], tri[fid[mask]])
        flip = np.einsum("ni,ni->n", seen, hit) > 0
        seen[flip] *= -1.0
    out[mask] = seen
    return out
