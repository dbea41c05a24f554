"""Motion-based splitting with Kabsch residual costs (prefix-summed moments)."""

from __future__ import annotations

import numpy as np

from transfer4d.kinematics import axis_angle_to_matrix, kabsch
from transfer4d.skeleton.fixtures import bending_tube, tube
from transfer4d.skeleton.split import functional_curves, node_moments, segment_cost, split_curve


def _nodes_along_x(V, num_nodes):
    L = V[:, 0].max()
    return np.minimum((V[:, 0] / L * num_nodes).astype(np.int64), num_nodes - 1)


def test_residual_cost_matches_direct_kabsch():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(50, 3))
    R = axis_angle_to_matrix(rng.normal(size=(4, 3)))
    Y = np.einsum("tab,vb->tva", R, X) + rng.normal(size=(4, 1, 3)) + 0.05 * rng.normal(size=(4, 50, 3))
    labels = rng.integers(0, 5, size=50)
    m = node_moments(X, Y, labels, 5)
    nodes = np.array([1, 2, 4])
    sel = np.isin(labels, nodes)
    Rk, tk = kabsch(np.broadcast_to(X[sel], (4, sel.sum(), 3)), Y[:, sel])
    direct = (
        (
            (
                np.einsum("tab,tvb->tva", Rk, np.broadcast_to(X[sel], (4, sel.sum(), 3)))
                + tk[:, None]
                - Y[:, sel]
            )
            ** 2
        ).sum(axis=(1, 2))
    ).mean()
    assert np.isclose(segment_cost(m, nodes), direct, rtol=1e-6)


def test_split_finds_the_elbow_of_a_bending_tube():
    V, F, N, traj, W, elbow = bending_tube(frames=15, blend_m=0.1, rings=100)
    node = _nodes_along_x(V, 20)
    m = node_moments(V, traj, node, 20)
    splits = split_curve(np.arange(20), m, eps_split=0.2, max_splits=3)
    assert len(splits) >= 1
    # The elbow is at x = 1.0, i.e. between nodes 9 and 10: the main split is node 10 (± 1).
    assert any(abs(r - 10) <= 1 for r in splits)
    # Further splits, if any, must be worth it: each accepted split cut the cost of its segment by > 20%.
    assert len(splits) <= 3


def test_rigid_tube_is_not_split():
    V, F, N = tube(rings=60)
    R = axis_angle_to_matrix(np.array([[0.0, 0, a] for a in np.linspace(0, 1, 8)]))
    traj = np.einsum("tab,vb->tva", R, V) + np.array([0.1, 0.2, 0.0])
    node = _nodes_along_x(V, 12)
    m = node_moments(V, traj, node, 12)
    assert split_curve(np.arange(12), m, rigid_cost_per_vertex_m2=1e-10) == []


def test_two_elbows_give_two_splits_and_max_splits_is_respected():
    V, F, N = tube(length_m=3.0, rings=150)
    T = 12
    a = np.linspace(0, 1.0, T)
    R1 = axis_angle_to_matrix(np.stack([np.zeros(T), np.zeros(T), a], 1))
    R2 = axis_angle_to_matrix(np.stack([np.zeros(T), np.zeros(T), -1.3 * a], 1))
    e1, e2 = np.array([1.0, 0, 0]), np.array([2.0, 0, 0])
    seg = np.digitize(V[:, 0], [1.0, 2.0])
    traj = np.repeat(V[None], T, axis=0)
    p2 = np.einsum("tab,vb->tva", R1, V - e1) + e1
    e2_t = np.einsum("tab,b->ta", R1, e2 - e1) + e1
    p3 = np.einsum("tab,tbc,vc->tva", R1, R2, V - e2) + e2_t[:, None]
    traj[:, seg == 1] = p2[:, seg == 1]
    traj[:, seg == 2] = p3[:, seg == 2]
    node = _nodes_along_x(V, 30)
    m = node_moments(V, traj, node, 30)
    splits = split_curve(np.arange(30), m)
    assert len(splits) == 2
    assert abs(splits[0] - 10) <= 1 and abs(splits[1] - 20) <= 1
    assert len(split_curve(np.arange(30), m, max_splits=1)) == 1


def test_functional_curves_of_a_star_tree():
    # Centre 0 with three arms of lengths 2, 3, 1.
    edges = np.array([[0, 1], [1, 2], [0, 3], [3, 4], [4, 5], [0, 6]])
    curves = functional_curves(7, edges)
    assert len(curves) == 3
    assert sorted(len(c) for c in curves) == [2, 3, 4]
    for c in curves:
        assert 0 in (c[0], c[-1])
    # A simple path is one curve between its two leaves.
    path = functional_curves(4, np.array([[0, 1], [1, 2], [2, 3]]))
    assert len(path) == 1 and sorted([path[0][0], path[0][-1]]) == [0, 3]


def test_regrouped_moments_equal_recomputed_ones():
    """Merging nodes (the spur cut) regroups their moments instead of summing over the vertices again."""
    from transfer4d.skeleton.split import node_moments, regroup_moments

    rng = np.random.default_rng(0)
    X, Y = rng.normal(size=(300, 3)), rng.normal(size=(4, 300, 3))
    lab = rng.integers(0, 9, 300)
    lab[lab == 4] = 3  # node 4 has no vertices
    new_of_old = np.array([0, 1, 1, 2, -1, 2, 3, 0, 4])
    merged = regroup_moments(node_moments(X, Y, lab, 9), new_of_old, 5)
    direct = node_moments(X, Y, new_of_old[lab], 5)
    for a, b in zip(merged.__dict__.values(), direct.__dict__.values(), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)
