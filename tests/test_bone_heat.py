"""Bone-heat weights on a capsule with a 3-joint chain: range, partition of unity, ≈1 mid-bone, fallbacks."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from transfer4d.errors import ShapeError
from transfer4d.transfer.bone_heat import (
    bone_heat_weights,
    dense_from_influences,
    limit_influences,
    point_segment_distances,
)
from transfer_fixtures import chain_skeleton, tube_mesh


@pytest.fixture(scope="module")
def tube():
    V, F = tube_mesh(length=2.0, radius=0.2, max_edge=0.08)
    P, parents = chain_skeleton(2.0, 3)
    return V, F, P, parents, bone_heat_weights(V, F, P, parents)


def test_weights_partition_of_unity(tube):
    V, F, P, parents, res = tube
    W = res.weights
    assert W.shape == (V.shape[0], 3)
    assert W.min() >= 0.0 and W.max() <= 1.0
    assert np.allclose(W.sum(1), 1.0)
    assert np.all(W[:, 2] == 0.0)  # the leaf joint owns no bone
    assert res.fallback_vertices == 0 and res.invisible_vertices == 0


def test_weights_near_one_mid_bone_and_blend_at_joint(tube):
    V, F, P, parents, res = tube
    W, z = res.weights, V[:, 2]
    mid0 = np.abs(z + 0.5) < 0.05  # middle of bone 0→1 (moved by joint 0)
    mid1 = np.abs(z - 0.5) < 0.05  # middle of bone 1→2 (moved by joint 1)
    assert W[mid0, 0].min() > 0.9 and W[mid1, 1].min() > 0.9
    at_joint = np.abs(z) < 0.03
    assert np.all(np.abs(W[at_joint, 0] - 0.5) < 0.2)  # smooth blend, not a hard switch
    # monotone along the tube
    order = np.argsort(z)
    profile = np.convolve(W[order, 0], np.ones(50) / 50, mode="valid")
    assert np.all(np.diff(profile) < 1e-3)


def test_loose_piece_falls_back_to_nearest_bone(tube):
    V, F, P, parents, _ = tube
    far = trimesh.creation.icosphere(subdivisions=1, radius=0.05)
    shift = np.array([1.0, 0.0, 0.6])
    V2 = np.vstack([V, np.asarray(far.vertices) + shift])
    F2 = np.vstack([F, np.asarray(far.faces) + V.shape[0]])
    res = bone_heat_weights(V2, F2, P, parents)
    W = res.weights
    assert np.allclose(W.sum(1), 1.0)
    # the bones are inside the tube, so the loose sphere sees none: its component falls back, and says so
    assert res.fallback_components == 1 and res.fallback_vertices == far.vertices.shape[0]
    assert not np.any(W.sum(1) == 0)
    # the loose sphere sits beside bone 1→2 (moved by joint 1)
    assert W[V.shape[0] :, 1].mean() > 0.9


def test_hidden_component_is_detected_and_falls_back():
    # two loose pieces beside the body (a plate, a sphere behind it): their vertices see no bone (the body's
    # own surface hides it), so heat cannot reach them; the nearest-bone fallback must kick in and be counted
    V, F = tube_mesh(length=1.0, radius=0.1, max_edge=0.1)
    plate = trimesh.creation.box(extents=(0.05, 2.0, 3.0))
    plate = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(plate.vertices, plate.faces, max_edge=0.2))
    plate.merge_vertices()
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    parts = [
        (V, F),
        (np.asarray(plate.vertices) + [0.5, 0, 0], np.asarray(plate.faces)),
        (np.asarray(sphere.vertices) + [1.0, 0, 0], np.asarray(sphere.faces)),
    ]
    offsets = np.cumsum([0] + [p[0].shape[0] for p in parts])
    V2 = np.vstack([p[0] for p in parts])
    F2 = np.vstack([p[1] + o for p, o in zip(parts, offsets, strict=False)])
    P, parents = chain_skeleton(1.0, 3)
    res = bone_heat_weights(V2, F2, P, parents)
    loose = V2.shape[0] - V.shape[0]
    assert np.allclose(res.weights.sum(1), 1.0)
    assert res.fallback_components == 2
    assert res.fallback_vertices == loose
    assert res.invisible_vertices >= loose
    assert np.all(res.nearest_bone[offsets[1] :] >= 1)
    # the body itself is untouched by the fallback: its weights match a run without the loose pieces
    alone = bone_heat_weights(V, F, P, parents)
    assert np.allclose(res.weights[: V.shape[0]], alone.weights, atol=1e-9)


def test_limit_influences():
    W = np.array([[0.1, 0.2, 0.3, 0.25, 0.15], [1.0, 0, 0, 0, 0]])
    j, w = limit_influences(W, 4)
    assert j.shape == (2, 4) and np.allclose(w.sum(1), 1.0)
    assert list(j[0]) == [2, 3, 1, 4]
    assert np.allclose(w[0], np.array([0.3, 0.25, 0.2, 0.15]) / 0.9)
    assert list(j[1]) == [0, 0, 0, 0] and np.allclose(w[1], [1, 0, 0, 0])
    assert np.allclose(dense_from_influences(j, w, 5)[1], [1, 0, 0, 0, 0])
    # fewer joints than slots: padded
    j2, w2 = limit_influences(np.array([[0.4, 0.6]]), 4)
    assert j2.shape == (1, 4) and np.allclose(w2, [[0.6, 0.4, 0, 0]])


def test_point_segment_distances_hand_computed():
    d, q = point_segment_distances(
        np.array([[0.0, 1.0, 0.5], [0.0, 0.0, 3.0]]), np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])
    )
    assert np.allclose(d[:, 0], [1.0, 2.0]) and np.allclose(q[1, 0], [0, 0, 1])


def test_shape_errors():
    V, F = tube_mesh(length=1.0, radius=0.1, max_edge=0.2)
    with pytest.raises(ShapeError):
        bone_heat_weights(V, F, np.zeros((1, 3)), np.array([-1]))


def test_weights_from_the_per_mesh_cache_are_those_of_a_fresh_solve():
    """The cache of bone distances, ray visibility and the Laplacian (a transfer weights one target again after
    every fold trial) changes nothing: a second skeleton sharing some bones with the first, and the first again,
    get the weights a cold solve gives, to the bit."""
    import transfer4d.transfer.bone_heat as bone_heat

    V, F = tube_mesh(length=2.0, radius=0.2, max_edge=0.08)
    P, parents = chain_skeleton(2.0, 5)
    bent = P.copy()
    bent[3:, 0] += 0.08  # the last two bones moved, the first two shared
    cold = []
    for Q in (P, bent):  # each solved from an empty cache
        bone_heat._MESH_CACHE.clear()
        cold.append(bone_heat_weights(V, F, Q, parents).weights)
    bone_heat._MESH_CACHE.clear()
    warm = [bone_heat_weights(V, F, Q, parents).weights for Q in (P, bent, P)]
    assert len(bone_heat._MESH_CACHE) == 1 and len(next(iter(bone_heat._MESH_CACHE.values()))["bones"]) == 6
    assert all(np.array_equal(w, c) for w, c in zip(warm, [cold[0], cold[1], cold[0]], strict=True))


def test_skin_beside_a_bone_under_it_goes_to_the_bone_at_its_centre():
    """A tube with a bone along its axis (a body's spine) and a second bone 14 cm off the axis, 11 cm under the
    +x skin and off the line from that skin to the axis (a leg's first bone running through the chest). Ranked by
    distance from the vertex (Pinocchio), that skin goes to the second bone; ranked partly from its medial
    point (the middle of its inward ray, on the axis), to the axis bone."""
    V, F = tube_mesh(length=2.0, radius=0.2, max_edge=0.05)
    P = np.array([[0, 0, -1.0], [0, 0, 0.0], [0, 0, 1.0], [0.12, 0.08, 0.0], [0.12, 0.08, 0.3]])
    parents = np.array([-1, 0, 1, 1, 3])
    skin = (V[:, 0] > 0.19) & (np.abs(V[:, 1]) < 0.03) & (V[:, 2] > 0.1) & (V[:, 2] < 0.2)
    assert skin.sum() >= 2
    by_vertex = bone_heat_weights(V, F, P, parents, medial_rank=0.0).nearest_bone[skin]
    by_centre = bone_heat_weights(V, F, P, parents, medial_rank=0.5).nearest_bone[skin]
    assert (by_vertex == 4).all()  # the bone 3 → 4 under the skin
    assert (by_centre == 2).all()  # the axis bone 1 → 2
