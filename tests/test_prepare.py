"""Target preparation: cleaning report, vertex map, hole filling, orientation, units and every InputError."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from transfer4d.errors import InputError
from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.transfer.medial import inside
from transfer4d.transfer.prepare import (
    SOURCE_UP,
    align_target,
    align_target_candidates,
    parse_axis,
    parse_rotation,
    prepare_target,
)
from transfer_fixtures import segments_mesh, tube_mesh


def _rot_angle_deg(R):
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def test_merge_duplicates_keeps_vertex_map():
    V, F = tube_mesh(length=1.0, radius=0.2, max_edge=0.2)
    # split every face into its own vertices (as an STL would) and put a stray vertex in front
    soup = V[F].reshape(-1, 3)
    Vf = np.vstack([[[9.0, 9.0, 9.0]], soup])
    Ff = np.arange(1, soup.shape[0] + 1).reshape(-1, 3)
    p = prepare_target(Vf, Ff)
    assert p.vertices.shape[0] == V.shape[0]
    assert p.report["merged_vertices"] == Vf.shape[0] - V.shape[0] - 1
    m = p.prepared_of_original
    assert m[0] == -1  # the stray vertex is dropped (no face uses it as part of a kept component)
    assert np.allclose(p.vertices[m[1:]], soup)  # every file vertex maps to its prepared copy
    assert p.report["holes_filled"] == 0 and not p.report["flipped_faces"]


def test_tiny_components_keep_largest_and_flip():
    V, F = tube_mesh(length=1.0, radius=0.2, max_edge=0.2)
    crumb = trimesh.creation.icosphere(subdivisions=1, radius=0.01)
    big = trimesh.creation.icosphere(subdivisions=2, radius=0.15)
    parts = [
        (V, F[:, ::-1]),
        (np.asarray(crumb.vertices) + 2.0, np.asarray(crumb.faces)),
        (np.asarray(big.vertices) - 2.0, np.asarray(big.faces)[:, ::-1]),
    ]
    off = np.cumsum([0] + [q[0].shape[0] for q in parts])
    V2 = np.vstack([q[0] for q in parts])
    F2 = np.vstack([q[1] + o for q, o in zip(parts, off, strict=False)])
    p = prepare_target(V2, F2)
    assert p.report["components"] == 3 and p.report["dropped_components"] == 1
    assert np.all(p.prepared_of_original[off[1] : off[2]] == -1)
    assert p.report["flipped_faces"]  # inside-out input is turned outward
    mesh = trimesh.Trimesh(p.vertices, p.faces)
    assert mesh.volume > 0
    q = prepare_target(V2, F2, keep_largest=True)
    assert q.report["dropped_components"] == 2 and q.vertices.shape[0] == V.shape[0]


def test_hole_filling_closes_the_mesh():
    V, F = tube_mesh(length=1.0, radius=0.2, max_edge=0.1)
    top = V[F].mean(1)[:, 2] > 0.62  # cut the top cap open
    p = prepare_target(V, F[~top])
    assert p.report["holes_filled"] == 1
    mesh = trimesh.Trimesh(p.vertices, p.faces, process=False)
    assert mesh.is_watertight and mesh.volume > 0
    assert inside(p.vertices, p.faces, np.array([[0.0, 0.0, 0.4]]))[0]


def test_unit_scale_for_a_mesh_in_millimetres():
    V, F = tube_mesh(length=1.0, radius=0.2, max_edge=0.2)
    size = np.linalg.norm(np.ptp(V, axis=0))
    p = prepare_target(V * 1000.0, F, source_size_m=size * 1.3)  # millimetres: snapped to the unit
    assert p.unit_scale == 1e-3 and np.allclose(np.ptp(p.vertices, axis=0), np.ptp(V, axis=0))
    q = prepare_target(V * 370.0, F, source_size_m=size)  # no common unit near: matched to the size
    assert np.isclose(q.unit_scale, 1 / 370.0)
    assert prepare_target(V, F, source_size_m=1.2).unit_scale == 1.0
    assert prepare_target(V, F, unit_scale=2.0).unit_scale == 2.0


def test_input_errors():
    with pytest.raises(InputError, match="sheet.obj: .*no volume"):
        plane = trimesh.creation.box(extents=(1, 1, 1))
        keep = plane.face_normals[:, 2] > 0.5  # one square: an open sheet
        prepare_target(plane.vertices, plane.faces[keep], name="sheet.obj")
    with pytest.raises(InputError, match="no vertices"):
        prepare_target(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(InputError, match="no triangles"):
        prepare_target(np.eye(3), np.zeros((0, 3), dtype=np.int64))
    with pytest.raises(InputError, match="degenerate|no extent"):
        prepare_target(np.zeros((3, 3)), np.array([[0, 1, 2]]))
    with pytest.raises(InputError, match="degenerate"):
        prepare_target(np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]), np.array([[0, 1, 2]]))


def test_parse_axis_and_rotation():
    assert np.allclose(parse_axis("+z"), [0, 0, 1]) and np.allclose(parse_axis("-y"), [0, -1, 0])
    assert np.allclose(parse_axis("x"), [1, 0, 0])
    R = parse_rotation("x90")
    assert np.allclose(R @ [0, 1, 0], [0, 0, 1])
    R2 = parse_rotation("x90, y180")
    assert np.allclose(R2, parse_rotation("y180") @ R)
    for bad in ("up", "+w", ""):
        with pytest.raises(InputError, match="--up"):
            parse_axis(bad)
    for bad in ("x", "90", "x90 q", "spin"):
        with pytest.raises(InputError, match="--rotate"):
            parse_rotation(bad)


@pytest.fixture(scope="module")
def bent_tube():
    """An L-shaped tube with a short spur (no symmetry) around its 4-joint skeleton."""
    joints = np.array([[0.0, 0, -0.6], [0, 0, 0.6], [0.6, 0, 0.6], [0.0, 0.3, -0.6]])
    parents = np.array([-1, 0, 1, 0])
    V, F = segments_mesh(joints, parents, radius=0.12, spacing=0.04)
    return V, F, joints, parents


def test_align_identity_when_skeleton_already_inside(bent_tube):
    V, F, joints, parents = bent_tube
    p = prepare_target(V, F)
    a = align_target(p, joints, parents)
    assert a.report["orientation"].startswith("identity")
    assert np.allclose(a.vertices[p.prepared_of_original], V) and a.size_ratio == 1.0


@pytest.mark.parametrize("angle", [np.pi / 2, np.pi, -np.pi / 2])
def test_align_finds_rotation_about_vertical(bent_tube, angle):
    V, F, joints, parents = bent_tube
    Ry = axis_angle_to_matrix(np.array([0.0, angle, 0.0]))
    p = prepare_target(V @ Ry.T + [1.0, 2.0, 3.0], F)
    a = align_target(p, joints, parents)
    R = a.source_from_file[:3, :3]
    assert _rot_angle_deg(R @ Ry) < 5.0  # undoes the rotation
    assert 0.9 < a.size_ratio < 1.1
    assert np.abs(a.vertices[p.prepared_of_original] - V).max() < 0.05 * np.ptp(V, axis=0).max()


def test_align_respects_rotate_and_up(bent_tube):
    V, F, joints, parents = bent_tube
    Rx = axis_angle_to_matrix(np.array([np.pi / 2, 0.0, 0.0]))
    a = align_target(prepare_target(V @ Rx.T, F), joints, parents, rotate=Rx.T)
    assert _rot_angle_deg(a.source_from_file[:3, :3] @ Rx) < 1e-6
    a2 = align_target(prepare_target(V @ Rx.T, F), joints, parents, up=np.array([0.0, 0.0, -1.0]))
    R = a2.source_from_file[:3, :3]
    assert R @ np.array([0.0, 0.0, -1.0]) @ SOURCE_UP > 0.9
    with pytest.raises(InputError, match="inside"):
        # a flat sliver: closed, but no inward ray lands inside it
        sliver = trimesh.creation.box(extents=(1.0, 1.0, 1e-4))
        align_target(
            prepare_target(sliver.vertices, sliver.faces, name="sliver.stl"),
            joints,
            parents,
            name="sliver.stl",
        )


def test_up_rules_out_the_unmoved_shortcut_and_a_tipping_fit(bent_tube):
    """A target given in a +y-up file frame that happens to hold the skeleton unmoved is not taken as is when
    its up (+y) is not the source's (−y: camera y points down); and the ICP may not tip the up away."""
    V, F, joints, parents = bent_tube
    p = prepare_target(V, F)
    assert align_target(p, joints, parents, up=SOURCE_UP).report["orientation"].startswith("identity")
    for up in (np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])):
        for a in align_target_candidates(p, joints, parents, up=up, top_k=3):
            assert not a.report["orientation"].startswith("identity")
            assert a.source_from_file[:3, :3] @ up @ SOURCE_UP > np.cos(np.radians(35.0))


