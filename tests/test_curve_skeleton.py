"""Curve skeleton (MSLS via pygel3d) and its clean-up into one tree."""

from __future__ import annotations

import numpy as np
import pytest

from transfer4d.errors import InputError, ShapeError
from transfer4d.skeleton.cleanup import clean_skeleton, connect_components, merge_cycles, prune_leaf_branches
from transfer4d.skeleton.curve_skeleton import CurveSkeleton, canonical_edges, curve_skeleton
from transfer4d.skeleton.fixtures import star_mesh


@pytest.fixture(scope="module")
def star():
    V, F, tips = star_mesh()
    return V, F, tips


def test_star_has_one_branch_per_arm(star):
    V, F, tips = star
    skel = clean_skeleton(curve_skeleton(V, F))
    deg = skel.degrees()
    leaves = np.flatnonzero(deg == 1)
    assert len(leaves) == 4
    assert len(skel.edges) == skel.num_nodes - 1  # a tree
    # Each arm tip has its own leaf close to it.
    d = np.linalg.norm(skel.node_positions[leaves][:, None] - tips[None], axis=-1)
    nearest_tip = np.argmin(d, axis=1)
    assert sorted(nearest_tip) == [0, 1, 2, 3]
    assert d.min(axis=1).max() < 0.35
    # One central branch node of degree 4 (or two of degree 3 very close together).
    assert deg.max() >= 3


def test_vertex_map_is_complete_and_local(star):
    V, F, _ = star
    skel = curve_skeleton(V, F)
    assert skel.vertex_node.shape == (len(V),)
    dist = np.linalg.norm(V - skel.node_positions[skel.vertex_node], axis=1)
    assert np.median(dist) < 0.25  # vertices map to a nearby node (arm radius 0.08, body 0.25)


