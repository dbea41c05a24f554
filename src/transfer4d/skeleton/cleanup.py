"""Clean a raw curve skeleton into one tree: merge cycles, connect components, prune short leaf branches.

Order: cycles are contracted first (each biconnected block with a cycle becomes one node), then disjoint
components are joined by their nearest node pairs (a minimum spanning tree over components), then leaf
branches of at most ``max_prune_nodes`` nodes are removed (repeated until none is left). Vertices of removed or
merged nodes move to the node that absorbs them, so the vertex → node map stays complete.

After joint placement, ``prune_spurs`` removes the leaf branches that do not stick out of the body: a partial
view's ragged silhouette and a flat ear seen edge-on give the curve skeleton many short side branches (13 of
the 18 leaves on a real elephant seen from the front were 2–15 cm spurs off a 10 cm-thick body), and each
would become a bone, a leaf joint and a helper joint that a target cannot host.
"""

from __future__ import annotations

import logging

import networkx as nx
import numpy as np
from scipy.sparse.csgraph import minimum_spanning_tree
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from transfer4d.skeleton.curve_skeleton import CurveSkeleton, canonical_edges
from transfer4d.skeleton.split import NodeMoments, rigid_cost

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
            path, cur = _leaf_branch(g, deg, leaf)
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


def node_radii(node_positions: np.ndarray, vertex_node: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(N,) local thickness: median distance (m) of each node's vertices to the node.

    Nodes with no vertex of their own (junctions made by merging) take the radius of the nearest node that has.
    """
    P = np.asarray(node_positions, dtype=np.float64)
    lab = np.asarray(vertex_node, dtype=np.int64)
    d = np.linalg.norm(np.asarray(vertices, dtype=np.float64) - P[lab], axis=1)
    order = np.argsort(lab, kind="stable")
    starts = np.searchsorted(lab[order], np.arange(len(P) + 1))
    radius = np.full(len(P), np.nan)
    for n in np.flatnonzero(np.diff(starts) > 0):
        radius[n] = np.median(d[order[starts[n] : starts[n + 1]]])
    known = np.flatnonzero(np.isfinite(radius))
    if known.size == 0:
        return np.zeros(len(P))
    missing = np.flatnonzero(~np.isfinite(radius))
    if missing.size:
        _, nearest = cKDTree(P[known]).query(P[missing])
        radius[missing] = radius[known[nearest]]
    return radius


def _set_cost(moments: NodeMoments, owner: np.ndarray, nodes) -> tuple[float, float]:
    """(vertex count, rigid residual cost) of the vertices now owned by ``nodes``."""
    members = np.flatnonzero(np.isin(owner, np.asarray(list(nodes))))
    parts = [a[members].sum(axis=0) for a in (moments.count, moments.sx, moments.sxx, moments.sy,
                                              moments.syy, moments.sxy)]  # fmt: skip
    return float(parts[0]), float(rigid_cost(*parts))


# A branch whose own motion is this many times ``min_misfit_m`` away from the body's moves on its own whatever ε
# says (5 × the default 0.002: 1% of the body's size, RMS): ε compares the branch's misfit with the junction
# region's own residual, which a large, bending body inflates. The real chicken from the side had branches at
# 6.2–10× the threshold with ε 0.02–0.11 cut one after the other, down to a single bone; at 3× a 98-vertex
# branch of the gallop from 45° (3.8×) stayed too and stretched its transfers (wolf 1.49× → 3.14×).
STRONG_MOTION_FACTOR = 5.0


def _moves_on_its_own(
    moments: NodeMoments, owner: np.ndarray, path: list[int], junction: int, g: nx.Graph, eps_keep: float,
    min_misfit_m: float,
) -> bool:
    """Whether the branch ``path`` moves against its junction region (junction + its other neighbours): its
    misfit is above ``min_misfit_m`` and cutting it pays as a motion split would (ε > ``eps_keep``), or its
    misfit is above ``STRONG_MOTION_FACTOR`` × ``min_misfit_m``."""
    body = {junction, *(m for m in g.neighbors(junction) if m not in path)}
    n_branch, rc_branch = _set_cost(moments, owner, path)
    _, rc_body = _set_cost(moments, owner, body)
    _, rc_all = _set_cost(moments, owner, [*path, *body])
    if n_branch == 0 or rc_all <= 0:
        return False
    # What one rigid motion of branch + body costs beyond two, per branch vertex: how far the branch's own
    # motion is from the body's. Tracking noise moves a spur by millimetres; a wagging tail by centimetres.
    misfit_m = np.sqrt(max(rc_all - rc_body - rc_branch, 0.0) / n_branch)
    if min_misfit_m > 0 and misfit_m > STRONG_MOTION_FACTOR * min_misfit_m:
        return True
    return misfit_m > min_misfit_m and 1.0 - (rc_branch + rc_body) / rc_all > eps_keep


def _body_radius(g: nx.Graph, radius: np.ndarray, junction: int, path: list[int]) -> float:
    """Thickness of the body where a branch joins it: the largest radius of the junction and its other
    neighbours (a junction node made of a few vertices under-reports it: a 4 cm radius on a 10 cm-thick neck)."""
    return float(max(radius[junction], *(radius[m] for m in g.neighbors(junction) if m not in path)))


def _leaf_branch(g: nx.Graph, deg: dict, leaf: int) -> tuple[list[int], int]:
    """Nodes from ``leaf`` up to (excluding) the first node of degree ≠ 2, and that node."""
    path, prev, cur = [leaf], None, leaf
    while True:
        nxt = [m for m in g.neighbors(cur) if m != prev]
        if len(nxt) != 1:
            return path, cur
        prev, cur = cur, nxt[0]
        if deg[cur] != 2:
            return path, cur
        path.append(cur)


def prune_spurs(
    skel: CurveSkeleton,
    vertices: np.ndarray,
    *,
    spur_protrusion: float = 2.0,
    moments: NodeMoments | None = None,
    eps_keep: float = 0.2,
    min_misfit_m: float = 0.0,
) -> tuple[CurveSkeleton, np.ndarray, dict]:
    """Remove the leaf branches that stick out of the body by less than ``spur_protrusion`` × their own
    thickness, unless they move on their own.

    skel     : tree with *placed* node positions (after ``joints.place_joints``)
    vertices : (V, 3) rest vertices, metres
    moments  : ``split.NodeMoments`` of ``skel``'s nodes, for the motion test (None: geometry alone)
    A branch's length L runs along its nodes from the junction to the leaf; it sticks out of the body by
    L − r_body, measured in its own thickness r_branch (``node_radii``: the largest of the junction and its
    other neighbours, and the median
    along the branch). A limb sticks out by more than it is thick (a synthetic bear's stubby legs and tail:
    2.4–7×), a spur off a ragged silhouette does not (a real elephant seen from the front: −1.6–1.1×, its legs
    and trunk 16–22×). A short branch that moves against the body (a stubby tail wagging) is a limb all the
    same: it stays when cutting it from its junction and the junction's other neighbours pays as a motion split
    would (ε > ``eps_keep``, ``split.split_curve``'s test) and its motion is more than ``min_misfit_m`` (RMS
    per branch vertex) from the body's (measured: real elephant spurs ≤ 0.0017 × diagonal, moving synthetic
    bear limbs ≥ 0.0025 ×). The least protruding branch goes first and degrees are recomputed, because
    removing one spur can turn its junction into the middle of a longer limb. Surviving nodes keep their
    positions; a pruned branch's vertices go to its junction. Returns the pruned tree, the kept nodes' indices
    in ``skel`` and a report.
    """
    radius = node_radii(skel.node_positions, skel.vertex_node, vertices)
    P = skel.node_positions
    owner = np.arange(skel.num_nodes)
    g = nx.Graph()
    g.add_nodes_from(range(skel.num_nodes))
    g.add_edges_from(map(tuple, skel.edges))
    removed = []
    while True:
        deg = dict(g.degree())
        if not any(d >= 3 for d in deg.values()):
            break
        best = None
        for leaf in [n for n, d in deg.items() if d == 1]:
            path, junction = _leaf_branch(g, deg, leaf)
            if deg[junction] < 3:
                continue
            chain = np.asarray([*path, junction])
            length = float(np.linalg.norm(np.diff(P[chain], axis=0), axis=1).sum())
            ratio = (length - _body_radius(g, radius, junction, path)) / max(float(np.median(radius[path])), 1e-12)
            if ratio >= spur_protrusion or (best is not None and ratio >= best[0]):
                continue
            if moments is not None and _moves_on_its_own(
                moments, owner, path, junction, g, eps_keep, min_misfit_m
            ):
                continue
            best = (ratio, path, junction, length)
        if best is None:
            break
        ratio, path, junction, length = best
        for n in path:
            owner[owner == n] = junction
        g.remove_nodes_from(path)
        removed.append({"nodes": len(path), "length_m": length, "protrusion": ratio})
    report = {"spurs_removed": len(removed), "spur_lengths_m": [r["length_m"] for r in removed]}
    if not removed:
        return skel, np.arange(skel.num_nodes), report
    reps, new_index = np.unique(owner, return_inverse=True)
    edges = canonical_edges(new_index[skel.edges])
    log.info("pruned %d spurs (leaf branches sticking out < %.1f× their thickness)", len(removed), spur_protrusion)
    pruned = CurveSkeleton(node_positions=P[reps], edges=edges, vertex_node=new_index[skel.vertex_node])
    return pruned, reps, report
