"""Tests of the depth-sensor noise model."""

from __future__ import annotations

import numpy as np
import pytest

from transfer4d.camera import backproject_image
from transfer4d.errors import InputError, ShapeError
from transfer4d.render import face_normals_at_pixels, rasterize
from transfer4d.synth.sensor_noise import NOISE_MODELS, SensorNoise, apply_sensor_noise, axial_sigma_m

H, W = 96, 112
K = np.array([[90.0, 0.0, 55.5], [0.0, 90.0, 47.5], [0.0, 0.0, 1.0]])


def plane(z: float, half: float, slope: float = 0.0):
    """Quad on the plane z' = z + slope * x, |x|, |y| <= half; returns vertices, faces, raster, normals."""
    corners = [[x, y, z + slope * x] for x, y in [(-half, -half), (half, -half), (half, half), (-half, half)]]
    V = np.array(corners, dtype=np.float64)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    r = rasterize(V, F, K, H, W)
    return V, F, r, face_normals_at_pixels(V, F, r)


def test_none_leaves_depth_unchanged():
    _, _, r, n = plane(2.5, 0.8, slope=0.3)
    assert NOISE_MODELS["none"] is None
    out = apply_sensor_noise(r, n, K, rng=np.random.default_rng(0), noise=NOISE_MODELS["none"])
    np.testing.assert_array_equal(out, r.depth_m)
    assert out is not r.depth_m


def test_kinect_noise_std_matches_model_at_known_depth():
    z = 2.5
    _, _, r, n = plane(z, 5.0)  # fills the image
    noise = NOISE_MODELS["kinect"]
    out = apply_sensor_noise(r, n, K, rng=np.random.default_rng(1), noise=noise)
    valid = out > 0
    assert valid.mean() > 0.95  # only the (rare) random dropout could remove pixels here: none by default
    residual = out[valid] - z
    rays = backproject_image(np.ones((H, W)), K)
    theta = np.arccos(1.0 / np.linalg.norm(rays, axis=-1))[valid]
    sigma = axial_sigma_m(np.full(theta.shape, z), theta, noise)
    expected = np.sqrt(np.mean(sigma**2) + noise.quantisation_m**2 / 12)
    assert 0.0015 < expected < 0.005  # "a few mm" at 2.5 m
    assert abs(residual.std() / expected - 1) < 0.05
    assert abs(residual.mean()) < 0.1 * expected


def test_axial_sigma_is_a_few_mm_over_the_working_range():
    noise = SensorNoise()
    s = axial_sigma_m(np.array([1.5, 2.5, 4.0]), np.zeros(3), noise)
    assert np.all(np.diff(s) > 0)
    assert 0.0015 < s[0] < 0.0025 and s[2] < 0.006
    assert axial_sigma_m(2.5, np.deg2rad(70.0), noise) > axial_sigma_m(2.5, np.deg2rad(20.0), noise)


def test_output_is_quantised_to_millimetres():
    _, _, r, n = plane(2.0, 0.9, slope=0.5)
    out = apply_sensor_noise(r, n, K, rng=np.random.default_rng(2))
    mm = out * 1000.0
    np.testing.assert_allclose(mm, np.rint(mm), atol=1e-9)
    assert len(np.unique(out[out > 0])) > 20  # really noisy, not constant


def test_grazing_pixels_are_invalid():
    slope = 4.0  # plane z = 2 + 4x: normal ∝ (-4, 0, 1), ~76° from the optical axis
    _, _, r, n = plane(2.0, 0.35, slope=slope)
    noise = SensorNoise(edge_dropout_prob=0.0)
    out = apply_sensor_noise(r, n, K, rng=np.random.default_rng(3), noise=noise)
    rays = backproject_image(np.ones((H, W)), K)
    normal = np.array([-slope, 0.0, 1.0]) / np.hypot(slope, 1.0)
    theta = np.degrees(np.arccos(np.abs(rays @ normal) / np.linalg.norm(rays, axis=-1)))
    covered = r.face_id >= 0
    grazing = covered & (theta > 80.5)
    facing = covered & (theta < 79.5)
    assert grazing.sum() > 30 and facing.sum() > 30
    assert np.all(out[grazing] == 0)
    assert np.all(out[facing] > 0)
    assert np.all(out[~covered] == 0)