def test_simplified_mesh_keeps_map_for_all_vertices(star):
    V, F, _ = star
    skel = curve_skeleton(V, F, max_vertices=len(V) // 3)
    assert skel.vertex_node.shape == (len(V),)
    assert skel.vertex_node.min() >= 0 and skel.vertex_node.max() < skel.num_nodes
    cleaned = clean_skeleton(skel)
    assert np.sum(cleaned.degrees() == 1) == 4


def test_tiny_mesh_is_an_input_error():
    with pytest.raises(InputError):
        curve_skeleton(np.zeros((3, 3)), np.array([[0, 1, 2]]))
    with pytest.raises(ShapeError):
        curve_skeleton(np.zeros((10, 2)), np.zeros((4, 3), dtype=np.int64))


def _skel(positions, edges, vertex_node):
    return CurveSkeleton(
        np.asarray(positions, float), canonical_edges(np.asarray(edges)), np.asarray(vertex_node)
    )


def test_merge_cycles_contracts_a_loop():
    # Path 0-1-2 with a triangle 2-3-4 and a tail 4-5.
    P = np.arange(6)[:, None] * np.array([1.0, 0, 0])
    s = _skel(P, [[0, 1], [1, 2], [2, 3], [3, 4], [4, 2], [4, 5]], np.arange(6))
    m = merge_cycles(s)
    assert m.num_nodes == 4 and len(m.edges) == 3
    # Vertices of the loop nodes all map to the same merged node.
    assert len(np.unique(m.vertex_node[[2, 3, 4]])) == 1


def test_connect_components_joins_nearest_nodes():
    P = np.array([[0.0, 0, 0], [1, 0, 0], [5, 0, 0], [6, 0, 0]])
    s = _skel(P, [[0, 1], [2, 3]], np.arange(4))
    c = connect_components(s)
    assert len(c.edges) == 3
    assert [1, 2] in c.edges.tolist()


def test_prune_short_leaf_branches():
    # Spine 0..11, a 2-node twig at node 5 (12, 13), a 5-node branch at node 6 (14..18).
    P = np.zeros((19, 3))
    edges = (
        [[i, i + 1] for i in range(11)] + [[5, 12], [12, 13], [6, 14]] + [[i, i + 1] for i in range(14, 18)]
    )
    s = _skel(P, edges, np.arange(19))
    p = prune_leaf_branches(s, max_prune_nodes=3)
    assert p.num_nodes == 17
    assert np.sum(p.degrees() == 1) == 3
    assert p.vertex_node[12] == p.vertex_node[5] and p.vertex_node[13] == p.vertex_node[5]
    assert prune_leaf_branches(s, max_prune_nodes=1).num_nodes == 19


def _body_limb_spur(frames: int = 1, spur_turn_rad: float = 0.0):
    """A tree of rings: a thick body along x (radius 0.2 m, 11 nodes), a leg hanging from its middle
    (1 m, radius 0.05), and a 0.1 m spur (radius 0.05) on top; the spur turns about its junction by
    ``spur_turn_rad`` × t at frame t. Returns (CurveSkeleton, vertices (V, 3), trajectory (T, V, 3), spur nodes)."""
    body = np.stack([np.linspace(-1, 1, 11), np.zeros(11), np.zeros(11)], axis=1)
    leg = np.stack([np.zeros(10), np.linspace(0.1, 1.0, 10), np.zeros(10)], axis=1)  # y down: hanging
    spur = np.array([[0.0, -0.05, 0.0], [0.0, -0.1, 0.0]])
    P = np.concatenate([body, leg, spur])
    edges = [(i, i + 1) for i in range(10)] + [(5, 11)] + [(11 + i, 12 + i) for i in range(9)] + [(5, 21), (21, 22)]
    ring = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    V, lab = [], []
    for n, p in enumerate(P):
        r, axis = (0.2, 0) if n < 11 else (0.05, 1)
        circle = np.stack([np.zeros(24), np.cos(ring), np.sin(ring)], axis=1) * r
        if axis == 1:
            circle = circle[:, [1, 0, 2]]
        V.append(p + circle)
        lab.append(np.full(24, n))
    V, lab = np.concatenate(V), np.concatenate(lab)
    Y = np.repeat(V[None], frames, axis=0).copy()
    on_spur = np.isin(lab, [21, 22])
    for t in range(frames):
        a = spur_turn_rad * t
        R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        Y[t, on_spur] = (V[on_spur] - P[5]) @ R.T + P[5]
    skel = CurveSkeleton(node_positions=P, edges=canonical_edges(np.array(edges)), vertex_node=lab)
    return skel, V, Y


def test_spur_that_does_not_stick_out_is_pruned_and_the_limb_stays():
    from transfer4d.skeleton.cleanup import prune_spurs

    skel, V, _ = _body_limb_spur()
    pruned, kept, report = prune_spurs(skel, V)
    assert report["spurs_removed"] == 1
    assert np.sum(pruned.degrees() == 1) == 3  # the body's two ends and the leg's foot
    assert 21 not in kept and 22 not in kept and 20 in kept  # the spur's nodes went, the foot stayed
    np.testing.assert_array_equal(pruned.node_positions, skel.node_positions[kept])  # nodes did not move
    assert len(pruned.edges) == pruned.num_nodes - 1
    spur_vertices = np.isin(skel.vertex_node, [21, 22])
    junction = int(np.flatnonzero(kept == 5)[0])
    assert np.all(pruned.vertex_node[spur_vertices] == junction)  # the map stays complete


def test_short_branch_that_moves_on_its_own_is_kept():
    from transfer4d.skeleton.cleanup import prune_spurs
    from transfer4d.skeleton.split import node_moments

    skel, V, Y = _body_limb_spur(frames=6, spur_turn_rad=0.3)
    moments = node_moments(V, Y, skel.vertex_node, skel.num_nodes)
    _, kept, report = prune_spurs(skel, V, moments=moments, min_misfit_m=0.005)
    assert report["spurs_removed"] == 0 and 22 in kept
    still, _, _ = _body_limb_spur(frames=6, spur_turn_rad=0.0)
    moments = node_moments(V, Y * 0 + V, skel.vertex_node, skel.num_nodes)
    assert prune_spurs(still, V, moments=moments, min_misfit_m=0.005)[2]["spurs_removed"] == 1


def test_a_branch_moving_far_from_a_bending_body_is_kept(monkeypatch):
    """ε compares a branch's misfit with its junction region's own residual; a body that bends inflates that,
    so a branch moving well beyond the spur threshold is kept on its misfit alone (``STRONG_MOTION_FACTOR``)."""
    from transfer4d.skeleton import cleanup
    from transfer4d.skeleton.split import node_moments

    skel, V, Y = _body_limb_spur(frames=6, spur_turn_rad=0.05)
    on_body = skel.vertex_node < 11
    for t in range(6):  # the body folds about its middle: each half turns the other way about z
        for sign in (-1.0, 1.0):
            half = on_body & (np.sign(V[:, 0]) == sign)
            a = 0.2 * t * sign  # misfit 44 mm against the junction region, ε 0.12
            R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
            Y[t, half] = V[half] @ R.T
    moments = node_moments(V, Y, skel.vertex_node, skel.num_nodes)
    _, kept, report = cleanup.prune_spurs(skel, V, moments=moments, min_misfit_m=0.005)
    assert report["spurs_removed"] == 0 and 22 in kept
    monkeypatch.setattr(cleanup, "STRONG_MOTION_FACTOR", np.inf)  # ε alone: the bending body hides the spur
    assert cleanup.prune_spurs(skel, V, moments=moments, min_misfit_m=0.005)[2]["spurs_removed"] == 1
