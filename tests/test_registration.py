"""Colour registered to depth, against the lens model and scene written out independently in tests/recorders.py."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from recorders import distort, k4a_rig, realsense_rig, render_color, render_depth_mm, truth_color_pixels
from transfer4d.errors import InputError
from transfer4d.io.registration import ColorRegistration, Lens, pixel_rays, project, rigid, undistort


def _lenses(rig):
    depth = Lens(rig.depth_K, rig.depth_hw, "brown_conrady", rig.depth_coeffs)
    color = Lens(rig.color_K, rig.color_hw, "brown_conrady", rig.color_coeffs)
    return depth, color, rigid(rig.rotation, rig.translation)


@settings(max_examples=40, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-0.5, 0.5), st.floats(0.3, 5.0))
def test_project_matches_the_formula_and_undistort_inverts_it(x, y, z):
    rig = k4a_rig()
    lens = Lens(rig.color_K, rig.color_hw, "brown_conrady", rig.color_coeffs)
    pixel = project(np.array([[x * z, y * z, z]]), lens)
    expected = distort(np.array([[x, y]]), rig.color_coeffs) * np.diag(rig.color_K)[:2] + rig.color_K[:2, 2]
    np.testing.assert_allclose(pixel, expected, atol=1e-6)
    np.testing.assert_allclose(undistort(pixel, lens), [[x, y]], atol=1e-6)


def test_the_distortion_formula_is_opencvs():
    import cv2

    from transfer4d.io.registration import _apply_formula

    coeffs = k4a_rig().color_coeffs
    normalized = np.random.default_rng(0).uniform(-0.6, 0.6, (500, 2))
    expected, _ = cv2.projectPoints(np.c_[normalized, np.ones(500)], np.zeros(3), np.zeros(3), np.eye(3), coeffs)
    np.testing.assert_allclose(_apply_formula(normalized, coeffs), expected.reshape(-1, 2), atol=1e-9)
    np.testing.assert_allclose(
        _apply_formula(normalized, coeffs[:5]), _apply_formula(normalized, np.r_[coeffs[:5], 0, 0, 0])
    )


def test_lens_without_distortion_is_a_pinhole_and_zero_coefficients_mean_none():
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    lens = Lens(K, (80, 100), "brown_conrady", np.zeros(5))
    assert lens.model == "none"
    rays = pixel_rays(lens)
    np.testing.assert_allclose(rays[40, 50], [0.0, 0.0])
    np.testing.assert_allclose(rays[0, 0], [-0.5, -0.4])
    with pytest.raises(ValueError, match="coefficients"):
        Lens(K, (80, 100), "brown_conrady", np.ones(3))


@pytest.mark.parametrize("make_rig", [k4a_rig, realsense_rig])
def test_registered_coordinates_and_visibility_match_the_truth(make_rig):
    rig = make_rig()
    depth_lens, color_lens, extrinsics = _lenses(rig)
    registration = ColorRegistration(depth_lens, color_lens, extrinsics)
    depth_mm = render_depth_mm(rig, 2)
    coords, seen = registration.coordinates(depth_mm / 1000.0)
    truth, _, truly_seen = truth_color_pixels(rig, depth_mm, 2)
    both = seen & truly_seen
    error_px = np.linalg.norm(coords[both] - truth[both], axis=1)
    assert error_px.max() < 0.02, error_px.max()  # the acceptance bar is 1 px
    # occlusion: the cell z-buffer differs from the exact test only along the ball's silhouette
    assert (seen != truly_seen).mean() < 0.01
    hidden = (depth_mm > 0) & ~truly_seen
    assert hidden.sum() > 100 and not seen[hidden & ~_near_edge(truly_seen)].any()


def _near_edge(mask, radius=3):
    from scipy.ndimage import binary_dilation

    return binary_dilation(mask, iterations=radius) & binary_dilation(~mask, iterations=radius)


def test_registered_colour_is_the_colour_of_each_depth_pixel():
    rig = k4a_rig()
    registration = ColorRegistration(*_lenses(rig))
    depth_mm = render_depth_mm(rig, 1)
    registered = registration(depth_mm / 1000.0, render_color(rig, 1))
    _, truth, seen = truth_color_pixels(rig, depth_mm, 1)
    inner = seen & ~_near_edge(seen)
    error = np.abs(registered.astype(float) - truth)[inner]
    assert np.median(error) < 1.0 and np.percentile(error, 99) < 4.0
    assert not registered[(depth_mm > 0) & ~seen & ~_near_edge(seen)].any()  # hidden pixels are black
    assert not registered[depth_mm == 0].any()


def test_registration_rejects_wrong_sizes_and_bad_extrinsics():
    rig = realsense_rig()
    depth_lens, color_lens, extrinsics = _lenses(rig)
    registration = ColorRegistration(depth_lens, color_lens, extrinsics)
    with pytest.raises(InputError, match="colour frame is"):
        registration(np.ones(rig.depth_hw), np.zeros((10, 10, 3), np.uint8))
    bad = extrinsics.copy()
    bad[0, 3] = np.nan
    with pytest.raises(InputError, match="extrinsics"):
        ColorRegistration(depth_lens, color_lens, bad)
    empty = registration(np.zeros(rig.depth_hw), np.zeros((*rig.color_hw, 3), np.uint8))
    assert empty.shape == (*rig.depth_hw, 3) and not empty.any()
