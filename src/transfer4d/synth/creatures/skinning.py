"""Skin weights from the primitives that built the surface.

For a vertex, joint ``j`` gets ``s_j`` = the signed distance to the nearest primitive it owns (0 on the
primitive that produced the surface there, > 0 for primitives farther away). Weights are a soft-min over
joints, ``w_j ∝ exp(−(s_j − min_k s_k) / τ)`` with ``τ = TAU_FRACTION ·`` the local radius of the closest
primitive, so the blend spans about one limb radius either side of a joint; the 4 largest are kept and renormalised.
"""

from __future__ import annotations

import numpy as np

from transfer4d.synth.creatures.surface import primitive_distance

TAU_FRACTION = 0.5
MAX_INFLUENCES = 4


def skin_weights(vertices: np.ndarray, prims: dict, num_joints: int) -> np.ndarray:
    """Skin weights (V, J) float64: ≥ 0, rows sum to 1, at most 4 non-zeros per row.

    vertices   : (V, 3) metres, creature rest frame
    prims      : primitive arrays (``Blueprint.arrays()``); ``owner`` (P,) names the joint of each
    num_joints : J
    """
    V = vertices.shape[0]
    P = len(prims["ra"])
    dist = np.full((V, num_joints), np.inf)
    radius = np.zeros((V, num_joints))
    for i in range(P):
        d, r = primitive_distance(vertices, prims, i, with_radius=True)
        j = prims["owner"][i]
        closer = d < dist[:, j]
        dist[closer, j] = d[closer]
        radius[closer, j] = r[closer]
    best = np.argmin(dist, axis=1)
    rows = np.arange(V)
    tau = TAU_FRACTION * np.maximum(radius[rows, best], 1e-4)
    logits = -(dist - dist[rows, best][:, None]) / tau[:, None]
    k = min(MAX_INFLUENCES, num_joints)
    top = np.argpartition(-logits, k - 1, axis=1)[:, :k]
    w_top = np.exp(np.take_along_axis(logits, top, axis=1))
    w_top[~np.isfinite(w_top)] = 0.0
    w_top /= w_top.sum(axis=1, keepdims=True)
    weights = np.zeros((V, num_joints))
    np.put_along_axis(weights, top, w_top, axis=1)
    weights[weights < 1e-6] = 0.0
    return weights / weights.sum(axis=1, keepdims=True)
