"""Rigid fits of the coarse stages: one robust point-to-plane ICP step, and closed-form rigid chamfer ICP.

Both return a rigid motion of the deformed surface that ``solver.GraphRegistration`` applies on top of the current
deformation of every node: x ↦ Q (x − c) + c + t for the ICP step (linearised about the points' centroid c), and
x ↦ Q x + d for the chamfer ICP.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from transfer4d.kinematics import axis_angle_to_matrix, kabsch

__all__ = ["rigid_chamfer", "rigid_plane_step"]


def rigid_plane_step(
    x: np.ndarray, p: np.ndarray, n: np.ndarray, cw: np.ndarray, pw: np.ndarray, huber_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """One Gauss–Newton step of rigid ICP, point-to-plane with Huber IRLS weights plus a point-to-point part.

    x (C, 3) deformed source points, p (C, 3) their target points, n (C, 3) target normals (zero: point-to-point
    only), cw (C,) weights, pw (C,) relative point-to-point weights; metres.
    returns Q (3, 3), c (3,), t (3,) with x ↦ Q (x − c) + c + t (c: the points' centroid, about which the
    rotation is linearised), and the largest component of the update (radians / metres)
    """
    c = x.mean(axis=0)
    xc = x - c
    e = x - p
    r_pl = np.einsum("ij,ij->i", e, n)
    ar = np.abs(r_pl)
    psi = cw * np.where(ar <= huber_m, 1.0, huber_m / np.maximum(ar, 1e-300))
    Jp = np.concatenate([np.cross(xc, n), n], axis=1)  # (C, 6)
    A = np.einsum("c,ci,cj->ij", psi, Jp, Jp)
    b = -np.einsum("c,ci,c->i", psi, Jp, r_pl)
    # point-to-point: J = [−[xc]×, I]; JᵀJ = [[[xc]×ᵀ[xc]×, [xc]×], [[xc]×ᵀ, I]] summed
    w = pw * psi
    xx = np.einsum("c,ci,cj->ij", w, xc, xc)
    sx = np.einsum("c,ci->i", w, xc)
    A[:3, :3] += np.trace(xx) * np.eye(3) - xx
    skew = np.array([[0, -sx[2], sx[1]], [sx[2], 0, -sx[0]], [-sx[1], sx[0], 0]])
    A[:3, 3:] += skew
    A[3:, :3] += skew.T
    A[3:, 3:] += w.sum() * np.eye(3)
    b[:3] -= np.einsum("c,ci->i", w, np.cross(xc, e))
    b[3:] -= np.einsum("c,ci->i", w, e)
    A += 1e-9 * np.trace(A) * np.eye(6)
    delta = np.linalg.solve(A, b)
    Q = axis_angle_to_matrix(delta[:3])
    return Q, c, delta[3:], float(np.abs(delta).max())


def rigid_chamfer(P: np.ndarray, Y: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form rigid chamfer ICP: Kabsch on the nearest pairs in both directions, no rejection.

    P (n, 3) source points, Y (m, 3) target points, metres; stops early when the pairs repeat.
    returns Q (3, 3), d (3,) with P ↦ Q P + d
    """
    tree = cKDTree(Y)
    Q, d = np.eye(3), np.zeros(3)
    pairs_prev = None
    for _ in range(iterations):
        X = P @ Q.T + d
        _, fwd = tree.query(X, k=1)
        _, bwd = cKDTree(X).query(Y, k=1)
        pairs = np.concatenate([fwd, bwd])
        if pairs_prev is not None and np.array_equal(pairs, pairs_prev):
            break  # converged: same pairs, same closed-form solution
        pairs_prev = pairs
        Q, d = kabsch(np.concatenate([P, P[bwd]]), np.concatenate([Y[fwd], Y]))
    return Q, d
