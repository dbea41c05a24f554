"""Clean a raw curve skeleton into one tree: merge cycles, connect components, prune short leaf branches.

Order: cycles are contracted first (each biconnected block with a cycle becomes one node), then disjoint
components are joined by their nearest node pairs (a minimum spanning tree over components), then leaf
branches of at most ``max_prune_nodes`` nodes are removed (repeated until none is left). Vertices of removed or
merged nodes move to the node that absorbs them, so the vertex → node map stays complete.
"""

from __future__ import annotations

import logging

import networkx as nx
import numpy as np
from scipy.sparse.csgraph import minimum_spanning_tree
from scipy.spatial.distance import cdist

from transfer4d.skeleton.curve_skeleton import CurveSkeleton, canonical_edges

log = logging.getLogger(__name__)


def _relabel(
    positions: np.ndarray, edges: np.ndarray, vertex_node: np.ndarray, owner: np.ndarray
) -> CurveSkeleton:
    """Collapse nodes by ``owner`` (N,) → representative index; positions averaged by vertex count."""
    reps, new_index = np.unique(owner, return_inverse=True)
    counts = np.bincount(vertex_node, minlength=len(positions)).astype(np.float64) + 1e-3
    new_pos = np.zeros((len(reps), 3))
    np.add.at(new_pos, new_index, positions * counts[:, None])
    new_pos /= np.bincount(new_index, weights=counts)[:, None]
    new_edges = canonical_edges(new_index[edges]) if len(edges) else np.zeros((0, 2), dtype=np.int64)
    return CurveSkeleton(node_positions=new_pos, edges=new_edges, vertex_node=new_index[vertex_node])


def merge_cycles(skel: CurveSkeleton) -> CurveSkeleton:
    """Contract every biconnected block that contains a cycle into a single node."""
    g = nx.Graph()
    g.add_nodes_from(range(skel.num_nodes))
    g.add_edges_from(map(tuple, skel.edges))
    owner = np.arange(skel.num_nodes)
    merged = 0
    # Blocks sharing a cut vertex must end up in one node: union them through the owner array.
    parent = np.arange(skel.num_nodes)

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for block in nx.biconnected_components(g):
        if len(block) > 2:
            block = list(block)
            root = find(block[0])
            for b in block[1:]:
                parent[find(b)] = root
            merged += 1
    if merged == 0:
        return skel
    owner = np.array([find(i) for i in range(skel.num_nodes)])
    log.debug("merged %d cycles", merged)
    return _relabel(skel.node_positions, skel.edges, skel.vertex_node, owner)


def connect_components(skel: CurveSkeleton) -> CurveSkeleton:
    """Join disjoint components with edges between their nearest nodes (MST over components)."""
    g = nx.Graph()
    g.add_nodes_from(range(skel.num_nodes))
    g.add_edges_from(map(tuple, skel.edges))
    comps = [np.fromiter(c, dtype=np.int64) for c in nx.connected_components(g)]
    if len(comps) <= 1:
        return skel
    k = len(comps)
    dist = np.zeros((k, k))
    pair = {}
    P = skel.node_positions
    for a in range(k):
        for b in range(a + 1, k):
            d = cdist(P[comps[a]], P[comps[b]])
            i, j = np.unravel_index(np.argmin(d), d.shape)
            dist[a, b] = d[i, j] + 1e-12
            pair[(a, b)] = (comps[a][i], comps[b][j])
    mst = minimum_spanning_tree(dist).tocoo()
    new = [pair[(min(a, b), max(a, b))] for a, b in zip(mst.row, mst.col, strict=True)]
    edges = canonical_edges(np.concatenate([skel.edges, np.asarray(new, dtype=np.int64).reshape(-1, 2)]))
    log.debug("connected %d components", k)
    return CurveSkeleton(node_positions=P, edges=edges, vertex_node=skel.vertex_node)


def prune_leaf_branches(skel: CurveSkeleton, *, max_prune_nodes: int = 3) -> CurveSkeleton:
    """Remove leaf branches (leaf … up to a branch node, exclusive) of ≤ ``max_prune_nodes`` nodes,
    repeatedly."""
    owner = np.arange(skel.num_nodes)
    edges = skel.edges
    while True:
        alive = np.unique(owner)
        g = nx.Graph()
        g.add_nodes_from(alive)
        g.add_edges_from(map(tuple, edges))
        deg = dict(g.degree())
        if not any(d >= 3 for d in deg.values()):
            break
        removed_any = False
        for leaf in [n for n, d in deg.items() if d == 1]:
            path = [leaf]
            prev, cur = None, leaf
            while True:
                nxt = [m for m in g.neighbors(cur) if m != prev]
                if len(nxt) != 1:
                    break
                prev, cur = cur, nxt[0]
                if deg[cur] != 2:
                    break
                path.append(cur)
            if deg.get(cur, 0) >= 3 and len(path) <= max_prune_nodes:
                for n in path:
                    owner[owner == n] = cur
                removed_any = True
                break  # degrees changed: recompute
        if not removed_any:
            break
        edges = canonical_edges(owner[edges])
    if np.array_equal(owner, np.arange(skel.num_nodes)):
        return skel
    return _relabel(skel.node_positions, skel.edges, skel.vertex_node, owner)


def clean_skeleton(skel: CurveSkeleton, *, max_prune_nodes: int = 3) -> CurveSkeleton:
    """Cycles merged, components connected, short leaf branches pruned: one tree (see module docstring)."""
    out = merge_cycles(skel)
    out = connect_components(out)
    out = merge_cycles(out)  # connecting never makes cycles, but a tree check is cheap
    out = prune_leaf_branches(out, max_prune_nodes=max_prune_nodes)
    if len(out.edges) != out.num_nodes - 1:
        raise AssertionError(f"cleaned skeleton is not a tree: {out.num_nodes} nodes, {len(out.edges)} edges")
    log.info("cleaned skeleton: %d nodes (%d leaves)", out.num_nodes, int(np.sum(out.degrees() == 1)))
    return out
