"""The Gauss–Newton solver's arithmetic: numba kernels that accumulate the data and ARAP terms into the 6×6 blocks
of the normal equations, the energies, block-Jacobi preconditioned CG, and the image-plane pulls of the
silhouette and coverage terms. Pure functions over arrays; ``solver.GraphRegistration`` owns the state."""

from __future__ import annotations

import numpy as np
from numba import njit

from transfer4d.camera import project

__all__ = [
    "accumulate_arap",
    "accumulate_data",
    "arap_energy",
    "huber_energy",
    "image_plane_pull",
    "pcg",
    "pixels",
]


@njit(cache=True)
def accumulate_data(vid, p, n, cw, pw, V, nodes, weights, G, R, T, vert_block, huber, blocks, rhs):
    """Add the data term of every correspondence to the 6×6 blocks and the right-hand side.

    vid (C,) source vertex, p (C,3) target point, n (C,3) target normal, cw (C,) weight (incl. λ and 1/C),
    pw (C,) relative point-to-point weight.
    Only the block of each node pair (k ≤ m in the vertex's node order) is written, as H_km; the caller adds
    the transposes (``_symmetrize``), which halves the scattered writes.
    With a_k = R_k (v − g_k), c_k = a_k × n and S_k = [a_k]×, the plane row of node k is w_k [c_k, n] and its
    point rows w_k [−S_k, I], so
    H_km = w_k w_m (s_pl [c_k; n][c_m; n]ᵀ + s_pt [[(a_k·a_m) I − a_m a_kᵀ, S_k], [−S_m, I]]).
    Returns (energy, sum of squared point-to-plane residuals, count).
    """
    C = vid.shape[0]
    energy = 0.0
    sq = 0.0
    a = np.zeros((4, 3))
    cr = np.zeros((4, 3))
    for c in range(C):
        i = vid[c]
        vx = 0.0
        vy = 0.0
        vz = 0.0
        for k in range(4):
            j = nodes[i, k]
            w = weights[i, k]
            if j < 0 or w == 0.0:
                a[k, 0] = 0.0
                a[k, 1] = 0.0
                a[k, 2] = 0.0
                continue
            dx = V[i, 0] - G[j, 0]
            dy = V[i, 1] - G[j, 1]
            dz = V[i, 2] - G[j, 2]
            ax = R[j, 0, 0] * dx + R[j, 0, 1] * dy + R[j, 0, 2] * dz
            ay = R[j, 1, 0] * dx + R[j, 1, 1] * dy + R[j, 1, 2] * dz
            az = R[j, 2, 0] * dx + R[j, 2, 1] * dy + R[j, 2, 2] * dz
            a[k, 0] = ax
            a[k, 1] = ay
            a[k, 2] = az
            vx += w * (ax + G[j, 0] + T[j, 0])
            vy += w * (ay + G[j, 1] + T[j, 1])
            vz += w * (az + G[j, 2] + T[j, 2])
        ex = vx - p[c, 0]
        ey = vy - p[c, 1]
        ez = vz - p[c, 2]
        nx = n[c, 0]
        ny = n[c, 1]
        nz = n[c, 2]
        r_pl = nx * ex + ny * ey + nz * ez
        lam_pt = pw[c]
        ar = abs(r_pl)
        psi = 1.0 if ar <= huber else huber / ar
        s_pl = cw[c] * psi
        s_pt = cw[c] * psi * lam_pt
        e2 = ex * ex + ey * ey + ez * ez
        if ar <= huber:
            energy += cw[c] * (r_pl * r_pl + lam_pt * e2)
        else:
            energy += cw[c] * (2.0 * huber * ar - huber * huber + lam_pt * psi * e2)
        sq += r_pl * r_pl
        for k in range(4):
            cr[k, 0] = a[k, 1] * nz - a[k, 2] * ny
            cr[k, 1] = a[k, 2] * nx - a[k, 0] * nz
            cr[k, 2] = a[k, 0] * ny - a[k, 1] * nx
        for k in range(4):
            jk = nodes[i, k]
            wk = weights[i, k]
            if jk < 0 or wk == 0.0:
                continue
            # gradient: w_k (s_pl r_pl [c_k; n] + s_pt [a_k × e; e])
            gp = wk * s_pl * r_pl
            gq = wk * s_pt
            rhs[jk, 0] -= gp * cr[k, 0] + gq * (a[k, 1] * ez - a[k, 2] * ey)
            rhs[jk, 1] -= gp * cr[k, 1] + gq * (a[k, 2] * ex - a[k, 0] * ez)
            rhs[jk, 2] -= gp * cr[k, 2] + gq * (a[k, 0] * ey - a[k, 1] * ex)
            rhs[jk, 3] -= gp * nx + gq * ex
            rhs[jk, 4] -= gp * ny + gq * ey
            rhs[jk, 5] -= gp * nz + gq * ez
            for m in range(k, 4):
                jm = nodes[i, m]
                wm = weights[i, m]
                if jm < 0 or wm == 0.0:
                    continue
                H = blocks[vert_block[i, k, m]]
                sp = wk * wm * s_pl
                sq_ = wk * wm * s_pt
                pk = (cr[k, 0], cr[k, 1], cr[k, 2], nx, ny, nz)
                pm = (cr[m, 0], cr[m, 1], cr[m, 2], nx, ny, nz)
                for u in range(6):
                    spu = sp * pk[u]
                    for v in range(6):
                        H[u, v] += spu * pm[v]
                akx, aky, akz = a[k, 0], a[k, 1], a[k, 2]
                amx, amy, amz = a[m, 0], a[m, 1], a[m, 2]
                dot = akx * amx + aky * amy + akz * amz
                # top-left (a_k·a_m) I − a_m a_kᵀ
                H[0, 0] += sq_ * (dot - amx * akx)
                H[0, 1] -= sq_ * amx * aky
                H[0, 2] -= sq_ * amx * akz
                H[1, 0] -= sq_ * amy * akx
                H[1, 1] += sq_ * (dot - amy * aky)
                H[1, 2] -= sq_ * amy * akz
                H[2, 0] -= sq_ * amz * akx
                H[2, 1] -= sq_ * amz * aky
                H[2, 2] += sq_ * (dot - amz * akz)
                # top-right S_k = [[0, −akz, aky], [akz, 0, −akx], [−aky, akx, 0]]
                H[0, 4] -= sq_ * akz
                H[0, 5] += sq_ * aky
                H[1, 3] += sq_ * akz
                H[1, 5] -= sq_ * akx
                H[2, 3] -= sq_ * aky
                H[2, 4] += sq_ * akx
                # bottom-left −S_m
                H[3, 1] += sq_ * amz
                H[3, 2] -= sq_ * amy
                H[4, 0] -= sq_ * amz
                H[4, 2] += sq_ * amx
                H[5, 0] += sq_ * amy
                H[5, 1] -= sq_ * amx
                H[3, 3] += sq_
                H[4, 4] += sq_
                H[5, 5] += sq_
    return energy, sq, C


