"""The Gauss–Newton normal equations' fixed block pattern and their damped (LM) solve.

The 6N × 6N matrix JᵀJ of a deformation graph with N nodes has a 6×6 block for every node pair that shares a
vertex, every graph edge and the diagonal. That pattern depends on the mesh and the graph only, so it is built
once per mesh (``BlockPattern.build``); the kernels of ``track.kernels`` write the values of its blocks every
iteration. The blocks are kept in row-major key order, which is the order of a block-sparse (BSR) matrix, so its
index arrays are reused every iteration and only the values change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import bsr_matrix

from transfer4d.track.kernels import pcg

__all__ = ["BlockPattern", "solve_damped"]


@dataclass(frozen=True)
class BlockPattern:
    """Where the 6×6 blocks of the normal equations are, for one mesh and graph.

    num_nodes       : N
    num_blocks      : B, the blocks of the pattern
    keys            : (B,) row-major block keys row · N + column, sorted
    vert_block      : (V, 4, 4) block of each pair of a vertex's nodes (0 where either is unused)
    edge_block      : (E, 4) blocks (i, i), (i, j), (j, i), (j, j) of each directed graph edge (i, j)
    diag_block      : (N,) block (j, j) of each node
    block_transpose : (B,) the block at the transposed position of each block (the pattern is symmetric)
    bsr_indices, bsr_indptr : the BSR matrix's block columns and row pointers (int32)
    csr_perm        : (36 B,) order of the blocks' flattened values as the CSR of the 6N × 6N matrix
    csr_indices, csr_indptr, coo_rows : that CSR's columns, row pointers and the rows of its values (int32)
    """

    num_nodes: int
    num_blocks: int
    keys: np.ndarray
    vert_block: np.ndarray
    edge_block: np.ndarray
    diag_block: np.ndarray
    block_transpose: np.ndarray
    bsr_indices: np.ndarray
    bsr_indptr: np.ndarray
    csr_perm: np.ndarray
    csr_indices: np.ndarray
    csr_indptr: np.ndarray
    coo_rows: np.ndarray

    @classmethod
    def build(cls, vertex_nodes: np.ndarray, directed_edges: np.ndarray, num_nodes: int) -> BlockPattern:
        """vertex_nodes (V, 4) int64 (−1 unused); directed_edges (E, 2) int64 (both directions of each edge)."""
        N = num_nodes
        valid = vertex_nodes >= 0
        k_idx = np.where(valid, vertex_nodes, 0)
        pairs_v = (k_idx[:, :, None] * N + k_idx[:, None, :]).reshape(-1)
        ok_v = (valid[:, :, None] & valid[:, None, :]).reshape(-1)
        de = directed_edges
        diagonal = np.arange(N) * N + np.arange(N)
        keys = np.unique(np.concatenate([pairs_v[ok_v], de[:, 0] * N + de[:, 1], de[:, 1] * N + de[:, 0], diagonal]))
        vb = np.searchsorted(keys, pairs_v).reshape(-1, 4, 4)
        vb[~(valid[:, :, None] & valid[:, None, :])] = 0
        i, j = de[:, 0], de[:, 1]
        edge_block = np.stack(
            [
                np.searchsorted(keys, i * N + i),
                np.searchsorted(keys, i * N + j),
                np.searchsorted(keys, j * N + i),
                np.searchsorted(keys, j * N + j),
            ],
            axis=1,
        )
        br, bc = np.divmod(keys, N)
        # CSR of the 6N × 6N matrix from the (B, 6, 6) blocks: rows 6·br+u, cols 6·bc+v
        u = np.arange(6)
        rows = ((6 * br[:, None, None] + u[None, :, None]) + 0 * u[None, None, :]).reshape(-1)
        cols = ((6 * bc[:, None, None] + u[None, None, :]) + 0 * u[None, :, None]).reshape(-1)
        order = np.lexsort((cols, rows))
        return cls(
            num_nodes=N,
            num_blocks=int(keys.size),
            keys=keys,
            vert_block=np.ascontiguousarray(vb, dtype=np.int64),
            edge_block=np.ascontiguousarray(edge_block, dtype=np.int64),
            diag_block=np.searchsorted(keys, diagonal),
            block_transpose=np.searchsorted(keys, bc * N + br),
            bsr_indices=bc.astype(np.int32),
            bsr_indptr=np.searchsorted(br, np.arange(N + 1)).astype(np.int32),
            csr_perm=order,
            csr_indices=cols[order].astype(np.int32),
            csr_indptr=np.searchsorted(rows[order], np.arange(6 * N + 1)).astype(np.int32),
            coo_rows=rows[order].astype(np.int32),
        )

    def symmetrize(self, upper: np.ndarray) -> np.ndarray:
        """Full blocks from the data kernel's one-sided ones: H_ab = P_ab + P_baᵀ off the diagonal."""
        full = upper + upper[self.block_transpose].transpose(0, 2, 1)
        full[self.diag_block] = upper[self.diag_block]
        return full


def solve_damped(
    pattern: BlockPattern, blocks: np.ndarray, rhs: np.ndarray, mu: float, linear_solver: str, cg_iterations: int
) -> np.ndarray:
    """LM step: solve (H + μ (diag H + ε)) δ = rhs.

    blocks : (B, 6, 6) the values of H on ``pattern``; rhs : (N, 6)
    linear_solver : "cg" (block-Jacobi preconditioned CG, at most ``cg_iterations``) or "cholesky" (cholespy)
    returns δ (N, 6)
    """
    N = pattern.num_nodes
    diag = blocks[pattern.diag_block]  # (N, 6, 6)
    dvals = np.einsum("nii->ni", diag)
    scale = float(np.mean(dvals)) if dvals.size else 1.0
    damp = mu * (dvals + 1e-6 * scale) + 1e-12  # (N, 6)
    b = rhs.reshape(-1)
    if linear_solver == "cholesky":
        from cholespy import CholeskySolverD, MatrixType

        damped = blocks.copy()
        idx = np.arange(6)
        damped[pattern.diag_block[:, None], idx[None, :], idx[None, :]] += damp
        data = damped.reshape(-1)[pattern.csr_perm]
        solver = CholeskySolverD(6 * N, pattern.coo_rows, pattern.csr_indices, data, MatrixType.COO)
        x = np.zeros(6 * N)
        solver.solve(b, x)
        return x.reshape(N, 6)
    # the damping stays out of the matrix (a diagonal added in the product): no copy of the blocks per trial μ
    A = bsr_matrix((blocks, pattern.bsr_indices, pattern.bsr_indptr), shape=(6 * N, 6 * N), copy=False)
    damp_flat = damp.reshape(-1)
    diag = diag.copy()
    diag[:, np.arange(6), np.arange(6)] += damp
    Minv = np.linalg.inv(diag)  # block-Jacobi preconditioner

    def matvec(x):
        return A @ x + damp_flat * x

    return pcg(matvec, b, Minv, cg_iterations).reshape(N, 6)
