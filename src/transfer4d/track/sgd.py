"""Reference optimiser: the published gradient-descent setting, on the same graph and energy terms.

Per frame: 100 iterations; each samples K = 5000 source vertices and K target points, finds chamfer-style
closest points in both directions (k-d trees), and minimises

    E = λ_data · [ mean_i ‖x_i − nn_target(x_i)‖² + mean_m ‖y_m − nn_source(y_m)‖² ]
      + λ_arap · mean_(i,j) ‖R_i(g_j − g_i) + g_i + T_i − (g_j + T_j)‖²       (both directions of each edge)

with (λ_data, λ_arap) = (1000, 10), learning rate 6e-2 decayed ×0.999 per iteration.

What is implemented: **Adam** (β = (0.9, 0.999), ε = 1e-8), as the published PyTorch code used, with
analytic gradients in plain numpy. Rotations are updated in the tangent space: the Adam step s_θ of node j is
applied as R_j ← exp(−[s_θ]×) R_j, which for small steps equals Adam on an axis-angle parameter at the current rotation.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from transfer4d.errors import InputError
from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.track.deformation_graph import DeformationGraph
from transfer4d.track.solver import RegistrationInfo
from transfer4d.track.target import TargetFrame

log = logging.getLogger(__name__)

__all__ = ["SGDRegistration", "SGDSettings"]


@dataclass(frozen=True)
class SGDSettings:
    """The published setting (defaults) of the gradient-descent reference optimiser."""

    iterations: int = 100
    points: int = 5000
    learning_rate: float = 6e-2
    decay: float = 0.999
    lambda_data: float = 1000.0
    lambda_arap: float = 10.0
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-8

    def __post_init__(self):
        if self.iterations < 1 or self.points < 1:
            raise InputError("sgd iterations and points must be ≥ 1")
        if not self.learning_rate > 0:
            raise InputError(f"sgd learning rate must be > 0, got {self.learning_rate}")


class SGDRegistration:
    """Adam on the chamfer + ARAP energy; same interface as ``GraphRegistration``.

    vertices (V, 3), normals (V, 3) (unused, interface parity), graph, settings, seed.
    """

    def __init__(
        self, vertices, normals, graph: DeformationGraph, settings: SGDSettings = SGDSettings(), *, seed=0
    ):
        self.V = np.asarray(vertices, dtype=np.float64)
        self.graph = graph
        self.settings = settings
        self.rng = np.random.default_rng(seed)
        self.nodes = np.maximum(graph.vertex_nodes, 0)
        self.weights = np.asarray(graph.vertex_weights, dtype=np.float64)
        self.G = np.asarray(graph.node_positions, dtype=np.float64)
        e = np.asarray(graph.node_edges, dtype=np.int64).reshape(-1, 2)
        self.edges = np.concatenate([e, e[:, ::-1]])
        self.edge_weights = np.tile(graph.arap_weights, 2)

    def _energy_and_gradient(self, target: TargetFrame, R, T, vid, tid):
        s = self.settings
        N = self.G.shape[0]
        nodes = self.nodes[vid]  # (K, 4)
        w = self.weights[vid]
        a = np.einsum("nkab,nkb->nka", R[nodes], self.V[vid][:, None, :] - self.G[nodes])  # (K, 4, 3)
        x = np.einsum("nk,nka->na", w, a + self.G[nodes] + T[nodes])
        # source → target
        _, ti = target.tree.query(x, k=1)
        e_f = x - target.points[ti]
        # target → source
        y = target.points[tid]
        _, si = cKDTree(x, balanced_tree=False, compact_nodes=False).query(y, k=1)
        e_b = x[si] - y  # gradient flows to the source point
        kf, kb = x.shape[0], y.shape[0]
        energy = s.lambda_data * (np.einsum("ij,ij->", e_f, e_f) / kf + np.einsum("ij,ij->", e_b, e_b) / kb)
        # dE/dx per sampled source point
        gx = (2 * s.lambda_data / kf) * e_f
        np.add.at(gx, si, (2 * s.lambda_data / kb) * e_b)
        g_theta = np.zeros((N, 3))
        g_t = np.zeros((N, 3))
        wg = w[:, :, None] * gx[:, None, :]  # (K, 4, 3)
        flat = nodes.ravel()
        for d in range(3):
            g_t[:, d] = np.bincount(flat, weights=wg[:, :, d].ravel(), minlength=N)
        cr = np.cross(a, wg)  # a × (w ∂E/∂x)
        for d in range(3):
            g_theta[:, d] = np.bincount(flat, weights=cr[:, :, d].ravel(), minlength=N)
        # ARAP
        if self.edges.shape[0]:
            i, j = self.edges[:, 0], self.edges[:, 1]
            b = np.einsum("eab,eb->ea", R[i], self.G[j] - self.G[i])
            r = b + self.G[i] + T[i] - self.G[j] - T[j]
            ne = self.edges.shape[0]
            we = self.edge_weights[:, None]
            energy += s.lambda_arap * np.einsum("ij,ij->", we * r, r) / ne
            gr = (2 * s.lambda_arap / ne) * we * r
            cb = np.cross(b, gr)
            for d in range(3):
                g_theta[:, d] += np.bincount(i, weights=cb[:, d], minlength=N)
                g_t[:, d] += np.bincount(i, weights=gr[:, d], minlength=N) - np.bincount(
                    j, weights=gr[:, d], minlength=N
                )
        return float(energy), g_theta, g_t

    def register(self, target: TargetFrame, rotations: np.ndarray, translations: np.ndarray):
        """Fit one frame from initial node transforms; returns (R (N,3,3), T (N,3), RegistrationInfo)."""
        t0 = time.perf_counter()
        s = self.settings
        R = np.array(rotations, dtype=np.float64, copy=True)
        T = np.array(translations, dtype=np.float64, copy=True)
        if target.num_points == 0:
            log.warning("empty target frame: transforms kept from the previous frame")
            return R, T, RegistrationInfo(0, np.zeros(1), 0, float("nan"), time.perf_counter() - t0)
        N = self.G.shape[0]
        m = np.zeros((N, 6))
        v = np.zeros((N, 6))
        history = []
        lr = s.learning_rate
        for k in range(1, s.iterations + 1):
            vid = self.rng.choice(self.V.shape[0], size=min(s.points, self.V.shape[0]), replace=False)
            tid = self.rng.choice(target.num_points, size=min(s.points, target.num_points), replace=False)
            energy, g_theta, g_t = self._energy_and_gradient(target, R, T, vid, tid)
            history.append(energy)
            g = np.concatenate([g_theta, g_t], axis=1)
            m = s.beta1 * m + (1 - s.beta1) * g
            v = s.beta2 * v + (1 - s.beta2) * g * g
            m_hat = m / (1 - s.beta1**k)
            v_hat = v / (1 - s.beta2**k)
            step = lr * m_hat / (np.sqrt(v_hat) + s.eps)
            R = axis_angle_to_matrix(-step[:, :3]) @ R
            T = T - step[:, 3:]
            lr *= s.decay
        return (
            R,
            T,
            RegistrationInfo(
                s.iterations, np.asarray(history), int(s.points), float("nan"), time.perf_counter() - t0
            ),
        )
