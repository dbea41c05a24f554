"""Deformation graph: σ-coverage, ≤8 geodesic neighbours, ≤4 normalised Gaussian weights, deformation."""

import numpy as np
import pytest

from transfer4d.errors import InputError, ShapeError
from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.track.deformation_graph import (
    bridge_edges,
    build_deformation_graph,
    deform_normals,
    deform_points,
    deform_points_and_normals,
    farthest_point_cover,
)


def grid_mesh(nx, ny, spacing, origin=(0.0, 0.0, 1.0)):
    """Flat (nx × ny) vertex grid in the z = const plane, two triangles per cell."""
    x, y = np.meshgrid(np.arange(nx) * spacing, np.arange(ny) * spacing)
    V = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1) + np.asarray(origin)
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    F = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    return V, F


def test_coverage_neighbours_weights():
    V, F = grid_mesh(60, 40, 0.01)  # 0.6 m × 0.4 m
    sigma = 0.05
    g = build_deformation_graph(V, F, sigma_m=sigma)
    # every vertex within σ of a node
    d = np.linalg.norm(V[:, None, :] - g.node_positions[None], axis=2).min(axis=1)
    assert d.max() <= sigma + 1e-12
    # nodes are mesh vertices
    np.testing.assert_array_equal(g.node_positions, V[g.node_vertex])
    # edges: i < j, unique, at most 8 neighbours per node, graph connected
    e = g.node_edges
    assert e.dtype == np.int64 and np.all(e[:, 0] < e[:, 1])
    assert len({tuple(x) for x in e}) == len(e)
    deg = np.bincount(e.ravel(), minlength=g.num_nodes)
    assert deg.max() <= 8 and deg.min() >= 1
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    A = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(g.num_nodes,) * 2)
    assert connected_components(A, directed=False)[0] == 1
    # ≤4 influences, weights ≥ 0 summing to 1, unused slots −1 with weight 0
    assert g.vertex_nodes.shape == (V.shape[0], 4) and g.vertex_weights.shape == (V.shape[0], 4)
    np.testing.assert_allclose(g.vertex_weights.sum(axis=1), 1.0)
    assert np.all(g.vertex_weights >= 0)
    assert np.all(g.vertex_weights[g.vertex_nodes < 0] == 0)
    # Gaussian weights: ratio of two influences = exp(−(d1² − d0²) / 2σ²)
    i = np.flatnonzero((g.vertex_nodes >= 0).sum(1) >= 2)[0]
    n0, n1 = g.vertex_nodes[i, :2]
    d0, d1 = np.sum((V[i] - g.node_positions[[n0, n1]]) ** 2, axis=1)
    assert g.vertex_weights[i, 1] / g.vertex_weights[i, 0] == pytest.approx(
        np.exp(-(d1 - d0) / (2 * sigma**2))
    )


def test_node_count_scales_with_sigma():
    V, F = grid_mesh(50, 50, 0.01)
    n_small = build_deformation_graph(V, F, sigma_m=0.03).num_nodes
    n_large = build_deformation_graph(V, F, sigma_m=0.1).num_nodes
    assert n_small > 4 * n_large


def _strips(*offsets_y):
    """Parallel 0.39 m × 0.04 m strips, one per y offset (m), not connected along the surface."""
    parts = [grid_mesh(40, 5, 0.01, origin=(0.0, y, 1.0)) for y in offsets_y]
    starts = np.cumsum([0] + [len(V) for V, _ in parts])[:-1]
    faces = [F + k for (_, F), k in zip(parts, starts, strict=True)]
    return np.concatenate([V for V, _ in parts]), np.concatenate(faces)


def test_geodesic_edges_do_not_jump_between_pieces():
    # two parallel strips 2 cm apart (closer than σ) but not connected along the surface
    V, F = _strips(0.0, 0.06)
    vpiece = (V[:, 1] > 0.05).astype(int)
    for links in (0, 3):
        g = build_deformation_graph(V, F, sigma_m=0.05, bridge_links=links)
        piece = (g.node_positions[:, 1] > 0.05).astype(int)
        crossing = piece[g.node_edges[:, 0]] != piece[g.node_edges[:, 1]]
        # the only edges between the pieces are the bridges, and they carry no skin
        assert crossing.sum() == links
        used = g.vertex_nodes >= 0
        assert np.all(piece[g.vertex_nodes[used]] == np.broadcast_to(vpiece[:, None], used.shape)[used])
        assert {0, 1} <= set(piece)


