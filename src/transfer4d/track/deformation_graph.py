"""Embedded deformation graph on the incomplete source mesh.

Construction (``build_deformation_graph``):

1. **Nodes** — farthest-point sampling per connected piece of the mesh until every vertex lies within
   ``sigma_m`` (Euclidean) of a node of its own piece (σ-coverage with near-minimal node count).
2. **Geodesic Voronoi cells** — one multi-source Dijkstra on the mesh edge graph (edge lengths in metres,
   ``scipy.sparse.csgraph.dijkstra(min_only=True)``) labels each vertex with its geodesically nearest node.
3. **Edges** — two nodes are neighbours when their cells touch along a mesh edge (their influence regions
   overlap along the surface, so legs that nearly touch in space but not along the mesh stay unlinked). A node
   keeps at most ``max_neighbours`` (8) edges: an edge survives when it is among the ``max_neighbours``
   shortest of both its ends.
4. **Skinning** — each vertex is bound to the ≤4 nearest (Euclidean) nodes among its cell's node and that
   node's graph neighbours, with w ∝ exp(−‖v − g‖² / (2σ²)), normalised.
5. **Bridges** (``bridge_edges``) — the mesh of one object seen from one side often falls into pieces at depth
   steps (a trunk in front of the chest, a foot below a belly). Steps 3–4 leave such a piece a graph of its own:
   no ARAP term holds it to the body, and where its data is thin it drifts (on a real gallop seen from the front,
   a front leg cut off under the head, 645 of 34k vertices, ended 1.7 m from the animal). The pieces are linked
   into one graph along a minimum spanning tree of the pieces (piece-to-piece distance: their nearest two nodes),
   by the ``bridge_links`` nearest node pairs of each linked pair. Bridges are ARAP edges only (skinning, step 4,
   stays within each piece), and weak ones (``bridge_weight``, 0.1 × a geodesic edge's weight): they are a guess
   at how the pieces join, and at full weight a swinging foot bridged to the belly was dragged by it.

Deformation of a point bound to nodes j with weights w_j: ``v' = Σ_j w_j (R_j (v − g_j) + g_j + T_j)``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from transfer4d.errors import InputError, ShapeError

log = logging.getLogger(__name__)

__all__ = [
    "DeformationGraph",
    "bridge_edges",
    "build_deformation_graph",
    "deform_normals",
    "deform_points",
    "deform_points_and_normals",
    "farthest_point_cover",
    "geodesic_cells",
    "skin_to_cells",
]

MAX_INFLUENCES = 4


@dataclass(frozen=True)
class DeformationGraph:
    """Embedded deformation graph on the source mesh.

    node_positions : (N, 3) float64 — metres, camera frame of the source frame
    node_edges     : (E, 2) int64 — node pairs, i < j: ≤ 8 geodesic neighbours per node, then the bridges between
                     pieces of the mesh (module docstring, step 5)
    vertex_nodes   : (V, 4) int64 — the ≤4 nodes influencing each vertex (-1 = unused)
    vertex_weights : (V, 4) float64 — rows sum to 1 (0 where unused)
    node_vertex    : (N,) int64 — the mesh vertex each node sits on
    sigma_m        : node spacing / Gaussian width in metres
    edge_weights   : (E,) float64 — ARAP weight of each edge: 1, and ``bridge_weight`` on the bridges (None: all 1).
                     The tracker's alone: ``track.npz`` keeps the edges, not their weights
    """

    node_positions: np.ndarray
    node_edges: np.ndarray
    vertex_nodes: np.ndarray
    vertex_weights: np.ndarray
    node_vertex: np.ndarray
    sigma_m: float
    edge_weights: np.ndarray | None = None

    @property
    def num_nodes(self) -> int:
        return self.node_positions.shape[0]

    @property
    def arap_weights(self) -> np.ndarray:
        """(E,) float64 ARAP weight of each edge (``edge_weights``, or 1 where none are given)."""
        if self.edge_weights is None:
            return np.ones(self.node_edges.shape[0])
        return np.asarray(self.edge_weights, dtype=np.float64)


@njit(cache=True)
def _fps(points, sigma, start):
    """Farthest-point sampling until the covering radius is ≤ sigma. points (n, 3); returns chosen indices."""
    n = points.shape[0]
    dist = np.full(n, np.inf)
    chosen = np.empty(n, dtype=np.int64)
    k = 0
    cur = start
    while True:
        chosen[k] = cur
        k += 1
        px, py, pz = points[cur, 0], points[cur, 1], points[cur, 2]
        best = -1.0
        arg = 0
        for i in range(n):
            dx = points[i, 0] - px
            dy = points[i, 1] - py
            dz = points[i, 2] - pz
            d = dx * dx + dy * dy + dz * dz
            if d < dist[i]:
                dist[i] = d
            if dist[i] > best:
                best = dist[i]
                arg = i
        if best <= sigma * sigma or k == n:
            break
        cur = arg
    return chosen[:k]


def farthest_point_cover(points: np.ndarray, sigma_m: float) -> np.ndarray:
    """Indices of points chosen by farthest-point sampling so that every point is within ``sigma_m`` of one.

    points  : (n, 3) float64 metres
    returns : (k,) int64 indices into ``points`` (the first is the point nearest the centroid)
    """
    P = np.ascontiguousarray(points, dtype=np.float64)
    if P.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    start = int(np.argmin(((P - P.mean(axis=0)) ** 2).sum(axis=1)))
    return _fps(P, float(sigma_m), start)


def mesh_edge_graph(vertices: np.ndarray, faces: np.ndarray):
    """Symmetric sparse (V, V) csr matrix of mesh edge lengths (metres)."""
    F = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.sort(e, axis=1)
    n = vertices.shape[0]
    key = np.unique(e[:, 0] * n + e[:, 1])  # 1-D keys: np.unique(axis=0) sorts rows ~10× slower
    e = np.stack([key // n, key % n], axis=1)
    length = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    length = np.maximum(length, 1e-12)  # zero weights would read as missing edges
    g = coo_matrix((np.r_[length, length], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n))
    return g.tocsr(), e


def geodesic_cells(vertices: np.ndarray, edge_graph, sigma_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 1–2 of ``build_deformation_graph``: farthest-point σ-coverage nodes in every connected piece of a
    mesh, and the geodesic Voronoi cell of every vertex (one multi-source Dijkstra along the mesh edges).

    vertices   : (V, 3) metres
    edge_graph : (V, V) sparse mesh edge lengths (``mesh_edge_graph``; a vertex in no edge is a piece alone)
    returns    : node_vertex (N,) int64 — the vertex each node sits on; cell (V,) int64 — node index 0 … N − 1;
                 piece (V,) int — the connected piece of each vertex
    """
    n_comp, comp = connected_components(edge_graph, directed=False)
    order = np.argsort(comp, kind="stable")
    bounds = np.searchsorted(comp[order], np.arange(n_comp + 1))
    pieces = [order[bounds[k] : bounds[k + 1]] for k in range(n_comp)]
    node_vertex = np.concatenate([p[farthest_point_cover(vertices[p], sigma_m)] for p in pieces]).astype(np.int64)
    _, _, source = dijkstra(edge_graph, directed=False, indices=node_vertex, min_only=True, return_predecessors=True)
    node_of_vertex = np.full(vertices.shape[0], -1, dtype=np.int64)
    node_of_vertex[node_vertex] = np.arange(node_vertex.size)
    cell = node_of_vertex[source]  # source is the vertex index of the nearest node
    if np.any(cell < 0):  # cannot happen: every piece has a node
        raise RuntimeError("deformation graph: a vertex is unreachable from every node")
    return node_vertex, cell, comp


