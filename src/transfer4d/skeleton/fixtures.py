"""Hand-made geometric test cases (tubes, half-cylinder scans, stars) shared by tests and benchmarks.

All units metres; tubes run along +x; "scan" variants keep only the half facing a camera at −z.
"""

from __future__ import annotations

import numpy as np

from transfer4d.kinematics import axis_angle_to_matrix


def tube(
    *, length_m: float = 2.0, radius_m: float = 0.1, rings: int = 80, segments: int = 24, half: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Open cylinder along x from 0 to ``length_m``.

    half    : keep only the side facing −z (θ ∈ [π, 2π], i.e. z ≤ 0), as a depth camera at −z would see it
    returns : vertices (V, 3), faces (F, 3) int64, normals (V, 3) (outward, unit)
    """
    x = np.linspace(0.0, length_m, rings)
    if half:
        th = np.linspace(np.pi, 2 * np.pi, segments)
    else:
        th = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    X, TH = np.meshgrid(x, th, indexing="ij")
    normals = np.stack([np.zeros(X.size), np.cos(TH).ravel(), np.sin(TH).ravel()], axis=1)
    V = np.stack([X.ravel(), radius_m * normals[:, 1], radius_m * normals[:, 2]], axis=1)
    idx = np.arange(rings * segments).reshape(rings, segments)
    nxt = np.roll(idx, -1, axis=1)
    if half:
        a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    else:
        a, b, c, d = idx[:-1], idx[1:], nxt[1:], nxt[:-1]
    F = np.concatenate(
        [np.stack([a.ravel(), b.ravel(), c.ravel()], 1), np.stack([a.ravel(), c.ravel(), d.ravel()], 1)]
    )
    return V, F.astype(np.int64), normals


def bending_tube(
    *, frames: int = 20, max_angle_rad: float = 1.2, blend_m: float = 0.3, half: bool = False, **tube_kwargs
):
    """Two-segment tube bending at its middle (the elbow at x = L/2) about z, by LBS with known weights.

    returns : vertices (V, 3), faces, normals, trajectory (T, V, 3), weights (V, 2) (smoothstep across the
              elbow), elbow (3,)
    """
    V, F, N = tube(half=half, **tube_kwargs)
    L = V[:, 0].max()
    elbow = np.array([L / 2, 0.0, 0.0])
    s = np.clip((V[:, 0] - (elbow[0] - blend_m / 2)) / blend_m, 0.0, 1.0)
    w1 = s * s * (3 - 2 * s)
    W = np.stack([1 - w1, w1], axis=1)
    ang = np.linspace(0.0, max_angle_rad, frames)
    R = axis_angle_to_matrix(np.stack([np.zeros(frames), np.zeros(frames), ang], axis=1))
    moved = np.einsum("tab,vb->tva", R, V - elbow) + elbow
    traj = W[None, :, :1] * V[None] + W[None, :, 1:] * moved
    drift = np.linspace(0.0, 0.1, frames)[:, None, None] * np.array([1.0, 0.5, 0.0])
    return V, F, N, traj + drift, W, elbow


def star_mesh(
    *,
    directions: np.ndarray | None = None,
    arm_length_m: float = 0.8,
    arm_radius_m: float = 0.08,
    body_radius_m: float = 0.25,
    voxel_m: float = 0.025,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Watertight star: a ball with capsule arms along ``directions`` (default ±x, ±y), by marching cubes.

    returns : vertices (V, 3), faces (F, 3) int64, arm tip positions (A, 3)
    """
    from skimage import measure

    if directions is None:
        directions = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])
    dirs = np.asarray(directions, dtype=np.float64)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    reach = body_radius_m + arm_length_m + 2 * arm_radius_m
    ax = np.arange(-reach, reach + voxel_m, voxel_m)
    G = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), axis=-1)
    sdf = np.linalg.norm(G, axis=-1) - body_radius_m
    tips = dirs * (body_radius_m + arm_length_m)
    for tip in tips:
        t = np.clip(G @ tip / (tip @ tip), 0.0, 1.0)
        d = np.linalg.norm(G - t[..., None] * tip, axis=-1) - arm_radius_m
        sdf = np.minimum(sdf, d)
    verts, faces, _, _ = measure.marching_cubes(sdf, 0.0, spacing=(voxel_m,) * 3)
    return verts + ax[0], faces.astype(np.int64), tips
