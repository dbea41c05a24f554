"""Joints and bones from a cleaned, split curve skeleton; root choice and orientation; vertex → bone labels.

Joints are the functional nodes (leaves, branch nodes) plus the split nodes; a bone joins consecutive joints
along a curve and owns the curve nodes between them. The root is the most central joint: the one whose largest
path length (along bones, in metres) to any other joint is smallest. Bones point away from the root; joints are
ordered breadth-first from it, so parents precede children.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, shortest_path

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class JointTree:
    """Oriented skeleton tree.

    joint_node      : (J,) int64 — skeleton node of each joint
    joint_positions : (J, 3) float64 — rest positions (metres)
    joint_parents   : (J,) int64 — −1 for the root (joint 0); parents precede children
    bone_joints     : (B, 2) int64 — (parent joint, child joint) of each bone; bone b ends at joint b + 1
    bone_nodes      : tuple of B (L_b,) int64 arrays — curve nodes of each bone (its interior and its
                      child-end node); the vertices of a split node go to the bone after it along its curve,
                      functional nodes are shared and labelled per vertex (nearest bone)
    vertex_bone     : (V,) int64 — bone label of each vertex
    """

    joint_node: np.ndarray
    joint_positions: np.ndarray
    joint_parents: np.ndarray
    bone_joints: np.ndarray
    bone_nodes: tuple
    vertex_bone: np.ndarray

    @property
    def num_bones(self) -> int:
        return int(self.bone_joints.shape[0])


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances (n, k) from points p (n, 3) to k segments a–b (k, 3)."""
    ab = b - a
    denom = np.maximum((ab * ab).sum(-1), 1e-18)
    t = np.clip(np.einsum("nkc,kc->nk", p[:, None, :] - a[None], ab) / denom, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(p[:, None, :] - closest, axis=-1)


def build_joint_tree(
    node_positions: np.ndarray,
    curves: list[np.ndarray],
    curve_splits: list[list[int]],
    vertex_node: np.ndarray,
    vertices: np.ndarray,
) -> JointTree:
    """Assemble the oriented joint tree.

    node_positions : (N, 3) — placed joint positions of all skeleton nodes
    curves         : node paths between functional nodes (``split.functional_curves``)
    curve_splits   : per curve, indices into the path where it is split (``split.split_curve``)
    vertex_node    : (V,) node of each vertex
    vertices       : (V, 3) rest vertex positions (for labelling vertices of shared joint nodes)
    """
    P = np.asarray(node_positions, dtype=np.float64)
    lab = np.asarray(vertex_node, dtype=np.int64)
    if not curves:  # a single node: one joint, one (degenerate) bone owning every vertex
        return _single_joint_tree(P, lab, vertices)
    # Segments between consecutive joints along each curve: (joint node a, joint node b, owned nodes).
    segments = []
    for path, cuts in zip(curves, curve_splits, strict=True):
        idx = [0, *cuts, len(path) - 1]
        for s in range(len(idx) - 1):
            lo, hi = idx[s], idx[s + 1]
            if hi == lo:
                continue
            segments.append((int(path[lo]), int(path[hi]), path[lo : hi + 1], s > 0))
    joint_nodes = sorted({s[0] for s in segments} | {s[1] for s in segments})
    jindex = {n: i for i, n in enumerate(joint_nodes)}
    J = len(joint_nodes)
    a = np.array([jindex[s[0]] for s in segments])
    b = np.array([jindex[s[1]] for s in segments])
    length = np.linalg.norm(P[[s[0] for s in segments]] - P[[s[1] for s in segments]], axis=1) + 1e-9
    adj = coo_matrix((np.r_[length, length], (np.r_[a, b], np.r_[b, a])), shape=(J, J)).tocsr()
    dist = shortest_path(adj, directed=False)
    root = int(np.argmin(dist.max(axis=1)))
    order, pred = breadth_first_order(adj, root, directed=False, return_predecessors=True)
    new_of_old = np.empty(J, dtype=np.int64)
    new_of_old[order] = np.arange(J)
    parents = np.where(pred[order] < 0, -1, new_of_old[np.maximum(pred[order], 0)])
    parents[0] = -1
    joint_node = np.asarray(joint_nodes, dtype=np.int64)[order]
    # Bone b ends at joint b+1 (each non-root joint has exactly one parent bone).
    seg_of_child = {}
    split_node_bone = {}  # split node → the bone of the piece after it along its curve
    for s, (na, nb, nodes, starts_at_split) in enumerate(segments):
        ja, jb = new_of_old[jindex[na]], new_of_old[jindex[nb]]
        child = jb if parents[jb] == ja else ja
        seg_of_child[int(child)] = (s, nodes if child == jb else nodes[::-1])
        if starts_at_split:
            split_node_bone[int(na)] = int(child) - 1
    bone_joints = np.stack([parents[1:], np.arange(1, J)], axis=1).astype(np.int64)
    bone_nodes = tuple(seg_of_child[j][1][1:] for j in range(1, J))  # exclude the parent-end node
    # Vertex labels: nodes owned by exactly one bone label their vertices; shared nodes (joints) per vertex.

    node_bone = -np.ones(len(P), dtype=np.int64)
    for bi, nodes in enumerate(bone_nodes):
        interior = nodes[:-1]
        node_bone[interior] = bi
    # A split node's vertices go with the piece after it, as the split cost (``split.split_curve``: the pieces
    # path[..r−1] and path[r..]) counted them; labelling them by distance instead gave a short limb's bone the
    # cut node's vertices too (a bear's tail bone was then mostly rump).
    for node, bi in split_node_bone.items():
        node_bone[node] = bi
    vertex_bone = node_bone[lab]
    X = np.asarray(vertices, dtype=np.float64)
    jpos = P[joint_node]
    incident = [[] for _ in range(J)]
    for bi, (pj, cj) in enumerate(bone_joints):
        incident[pj].append(bi)
        incident[cj].append(bi)
    node_joint = -np.ones(len(P), dtype=np.int64)
    node_joint[joint_node] = np.arange(J)
    shared = np.flatnonzero((vertex_bone < 0) & (node_joint[lab] >= 0))
    for j in np.unique(node_joint[lab[shared]]):
        vs = shared[node_joint[lab[shared]] == j]
        bones = np.asarray(incident[j])
        d = _point_segment_distance(X[vs], jpos[bone_joints[bones, 0]], jpos[bone_joints[bones, 1]])
        vertex_bone[vs] = bones[np.argmin(d, axis=1)]
    rest = np.flatnonzero(vertex_bone < 0)  # nodes not on any curve (should not happen): nearest bone
    if len(rest):
        d = _point_segment_distance(X[rest], jpos[bone_joints[:, 0]], jpos[bone_joints[:, 1]])
        vertex_bone[rest] = np.argmin(d, axis=1)
    log.info("joint tree: %d joints, %d bones, root at node %d", J, J - 1, joint_node[0])
    return JointTree(
        joint_node=joint_node,
        joint_positions=jpos,
        joint_parents=parents.astype(np.int64),
        bone_joints=bone_joints,
        bone_nodes=bone_nodes,
        vertex_bone=vertex_bone,
    )


def _single_joint_tree(P: np.ndarray, lab: np.ndarray, vertices: np.ndarray) -> JointTree:
    """Degenerate skeleton (one node): a root and one child joint along the main axis, one bone."""
    X = np.asarray(vertices, dtype=np.float64)
    c = X.mean(axis=0)
    _, _, Vt = np.linalg.svd(X - c, full_matrices=False)
    ext = (X - c) @ Vt[0]
    pos = np.stack([c + ext.min() * Vt[0], c + ext.max() * Vt[0]])
    return JointTree(
        joint_node=np.zeros(2, dtype=np.int64),
        joint_positions=pos,
        joint_parents=np.array([-1, 0], dtype=np.int64),
        bone_joints=np.array([[0, 1]], dtype=np.int64),
        bone_nodes=(np.arange(len(P)),),
        vertex_bone=np.zeros(len(lab), dtype=np.int64),
    )
