"""Depth mesh: grid triangulation of a hand-made depth image."""

import numpy as np
import pytest

from transfer4d.camera import backproject_image
from transfer4d.errors import InputError, ShapeError
from transfer4d.track.depth_mesh import build_depth_mesh, vertex_normals

K = np.array([[100.0, 0.0, 8.0], [0.0, 100.0, 6.0], [0.0, 0.0, 1.0]])


def test_plane_vertices_faces_normals_pixels():
    d = np.zeros((12, 16))
    d[2:6, 3:8] = 1.0  # 4 × 5 pixels at 1 m (pixel pitch 1 cm)
    mesh = build_depth_mesh(d, d > 0, K, min_component_vertices=1)
    assert mesh.vertices.shape == (20, 3) and mesh.vertices.dtype == np.float64
    assert mesh.faces.shape == (2 * 3 * 4, 3) and mesh.faces.dtype == np.int64
    assert mesh.vertex_pixel.dtype == np.int64
    assert {tuple(p) for p in mesh.vertex_pixel} == {(r, c) for r in range(2, 6) for c in range(3, 8)}
    P = backproject_image(d, K)
    np.testing.assert_allclose(mesh.vertices, P[mesh.vertex_pixel[:, 0], mesh.vertex_pixel[:, 1]])
    np.testing.assert_allclose(mesh.normals, np.tile([0.0, 0.0, -1.0], (20, 1)), atol=1e-12)
    # winding: face normals point towards the camera (−z)
    tri = mesh.vertices[mesh.faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(fn[:, 2] < 0)


def test_long_edges_cut_and_small_pieces_dropped():
    d = np.zeros((12, 16))
    d[1:11, 1:8] = 1.0
    d[1:11, 8:15] = 1.5  # a 0.5 m step: no triangles across it
    mesh = build_depth_mesh(d, d > 0, K, max_edge_m=0.05, min_component_vertices=1)
    z = mesh.vertices[mesh.faces][:, :, 2]
    assert np.all(np.ptp(z, axis=1) < 1e-9)
    assert mesh.faces.shape[0] == 2 * (9 * 6) * 2
    # a 3×3 speck far from the rest is dropped with min_component_vertices=10
    d2 = d.copy()
    d2[:, 8:] = 0
    d2[8:11, 12:15] = 1.0
    mesh2 = build_depth_mesh(d2, d2 > 0, K, min_component_vertices=10)
    assert mesh2.vertices.shape[0] == 10 * 7
    assert mesh2.vertex_pixel[:, 1].max() == 7


def test_pieces_below_a_share_of_the_mesh_are_dropped():
    """A piece the deformation graph cannot tie to the body (no mesh edge reaches it) is dropped when it holds
    less than ``min_component_fraction`` of the vertices, whatever its absolute size."""
    d = np.zeros((12, 16))
    d[1:11, 1:8] = 1.0  # 70 vertices
    d[8:11, 12:15] = 1.0  # a 9-vertex piece: 11% of the 79
    kept = build_depth_mesh(d, d > 0, K, min_component_vertices=1, min_component_fraction=0.1)
    dropped = build_depth_mesh(d, d > 0, K, min_component_vertices=1, min_component_fraction=0.12)
    assert kept.vertices.shape[0] == 79 and dropped.vertices.shape[0] == 70


def test_isolated_pixels_and_mask():
    d = np.ones((6, 6))
    mask = np.zeros((6, 6), bool)
    mask[0:3, 0:3] = True
    mask[5, 5] = True  # isolated pixel: no triangle, dropped
    mesh = build_depth_mesh(d, mask, K, min_component_vertices=1)
    assert mesh.vertices.shape[0] == 9


def test_vertex_normals_of_tilted_plane():
    V = np.array([[0, 0, 1.0], [1, 0, 2.0], [0, 1, 1.0]])
    F = np.array([[0, 2, 1]])
    n = vertex_normals(V, F)
    expect = np.cross(V[2] - V[0], V[1] - V[0])
    np.testing.assert_allclose(n[0], expect / np.linalg.norm(expect))


def test_errors():
    with pytest.raises(InputError):
        build_depth_mesh(np.zeros((5, 5)), np.ones((5, 5), bool), K)
    with pytest.raises(InputError):
        build_depth_mesh(np.ones((5, 5)), np.ones((5, 5), bool), K, min_component_vertices=100)
    with pytest.raises(InputError):
        build_depth_mesh(np.ones((5, 5)), np.ones((5, 5), bool), K, max_edge_m=0.0)
    with pytest.raises(ShapeError):
        build_depth_mesh(np.ones((5, 5)), np.ones((4, 5), bool), K)
