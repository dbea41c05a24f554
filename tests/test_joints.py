"""Joint placement (one sparse least squares over all nodes) moves nodes of a partial scan to the axis."""

from __future__ import annotations

import numpy as np
import pytest

from transfer4d.errors import ShapeError
from transfer4d.skeleton.fixtures import tube
from transfer4d.skeleton.joints import place_joints


def _ring_nodes(V: np.ndarray, num_nodes: int, length: float):
    node = np.minimum((V[:, 0] / length * num_nodes).astype(np.int64), num_nodes - 1)
    centroids = np.stack([V[node == i].mean(axis=0) for i in range(num_nodes)])
    edges = np.stack([np.arange(num_nodes - 1), np.arange(1, num_nodes)], axis=1)
    return node, centroids, edges


def test_half_cylinder_scan_node_moves_to_axis():
    r = 0.1
    V, F, N = tube(length_m=1.0, radius_m=r, rings=60, segments=25, half=True)
    node, centroids, edges = _ring_nodes(V, 10, 1.0)
    # The visible half's centroid sits 2r/π ≈ 0.64 r in front of the axis (towards the camera, −z).
    axis_dist0 = np.linalg.norm(centroids[:, 1:], axis=1)
    assert np.all(axis_dist0 > 0.55 * r)
    J = place_joints(centroids, edges, node, V, N)
    axis_dist = np.linalg.norm(J[:, 1:], axis=1)
    # Closed form for a uniformly sampled half ring: |j| = (λ_e / (λ_c/2 + λ_e)) · 2r/π = 0.21 r.
    assert np.all(axis_dist[2:-2] < 0.3 * r)
    assert np.allclose(axis_dist[4:6], 0.2 / 0.6 * 2 * r / np.pi, atol=0.03 * r)
    # Along the axis, interior nodes stay where they were (smoothness does not move a straight chain).
    assert np.allclose(J[2:-2, 0], centroids[2:-2, 0], atol=0.02)


def test_full_cylinder_stays_on_axis_and_orientation_of_normals_is_irrelevant():
    V, F, N = tube(length_m=1.0, radius_m=0.1, rings=40, segments=24)
    node, centroids, edges = _ring_nodes(V, 8, 1.0)
    J1 = place_joints(centroids, edges, node, V, N)
    J2 = place_joints(centroids, edges, node, V, -N)
    assert np.allclose(J1, J2)
    assert np.abs(J1[:, 1:]).max() < 1e-6


def test_single_node_closed_form():
    # Normals along ±z: the cross-product term measures only the x, y distance to the line along z through
    # each
    # vertex; the Euclidean term pulls in x, y and z. The minimiser: x = 0.3, y = 0, z = mean vertex z = 1/3.
    V = np.array([[0.3, 0.0, 1.0], [0.3, 0.0, -1.0], [0.3, 0.0, 1.0]])
    N = np.array([[0.0, 0, 1], [0.0, 0, -1], [0.0, 0, 1]])
    J = place_joints(np.zeros((1, 3)), np.zeros((0, 2), dtype=np.int64), np.zeros(3, dtype=np.int64), V, N)
    assert np.allclose(J[0], [0.3, 0.0, 1.0 / 3.0], atol=1e-6)


def test_node_without_vertices_is_interpolated():
    V = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    N = np.array([[0.0, 0, 1], [0.0, 0, 1]])
    edges = np.array([[0, 1], [1, 2]])
    J = place_joints(np.array([[0.0, 0, 0], [5.0, 5, 5], [2.0, 0, 0]]), edges, np.array([0, 2]), V, N)
    assert np.allclose(J[1], (J[0] + J[2]) / 2, atol=1e-4)


def test_shape_mismatch_raises():
    with pytest.raises(ShapeError):
        place_joints(
            np.zeros((2, 3)),
            np.zeros((0, 2), dtype=np.int64),
            np.zeros(3, dtype=np.int64),
            np.zeros((3, 3)),
            np.zeros((2, 3)),
        )
