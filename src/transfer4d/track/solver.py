"""Gauss–Newton / Levenberg–Marquardt registration of an embedded deformation graph to a depth frame.

Unknowns: per node j a rotation R_j and translation T_j; each iteration solves for a tangent update
(δθ_j, δt_j) ∈ R⁶ and applies R_j ← exp([δθ_j]×) R_j, T_j ← T_j + δt_j (so rotations stay orthonormal).
A source point v bound to nodes k with weights w_k moves to v' = Σ_k w_k (R_k (v − g_k) + g_k + T_k).

Energy (per iteration, with correspondences (v', p, n) held fixed)::

    E = λ_data · mean_c ψ(c) [ (n·(v'−p))² + λ_pt ‖v'−p‖² ]
      + λ_arap · mean_(i,j) w_ij ‖R_i(g_j−g_i) + g_i + T_i − g_j − T_j‖²     (w_ij: the graph's ``arap_weights``)

- correspondences in both directions: sampled source points → nearest target point (k-d tree, or projective
  look-up), and sampled target points → nearest deformed source point, each with the *target* normal n;
  pairs farther than ``max_distance_m`` or whose normals differ by more than ``max_normal_angle_deg`` are
  rejected; ψ is the Huber IRLS weight of the point-to-plane residual (scale ``huber_m``);
- backward pairs are point-to-plane only by default (``backward_point``); the point-to-point part is the
  forward pairs' ``λ_pt``;
- coarse to fine: optional global rigid point-to-plane ICP first (``rigid_iterations``), and an optional
  chamfer-like large-motion stage before that (``coarse_iterations``): a closed-form rigid chamfer ICP
  (``coarse_rigid_iterations``), then non-rigid chamfer levels with the stiffness and the rejection distance
  annealed from coarse to fine (``coarse_levels``), optionally on a coarser deformation graph
  (``GraphRegistration(coarse_graph=...)``) whose result initialises the fine graph
  (``transfer_node_transforms``);
- optional silhouette terms (``silhouette_weight``, ``coverage_weight``): deformed source points that project
  outside the target mask are pulled, in the image plane at their own depth, towards the nearest mask pixel;
  mask pixels that no projected source vertex covers pull the nearest (in the image) vertex towards them. Both
  are point-to-plane pairs whose "normal" is the pull direction, so they share the data kernel;
- E_arap runs over both directions of every graph edge;
- the 6N×6N normal equations JᵀJ δ = −Jᵀr are accumulated by a numba kernel straight into 6×6 blocks of a
  *fixed* block-sparsity pattern (all node pairs that share a vertex, graph edges, the diagonal), built once
  per mesh; the blocks are in row-major key order, so they are the data of a block-sparse (BSR) matrix whose
  index arrays are reused every iteration, only the values change;
- the linear system is solved by block-Jacobi preconditioned conjugate gradients (default; inexact steps are
  fine inside GN) or by a sparse Cholesky factorisation (cholespy); LM damping μ·(diag(H) + ε) with
  step acceptance on the fixed-correspondence energy.

This module holds the iteration (sampling, the coarse-to-fine schedule, LM steps); the rest is split by what it
does: ``gn_settings`` (the options), ``correspondences`` (each term's pairs), ``kernels`` (numba accumulation,
energies, CG), ``normal_equations`` (the block pattern and the damped solve), ``rigid_fit`` (the rigid stages).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace

import numpy as np

from transfer4d.kinematics import axis_angle_to_matrix, nearest_rotation
from transfer4d.track.correspondences import (
    SkinnedSource,
    backward_pairs,
    coverage_pairs,
    forward_pairs,
    match_pairs,
    match_residuals,
    nearest_mask_pixel,
    no_pairs,
    silhouette_pairs,
)
from transfer4d.track.deformation_graph import DeformationGraph, deform_points
from transfer4d.track.gn_settings import GNSettings
from transfer4d.track.kernels import accumulate_arap, accumulate_data, arap_energy, huber_energy
from transfer4d.track.normal_equations import BlockPattern, solve_damped
from transfer4d.track.rigid_fit import rigid_chamfer, rigid_plane_step
from transfer4d.track.target import TargetFrame

log = logging.getLogger(__name__)

__all__ = ["GNSettings", "GraphRegistration", "RegistrationInfo", "transfer_node_transforms"]


@dataclass(frozen=True)
class RegistrationInfo:
    """What one frame's registration did.

    iterations : GN iterations run
    energy     : (iterations + 1,) energy history (fixed-correspondence energies after each step)
    inliers    : correspondences kept in the last iteration (silhouette / coverage pulls included)
    rmse_m     : RMS point-to-plane residual of the inliers in the last iteration, metres
    seconds    : wall time
    """

    iterations: int
    energy: np.ndarray
    inliers: int
    rmse_m: float
    seconds: float


class GraphRegistration:
    """Register a deformation graph to depth frames; build once per source mesh, call ``register`` per frame.

    Parameters
    ----------
    vertices : (V, 3) source mesh vertices at the source frame (metres)
    normals  : (V, 3) unit source normals
    graph    : the mesh's DeformationGraph
    settings : GNSettings (default: GNSettings())
    seed     : random seed of the point sampling
    """

    def __init__(
        self,
        vertices,
        normals,
        graph: DeformationGraph,
        settings: GNSettings | None = None,
        *,
        seed=0,
        coarse_graph: DeformationGraph | None = None,
    ):
        self.V = np.ascontiguousarray(vertices, dtype=np.float64)
        self.normals = np.ascontiguousarray(normals, dtype=np.float64)
        self.graph = graph
        settings = GNSettings() if settings is None else settings
        self.settings = settings
        self.rng = np.random.default_rng(seed)
        self.coarse_graph = coarse_graph
        self._coarse_reg: GraphRegistration | None = None
        self._mask_cache: tuple | None = None
        self._match_tau = 8.0 * settings.match_scale_m  # IRLS scale of the matches (set per GN iteration)
        self._match_count = 0  # matches among the last correspondences
        self.nodes = np.ascontiguousarray(graph.vertex_nodes, dtype=np.int64)
        self.weights = np.ascontiguousarray(graph.vertex_weights, dtype=np.float64)
        self.G = np.ascontiguousarray(graph.node_positions, dtype=np.float64)
        self.source = SkinnedSource(self.V, self.normals, self.nodes, self.weights, self.G)
        self.N = self.G.shape[0]
        e = np.asarray(graph.node_edges, dtype=np.int64).reshape(-1, 2)
        self.directed_edges = np.ascontiguousarray(np.concatenate([e, e[:, ::-1]]), dtype=np.int64)
        self.directed_edge_weights = np.ascontiguousarray(np.tile(graph.arap_weights, 2), dtype=np.float64)
        self.pattern = BlockPattern.build(self.nodes, self.directed_edges, self.N)

    # -------- correspondences

    def _sample(self, count: int, total: int) -> np.ndarray:
        if count >= total:
            return np.arange(total)
        # sorted: neighbouring samples are neighbouring pixels, which keeps the k-d tree queries cache-friendly
        return np.sort(self.rng.choice(total, size=count, replace=False))

    def _correspondences(self, target: TargetFrame, R, T):
        """Every term's pairs at the current pose, concatenated (``correspondences.Pairs``)."""
        s = self.settings
        if not s.data_term:
            return self._only_matches(target, R, T)
        vid = self._sample(s.points, self.V.shape[0])
        forward, vs = forward_pairs(self.source, target, R, T, vid, s)
        parts = [forward]
        if s.backward_weight > 0:
            tid = self._sample(s.points, target.num_points)
            pool = self._sample(2 * s.points, self.V.shape[0])
            parts.append(backward_pairs(self.source, target, R, T, tid, pool, s))
        if s.silhouette_weight > 0:
            parts.append(self._silhouette_pairs(target, vid, vs))
        if s.coverage_weight > 0:
            parts.append(self._coverage_pairs(target, R, T))
        matches = getattr(target, "matches", None)
        self._match_count = 0
        if s.match_weight > 0 and matches is not None and matches.count:
            parts.append(match_pairs(self.source, matches, R, T, s, self._match_tau))
            self._match_count = parts[-1][0].size
        if len(parts) == 1:
            return parts[0]
        return tuple(np.concatenate(column) for column in zip(*parts, strict=True))

    def _only_matches(self, target: TargetFrame, R, T):
        """The match pairs alone (``data_term`` off)."""
        matches = getattr(target, "matches", None)
        self._match_count = 0  # with no depth data the matches are the data: the RMSE is theirs
        if matches is None or not matches.count:
            return no_pairs()
        return match_pairs(self.source, matches, R, T, self.settings, self._match_tau)

    def match_residuals(self, matches, R, T) -> np.ndarray:
        """(M,) distance of each match's vertex, deformed by (R, T), from its target point (metres)."""
        return match_residuals(self.source, matches, R, T)

    def _silhouette_pairs(self, target: TargetFrame, vid: np.ndarray, vs: np.ndarray):
        """Silhouette term: sampled points ``vid`` (deformed: ``vs``) projecting outside the mask → pulls."""
        if self._mask_cache is None or self._mask_cache[0] is not target:  # once per target frame
            self._mask_cache = (target, nearest_mask_pixel(target.mask))
        return silhouette_pairs(target, vid, vs, self._mask_cache[1], self.settings)

    def _coverage_pairs(self, target: TargetFrame, R, T):
        """Coverage term: mask pixels that no projected vertex covers → pulls on the nearest projected vertex."""
        return coverage_pairs(self.source, target, R, T, self.settings, self.rng)

    def _energy(self, vid, p, n, cw, pw, R, T) -> float:
        s = self.settings
        e = self.source.deform(vid, R, T) - p
        r_pl = np.einsum("ij,ij->i", e, n)
        data = huber_energy(r_pl, np.einsum("ij,ij->i", e, e), cw, s.huber_m, pw)
        return data + self._arap_weight() * arap_energy(self.directed_edges, self.G, R, T, self.directed_edge_weights)

    def _arap_weight(self) -> float:
        return self.settings.lambda_arap / max(self.directed_edges.shape[0], 1)

    # -------- linear algebra

    def _assemble(self, vid, p, n, cw, pw, R, T):
        """The normal equations at (R, T): blocks (B, 6, 6) on ``self.pattern``, rhs (N, 6), energy, and the sum of
        squared point-to-plane residuals."""
        s = self.settings
        pattern = self.pattern
        blocks = np.zeros((pattern.num_blocks, 6, 6))
        rhs = np.zeros((self.N, 6))
        e_data, sq, _ = accumulate_data(
            np.ascontiguousarray(vid, dtype=np.int64),
            np.ascontiguousarray(p),
            np.ascontiguousarray(n),
            np.ascontiguousarray(cw),
            np.ascontiguousarray(pw, dtype=np.float64),
            self.V,
            self.nodes,
            self.weights,
            self.G,
            R,
            T,
            pattern.vert_block,
            float(s.huber_m),
            blocks,
            rhs,
        )
        blocks = pattern.symmetrize(blocks)
        e_arap = accumulate_arap(
            self.directed_edges, self.G, R, T, self._arap_weight() * self.directed_edge_weights, pattern.edge_block,
            blocks, rhs,
        )
        return blocks, rhs, e_data + e_arap, sq

    def _solve(self, blocks: np.ndarray, rhs: np.ndarray, mu: float) -> np.ndarray:
        """LM step: solve (H + μ (diag H + ε)) δ = rhs; blocks (B, 6, 6), rhs (N, 6) → δ (N, 6)."""
        s = self.settings
        return solve_damped(self.pattern, blocks, rhs, mu, s.linear_solver, s.cg_iterations)

    def _rigid_align(self, target: TargetFrame, R, T):
        """Global rigid ICP on the deformed source (coarse stage): x ↦ Q(x − c) + c + t on all nodes."""
        s = self.settings
        self._match_tau = 8.0 * s.match_scale_m  # a far start: every match far
        for _ in range(s.rigid_iterations):
            vid, p, n, cw, pw = self._correspondences(target, R, T)
            if vid.size < 6:
                break
            x = self.source.deform(vid, R, T)
            Q, c, t, largest = rigid_plane_step(x, p, n, cw, pw, s.huber_m)
            R = Q[None] @ R
            T = (self.G + T - c) @ Q.T + c + t - self.G
            if largest < s.tol:
                break
        return R, T

    def _rigid_chamfer(self, target: TargetFrame, R, T, iterations: int):
        """Closed-form rigid chamfer ICP (large-motion stage, ``rigid_fit.rigid_chamfer``) between ``points``
        deformed source samples and as many target samples; the rigid motion x ↦ Q x + d is applied on top of the
        current deformation of every node."""
        s = self.settings
        vid = self._sample(s.points, self.V.shape[0])
        P = self.source.deform(vid, R, T)
        Y = target.points[self._sample(s.points, target.num_points)]
        if P.shape[0] < 3 or Y.shape[0] < 3:
            return R, T
        Q, d = rigid_chamfer(P, Y, iterations)
        return Q[None] @ R, (self.G + T) @ Q.T + d - self.G

    def coarse_settings(self) -> GNSettings:
        """The settings of the large-motion stage's first level (see ``GNSettings.coarse_iterations``)."""
        s = self.settings
        return replace(
            s,
            iterations=max(s.coarse_iterations, 1),
            max_distance_m=s.coarse_max_distance_m,
            lambda_arap=s.coarse_arap * s.lambda_arap,
            lambda_point=1.0,
            backward_weight=1.0,
            backward_point=1.0,
            max_normal_angle_deg=180.0,
            huber_m=1e3,
            damping=0.1,
            rigid_iterations=0,
            coarse_iterations=0,
            coarse_levels=1,
            coarse_rigid_iterations=0,
            points=s.coarse_points if s.coarse_points > 0 else s.points,
            silhouette_weight=0.0,
            coverage_weight=0.0,
            tol=0.0,
        )

    def coarse_schedule(self) -> list[GNSettings]:
        """The large-motion stage's levels (see ``GNSettings.coarse_levels``): settings per level."""
        s = self.settings
        first = self.coarse_settings()
        L = s.coarse_levels
        counts = np.diff(np.round(np.linspace(0, s.coarse_iterations, L + 1)).astype(int))
        levels = []
        for level, count in enumerate(counts):
            if count < 1:
                continue
            f = level / (L - 1) if L > 1 else 0.0
            levels.append(
                replace(
                    first,
                    iterations=int(count),
                    lambda_arap=first.lambda_arap ** (1 - f) * s.lambda_arap**f,
                    max_distance_m=first.max_distance_m ** (1 - f) * s.max_distance_m**f,
                )
            )
        return levels

    def _large_motion(self, target: TargetFrame, R, T):
        """The large-motion stage: rigid chamfer ICP, then the annealed chamfer levels, on the coarse graph when
        there is one (its result carried over to this graph)."""
        s = self.settings
        reg = self
        if self.coarse_graph is not None:
            if self._coarse_reg is None:
                self._coarse_reg = GraphRegistration(self.V, self.normals, self.coarse_graph, s)
            reg = self._coarse_reg
            reg.rng = self.rng
            R, T = transfer_node_transforms(self.graph, R, T, self.coarse_graph)
        schedule = self.coarse_schedule()
        saved = reg.settings
        try:
            reg.settings = schedule[0] if schedule else self.coarse_settings()
            if s.coarse_rigid_iterations > 0:
                R, T = reg._rigid_chamfer(target, R, T, s.coarse_rigid_iterations)
            for level in schedule:
                reg.settings = level
                R, T, _ = reg._fit(target, R, T)
        finally:
            reg.settings = saved
        if reg is not self:
            R, T = transfer_node_transforms(self.coarse_graph, R, T, self.graph)
        return R, T

    # -------- public

    def register(self, target: TargetFrame, rotations: np.ndarray, translations: np.ndarray):
        """Fit the graph to one target frame, starting from the given node transforms.

        target       : TargetFrame
        rotations    : (N, 3, 3) initial node rotations (e.g. the previous frame's)
        translations : (N, 3) initial node translations (metres)
        returns      : rotations (N, 3, 3), translations (N, 3), RegistrationInfo
        """
        t0 = time.perf_counter()
        R = np.array(rotations, dtype=np.float64, copy=True)
        T = np.array(translations, dtype=np.float64, copy=True)
        if target.num_points == 0:
            log.warning("empty target frame: transforms kept from the previous frame")
            return R, T, RegistrationInfo(0, np.zeros(1), 0, float("nan"), time.perf_counter() - t0)
        if self.settings.coarse_iterations > 0 or self.settings.coarse_rigid_iterations > 0:
            R, T = self._large_motion(target, R, T)
        R, T, (it, history, inliers, rmse) = self._fit(target, R, T)
        return R, T, RegistrationInfo(it, history, inliers, rmse, time.perf_counter() - t0)

    def _fit(self, target: TargetFrame, R, T):
        """Rigid ICP (``rigid_iterations``), then the LM iterations with the current settings.

        returns R, T, (iterations, energy history, inliers, rmse_m)
        """
        s = self.settings
        if s.data_term:
            R, T = self._rigid_align(target, R, T)
        history = []
        mu = s.damping
        it = 0
        inliers, sq = 0, 0.0
        for it in range(1, s.iterations + 1):  # noqa: B007 (reported after the loop)
            self._match_tau = max(s.match_scale_m, 8.0 * s.match_scale_m / 2.0 ** (it - 1))
            vid, p, n, cw, pw = self._correspondences(target, R, T)
            inliers = vid.size - self._match_count  # matches have no plane residual: not in the RMSE
            if inliers == 0:
                log.warning("no correspondences survive rejection; frame left at its initial pose")
                break
            blocks, rhs, energy, sq = self._assemble(vid, p, n, cw, pw, R, T)
            if not history:
                history.append(energy)
            accepted = False
            for _ in range(4):
                delta = self._solve(blocks, rhs, mu)
                R_new = axis_angle_to_matrix(delta[:, :3]) @ R
                T_new = T + delta[:, 3:]
                e_new = self._energy(vid, p, n, cw, pw, R_new, T_new)
                if e_new <= energy:
                    accepted = True
                    mu = max(mu / 3.0, 1e-8)
                    break
                mu *= 10.0
            if not accepted:
                history.append(energy)
                break
            R, T = R_new, T_new
            history.append(e_new)
            if np.abs(delta).max() < s.tol:
                break
        rmse = float(np.sqrt(sq / max(inliers, 1)))
        return R, T, (it, np.asarray(history), int(inliers), rmse)


def transfer_node_transforms(
    source: DeformationGraph, rotations: np.ndarray, translations: np.ndarray, target: DeformationGraph
) -> tuple[np.ndarray, np.ndarray]:
    """Node transforms of graph ``target`` that reproduce the deformation of graph ``source`` (same mesh).

    Each target node, sitting on mesh vertex ``target.node_vertex[j]``, gets the translation that moves it where
    the source graph's deformation moves that vertex, and the rotation nearest (SVD) to the skinning-weighted
    blend of the source rotations: coarse-to-fine initialisation (a coarse graph's fit seeds the fine graph).

    rotations (Ns, 3, 3), translations (Ns, 3) metres : source graph transforms
    returns : rotations (Nt, 3, 3), translations (Nt, 3)
    """
    vid = np.asarray(target.node_vertex, dtype=np.int64)
    G = np.asarray(target.node_positions, dtype=np.float64)
    nodes = source.vertex_nodes[vid]
    w = source.vertex_weights[vid]
    Tt = deform_points(G, nodes, w, source.node_positions, rotations, translations) - G
    M = np.einsum("nk,nkab->nab", w, np.asarray(rotations)[np.where(nodes >= 0, nodes, 0)])
    return nearest_rotation(M), Tt