@njit(cache=True)
def accumulate_arap(edges, G, R, T, ew, edge_block, blocks, rhs):
    """ARAP over directed edges (i, j): r = R_i(g_j − g_i) + g_i + T_i − g_j − T_j, edge e weighted by ew[e].

    J_i = [−[b]×, I], J_j = [0, −I] with b = R_i (g_j − g_i). edge_block (E, 4): blocks (ii, ij, ji, jj).
    """
    energy = 0.0
    Ji = np.zeros((3, 6))
    for e in range(edges.shape[0]):
        i = edges[e, 0]
        j = edges[e, 1]
        dx = G[j, 0] - G[i, 0]
        dy = G[j, 1] - G[i, 1]
        dz = G[j, 2] - G[i, 2]
        bx = R[i, 0, 0] * dx + R[i, 0, 1] * dy + R[i, 0, 2] * dz
        by = R[i, 1, 0] * dx + R[i, 1, 1] * dy + R[i, 1, 2] * dz
        bz = R[i, 2, 0] * dx + R[i, 2, 1] * dy + R[i, 2, 2] * dz
        r0 = bx + G[i, 0] + T[i, 0] - G[j, 0] - T[j, 0]
        r1 = by + G[i, 1] + T[i, 1] - G[j, 1] - T[j, 1]
        r2 = bz + G[i, 2] + T[i, 2] - G[j, 2] - T[j, 2]
        w = ew[e]
        energy += w * (r0 * r0 + r1 * r1 + r2 * r2)
        Ji[0, 0] = 0.0
        Ji[0, 1] = bz
        Ji[0, 2] = -by
        Ji[1, 0] = -bz
        Ji[1, 1] = 0.0
        Ji[1, 2] = bx
        Ji[2, 0] = by
        Ji[2, 1] = -bx
        Ji[2, 2] = 0.0
        for q in range(3):
            for s in range(3):
                Ji[q, 3 + s] = 1.0 if q == s else 0.0
        r = (r0, r1, r2)
        bii = edge_block[e, 0]
        bij = edge_block[e, 1]
        bji = edge_block[e, 2]
        bjj = edge_block[e, 3]
        for u in range(6):
            g = Ji[0, u] * r[0] + Ji[1, u] * r[1] + Ji[2, u] * r[2]
            rhs[i, u] -= w * g
            for v in range(6):
                blocks[bii, u, v] += w * (Ji[0, u] * Ji[0, v] + Ji[1, u] * Ji[1, v] + Ji[2, u] * Ji[2, v])
        # J_j = [0, −I]: Jiᵀ J_j → −Ji[:, u] in column 3+s ; J_jᵀ J_j = I on translations
        for u in range(6):
            for s in range(3):
                blocks[bij, u, 3 + s] -= w * Ji[s, u]
                blocks[bji, 3 + s, u] -= w * Ji[s, u]
        for s in range(3):
            blocks[bjj, 3 + s, 3 + s] += w
            rhs[j, 3 + s] += w * r[s]
    return energy


