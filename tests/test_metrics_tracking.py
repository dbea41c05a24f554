"""Tracking metrics on hand-made cases: IoU, DIC (1/m²), GT correspondence and tracking error, rendering."""

import numpy as np
import pytest

from transfer4d.errors import ShapeError
from transfer4d.metrics.tracking import (
    depth_inverse_cost,
    render_sequence_masks,
    silhouette_iou,
    silhouette_metrics,
    tracking_error,
    true_trajectory,
)


def test_iou_hand_case():
    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[0:2, 0:2] = True  # 4 px
    b[1:3, 1:3] = True  # 4 px, overlap 1
    assert silhouette_iou(a, b) == pytest.approx(1 / 7)
    assert silhouette_iou(a, a) == 1.0
    assert silhouette_iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool)) == 1.0
    with pytest.raises(ShapeError):
        silhouette_iou(a, b[:3])


def test_dic_hand_case_units_inverse_metres_squared():
    rendered = np.array([[2.0, 0.0], [1.0, 0.0]])
    observed = np.array([[1.0, 4.0], [1.0, 0.0]])
    # union = 3 pixels: (1/2 − 1)² = 0.25, (0 − 1/4)² = 0.0625, (1 − 1)² = 0
    assert depth_inverse_cost(rendered, observed) == pytest.approx((0.25 + 0.0625) / 3)
    assert depth_inverse_cost(np.zeros((2, 2)), np.zeros((2, 2))) == 0.0
    # masks restrict the silhouettes
    m = np.array([[True, False], [False, False]])
    assert depth_inverse_cost(rendered, observed, m, m) == pytest.approx(0.25)
    with pytest.raises(ShapeError):
        depth_inverse_cost(rendered, observed[:1])


def test_true_trajectory_and_error():
    faces = np.array([[0, 1, 2]])
    V = np.array([[[0, 0, 1.0], [1, 0, 1.0], [0, 1, 1.0]], [[0, 0, 2.0], [1, 0, 2.0], [0, 1, 2.0]]])
    pixel_face = np.array([[0, -1]])
    pixel_bary = np.array([[[0.2, 0.3, 0.5], [0, 0, 0]]], dtype=np.float32)
    traj, ok = true_trajectory(np.array([[0, 0], [0, 1]]), pixel_face, pixel_bary, faces, V)
    assert ok.tolist() == [True, False]
    np.testing.assert_allclose(traj[:, 0], [[0.3, 0.5, 1.0], [0.3, 0.5, 2.0]], atol=1e-7)
    assert np.isnan(traj[:, 1]).all()
    tracked = traj.copy()
    tracked[1, 0, 2] += 0.1  # 10 cm off at frame 1
    err = tracking_error(tracked, traj, bbox_diag_m=2.0)
    assert err["track_err_mean_m"] == pytest.approx(0.05)
    assert err["track_err_median_m"] == pytest.approx(0.05)
    assert err["track_err_rel"] == pytest.approx(0.025)
    assert err["per_frame"] == pytest.approx([0.0, 0.1])


def test_true_trajectory_has_no_truth_for_vertices_without_a_pixel():
    """Vertex pixel −1 (a vertex not from the source frame) must not wrap to the last row / column."""
    faces = np.array([[0, 1, 2]])
    V = np.array([[[0, 0, 1.0], [1, 0, 1.0], [0, 1, 1.0]]])
    pixel_face = np.array([[-1, 0], [0, 0]])  # the last row and column (where −1 wraps to) all show the face
    pixel_bary = np.full((2, 2, 3), 1.0 / 3.0, dtype=np.float32)
    pix = np.array([[1, 1], [-1, -1], [-1, 0], [0, -1], [0, 0]])
    traj, ok = true_trajectory(pix, pixel_face, pixel_bary, faces, V)
    assert traj.shape == (1, 5, 3)
    assert ok.tolist() == [True, False, False, False, False]
    np.testing.assert_allclose(traj[0, 0], [1 / 3, 1 / 3, 1.0], atol=1e-7)
    assert np.isnan(traj[:, 1:]).all()
    err = tracking_error(traj + [0.0, 0.0, 0.1], traj, bbox_diag_m=1.0)  # only the vertex with truth counts
    assert err["track_err_mean_m"] == pytest.approx(0.1)


def test_render_masks_of_a_square():
    K = np.array([[10.0, 0, 4.5], [0, 10.0, 4.5], [0, 0, 1]])
    V = np.array([[-0.2, -0.2, 1.0], [0.2, -0.2, 1.0], [0.2, 0.2, 1.0], [-0.2, 0.2, 1.0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    depth, mask = render_sequence_masks(V[None], F, K, 10, 10)
    assert mask.shape == (1, 10, 10) and mask[0, 3:7, 3:7].all() and not mask[0, 0].any()
    assert np.allclose(depth[0][mask[0]], 1.0)
    iou, dic = silhouette_metrics(depth, mask, depth.astype(np.float64), mask)
    assert iou.tolist() == [1.0] and dic.tolist() == [0.0]
    # splatting covers boundary vertices that sit on pixel centres
    Vc = np.array([[-0.25, -0.25, 1.0], [0.25, -0.25, 1.0], [0.25, 0.25, 1.0], [-0.25, 0.25, 1.0]])
    _, m_splat = render_sequence_masks(Vc[None], F, K, 10, 10)
    _, m_plain = render_sequence_masks(Vc[None], F, K, 10, 10, splat_vertices=False)
    assert m_splat[0].sum() >= m_plain[0].sum() and m_splat[0, 2, 2] and m_splat[0, 7, 7]
