"""A registered colour stream for synthetic captures: a procedural albedo fixed to the surface, rendered through
the ground truth's per-pixel face and barycentrics (so colour and depth come from the same rasterisation, as a
depth camera's colour registered to depth does).

The albedo is a sum of seeded sinusoids of the rest-pose position (wavelengths 6–20 cm, per channel): it moves
with the surface, so brightness constancy holds, and it has detail at every orientation for the image flow.
No lighting is modelled: real colour also carries shading, which this test data leaves out.
"""

from __future__ import annotations

import numpy as np

from transfer4d.records import GroundTruth

__all__ = ["color_frames", "vertex_colors"]


def vertex_colors(
    rest_vertices: np.ndarray, *, seed: int = 0, waves: int = 6, wavelengths_m: tuple[float, float] = (0.06, 0.20)
) -> np.ndarray:
    """(V, 3) uint8 albedo of each vertex from its rest-pose position (V, 3) metres: ``waves`` sinusoids per
    channel with wavelengths drawn from ``wavelengths_m``."""
    rng = np.random.default_rng(seed)
    p = np.asarray(rest_vertices, dtype=np.float64)
    p = p - p.mean(axis=0)
    color = np.zeros((p.shape[0], 3))
    for channel in range(3):
        directions = rng.normal(size=(waves, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        wavelengths = rng.uniform(*wavelengths_m, size=waves)
        phases = rng.uniform(0, 2 * np.pi, size=waves)
        color[:, channel] = np.sin(2 * np.pi * (p @ directions.T) / wavelengths + phases).sum(axis=1)
    color = 128 + 110 * color / max(np.abs(color).max(), 1e-9)
    return np.clip(np.rint(color), 0, 255).astype(np.uint8)


def color_frames(gt: GroundTruth, colors: np.ndarray, *, noise: float = 2.0, seed: int = 0) -> np.ndarray:
    """(T, H, W, 3) uint8 colour images: per-vertex ``colors`` (V, 3) interpolated with the GT pixel barycentrics
    (black where no object face), plus Gaussian sensor noise of ``noise`` grey levels (0 = none)."""
    if gt.pixel_face is None or gt.pixel_bary is None:
        raise ValueError("colour needs the ground truth's per-pixel faces and barycentrics")
    rng = np.random.default_rng(seed)
    faces = np.asarray(gt.faces, dtype=np.int64)
    palette = np.asarray(colors, dtype=np.float32)
    T, H, W = gt.pixel_face.shape
    out = np.zeros((T, H, W, 3), dtype=np.uint8)
    for t in range(T):  # one frame at a time: (H, W, 3, 3) float32 at most
        face = np.asarray(gt.pixel_face[t])
        on = face >= 0
        bary = np.asarray(gt.pixel_bary[t], dtype=np.float32)[on]
        rgb = np.einsum("nk,nkc->nc", bary, palette[faces[face[on]]])
        if noise > 0:
            rgb += rng.normal(0.0, noise, size=rgb.shape).astype(np.float32)
        out[t][on] = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    return out
