"""Joint placement for incomplete (single-view) shapes: one sparse linear least-squares over all nodes.

    j_i* = argmin Σ_{v∈S_i} λ_cpp ‖(j_i − v) × n(v)‖² + λ_eucl ‖j_i − v‖²  +  λ_smooth Σ_{k∈N(i)} ‖j_i − j_k‖²

For a unit normal n, ‖(j − v) × n‖² = (j − v)ᵀ (I − n nᵀ)(j − v): the distance of j from the line through v
along
n. Points on the visible surface of a limb have normals through its axis, so this term pulls the node from the
visible surface to the medial axis; the Euclidean term keeps it near the data and the smoothness term keeps the
curve smooth. Each node gets a 3×3 data block A_i = Σ_v λ_cpp (I − n nᵀ) + λ_eucl I (built for all nodes at
once
with ``np.add.at``); the system (A + λ_smooth L ⊗ I₃) j = b is solved with one sparse factorisation.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from transfer4d.errors import ShapeError

log = logging.getLogger(__name__)


def place_joints(
    node_positions: np.ndarray,
    edges: np.ndarray,
    vertex_node: np.ndarray,
    vertices: np.ndarray,
    normals: np.ndarray,
    *,
    lambda_cpp: float = 0.8,
    lambda_eucl: float = 0.2,
    lambda_smooth: float = 200.0,
) -> np.ndarray:
    """Move skeleton nodes towards the medial axis of a partially seen surface.

    node_positions : (N, 3) float64 — initial node positions (metres); used only for nodes without vertices
    edges          : (E, 2) int64 — skeleton edges (the neighbourhoods N(i))
    vertex_node    : (V,) int64 — node of each vertex (the separator sets S_i)
    vertices       : (V, 3) float64 — metres
    normals        : (V, 3) float64 — unit vertex normals (orientation does not matter)
    returns        : (N, 3) float64 — placed joint positions, metres
    """
    P0 = np.asarray(node_positions, dtype=np.float64)
    X = np.asarray(vertices, dtype=np.float64)
    Nrm = np.asarray(normals, dtype=np.float64)
    lab = np.asarray(vertex_node, dtype=np.int64)
    E = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    N = P0.shape[0]
    if X.shape != Nrm.shape or X.shape[0] != lab.shape[0]:
        raise ShapeError(f"vertices {X.shape}, normals {Nrm.shape}, vertex_node {lab.shape} disagree on V")
    Nrm = Nrm / np.maximum(np.linalg.norm(Nrm, axis=1, keepdims=True), 1e-12)
    eye = np.eye(3)
    # Per-vertex quadric Q_v = λ_cpp (I − n nᵀ) + λ_eucl I; per-node sums of Q_v and Q_v v.
    Q = lambda_cpp * (eye[None] - Nrm[:, :, None] * Nrm[:, None, :]) + lambda_eucl * eye[None]
    A_blocks = np.zeros((N, 3, 3))
    np.add.at(A_blocks, lab, Q)
    b = np.zeros((N, 3))
    np.add.at(b, lab, np.einsum("vab,vb->va", Q, X))
    # Nodes without vertices: a weak pull to their initial position keeps the system non-singular.
    scale = max(float(np.trace(A_blocks, axis1=1, axis2=2).mean()) / 3.0, 1.0)
    weak = 1e-6 * scale
    A_blocks += weak * eye[None]
    b += weak * P0
    rows = np.repeat(np.arange(3 * N).reshape(N, 3), 3, axis=1).ravel()
    cols = np.tile(np.arange(3 * N).reshape(N, 3), (1, 3)).ravel()
    A = sp.csr_matrix((A_blocks.ravel(), (rows, cols)), shape=(3 * N, 3 * N))
    if len(E):
        adj = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(N, N))
        adj = adj + adj.T
        lap = sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj
        A = A + lambda_smooth * sp.kron(lap, sp.eye(3), format="csr")
    j = spsolve(A.tocsc(), b.ravel()).reshape(N, 3)
    log.debug("placed %d joints (mean move %.4f m)", N, float(np.linalg.norm(j - P0, axis=1).mean()))
    return j