def test_the_command_reads_the_target_up_as_plus_y_unless_told():
    from transfer4d.commands.transfer import _target_up

    assert np.allclose(_target_up(None, "wolf.obj", None), [0.0, 1.0, 0.0])
    assert np.allclose(_target_up("+z", "wolf.obj", None), [0.0, 0.0, 1.0])
    assert _target_up("any", "wolf.obj", None) is None
    assert _target_up(None, "gt", None) is None and _target_up(None, "wolf.obj", "x90") is None
    with pytest.raises(InputError, match="--up"):
        _target_up("sideways", "gt", None)


def _bone_samples_by_loop(P, parents, step):
    """The bone-by-bone definition ``bone_samples`` vectorises (its former body)."""
    pts, owner, frac = [P], [np.arange(P.shape[0])], [np.ones(P.shape[0])]
    for c in range(1, P.shape[0]):
        p = parents[c]
        k = max(int(np.ceil(np.linalg.norm(P[c] - P[p]) / step)), 1)
        f = (np.arange(1, k) / k) if k > 1 else np.zeros(0)
        pts.append(P[p] + f[:, None] * (P[c] - P[p]))
        owner.append(np.full(f.shape[0], c))
        frac.append(f)
    return np.vstack(pts), np.concatenate(owner), np.concatenate(frac)