def build_deformation_graph(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    sigma_m: float = 0.05,
    max_neighbours: int = 8,
    bridge_links: int = 3,
    bridge_weight: float = 0.1,
) -> DeformationGraph:
    """Build the embedded deformation graph of a mesh (see the module docstring for the method).

    Parameters
    ----------
    vertices : (V, 3) float64 metres
    faces    : (F, 3) int64
    sigma_m  : coverage radius and Gaussian skinning width, metres
    max_neighbours : most geodesic graph neighbours per node
    bridge_links   : node pairs linking two pieces of the mesh (step 5; 0: pieces stay separate graphs)
    bridge_weight  : ARAP weight of a bridge, relative to a geodesic edge's

    Returns
    -------
    DeformationGraph
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise ShapeError(f"vertices must be (V, 3), got {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3:
        raise ShapeError(f"faces must be (F, 3), got {F.shape}")
    if not sigma_m > 0:
        raise InputError(f"sigma must be > 0 m, got {sigma_m}")
    n_vert = V.shape[0]
    graph, mesh_edges = mesh_edge_graph(V, F)
    # 1–2. σ-coverage nodes per connected piece, and their geodesic Voronoi cells
    node_vertex, cell, _ = geodesic_cells(V, graph, sigma_m)
    node_pos = V[node_vertex].copy()

    # 3. edges between touching cells, ≤ max_neighbours per node (kept when in both ends' shortest lists)
    pairs = np.sort(cell[mesh_edges], axis=1)
    pairs = np.unique(pairs[pairs[:, 0] != pairs[:, 1]], axis=0)
    if pairs.shape[0]:
        length = np.linalg.norm(node_pos[pairs[:, 0]] - node_pos[pairs[:, 1]], axis=1)
        ends = np.r_[pairs[:, 0], pairs[:, 1]]
        o = np.lexsort((np.r_[length, length], ends))
        ends_sorted = ends[o]
        start = np.searchsorted(ends_sorted, ends_sorted, side="left")
        rank = np.arange(o.size) - start
        ok_end = np.zeros(o.size, dtype=bool)
        ok_end[o] = rank < max_neighbours
        keep = ok_end[: pairs.shape[0]] & ok_end[pairs.shape[0] :]
        node_edges = pairs[keep].astype(np.int64)
    else:
        node_edges = np.zeros((0, 2), dtype=np.int64)

    # 4. skinning: ≤4 nearest among the cell node and its neighbours
    vertex_nodes, w = skin_to_cells(V, cell, node_pos, node_edges, sigma_m)
    # 5. bridges between the pieces, after the skinning: they carry ARAP, not skin
    bridges = bridge_edges(node_pos, node_edges, links=bridge_links)
    edge_weights = np.r_[np.ones(node_edges.shape[0]), np.full(bridges.shape[0], float(bridge_weight))]
    node_edges = np.concatenate([node_edges, bridges])
    log.info(
        "deformation graph: %d nodes, %d edges (%d bridging pieces of the mesh; σ = %.3f m) on %d vertices",
        node_vertex.size,
        node_edges.shape[0],
        bridges.shape[0],
        sigma_m,
        n_vert,
    )
    return DeformationGraph(
        node_positions=node_pos,
        node_edges=node_edges,
        vertex_nodes=vertex_nodes,
        vertex_weights=w,
        node_vertex=node_vertex,
        sigma_m=float(sigma_m),
        edge_weights=edge_weights,
    )


def bridge_edges(node_positions: np.ndarray, node_edges: np.ndarray, *, links: int = 3) -> np.ndarray:
    """Edges that join a graph's connected pieces into one (step 5 of ``build_deformation_graph``).

    The pieces are joined along a minimum spanning tree, the distance between two pieces being that of their
    nearest two nodes; each tree edge gives the ``links`` nearest node pairs of its two pieces (more than one,
    so that the link holds the pieces' relative rotation too).

    node_positions : (N, 3) metres; node_edges : (E, 2) int64, the graph without bridges
    returns        : (B, 2) int64 node pairs, i < j, unique (empty when the graph is connected or links < 1)
    """
    from scipy.sparse.csgraph import minimum_spanning_tree
    from scipy.spatial import cKDTree

    none = np.zeros((0, 2), dtype=np.int64)
    if links < 1:
        return none
    N = node_positions.shape[0]
    e = np.asarray(node_edges, dtype=np.int64).reshape(-1, 2)
    adjacency = coo_matrix((np.ones(e.shape[0]), (e[:, 0], e[:, 1])), shape=(N, N))
    n_pieces, piece = connected_components(adjacency, directed=False)
    if n_pieces < 2:
        return none
    members = [np.flatnonzero(piece == k) for k in range(n_pieces)]
    trees = [cKDTree(node_positions[m]) for m in members]
    gap = np.zeros((n_pieces, n_pieces))
    for a in range(n_pieces):  # pieces are few (one per depth step): a loop over pairs is cheap
        for b in range(a + 1, n_pieces):
            gap[a, b] = trees[b].query(node_positions[members[a]])[0].min() + 1e-9  # 0 reads as "no edge"
    tree = minimum_spanning_tree(gap).tocoo()
    pairs = []
    for a, b in zip(tree.row, tree.col, strict=True):
        distance, nearest = trees[b].query(node_positions[members[a]])
        for i in np.argsort(distance, kind="stable")[:links]:
            pairs.append(sorted((int(members[a][i]), int(members[b][nearest[i]]))))
    return np.unique(np.asarray(pairs, dtype=np.int64).reshape(-1, 2), axis=0)


def skin_to_cells(
    vertices: np.ndarray, cell: np.ndarray, node_positions: np.ndarray, node_edges: np.ndarray, sigma_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Skinning of vertices to the ≤ 4 nearest (Euclidean) nodes among their cell's node and its graph
    neighbours, w ∝ exp(−‖v − g‖² / (2σ²)), normalised (step 4 of ``build_deformation_graph``).

    vertices       : (V, 3) metres
    cell           : (V,) int64 — the node whose geodesic cell holds each vertex
    node_positions : (N, 3); node_edges : (E, 2)
    returns        : vertex_nodes (V, 4) int64 (−1 = unused), vertex_weights (V, 4) float64, rows sum to 1
    """
    N = node_positions.shape[0]
    degree = np.bincount(node_edges.ravel(), minlength=N) if node_edges.size else np.zeros(N, dtype=np.int64)
    nbr = np.full((N, int(degree.max(initial=0)) + 1), -1, dtype=np.int64)
    nbr[:, 0] = np.arange(N)
    if node_edges.shape[0]:
        ends = np.r_[node_edges[:, 0], node_edges[:, 1]]
        other = np.r_[node_edges[:, 1], node_edges[:, 0]]
        o = np.argsort(ends, kind="stable")
        ends, other = ends[o], other[o]
        slot = np.arange(ends.size) - np.searchsorted(ends, ends, side="left")
        nbr[ends, slot + 1] = other
    cand = nbr[cell]  # (V, degree + 1)
    d2 = np.where(cand >= 0, ((vertices[:, None, :] - node_positions[np.maximum(cand, 0)]) ** 2).sum(-1), np.inf)
    k = min(MAX_INFLUENCES, cand.shape[1])
    pick = np.argsort(d2, axis=1)[:, :k]
    vertex_nodes = np.take_along_axis(cand, pick, axis=1)
    d2k = np.take_along_axis(d2, pick, axis=1)
    w = np.where(np.isfinite(d2k), np.exp(-(d2k - d2k[:, :1]) / (2.0 * sigma_m**2)), 0.0)
    w /= w.sum(axis=1, keepdims=True)
    vertex_nodes = np.where(w > 0, vertex_nodes, -1)
    if k < MAX_INFLUENCES:
        pad = MAX_INFLUENCES - k
        vertex_nodes = np.pad(vertex_nodes, ((0, 0), (0, pad)), constant_values=-1)
        w = np.pad(w, ((0, 0), (0, pad)))
    return vertex_nodes.astype(np.int64), w


@njit(cache=True)
def _deform(
    points, normals, point_nodes, point_weights, node_positions, rotations, translations, out_p, out_n
):
    n = points.shape[0]
    k_max = point_nodes.shape[1]
    for i in range(n):
        px = 0.0
        py = 0.0
        pz = 0.0
        nx = 0.0
        ny = 0.0
        nz = 0.0
        for k in range(k_max):
            j = point_nodes[i, k]
            w = point_weights[i, k]
            if j < 0 or w == 0.0:
                continue
            dx = points[i, 0] - node_positions[j, 0]
            dy = points[i, 1] - node_positions[j, 1]
            dz = points[i, 2] - node_positions[j, 2]
            R = rotations[j]
            px += w * (R[0, 0] * dx + R[0, 1] * dy + R[0, 2] * dz + node_positions[j, 0] + translations[j, 0])
            py += w * (R[1, 0] * dx + R[1, 1] * dy + R[1, 2] * dz + node_positions[j, 1] + translations[j, 1])
            pz += w * (R[2, 0] * dx + R[2, 1] * dy + R[2, 2] * dz + node_positions[j, 2] + translations[j, 2])
            if normals.shape[0] > 0:
                a = normals[i, 0]
                b = normals[i, 1]
                c = normals[i, 2]
                nx += w * (R[0, 0] * a + R[0, 1] * b + R[0, 2] * c)
                ny += w * (R[1, 0] * a + R[1, 1] * b + R[1, 2] * c)
                nz += w * (R[2, 0] * a + R[2, 1] * b + R[2, 2] * c)
        out_p[i, 0] = px
        out_p[i, 1] = py
        out_p[i, 2] = pz
        if normals.shape[0] > 0:
            length = np.sqrt(nx * nx + ny * ny + nz * nz)
            if length > 0:
                out_n[i, 0] = nx / length
                out_n[i, 1] = ny / length
                out_n[i, 2] = nz / length


def _as(a, dtype):
    return np.ascontiguousarray(a, dtype=dtype)


def deform_points(
    points: np.ndarray,
    point_nodes: np.ndarray,
    point_weights: np.ndarray,
    node_positions: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
) -> np.ndarray:
    """Apply the graph deformation: v' = Σ_j w_j (R_j (v − g_j) + g_j + T_j).

    points        : (n, 3) metres (positions at the source frame)
    point_nodes   : (n, k) int64 node indices (-1 = unused, weight must be 0)
    point_weights : (n, k) float64
    node_positions: (N, 3)
    rotations     : (N, 3, 3)
    translations  : (N, 3)
    returns       : (n, 3) float64
    """
    P = _as(points, np.float64)
    out = np.zeros_like(P)
    _deform(
        P,
        np.zeros((0, 3)),
        _as(point_nodes, np.int64),
        _as(point_weights, np.float64),
        _as(node_positions, np.float64),
        _as(rotations, np.float64),
        _as(translations, np.float64),
        out,
        np.zeros((0, 3)),
    )
    return out


def deform_points_and_normals(
    points, normals, point_nodes, point_weights, node_positions, rotations, translations
) -> tuple[np.ndarray, np.ndarray]:
    """``deform_points`` plus normals rotated by the blended Σ_j w_j R_j (renormalised); (n, 3) each."""
    P = _as(points, np.float64)
    out_p = np.zeros_like(P)
    out_n = np.zeros_like(P)
    _deform(
        P,
        _as(normals, np.float64),
        _as(point_nodes, np.int64),
        _as(point_weights, np.float64),
        _as(node_positions, np.float64),
        _as(rotations, np.float64),
        _as(translations, np.float64),
        out_p,
        out_n,
    )
    return out_p, out_n


def deform_normals(
    normals: np.ndarray, point_nodes: np.ndarray, point_weights: np.ndarray, rotations: np.ndarray
) -> np.ndarray:
    """Rotate normals with the blended node rotations and renormalise. Shapes as in ``deform_points``."""
    nodes = np.maximum(point_nodes, 0)
    R = np.einsum("nk,nkab->nab", point_weights, rotations[nodes])
    n = np.einsum("nab,nb->na", R, normals)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)