def test_deterministic_for_a_fixed_seed():
    _, _, r, n = plane(3.0, 1.0, slope=0.4)
    a = apply_sensor_noise(r, n, K, rng=np.random.default_rng(7))
    b = apply_sensor_noise(r, n, K, rng=np.random.default_rng(7))
    c = apply_sensor_noise(r, n, K, rng=np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_edge_dropout_hits_silhouette_only():
    _, _, r, n = plane(2.0, 0.6)
    covered = r.face_id >= 0
    interior = covered.copy()
    interior[1:] &= covered[:-1]
    interior[:-1] &= covered[1:]
    interior[:, 1:] &= covered[:, :-1]
    interior[:, :-1] &= covered[:, 1:]
    boundary = covered & ~interior
    assert boundary.sum() > 50

    def noisy(p):
        noise = SensorNoise(edge_dropout_prob=p)
        return apply_sensor_noise(r, n, K, rng=np.random.default_rng(4), noise=noise)

    all_drop = noisy(1.0)
    assert np.all(all_drop[boundary] == 0) and np.all(all_drop[interior] > 0)
    none_drop = noisy(0.0)
    assert np.all(none_drop[covered] > 0)
    some = noisy(0.3)
    dropped = np.mean(some[boundary] == 0)
    assert 0.15 < dropped < 0.45 and np.all(some[interior] > 0)


def test_depth_discontinuity_counts_as_edge():
    near = [[-0.3, -0.3, 1.5], [0.3, -0.3, 1.5], [0.3, 0.3, 1.5], [-0.3, 0.3, 1.5]]
    far = [[-5.0, -5.0, 3.0], [5.0, -5.0, 3.0], [5.0, 5.0, 3.0], [-5.0, 5.0, 3.0]]
    V = np.array(near + far, dtype=np.float64)
    F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    r = rasterize(V, F, K, H, W)
    n = face_normals_at_pixels(V, F, r)
    out = apply_sensor_noise(r, n, K, rng=np.random.default_rng(5), noise=SensorNoise(edge_dropout_prob=1.0))
    is_near = r.face_id <= 1
    jump = np.zeros_like(is_near)
    jump[:, 1:] |= is_near[:, 1:] != is_near[:, :-1]
    jump[:, :-1] |= is_near[:, 1:] != is_near[:, :-1]
    assert jump.sum() > 40 and np.all(out[jump] == 0)
    assert np.mean(out > 0) > 0.9


def test_out_of_range_reads_zero():
    _, _, r, n = plane(6.0, 20.0)
    out = apply_sensor_noise(r, n, K, rng=np.random.default_rng(6))
    assert np.all(r.depth_m > 0) and np.all(out == 0)
    out2 = apply_sensor_noise(r, n, K, rng=np.random.default_rng(6), noise=SensorNoise(max_range_m=8.0))
    assert np.all(out2 > 0)


def test_bad_parameters_and_shapes_raise():
    with pytest.raises(InputError):
        SensorNoise(axial_sigma_base_m=-0.001)
    with pytest.raises(InputError):
        SensorNoise(edge_dropout_prob=1.5)
    with pytest.raises(InputError):
        SensorNoise(grazing_angle_deg=95.0)
    with pytest.raises(InputError):
        SensorNoise(min_range_m=3.0, max_range_m=2.0)
    _, _, r, n = plane(2.0, 0.5)
    with pytest.raises(ShapeError):
        apply_sensor_noise(r, n[:, :, :2], K, rng=np.random.default_rng(0))
