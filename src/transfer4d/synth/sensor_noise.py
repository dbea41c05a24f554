"""Depth-sensor noise model for synthetic captures (Azure Kinect / Kinect v2 time-of-flight style).

Applied to an exact :class:`~transfer4d.render.rasterize.Raster`, in this order:

1. **Invalid readings** (read 0): pixels with no surface; pixels outside the operating range
   ``[min_range_m, max_range_m]``; pixels whose surface normal is more than ``grazing_angle_deg`` away from
   the viewing ray (ToF sensors return no or unreliable readings at grazing incidence).
2. **Axial noise**: zero-mean Gaussian along z with standard deviation following the model form of
   Nguyen, Izadi & Lovell, "Modeling Kinect Sensor Noise for Improved 3D Reconstruction and Tracking",
   3DIMPVT 2012 (eq. for the axial noise):

       sigma_z(z, theta) = a + b (z - z0)^2 + c / sqrt(z) * theta^2 / (pi/2 - theta)^2       [m]

   with z in metres and theta (radians) the angle between the surface normal and the viewing ray.
   Nguyen et al. fit a = 1.2 mm, b = 1.9 mm/m², z0 = 0.4 m, c = 0.1 mm·m^½ for the structured-light Kinect v1,
   whose error grows quadratically with depth. Time-of-flight sensors (Kinect v2, Azure Kinect) grow far more
   slowly — about 1–2 mm at 1 m to a few mm at 4 m (Azure Kinect hardware spec: random error σ ≤ 17 mm,
   typically much less) — so the defaults keep Nguyen's form and angle term but use a smaller quadratic
   coefficient: σ ≈ 1.8 mm at 1.5 m, 2.6 mm at 2.5 m, 4.7 mm at 4 m for a fronto-parallel surface.
3. **Silhouette-edge dropout**: pixels on the boundary of the rendered surface (a 4-neighbour is background
   or differs in depth by more than ``edge_jump_m``) are dropped with probability ``edge_dropout_prob``
   (ToF "flying pixel" filtering removes many such mixed pixels).
4. **Random dropout** of any valid pixel with probability ``random_dropout_prob`` (off by default).
5. **Quantisation** to multiples of ``quantisation_m`` (the sensor and our capture files store uint16 mm).

Not modelled: lateral (in-image) noise, spatially correlated noise, multipath, intensity-dependent noise.
Noise is i.i.d. per pixel; all randomness comes from the ``rng`` argument, so a fixed seed is reproducible.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, fields

import numpy as np

from transfer4d.camera import backproject_pixels
from transfer4d.errors import InputError, ShapeError
from transfer4d.render.rasterize import Raster

log = logging.getLogger(__name__)

__all__ = ["NOISE_MODELS", "SensorNoise", "apply_sensor_noise", "axial_sigma_m"]


@dataclass(frozen=True)
class SensorNoise:
    """Parameters of the depth-sensor noise model (see the module docstring for the model).

    axial_sigma_base_m   : a — constant part of the axial (z) standard deviation, metres
    axial_sigma_quad_m   : b — coefficient of (z - z0)², metres per square metre
    axial_ref_depth_m    : z0 — depth where the quadratic term vanishes, metres
    axial_angle_coeff_m  : c — coefficient of the incidence-angle term θ²/(π/2 − θ)² / √z, metres·√metre
    grazing_angle_deg    : pixels whose normal is more than this from the viewing ray read 0, degrees
    min_range_m          : nearer surfaces read 0, metres (Azure Kinect NFOV: ~0.5 m; 0.25 m with WFOV)
    max_range_m          : farther surfaces read 0, metres (Azure Kinect NFOV 2×2 binned: 5.46 m)
    edge_dropout_prob    : probability that a silhouette / depth-discontinuity pixel reads 0, in [0, 1]
    edge_jump_m          : depth difference to a 4-neighbour that counts as a discontinuity, metres
    random_dropout_prob  : probability that any valid pixel reads 0, in [0, 1]
    quantisation_m       : output depth is rounded to multiples of this, metres (0 = no rounding)
    """

    axial_sigma_base_m: float = 0.0015
    axial_sigma_quad_m: float = 0.00025
    axial_ref_depth_m: float = 0.4
    axial_angle_coeff_m: float = 0.0001
    grazing_angle_deg: float = 80.0
    min_range_m: float = 0.25
    max_range_m: float = 5.46
    edge_dropout_prob: float = 0.3
    edge_jump_m: float = 0.05
    random_dropout_prob: float = 0.0
    quantisation_m: float = 0.001

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise InputError(f"sensor noise: {f.name} must be a finite number >= 0, got {value!r}")
        for name in ("edge_dropout_prob", "random_dropout_prob"):
            if getattr(self, name) > 1:
                raise InputError(f"sensor noise: {name} must be in [0, 1], got {getattr(self, name)}")
        if not 0 < self.grazing_angle_deg < 90:
            raise InputError(
                f"sensor noise: grazing_angle_deg must be in (0, 90), got {self.grazing_angle_deg}"
            )
        if self.max_range_m <= self.min_range_m:
            raise InputError(
                f"sensor noise: max_range_m ({self.max_range_m}) must exceed min_range_m ({self.min_range_m})"
            )


NOISE_MODELS: dict[str, SensorNoise | None] = {"kinect": SensorNoise(), "none": None}


def axial_sigma_m(depth_m: np.ndarray, incidence_rad: np.ndarray, noise: SensorNoise) -> np.ndarray:
    """Axial noise standard deviation of the model, metres.

    depth_m       : (...) z-depth, metres (> 0)
    incidence_rad : (...) angle between surface normal and viewing ray, radians, in [0, π/2)
    returns       : (...) sigma_z in metres
    """
    z = np.asarray(depth_m, dtype=np.float64)
    theta = np.asarray(incidence_rad, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        angle = theta**2 / (np.pi / 2 - theta) ** 2 / np.sqrt(z)
    return (
        noise.axial_sigma_base_m
        + noise.axial_sigma_quad_m * (z - noise.axial_ref_depth_m) ** 2
        + noise.axial_angle_coeff_m * angle
    )


def _boundary(covered: np.ndarray, depth: np.ndarray, jump_m: float) -> np.ndarray:
    """(H, W) bool — covered pixels with a 4-neighbour that is uncovered or jumps by more than ``jump_m``."""
    edge = np.zeros_like(covered)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis] = slice(None, -1)
        b[axis] = slice(1, None)
        a_, b_ = tuple(a), tuple(b)
        differs = (covered[a_] != covered[b_]) | (
            covered[a_] & covered[b_] & (np.abs(depth[a_] - depth[b_]) > jump_m)
        )
        edge[a_] |= differs
        edge[b_] |= differs
    return edge & covered


def apply_sensor_noise(
    raster: Raster,
    normals_hw3: np.ndarray,
    K: np.ndarray,
    *,
    rng: np.random.Generator,
    noise: SensorNoise | None = SensorNoise(),
) -> np.ndarray:
    """Turn an exact rendered depth image into a sensor-like one.

    Parameters
    ----------
    raster      : exact render (its depth_m (H, W) metres, 0 = background, and face_id are used)
    normals_hw3 : (H, W, 3) surface normals in the camera frame (either orientation; unit or not),
                  e.g. :func:`transfer4d.render.rasterize.face_normals_at_pixels`; 0 vectors read as invalid
    K           : (3, 3) intrinsics (to get each pixel's viewing ray)
    rng         : random generator; three (H, W) arrays are drawn per call, whatever the parameters
    noise       : model parameters, or None for no noise at all (the exact depth is returned, a copy)

    Returns
    -------
    (H, W) float64 noisy depth in metres, multiples of ``noise.quantisation_m``; 0 = no reading
    """
    depth = np.asarray(raster.depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise ShapeError(f"raster.depth_m must be (H, W), got {depth.shape}")
    normals = np.asarray(normals_hw3, dtype=np.float64)
    if normals.shape != depth.shape + (3,):
        raise ShapeError(f"normals_hw3 must be {depth.shape + (3,)} to match the depth, got {normals.shape}")
    if noise is None:
        return depth.copy()
    H, W = depth.shape
    covered = depth > 0
    # draw first, for the whole image, so the random stream does not depend on the scene or the parameters
    gauss = rng.standard_normal((H, W))
    u_edge = rng.random((H, W))
    u_drop = rng.random((H, W))

    rows, cols = np.nonzero(covered)
    z = depth[rows, cols]
    rays = backproject_pixels(rows, cols, np.ones(len(rows)), K)  # (n, 3) viewing rays (x, y, 1)
    nrm = normals[rows, cols]
    n_len = np.linalg.norm(nrm, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cos_theta = np.abs(np.einsum("ni,ni->n", nrm, rays)) / (n_len * np.linalg.norm(rays, axis=1))
    cos_theta = np.where(n_len > 0, np.clip(cos_theta, 0.0, 1.0), 0.0)
    theta = np.arccos(cos_theta)

    ok = theta <= np.deg2rad(noise.grazing_angle_deg)
    ok &= (z >= noise.min_range_m) & (z <= noise.max_range_m)
    on_edge = _boundary(covered, depth, noise.edge_jump_m)[rows, cols]
    ok &= ~(on_edge & (u_edge[rows, cols] < noise.edge_dropout_prob))
    ok &= u_drop[rows, cols] >= noise.random_dropout_prob

    noisy = z + axial_sigma_m(z, np.where(ok, theta, 0.0), noise) * gauss[rows, cols]
    if noise.quantisation_m > 0:
        noisy = np.rint(noisy / noise.quantisation_m) * noise.quantisation_m
    ok &= noisy > 0
    out = np.zeros((H, W), dtype=np.float64)
    out[rows[ok], cols[ok]] = noisy[ok]
    log.debug("sensor noise: %d of %d surface pixels kept", int(ok.sum()), len(ok))
    return out