@pytest.mark.parametrize("seed", range(6))
def test_bone_samples_match_the_bone_by_bone_definition(seed):
    from transfer4d.transfer.prepare import bone_samples

    rng = np.random.default_rng(seed)
    J = int(rng.integers(1, 60))
    parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, J)])
    P = rng.normal(size=(J, 3))
    if J > 2:
        P[2] = P[parents[2]]  # a zero-length bone gets no samples
    step = float(rng.uniform(0.01, 0.6))
    for got, want in zip(bone_samples(P, parents, step=step), _bone_samples_by_loop(P, parents, step), strict=True):
        assert np.array_equal(got, want)


def test_inside_caches_the_hierarchy_per_mesh_content():
    """The winding-number hierarchy is reused for the same mesh, never for another one with the same shapes."""
    from transfer4d.transfer import medial

    V, F = tube_mesh(length=1.0, radius=0.1, max_edge=0.1)
    q = np.array([[0.0, 0.0, 0.5], [0.0, 0.3, 0.5]])
    medial._WINDING_CACHE.clear()
    first = inside(V, F, q)
    assert first.tolist() == [True, False] and len(medial._WINDING_CACHE) == 1
    assert inside(V.copy(), F, q).tolist() == first.tolist() and len(medial._WINDING_CACHE) == 1
    moved = V + [0.0, 0.3, 0.0]  # same shapes, other content: its own hierarchy
    assert inside(moved, F, q).tolist() == [False, True] and len(medial._WINDING_CACHE) == 2
    for shift in range(medial._WINDING_CACHE_SIZE + 2):
        inside(V + shift, F, q)
    assert len(medial._WINDING_CACHE) == medial._WINDING_CACHE_SIZE