@njit(cache=True)
def arap_energy(edges, G, R, T, ew):
    """Σ_e ew[e] ‖r_e‖² over directed edges (``accumulate_arap``'s energy)."""
    energy = 0.0
    for e in range(edges.shape[0]):
        i = edges[e, 0]
        j = edges[e, 1]
        for a in range(3):
            b = (
                R[i, a, 0] * (G[j, 0] - G[i, 0])
                + R[i, a, 1] * (G[j, 1] - G[i, 1])
                + R[i, a, 2] * (G[j, 2] - G[i, 2])
            )
            r = b + G[i, a] + T[i, a] - G[j, a] - T[j, a]
            energy += ew[e] * r * r
    return energy




def huber_energy(
    r_pl: np.ndarray, e2: np.ndarray, cw: np.ndarray, huber: float, lam_pt: np.ndarray
) -> float:
    ar = np.abs(r_pl)
    psi = np.where(ar <= huber, 1.0, huber / np.maximum(ar, 1e-300))
    rho = np.where(ar <= huber, r_pl**2, 2 * huber * ar - huber**2)
    return float(np.sum(cw * (rho + lam_pt * psi * e2)))


def pixels(points: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest pixel (row, column) int64 and depth z of (n, 3) camera-frame points (z ≤ 0: row = col = −1)."""
    uv, z = project(points, K)
    good = z > 0
    col = np.rint(uv[:, 0])
    row = np.rint(uv[:, 1])
    col = np.where(good, np.clip(col, -1, 1 << 30), -1).astype(np.int64)
    row = np.where(good, np.clip(row, -1, 1 << 30), -1).astype(np.int64)
    return row, col, z


def image_plane_pull(points: np.ndarray, rows: np.ndarray, cols: np.ndarray, K: np.ndarray):
    """Goal points (pixels back-projected at each point's own depth) and unit pull directions.

    points (n, 3) metres, rows/cols (n,) pixel indices → goal (n, 3), direction (n, 3), ok (n,) bool
    (False where the point already projects there).
    """
    z = points[:, 2]
    y = (rows - K[1, 2]) / K[1, 1]
    x = (cols - K[0, 2] - K[0, 1] * y) / K[0, 0]
    goal = np.stack([x * z, y * z, z], axis=1)
    d = goal - points
    length = np.linalg.norm(d, axis=1)
    ok = length > 1e-9
    n = np.divide(d, length[:, None], out=np.zeros_like(d), where=ok[:, None])
    return goal, n, ok


def pcg(matvec, b: np.ndarray, Minv: np.ndarray, maxiter: int, rtol: float = 1e-6) -> np.ndarray:
    """Block-Jacobi (6×6) preconditioned conjugate gradients. matvec: x ↦ A x (n,), b (n,), Minv (n/6, 6, 6)."""

    def precond(r):
        return np.matmul(Minv, r.reshape(-1, 6, 1)).reshape(-1)

    x = np.zeros_like(b)
    r = b.copy()
    z = precond(r)
    d = z.copy()
    rz = r @ z
    b_norm = np.linalg.norm(b)
    if b_norm == 0:
        return x
    for _ in range(maxiter):
        Ad = matvec(d)
        dAd = d @ Ad
        if dAd <= 0:
            break
        alpha = rz / dAd
        x += alpha * d
        r -= alpha * Ad
        if np.linalg.norm(r) < rtol * b_norm:
            break
        z = precond(r)
        rz_new = r @ z
        d = z + (rz_new / rz) * d
        rz = rz_new
    return x
