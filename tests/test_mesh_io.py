"""Mesh file reading/writing: formats, vertex order, every InputError path."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from transfer4d.errors import InputError
from transfer4d.io.mesh_io import read_mesh, write_mesh, write_mesh_sequence


def _box():
    m = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    return np.asarray(m.vertices), np.asarray(m.faces)


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".off", ".stl", ".glb"])
def test_read_formats(tmp_path, suffix):
    V, F = _box()
    path = tmp_path / f"box{suffix}"
    trimesh.Trimesh(V, F, process=False).export(path)
    V2, F2 = read_mesh(path)
    assert F2.shape[1] == 3 and F2.dtype == np.int64 and V2.dtype == np.float64
    assert np.allclose(V2.min(0), V.min(0)) and np.allclose(V2.max(0), V.max(0))
    # same surface area: nothing lost
    assert np.isclose(trimesh.Trimesh(V2, F2).area, trimesh.Trimesh(V, F).area)


def test_obj_keeps_vertex_order_and_triangulates_quads(tmp_path):
    path = tmp_path / "quad.obj"
    # an unused vertex first and a quad: order must be kept (metrics map by index), the quad split in two
    path.write_text("v 9 9 9\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nf 2 3 4 5\nf 2 3 6\n")
    V, F = read_mesh(path)
    assert V.shape == (6, 3) and np.allclose(V[0], 9.0) and np.allclose(V[3], [1, 1, 0])
    assert F.shape == (3, 3)


def test_write_roundtrip_and_sequence(tmp_path):
    V, F = _box()
    for suffix in (".obj", ".ply"):
        write_mesh(tmp_path / f"out{suffix}", V, F)
        V2, F2 = read_mesh(tmp_path / f"out{suffix}")
        assert np.allclose(V2, V, atol=1e-6) and np.array_equal(F2, F)
    seq = np.stack([V, V + 1.0])
    paths = write_mesh_sequence(tmp_path / "seq", seq, F, fmt="ply")
    assert [p.name for p in paths] == ["frame_000000.ply", "frame_000001.ply"]
    assert np.allclose(read_mesh(paths[1])[0], V + 1.0, atol=1e-6)


def test_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_mesh(tmp_path / "missing.obj")
    (tmp_path / "mesh.xyz").write_text("1 2 3\n")
    with pytest.raises(InputError, match="unsupported mesh format"):
        read_mesh(tmp_path / "mesh.xyz")
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(InputError, match=r"points\.obj: .*no (triangle|triangles)"):
        read_mesh(tmp_path / "points.obj")
    (tmp_path / "empty.ply").write_bytes(b"")
    with pytest.raises(InputError, match="empty.ply"):
        read_mesh(tmp_path / "empty.ply")
    (tmp_path / "garbage.glb").write_bytes(b"\x00\x01not a glb at all")
    with pytest.raises(InputError, match="garbage.glb"):
        read_mesh(tmp_path / "garbage.glb")
    with pytest.raises(InputError, match="can only write"):
        write_mesh(tmp_path / "x.stl", *_box())
