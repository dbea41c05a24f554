"""Triangle mesh files: read any format trimesh knows (OBJ, PLY, OFF, STL, GLB/GLTF), write OBJ / PLY.

Reading keeps the file's vertex order (``process=False``): the transfer stage keeps its own map from cleaned
vertices back to the file's vertices so that metrics compare like with like.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from transfer4d.artefacts import atomic_path
from transfer4d.errors import InputError, ShapeError

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".ply", ".off", ".stl", ".glb", ".gltf")
WRITE_SUFFIXES = (".obj", ".ply")


def read_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh, keeping the file's vertex order.

    Polygons are fan-triangulated by trimesh; a scene (GLB/GLTF with several meshes) is concatenated in world
    coordinates (node transforms applied).

    returns : vertices (V, 3) float64 (file units), faces (F, 3) int64
    raises  : InputError naming the file if it is missing, unreadable, empty or has no triangles
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: mesh file not found")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(f"{path}: unsupported mesh format {path.suffix!r} (use {', '.join(MESH_SUFFIXES)})")
    try:
        loaded = trimesh.load(str(path), process=False, maintain_order=True)
    except Exception as exc:  # trimesh raises many types for bad files
        raise InputError(f"{path}: cannot read mesh ({type(exc).__name__}: {exc})") from None
    if isinstance(loaded, trimesh.Scene):
        geometries = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)]
        if not geometries:
            raise InputError(f"{path}: the file holds no triangle mesh")
        loaded = trimesh.util.concatenate(geometries)
    if not isinstance(loaded, trimesh.Trimesh):
        raise InputError(f"{path}: the file holds no triangle mesh (got {type(loaded).__name__})")
    vertices = np.asarray(loaded.vertices, dtype=np.float64)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    if vertices.shape[0] == 0:
        raise InputError(f"{path}: the mesh has no vertices")
    if faces.ndim != 2 or faces.shape[0] == 0:
        raise InputError(f"{path}: the mesh has no triangles (a point cloud or only lines cannot be a target)")
    if faces.shape[1] != 3:
        raise InputError(f"{path}: faces with {faces.shape[1]} corners could not be triangulated")
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{path}: the mesh has non-finite vertex coordinates")
    if faces.min() < 0 or faces.max() >= vertices.shape[0]:
        raise InputError(f"{path}: face indices out of range")
    log.debug("read %s: %d vertices, %d faces", path, vertices.shape[0], faces.shape[0])
    return vertices, faces


def write_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """Write a triangle mesh as OBJ or PLY (chosen by suffix), vertex order kept.

    vertices : (V, 3) metres
    faces    : (F, 3) int
    """
    import trimesh

    path = Path(path)
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise ShapeError(f"write_mesh: vertices must be (V, 3) and faces (F, 3), got {V.shape}, {F.shape}")
    suffix = path.suffix.lower()
    if suffix not in WRITE_SUFFIXES:
        raise InputError(f"{path}: can only write {', '.join(WRITE_SUFFIXES)} meshes")
    mesh = trimesh.Trimesh(V, F, process=False)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        mesh.export(fh, file_type=suffix[1:])
    return path


def write_mesh_sequence(
    folder: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    fmt: str = "obj",
    stem: str = "frame",
) -> list[Path]:
    """Write one mesh per frame: ``folder/frame_000000.obj`` …

    vertices : (T, V, 3) metres
    faces    : (F, 3) int
    returns  : the written paths, in frame order
    """
    V = np.asarray(vertices, dtype=np.float64)
    if V.ndim != 3 or V.shape[2] != 3:
        raise ShapeError(f"write_mesh_sequence: vertices must be (T, V, 3), got {V.shape}")
    fmt = fmt.lower().lstrip(".")
    if f".{fmt}" not in WRITE_SUFFIXES:
        raise InputError(f"mesh sequence format must be obj or ply, got {fmt!r}")
    folder = Path(folder)
    return [write_mesh(folder / f"{stem}_{t:06d}.{fmt}", V[t], faces) for t in range(V.shape[0])]
