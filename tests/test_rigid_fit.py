"""Rigid stages of the solver: one point-to-plane ICP step and closed-form rigid chamfer ICP."""

import numpy as np

from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.track.rigid_fit import rigid_chamfer, rigid_plane_step


def _box_points(rng, n=3000):
    """Points on the faces of a 0.4 × 0.3 × 0.2 m box, with the faces' normals (three normal directions)."""
    half = np.array([0.2, 0.15, 0.1])
    axis = rng.integers(0, 3, n)
    sign = rng.choice([-1.0, 1.0], n)
    x = rng.uniform(-1, 1, (n, 3)) * half
    x[np.arange(n), axis] = sign * half[axis]
    normals = np.zeros((n, 3))
    normals[np.arange(n), axis] = sign
    return x + np.array([0.0, 0.0, 1.5]), normals


def test_point_to_plane_steps_recover_a_small_rigid_motion():
    rng = np.random.default_rng(0)
    p, n = _box_points(rng)
    Q_true = axis_angle_to_matrix(np.deg2rad(np.array([2.0, -3.0, 1.5])))
    c = p.mean(axis=0)
    x = (p - c) @ Q_true.T + c + np.array([0.01, -0.02, 0.015])  # the source, moved off the target
    ones = np.ones(len(x))
    for _ in range(5):  # the plane pairs of a box pin all six degrees of freedom
        Q, centre, t, largest = rigid_plane_step(x, p, n, ones, 0.1 * ones, huber_m=1.0)
        x = (x - centre) @ Q.T + centre + t
    assert np.abs(x - p).max() < 1e-6
    assert largest < 1e-5


def test_rigid_chamfer_recovers_a_turn_with_no_known_pairs():
    rng = np.random.default_rng(1)
    Y, _ = _box_points(rng, 2000)
    Q_true = axis_angle_to_matrix(np.deg2rad(np.array([0.0, 20.0, 0.0])))
    c = Y.mean(axis=0)
    P = (Y[rng.permutation(len(Y))] - c) @ Q_true.T + c + np.array([0.03, 0.0, -0.02])
    Q, d = rigid_chamfer(P, Y, iterations=60)
    moved = P @ Q.T + d
    np.testing.assert_allclose(Q @ Q_true, np.eye(3), atol=1e-3)
    assert np.linalg.norm(moved.mean(axis=0) - c) < 1e-3