def test_bridges_join_the_pieces_along_a_minimum_spanning_tree():
    # strips at y = 0, 0.06 and 0.30 m: the tree links 0–0.06 and 0.06–0.30, never 0–0.30
    V, F = _strips(0.0, 0.06, 0.30)
    g = build_deformation_graph(V, F, sigma_m=0.05, bridge_links=2)
    piece = np.digitize(g.node_positions[:, 1], [0.05, 0.2])
    a, b = piece[g.node_edges[:, 0]], piece[g.node_edges[:, 1]]
    links = sorted(zip(*np.sort([a[a != b], b[a != b]], axis=0).tolist(), strict=True))
    assert links == [(0, 1), (0, 1), (1, 2), (1, 2)]
    np.testing.assert_array_equal(g.arap_weights, np.where(a != b, 0.1, 1.0))  # bridges are weak ARAP edges
    # each bridge is among the nearest node pairs of its two pieces
    for i, j in g.node_edges[a != b]:
        gap = np.linalg.norm(g.node_positions[piece == piece[i]][:, None] - g.node_positions[piece == piece[j]], axis=2)
        assert np.linalg.norm(g.node_positions[i] - g.node_positions[j]) <= np.sort(gap.min(axis=1))[1] + 1e-12
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = g.node_edges
    A = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(g.num_nodes,) * 2)
    assert connected_components(A, directed=False)[0] == 1
    assert bridge_edges(g.node_positions, e).shape == (0, 2)  # a connected graph needs none


def test_farthest_point_cover():
    rng = np.random.default_rng(0)
    P = rng.random((500, 3))
    idx = farthest_point_cover(P, 0.2)
    d = np.linalg.norm(P[:, None] - P[idx][None], axis=2).min(axis=1)
    assert d.max() <= 0.2 and len(set(idx.tolist())) == len(idx)
    assert farthest_point_cover(np.zeros((0, 3)), 0.1).size == 0


def test_deformation_identity_and_rigid():
    V, F = grid_mesh(30, 20, 0.01)
    g = build_deformation_graph(V, F, sigma_m=0.04)
    N = g.num_nodes
    eye = np.tile(np.eye(3), (N, 1, 1))
    out = deform_points(V, g.vertex_nodes, g.vertex_weights, g.node_positions, eye, np.zeros((N, 3)))
    np.testing.assert_allclose(out, V, atol=1e-14)
    # one rigid motion x ↦ Rx + t for every node: T_j = R g_j + t − g_j
    R = axis_angle_to_matrix(np.array([0.3, -0.2, 0.5]))
    t = np.array([0.1, -0.05, 0.2])
    Tn = g.node_positions @ R.T + t - g.node_positions
    Rn = np.tile(R, (N, 1, 1))
    moved = deform_points(V, g.vertex_nodes, g.vertex_weights, g.node_positions, Rn, Tn)
    np.testing.assert_allclose(moved, V @ R.T + t, atol=1e-12)
    normals = np.tile([0.0, 0.0, -1.0], (len(V), 1))
    p2, n2 = deform_points_and_normals(V, normals, g.vertex_nodes, g.vertex_weights, g.node_positions, Rn, Tn)
    np.testing.assert_allclose(p2, moved, atol=1e-12)
    np.testing.assert_allclose(n2, normals @ R.T, atol=1e-12)
    np.testing.assert_allclose(deform_normals(normals, g.vertex_nodes, g.vertex_weights, Rn), n2, atol=1e-12)


def test_errors():
    V, F = grid_mesh(5, 5, 0.01)
    with pytest.raises(InputError):
        build_deformation_graph(V, F, sigma_m=0.0)
    with pytest.raises(ShapeError):
        build_deformation_graph(V[:, :2], F)
    with pytest.raises(ShapeError):
        build_deformation_graph(V, F[:, :2])
