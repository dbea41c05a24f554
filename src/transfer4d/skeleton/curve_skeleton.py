"""Curve skeleton by multi-scale local separators (Bærentzen & Rotenberg 2021), via pygel3d.

``graph.MSLS_skeleton_and_map`` returns a skeleton graph and, for every mesh vertex, the skeleton node whose
separator it belongs to (the separator vertex sets S_i). MSLS works on the mesh's vertex–edge graph; its time
grows with the vertex count (≈ 2.6 s at 10k vertices, ≈ 20 s at 70k on 2 cores), so dense meshes are first
reduced to about ``max_vertices`` graph nodes.

Reduction: by default *vertex clustering* on a uniform voxel grid (cluster = mean of its vertices, an edge
between clusters joined by a mesh edge); the vertex → cluster map is exact. Quadric simplification
(``hmesh.quadric_simplify``, ``simplify="quadric"``, vertices then mapped to their nearest simplified vertex)
was
tried first: it keeps very few rings along a cylinder (a long arm becomes a handful of sliver triangles), and
MSLS on it gave 6–7 skeleton nodes for the test star (4 arms) so that every arm was pruned as a short branch;
clustering keeps the sampling uniform and the arms.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from transfer4d.errors import InputError, ShapeError
from transfer4d.skeleton.serial_pygel import serial_pygel

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CurveSkeleton:
    """A skeleton graph with the mesh-vertex → node map.

    node_positions : (N, 3) float64 — metres
    edges          : (E, 2) int64 — node pairs, i < j, no duplicates
    vertex_node    : (V,) int64 — skeleton node of every mesh vertex (its separator set S_i)
    reproducible   : whether MSLS ran seeded on one thread (``serial_pygel``): same input → same skeleton
    """

    node_positions: np.ndarray
    edges: np.ndarray
    vertex_node: np.ndarray
    reproducible: bool = False

    def __post_init__(self):
        if self.node_positions.ndim != 2 or self.node_positions.shape[1] != 3:
            raise ShapeError(f"node_positions must be (N, 3), got {self.node_positions.shape}")
        if self.edges.ndim != 2 or self.edges.shape[1] != 2:
            raise ShapeError(f"edges must be (E, 2), got {self.edges.shape}")
        n = self.node_positions.shape[0]
        if self.edges.size and (self.edges.min() < 0 or self.edges.max() >= n):
            raise ShapeError(f"edges index nodes outside 0..{n - 1}")
        if self.vertex_node.size and (self.vertex_node.min() < 0 or self.vertex_node.max() >= n):
            raise ShapeError(f"vertex_node indexes nodes outside 0..{n - 1}")

    @property
    def num_nodes(self) -> int:
        return self.node_positions.shape[0]

    def degrees(self) -> np.ndarray:
        """(N,) int64 node degrees."""
        return np.bincount(self.edges.ravel(), minlength=self.num_nodes).astype(np.int64)


def canonical_edges(edges: np.ndarray) -> np.ndarray:
    """(E, 2) int64 edges with i < j, self-loops and duplicates removed, sorted."""
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    e = np.sort(e, axis=1)
    e = e[e[:, 0] != e[:, 1]]
    return np.unique(e, axis=0) if len(e) else np.zeros((0, 2), dtype=np.int64)


@contextlib.contextmanager
def _quiet_stdout():
    """Silence fd 1 (the pygel3d C++ code prints progress with printf)."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):  # no real fd 1 (e.g. some test runners): nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def _simplify(vertices: np.ndarray, faces: np.ndarray, keep_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Quadric simplification (pygel3d); returns the simplified (vertices, faces)."""
    from pygel3d import hmesh

    m = hmesh.Manifold.from_triangles(vertices, faces)
    hmesh.quadric_simplify(m, keep_fraction)
    m.cleanup()
    pos = np.array(m.positions(), dtype=np.float64)
    tris = []
    for f in m.faces():
        vs = list(m.circulate_face(f, mode="v"))
        if len(vs) == 3:
            tris.append(vs)
    return pos, np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def _cluster(
    vertices: np.ndarray, faces: np.ndarray, target: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxel-grid vertex clustering to about ``target`` clusters.

    returns : cluster positions (C, 3), cluster edges (E, 2), vertex → cluster (V,)
    """
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    h = np.sqrt(max(area, 1e-12) / target)
    for _ in range(4):  # rescale the cell once or twice so that the count lands near the target
        key = np.floor((vertices - vertices.min(axis=0)) / h).astype(np.int64)
        _, cluster = np.unique(key, axis=0, return_inverse=True)
        count = int(cluster.max()) + 1
        if 0.8 * target <= count <= 1.1 * target:
            break
        h *= np.sqrt(count / target)
    cluster = cluster.ravel()
    counts = np.bincount(cluster, minlength=count).astype(np.float64)
    pos = np.stack([np.bincount(cluster, weights=vertices[:, d], minlength=count) for d in range(3)], 1)
    pos /= counts[:, None]
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return pos, canonical_edges(cluster[e]), cluster


def _graph_from_edges(positions: np.ndarray, edges: np.ndarray):
    from pygel3d import graph

    g = graph.Graph()
    for p in positions:
        g.add_node(p)
    for a, b in edges:
        g.connect_nodes(int(a), int(b))
    return g


def curve_skeleton(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    grow_thresh: int = 64,
    max_vertices: int = 10000,
    simplify: str = "cluster",
    seed: int | None = 1,
) -> CurveSkeleton:
    """Local-separator curve skeleton of a triangle mesh, with the vertex → node map.

    vertices     : (V, 3) float64 — metres
    faces        : (F, 3) int64
    grow_thresh  : MSLS separator growth limit (larger = coarser and faster)
    max_vertices : meshes with more vertices are reduced to about this many graph nodes first
    simplify     : "cluster" (voxel-grid vertex clustering, default) or "quadric" (see the module docstring)
    seed         : run MSLS seeded on one thread (reproducible, see ``serial_pygel``); None = as pygel3d
                   ships it (all cores, a different skeleton each call)
    returns      : ``CurveSkeleton`` (not yet cleaned: may have cycles or several components)
    """
    from pygel3d import graph

    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise ShapeError(
            f"curve_skeleton: vertices (V, 3) and faces (F, 3) expected, got {V.shape}, {F.shape}"
        )
    if len(V) < 4 or len(F) < 2:
        raise InputError(f"mesh has {len(V)} vertices and {len(F)} faces: too small for a skeleton")
    if simplify not in ("cluster", "quadric"):
        raise InputError(f"simplify must be 'cluster' or 'quadric', got {simplify!r}")
    work_V = V
    vertex_work = None  # exact vertex → work-node map when clustering
    if len(V) > max_vertices and simplify == "cluster":
        work_V, work_E, vertex_work = _cluster(V, F, max_vertices)
        log.info("clustered %d → %d vertices for the curve skeleton", len(V), len(work_V))
    elif len(V) > max_vertices:
        work_V, work_F = _simplify(V, F, max_vertices / len(V))
        work_E = canonical_edges(np.concatenate([work_F[:, [0, 1]], work_F[:, [1, 2]], work_F[:, [2, 0]]]))
        log.info("simplified %d → %d vertices for the curve skeleton", len(V), len(work_V))
    else:
        work_E = canonical_edges(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]))
    serial = serial_pygel(seed) if seed is not None else contextlib.nullcontext(False)
    with _quiet_stdout(), serial as reproducible:
        g = _graph_from_edges(work_V, work_E)
        skel, mapping = graph.MSLS_skeleton_and_map(g, grow_thresh=grow_thresh)
    node_ids = np.asarray(list(skel.nodes()), dtype=np.int64)
    positions_all = np.asarray(skel.positions(), dtype=np.float64)
    if node_ids.size == 0:
        raise InputError(
            f"no curve skeleton found for the tracked mesh ({len(V)} vertices, {len(F)} faces): too small or "
            "degenerate (check the source frame's mask and depth range)"
        )
    work_node = np.asarray(mapping, dtype=np.int64)[: len(work_V)]
    # Compact node indices (some may be unused after MSLS merges).
    remap = -np.ones(max(positions_all.shape[0], int(node_ids.max(initial=0)) + 1), dtype=np.int64)
    remap[node_ids] = np.arange(len(node_ids))
    edges = []
    for n in node_ids:
        for k in skel.neighbors(int(n)):
            edges.append((remap[n], remap[k]))
    edges = canonical_edges(np.asarray(edges, dtype=np.int64).reshape(-1, 2))
    bad = (work_node < 0) | (work_node >= len(remap))
    work_node = np.where(bad, -1, remap[np.clip(work_node, 0, len(remap) - 1)])
    if np.any(work_node < 0):  # unmapped vertices: take the nearest node
        miss = work_node < 0
        _, nearest = cKDTree(positions_all[node_ids]).query(work_V[miss])
        work_node[miss] = nearest
    if work_V is V:
        vertex_node = work_node
    elif vertex_work is not None:
        vertex_node = work_node[vertex_work]
    else:
        _, nearest = cKDTree(work_V).query(V)
        vertex_node = work_node[nearest]
    log.info("curve skeleton: %d nodes, %d edges", len(node_ids), len(edges))
    return CurveSkeleton(
        node_positions=positions_all[node_ids],
        edges=edges,
        vertex_node=vertex_node.astype(np.int64),
        reproducible=bool(reproducible),
    )
