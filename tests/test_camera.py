import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transfer4d.camera import backproject_image, backproject_pixels, project
from transfer4d.errors import ShapeError

K = np.array([[504.0, 0.0, 320.0], [0.0, 500.0, 288.0], [0.0, 0.0, 1.0]])


def test_centre_pixel_on_axis():
    depth = np.zeros((576, 640))
    depth[288, 320] = 2.0
    p = backproject_image(depth, K)
    assert np.allclose(p[288, 320], [0, 0, 2.0])
    assert np.allclose(p[0, 0], 0)


def test_axes_x_right_y_down():
    depth = np.full((576, 640), 1.0)
    p = backproject_image(depth, K)
    assert p[288, 639, 0] > 0 and p[575, 320, 1] > 0  # right is +x, down is +y
    assert np.isclose(p[288, 320 + 504, 0] if 320 + 504 < 640 else (p[288, 639, 0] * 504 / 319), 1.0)


@settings(max_examples=50, deadline=None)
@given(st.floats(0, 639), st.floats(0, 575), st.floats(0.2, 10.0))
def test_project_backproject_round_trip(col, row, z):
    p = backproject_pixels(np.array([row]), np.array([col]), np.array([z]), K)
    uv, depth = project(p, K)
    assert np.allclose(uv[0], [col, row], atol=1e-9) and np.isclose(depth[0], z)


def test_image_and_pixel_backprojection_agree():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 3, size=(20, 30))
    k = np.array([[40.0, 0.0, 15.0], [0.0, 41.0, 10.0], [0.0, 0.0, 1.0]])
    rows, cols = np.nonzero(depth > 0)
    assert np.allclose(
        backproject_image(depth, k)[rows, cols], backproject_pixels(rows, cols, depth[rows, cols], k)
    )


def test_shape_errors():
    with pytest.raises(ShapeError):
        backproject_image(np.zeros((2, 2, 2)), K)
    with pytest.raises(ShapeError):
        project(np.zeros((3,)), K)
    with pytest.raises(ShapeError):
        project(np.zeros((1, 3)), np.eye(4))
