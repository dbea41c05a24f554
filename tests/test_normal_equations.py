"""The normal equations' fixed block pattern and the damped solve (``track.normal_equations``)."""

import numpy as np

from transfer4d.track.normal_equations import BlockPattern, solve_damped


def _pattern():
    # 4 nodes on a chain, 3 vertices skinned to node pairs / triples (−1 = unused)
    nodes = np.array([[0, 1, -1, -1], [1, 2, 3, -1], [3, -1, -1, -1]], dtype=np.int64)
    e = np.array([[0, 1], [1, 2], [2, 3]], dtype=np.int64)
    return BlockPattern.build(nodes, np.concatenate([e, e[:, ::-1]]), 4)


def test_the_pattern_holds_the_diagonal_the_edges_and_the_pairs_sharing_a_vertex():
    p = _pattern()
    rows, cols = np.divmod(p.keys, 4)
    pairs = set(zip(rows.tolist(), cols.tolist(), strict=True))
    assert {(j, j) for j in range(4)} <= pairs
    assert {(0, 1), (1, 0), (1, 2), (2, 1), (2, 3), (3, 2), (1, 3), (3, 1)} == pairs - {(j, j) for j in range(4)}
    assert np.array_equal(p.keys[p.block_transpose], cols * 4 + rows)  # symmetric
    assert p.bsr_indptr[-1] == p.num_blocks


def test_cg_and_cholesky_solve_the_same_damped_system():
    p = _pattern()
    rng = np.random.default_rng(0)
    J = rng.normal(size=(60, 24))
    H = J.T @ J + np.eye(24)
    rows, cols = np.divmod(p.keys, 4)
    blocks = np.stack([H[6 * r : 6 * r + 6, 6 * c : 6 * c + 6] for r, c in zip(rows, cols, strict=True)])
    # H restricted to the pattern (the blocks of node pairs 0–2 and 0–3 are zero), still symmetric positive definite
    dense = np.zeros((24, 24))
    for (r, c), b in zip(zip(rows, cols, strict=True), blocks, strict=True):
        dense[6 * r : 6 * r + 6, 6 * c : 6 * c + 6] = b
    rhs = rng.normal(size=(4, 6))
    x_cg = solve_damped(p, blocks, rhs, 1e-3, "cg", 200)
    x_ch = solve_damped(p, blocks, rhs, 1e-3, "cholesky", 0)
    d = np.diag(dense)
    expected = np.linalg.solve(dense + np.diag(1e-3 * (d + 1e-6 * d.mean()) + 1e-12), rhs.reshape(-1))
    np.testing.assert_allclose(x_ch.reshape(-1), expected, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(x_cg, x_ch, atol=1e-5 * np.abs(x_ch).max())  # CG stops at a 1e-6 residual
