"""Depth images to colour pictures (for docs and quick looks; no plotting library needed)."""

from __future__ import annotations

import numpy as np

# Coefficients of Google's Turbo colormap polynomial approximation (Mikhailov 2019), channels r, g, b.
_TURBO = np.array(
    [
        [0.13572138, 4.61539260, -42.66032258, 132.13108234, -152.94239396, 59.28637943],
        [0.09140261, 2.19418839, 4.84296658, -14.18503333, 4.27729857, 2.82956604],
        [0.10667330, 12.64194608, -60.58204836, 110.36276771, -89.90310912, 27.34824973],
    ]
)


def turbo(values: np.ndarray) -> np.ndarray:
    """values (...) in [0, 1] → (..., 3) uint8 RGB."""
    x = np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0)
    powers = np.stack([x**k for k in range(6)], axis=-1)
    return (np.clip(powers @ _TURBO.T, 0.0, 1.0) * 255).astype(np.uint8)


def depth_to_rgb(
    depth_m: np.ndarray, *, near_m: float | None = None, far_m: float | None = None
) -> np.ndarray:
    """(H, W) depth in metres → (H, W, 3) uint8; near is red, far is blue, no reading is black."""
    depth = np.asarray(depth_m, dtype=np.float64)
    valid = depth > 0
    if not valid.any():
        return np.zeros((*depth.shape, 3), dtype=np.uint8)
    near = np.percentile(depth[valid], 1) if near_m is None else near_m
    far = np.percentile(depth[valid], 99) if far_m is None else far_m
    rgb = turbo(1.0 - (depth - near) / max(far - near, 1e-9))
    rgb[~valid] = 0
    return rgb
