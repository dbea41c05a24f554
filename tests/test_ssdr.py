"""SSDR (vectorised, seeded by labels): known two-bone weights, invariants, Dem Bones cross-check."""

from __future__ import annotations

import numpy as np
import pytest

from transfer4d.errors import ShapeError
from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.skeleton.fixtures import bending_tube, tube
from transfer4d.skeleton.ssdr import _active_set_qp, dem_bones_ssdr, motion_cluster_labels, reconstruct, ssdr


@pytest.fixture(scope="module")
def bend():
    return bending_tube(frames=24)


def test_recovers_known_two_bone_weights(bend):
    V, F, N, traj, W, elbow = bend
    labels = (V[:, 0] > elbow[0]).astype(np.int64)
    res = ssdr(V, traj, F, labels, iterations=10)
    assert np.abs(res.weights - W).max() < 0.02
    assert np.abs(res.weights - W).mean() < 0.003
    assert res.rmse_m < 2e-4  # tube length 2 m
    # The elbow bone's rotation at the last frame is the bend (1.2 rad about z).
    R = res.transforms[-1, 1, :3, :3]
    assert np.isclose(np.arccos((np.trace(R) - 1) / 2), 1.2, atol=0.01)


def test_weights_and_transforms_invariants(bend):
    V, F, N, traj, W, elbow = bend
    labels = np.digitize(V[:, 0], [0.5, 1.0, 1.5])  # 4 bones for a 2-bone motion
    res = ssdr(V, traj, F, labels, iterations=4, max_influences=2)
    assert res.weights.shape == (len(V), 4) and res.transforms.shape == (24, 4, 4, 4)
    assert np.all(res.weights >= 0)
    assert np.allclose(res.weights.sum(axis=1), 1.0)
    assert np.all((res.weights > 0).sum(axis=1) <= 2)
    R = res.transforms[..., :3, :3]
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(res.transforms[..., 3, :], [0, 0, 0, 1])
    # rmse reported = rmse of the reconstruction
    am = reconstruct(V, res.weights, res.transforms)
    assert np.isclose(np.sqrt(((am - traj) ** 2).sum(-1).mean()), res.rmse_m, rtol=1e-6)


def test_one_rigid_motion_gives_that_motion_for_every_bone():
    V, F, N = tube(rings=30, segments=12)
    T = 6
    R = axis_angle_to_matrix(np.stack([np.linspace(0, 0.5, T), np.zeros(T), np.linspace(0, 0.3, T)], 1))
    t = np.stack([np.linspace(0, 0.2, T), np.zeros(T), np.ones(T)], 1)
    traj = np.einsum("tab,vb->tva", R, V) + t[:, None]
    labels = np.digitize(V[:, 0], [0.7, 1.4])
    res = ssdr(V, traj, F, labels, iterations=3)
    assert res.rmse_m < 1e-6  # from the normal equations: float cancellation leaves ~1e-8
    assert np.allclose(res.transforms[:, :, :3, :3], R[:, None], atol=1e-8)
    assert np.allclose(res.transforms[:, :, :3, 3], t[:, None], atol=1e-8)


def test_subsampled_transform_fit_still_recovers_weights(bend):
    V, F, N, traj, W, elbow = bend
    labels = (V[:, 0] > elbow[0]).astype(np.int64)
    res = ssdr(V, traj, F, labels, iterations=8, max_sample_vertices=600)
    assert np.abs(res.weights - W).max() < 0.05


def test_active_set_qp_hand_case():
    G = np.eye(3)[None]
    h = np.array([[0.8, 0.5, -1.0]])
    w = _active_set_qp(G, h, np.ones((1, 3), dtype=bool))
    # Σw = 1 with the third weight clamped to 0: w = h + (1 − Σh)/2 on the first two.
    assert np.allclose(w, [[0.65, 0.35, 0.0]])


def test_plain_ssdr_baseline_labels(bend):
    V, F, N, traj, W, elbow = bend
    labels = motion_cluster_labels(V, traj, 2, seed=0)
    assert set(np.unique(labels)) == {0, 1}
    res = ssdr(V, traj, F, labels, iterations=10)
    assert res.rmse_m < 5e-3


def test_dem_bones_seeded_with_labels_agrees(bend):
    V, F, N, traj, W, elbow = bend
    labels = (V[:, 0] > elbow[0]).astype(np.int64)
    res = dem_bones_ssdr(V, traj, F, labels, iterations=10)
    assert res.weights.shape == W.shape
    assert np.abs(res.weights - W).max() < 0.15
    assert res.rmse_m < 2e-3


def test_shape_mismatch_raises(bend):
    V, F, N, traj, W, elbow = bend
    with pytest.raises(ShapeError):
        ssdr(V, traj[:, :-1], F, np.zeros(len(V), dtype=np.int64))


def _model_residual(X, Y_vt, idx, w, S):
    from transfer4d.skeleton.ssdr import predict

    return float(((predict(X, idx, w, S).transpose(1, 0, 2) - Y_vt) ** 2).sum())


def test_transform_sweep_is_exact_blockwise_descent():
    """One Gauss–Seidel sweep: every bone's transform stays rigid, the residual never grows, and the true
    transforms are a fixed point when the model is exact."""
    from transfer4d.skeleton.ssdr import update_transforms

    rng = np.random.default_rng(0)
    V, T, B, K = 600, 12, 5, 4
    X = rng.normal(size=(V, 3))
    idx = np.stack([rng.permutation(B)[:K] for _ in range(V)])
    w = rng.random((V, K))
    w[:, 3] = 0.0
    w /= w.sum(axis=1, keepdims=True)
    true = np.zeros((T, B, 3, 4))
    true[..., :3] = axis_angle_to_matrix(rng.normal(scale=0.3, size=(T, B, 3)))
    true[..., 3] = rng.normal(scale=0.1, size=(T, B, 3))
    from transfer4d.skeleton.ssdr import predict

    Y_vt = np.ascontiguousarray(predict(X, idx, w, true).transpose(1, 0, 2))
    np.testing.assert_allclose(update_transforms(X, Y_vt, idx, w, true), true, atol=1e-9)
    noisy = Y_vt + rng.normal(scale=0.02, size=Y_vt.shape)
    S = true.copy()
    S[..., 3] += rng.normal(scale=0.05, size=(T, B, 3))
    before = _model_residual(X, noisy, idx, w, S)
    S1 = update_transforms(X, noisy, idx, w, S)
    R = S1[..., :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    assert np.all(np.linalg.det(R) > 0)
    after = _model_residual(X, noisy, idx, w, S1)
    assert after < before
    assert _model_residual(X, noisy, idx, w, update_transforms(X, noisy, idx, w, S1)) <= after + 1e-12
