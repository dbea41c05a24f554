"""Gauss–Newton / Levenberg–Marquardt registration of an embedded deformation graph to a depth frame.

Unknowns: per node j a rotation R_j and translation T_j; each iteration solves for a tangent update
(δθ_j, δt_j) ∈ R⁶ and applies R_j ← exp([δθ_j]×) R_j, T_j ← T_j + δt_j (so rotations stay orthonormal).
A source point v bound to nodes k with weights w_k moves to v' = Σ_k w_k (R_k (v − g_k) + g_k + T_k).

Energy (per iteration, with correspondences (v', p, n) held fixed)::

    E = λ_data · mean_c ψ(c) [ (n·(v'−p))² + λ_pt ‖v'−p‖² ]
      + λ_arap · mean_(i,j) ‖R_i(g_j−g_i) + g_i + T_i − g_j − T_j‖²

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
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage
from scipy.sparse import bsr_matrix
from scipy.spatial import cKDTree

from transfer4d.errors import InputError
from transfer4d.kinematics import axis_angle_to_matrix, kabsch, nearest_rotation
from transfer4d.track.deformation_graph import DeformationGraph, deform_points, deform_points_and_normals
from transfer4d.track.kernels import (
    accumulate_arap,
    accumulate_data,
    arap_energy,
    huber_energy,
    image_plane_pull,
    pcg,
    pixels,
)
from transfer4d.track.target import TargetFrame

log = logging.getLogger(__name__)

__all__ = ["GNSettings", "GraphRegistration", "RegistrationInfo", "transfer_node_transforms"]


@dataclass(frozen=True)
class GNSettings:
    """Options of the Gauss–Newton / LM tracker (energy weights are for *mean* residuals).

    iterations          : GN iterations per frame (correspondences re-estimated each iteration)
    rigid_iterations    : global rigid point-to-plane ICP iterations run first (coarse stage; 0 = off)
    points              : source points sampled per iteration (and as many target points, backward term)
    lambda_data         : weight of the data term
    lambda_arap         : weight of the ARAP term
    lambda_point        : relative weight of the point-to-point part of the data term
    backward_weight     : weight of the target → source correspondences relative to source → target
    backward_point      : point-to-point weight of the backward pairs (0: point-to-plane only; the nearest
                          *sampled* source point is up to a sampling gap from the true one, and a pull across
                          that gap biases small motions, but large motions need it)
    max_distance_m      : correspondence rejection distance, metres
    max_normal_angle_deg: correspondence rejection angle between source and target normals
    huber_m             : Huber scale of the point-to-plane residual, metres
    association         : "nearest" (k-d tree) or "projective" (pixel look-up) for source → target
    linear_solver       : "cg" (block-Jacobi PCG) or "cholesky" (cholespy)
    cg_iterations       : most PCG iterations per GN step
    damping             : initial LM damping μ (relative to diag(H))
    tol                 : stop when the largest update is below this (radians / metres)
    coarse_iterations   : large-motion stage run first (0 = off): chamfer-like, i.e. point-to-point in both
                          directions with weight 1, rejection only beyond ``coarse_max_distance_m``, no
                          normal test, no robust kernel, ARAP × ``coarse_arap`` and strong LM damping (0.1)
                          so that each step stays small and correspondences are re-estimated often
    coarse_arap         : ARAP weight of the large-motion stage relative to ``lambda_arap`` (of its first level)
    coarse_levels       : the large-motion stage's iterations are split over this many levels whose ARAP weight
                          and rejection distance fall geometrically from ``coarse_arap`` × ``lambda_arap`` and
                          ``coarse_max_distance_m`` (first level) to ``lambda_arap`` and ``max_distance_m`` (last):
                          the stiffness annealing of non-rigid ICP (1 = one level at the first level's values)
    coarse_rigid_iterations : closed-form rigid chamfer ICP iterations (Kabsch on nearest pairs in both
                          directions, no rejection) run before the large-motion stage's non-rigid levels
    coarse_points       : points sampled per iteration in the large-motion stage (0 = ``points``)
    silhouette_weight   : weight of the silhouette term relative to the data term (0 = off): a sampled source
                          point projecting outside the target mask is pulled towards the nearest mask pixel (back-
                          projected at the point's depth), weight λ_data · w / points per point
    coverage_weight     : weight of the coverage term (0 = off): up to ``points`` mask pixels that no projected
                          source vertex covers each pull the nearest projected vertex towards them (at its depth),
                          weight λ_data · w / points per pixel; both terms act in the image plane only
    match_weight        : weight of the fixed matches a target frame may carry (``TargetFrame.matches``, e.g. from
                          image flow; 0 = ignored): point-to-point pulls of weight λ_data · w / points per match,
                          each times a Geman–McClure IRLS weight 1 / (1 + (r/τ)²)² of its residual r
    match_scale_m       : τ of that weight at the last GN iterations; the first iterations start at 8 τ and halve
                          it each iteration (graduated non-convexity: from a far start every match is far), so a
                          match the fitted, ARAP-smooth motion cannot explain ends with almost no weight
    data_term           : False: the fixed matches and ARAP only, no depth data and no rigid ICP (a frame's pose
                          initialised from matches that do not depend on the start, ``track.features``)
    """

    iterations: int = 8
    rigid_iterations: int = 3
    points: int = 2000
    lambda_data: float = 1.0
    lambda_arap: float = 1.0
    lambda_point: float = 0.1
    backward_weight: float = 0.5
    backward_point: float = 0.0
    max_distance_m: float = 0.05
    max_normal_angle_deg: float = 60.0
    huber_m: float = 0.01
    association: str = "nearest"
    linear_solver: str = "cg"
    cg_iterations: int = 30
    damping: float = 1e-4
    tol: float = 1e-5
    coarse_iterations: int = 0
    coarse_max_distance_m: float = 1.0
    coarse_arap: float = 0.1
    coarse_levels: int = 1
    coarse_rigid_iterations: int = 0
    coarse_points: int = 0
    silhouette_weight: float = 0.0
    coverage_weight: float = 0.0
    match_weight: float = 1.0
    match_scale_m: float = 0.02
    data_term: bool = True

    def __post_init__(self):
        if self.association not in ("nearest", "projective"):
            raise InputError(f"association must be 'nearest' or 'projective', got {self.association!r}")
        if self.linear_solver not in ("cg", "cholesky"):
            raise InputError(f"linear_solver must be 'cg' or 'cholesky', got {self.linear_solver!r}")
        if self.iterations < 1 or self.points < 1:
            raise InputError("iterations and points must be ≥ 1")
        if self.coarse_levels < 1:
            raise InputError(f"coarse_levels must be ≥ 1, got {self.coarse_levels}")
        if self.silhouette_weight < 0 or self.coverage_weight < 0 or self.match_weight < 0:
            raise InputError("silhouette_weight, coverage_weight and match_weight must be ≥ 0")
        if not self.match_scale_m > 0:
            raise InputError(f"match_scale_m must be > 0, got {self.match_scale_m}")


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
    settings : GNSettings
    seed     : random seed of the point sampling
    """

    def __init__(
        self,
        vertices,
        normals,
        graph: DeformationGraph,
        settings: GNSettings = GNSettings(),
        *,
        seed=0,
        coarse_graph: DeformationGraph | None = None,
    ):
        self.V = np.ascontiguousarray(vertices, dtype=np.float64)
        self.normals = np.ascontiguousarray(normals, dtype=np.float64)
        self.graph = graph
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
        N = self.G.shape[0]
        self.N = N
        e = np.asarray(graph.node_edges, dtype=np.int64).reshape(-1, 2)
        self.directed_edges = np.ascontiguousarray(np.concatenate([e, e[:, ::-1]]), dtype=np.int64)
        self._build_pattern()

    # -------- fixed block sparsity pattern

    def _build_pattern(self) -> None:
        N = self.N
        nodes = self.nodes
        valid = nodes >= 0
        k_idx = np.where(valid, nodes, 0)
        pairs_v = (k_idx[:, :, None] * N + k_idx[:, None, :]).reshape(-1)
        ok_v = (valid[:, :, None] & valid[:, None, :]).reshape(-1)
        de = self.directed_edges
        keys = np.concatenate(
            [
                pairs_v[ok_v],
                de[:, 0] * N + de[:, 1],
                de[:, 1] * N + de[:, 0],
                np.arange(N) * N + np.arange(N),
            ]
        )
        keys = np.unique(keys)
        self.block_keys = keys
        nb = keys.size
        vb = np.searchsorted(keys, pairs_v).reshape(-1, 4, 4)
        vb[~(valid[:, :, None] & valid[:, None, :])] = 0
        self.vert_block = np.ascontiguousarray(vb, dtype=np.int64)
        i, j = de[:, 0], de[:, 1]
        self.edge_block = np.ascontiguousarray(
            np.stack(
                [
                    np.searchsorted(keys, i * N + i),
                    np.searchsorted(keys, i * N + j),
                    np.searchsorted(keys, j * N + i),
                    np.searchsorted(keys, j * N + j),
                ],
                axis=1,
            ),
            dtype=np.int64,
        )
        self.diag_block = np.searchsorted(keys, np.arange(N) * N + np.arange(N))
        br, bc = np.divmod(keys, N)
        self.block_transpose = np.searchsorted(keys, bc * N + br)  # the pattern is symmetric
        # block-sparse (BSR) layout: keys are sorted row-major, so the blocks are already in BSR order
        self.bsr_indices = bc.astype(np.int32)
        self.bsr_indptr = np.searchsorted(br, np.arange(N + 1)).astype(np.int32)
        # CSR of the 6N × 6N matrix from the (nb, 6, 6) blocks: rows 6·br+u, cols 6·bc+v
        u = np.arange(6)
        rows = (6 * br[:, None, None] + u[None, :, None]) + 0 * u[None, None, :]
        cols = (6 * bc[:, None, None] + u[None, None, :]) + 0 * u[None, :, None]
        rows = rows.reshape(-1)
        cols = cols.reshape(-1)
        order = np.lexsort((cols, rows))
        self.csr_perm = order
        self.csr_indices = cols[order].astype(np.int32)
        self.csr_indptr = np.searchsorted(rows[order], np.arange(6 * N + 1)).astype(np.int32)
        self.coo_rows = rows[order].astype(np.int32)
        self.num_blocks = nb

    # -------- correspondences

    def _sample(self, count: int, total: int) -> np.ndarray:
        if count >= total:
            return np.arange(total)
        # sorted: neighbouring samples are neighbouring pixels, which keeps the k-d tree queries cache-friendly
        return np.sort(self.rng.choice(total, size=count, replace=False))

    def _correspondences(self, target: TargetFrame, R, T):
        s = self.settings
        if not s.data_term:
            return self._only_matches(target, R, T)
        cos_max = np.cos(np.deg2rad(s.max_normal_angle_deg))
        # forward: source samples → target
        vid = self._sample(s.points, self.V.shape[0])
        vs, ns = deform_points_and_normals(
            self.V[vid], self.normals[vid], self.nodes[vid], self.weights[vid], self.G, R, T
        )
        if s.association == "nearest":
            d, ti = target.tree.query(vs, k=1, distance_upper_bound=s.max_distance_m)
            ok = np.isfinite(d)
            ti = np.where(ok, ti, 0)
        else:
            uv = vs @ target.K.T
            with np.errstate(divide="ignore", invalid="ignore"):
                col = np.rint(uv[:, 0] / uv[:, 2])
                row = np.rint(uv[:, 1] / uv[:, 2])
            H, W = target.valid.shape
            inside = (uv[:, 2] > 0) & (col >= 0) & (col < W) & (row >= 0) & (row < H)
            rr = np.where(inside, row, 0).astype(np.int64)
            cc = np.where(inside, col, 0).astype(np.int64)
            ti = target.pixel_index[rr, cc]
            ok = inside & (ti >= 0)
            ti = np.where(ok, ti, 0)
            ok &= np.linalg.norm(target.points[ti] - vs, axis=1) < s.max_distance_m
        ok &= np.einsum("ij,ij->i", ns, target.normals[ti]) > cos_max
        f_vid, f_p, f_n = vid[ok], target.points[ti[ok]], target.normals[ti[ok]]
        f_w = np.full(f_vid.size, s.lambda_data / max(vid.size, 1))
        f_pw = np.full(f_vid.size, s.lambda_point)
        parts = [(f_vid, f_p, f_n, f_w, f_pw)]
        if s.backward_weight > 0:
            # backward: target samples → nearest deformed source sample
            tid = self._sample(s.points, target.num_points)
            pool = self._sample(2 * s.points, self.V.shape[0])
            vp, npool = deform_points_and_normals(
                self.V[pool], self.normals[pool], self.nodes[pool], self.weights[pool], self.G, R, T
            )
            d, si = cKDTree(vp).query(target.points[tid], k=1, distance_upper_bound=s.max_distance_m)
            okb = np.isfinite(d)
            si = np.where(okb, si, 0)
            okb &= np.einsum("ij,ij->i", npool[si], target.normals[tid]) > cos_max
            b_vid, b_p, b_n = pool[si[okb]], target.points[tid[okb]], target.normals[tid[okb]]
            b_w = np.full(b_vid.size, s.lambda_data * s.backward_weight / max(tid.size, 1))
            b_pw = np.full(b_vid.size, s.backward_point)
            parts.append((b_vid, b_p, b_n, b_w, b_pw))
        if s.silhouette_weight > 0:
            parts.append(self._silhouette_pairs(target, vid, vs))
        if s.coverage_weight > 0:
            parts.append(self._coverage_pairs(target, R, T))
        matches = getattr(target, "matches", None)
        self._match_count = 0
        if s.match_weight > 0 and matches is not None and matches.count:
            parts.append(self._match_pairs(matches, R, T))
            self._match_count = parts[-1][0].size
        if len(parts) == 1:
            return parts[0]
        return tuple(np.concatenate(column) for column in zip(*parts, strict=True))

    def _only_matches(self, target: TargetFrame, R, T):
        """The match pairs alone (``data_term`` off)."""
        matches = getattr(target, "matches", None)
        if matches is None or not matches.count:
            self._match_count = 0
            empty = np.zeros(0)
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3)), empty, empty
        pairs = self._match_pairs(matches, R, T)
        self._match_count = 0  # they are the data here: the RMSE is theirs
        return pairs

    def _match_pairs(self, matches, R, T):
        """Fixed matches → point-to-point pulls (zero normal: no plane part) with IRLS weights at scale τ."""
        s = self.settings
        vid = matches.vertex_ids
        v = deform_points(self.V[vid], self.nodes[vid], self.weights[vid], self.G, R, T)
        r = np.linalg.norm(v - matches.points, axis=1)
        gm = 1.0 / (1.0 + (r / self._match_tau) ** 2) ** 2
        w = s.lambda_data * s.match_weight / s.points * gm
        return vid, matches.points, np.zeros((vid.size, 3)), w, np.ones(vid.size)

    def match_residuals(self, matches, R, T) -> np.ndarray:
        """(M,) distance of each match's vertex, deformed by (R, T), from its target point (metres)."""
        vid = matches.vertex_ids
        v = deform_points(self.V[vid], self.nodes[vid], self.weights[vid], self.G, R, T)
        return np.linalg.norm(v - matches.points, axis=1)

    def _nearest_mask_pixel(self, target: TargetFrame) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) row and column of the nearest target-mask pixel of every pixel (cached per target)."""
        if self._mask_cache is None or self._mask_cache[0] is not target:
            _, (rows, cols) = ndimage.distance_transform_edt(~target.mask, return_indices=True)
            self._mask_cache = (target, rows, cols)
        return self._mask_cache[1], self._mask_cache[2]

    def _silhouette_pairs(self, target: TargetFrame, vid: np.ndarray, vs: np.ndarray):
        """Silhouette term: sampled points ``vid`` (deformed: ``vs``) projecting outside the mask → pulls."""
        s = self.settings
        H, W = target.mask.shape
        row, col, z = pixels(vs, target.K)
        rr = np.clip(row, 0, H - 1)
        cc = np.clip(col, 0, W - 1)
        outside = (z > 0) & ~(target.mask[rr, cc] & (rr == row) & (cc == col))
        near_r, near_c = self._nearest_mask_pixel(target)
        i = np.flatnonzero(outside)
        p, n, ok = image_plane_pull(vs[i], near_r[rr[i], cc[i]], near_c[rr[i], cc[i]], target.K)
        w = np.full(int(ok.sum()), s.lambda_data * s.silhouette_weight / max(vid.size, 1))
        return vid[i[ok]], p[ok], n[ok], w, np.zeros(w.size)

    def _coverage_pairs(self, target: TargetFrame, R, T):
        """Coverage term: mask pixels that no projected vertex covers → pulls on the nearest projected vertex."""
        s = self.settings
        H, W = target.mask.shape
        v = deform_points(self.V, self.nodes, self.weights, self.G, R, T)
        row, col, z = pixels(v, target.K)
        on = (z > 0) & (row >= 0) & (row < H) & (col >= 0) & (col < W)
        empty = (np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0))
        if not on.any():
            return empty
        # work on the bounding box of the mask and the projected vertices (one pixel margin)
        mr, mc = np.nonzero(target.mask)
        r0 = max(min(int(mr.min()), int(row[on].min())) - 1, 0)
        c0 = max(min(int(mc.min()), int(col[on].min())) - 1, 0)
        r1 = min(max(int(mr.max()), int(row[on].max())) + 2, H)
        c1 = min(max(int(mc.max()), int(col[on].max())) + 2, W)
        vertex_at = np.full((r1 - r0, c1 - c0), -1, dtype=np.int64)
        idx = np.flatnonzero(on)
        vertex_at[row[idx] - r0, col[idx] - c0] = idx
        splat = vertex_at >= 0
        # a stretched mesh leaves one-pixel gaps between its projected vertices: they count as covered
        covered = ndimage.binary_closing(splat, structure=np.ones((3, 3), dtype=bool))
        pr, pc = np.nonzero(target.mask[r0:r1, c0:c1] & ~covered)
        if pr.size == 0:
            return empty
        if pr.size > s.points:
            pick = self.rng.choice(pr.size, size=s.points, replace=False)
            pr, pc = pr[pick], pc[pick]
        _, (nr, nc) = ndimage.distance_transform_edt(~splat, return_indices=True)
        vi = vertex_at[nr[pr, pc], nc[pr, pc]]
        p, n, ok = image_plane_pull(v[vi], pr + r0, pc + c0, target.K)
        w = np.full(int(ok.sum()), s.lambda_data * s.coverage_weight / s.points)
        return vi[ok], p[ok], n[ok], w, np.zeros(w.size)

    def _energy(self, vid, p, n, cw, pw, R, T) -> float:
        s = self.settings
        v = deform_points(self.V[vid], self.nodes[vid], self.weights[vid], self.G, R, T)
        e = v - p
        r_pl = np.einsum("ij,ij->i", e, n)
        data = huber_energy(r_pl, np.einsum("ij,ij->i", e, e), cw, s.huber_m, pw)
        return data + self._arap_weight() * arap_energy(self.directed_edges, self.G, R, T)

    def _arap_weight(self) -> float:
        return self.settings.lambda_arap / max(self.directed_edges.shape[0], 1)

    # -------- linear algebra

    def _assemble(self, vid, p, n, cw, pw, R, T):
        s = self.settings
        blocks = np.zeros((self.num_blocks, 6, 6))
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
            self.vert_block,
            float(s.huber_m),
            blocks,
            rhs,
        )
        blocks = self._symmetrize(blocks)
        e_arap = accumulate_arap(
            self.directed_edges, self.G, R, T, self._arap_weight(), self.edge_block, blocks, rhs
        )
        return blocks, rhs, e_data + e_arap, sq

    def _symmetrize(self, upper: np.ndarray) -> np.ndarray:
        """Full blocks from the data kernel's one-sided ones: H_ab = P_ab + P_baᵀ off the diagonal."""
        full = upper + upper[self.block_transpose].transpose(0, 2, 1)
        full[self.diag_block] = upper[self.diag_block]
        return full

    def _solve(self, blocks: np.ndarray, rhs: np.ndarray, mu: float) -> np.ndarray:
        """LM step: solve (H + μ (diag H + ε)) δ = rhs; blocks (num_blocks, 6, 6), rhs (N, 6) → δ (N, 6)."""
        s = self.settings
        N = self.N
        diag = blocks[self.diag_block]  # (N, 6, 6)
        dvals = np.einsum("nii->ni", diag)
        scale = float(np.mean(dvals)) if dvals.size else 1.0
        damp = mu * (dvals + 1e-6 * scale) + 1e-12  # (N, 6)
        b = rhs.reshape(-1)
        if s.linear_solver == "cholesky":
            from cholespy import CholeskySolverD, MatrixType

            damped = blocks.copy()
            idx = np.arange(6)
            damped[self.diag_block[:, None], idx[None, :], idx[None, :]] += damp
            data = damped.reshape(-1)[self.csr_perm]
            solver = CholeskySolverD(6 * N, self.coo_rows, self.csr_indices, data, MatrixType.COO)
            x = np.zeros(6 * N)
            solver.solve(b, x)
            return x.reshape(N, 6)
        # the damping stays out of the matrix (a diagonal added in the product): no copy of the blocks per trial μ
        A = bsr_matrix((blocks, self.bsr_indices, self.bsr_indptr), shape=(6 * N, 6 * N), copy=False)
        damp_flat = damp.reshape(-1)
        diag = diag.copy()
        diag[:, np.arange(6), np.arange(6)] += damp
        Minv = np.linalg.inv(diag)  # block-Jacobi preconditioner

        def matvec(x):
            return A @ x + damp_flat * x

        return pcg(matvec, b, Minv, s.cg_iterations).reshape(N, 6)

    def _rigid_align(self, target: TargetFrame, R, T):
        """Global rigid ICP on the deformed source (coarse stage): x ↦ Q(x − c) + c + d on all nodes."""
        s = self.settings
        self._match_tau = 8.0 * s.match_scale_m  # a far start: every match far
        for _ in range(s.rigid_iterations):
            vid, p, n, cw, pw = self._correspondences(target, R, T)
            if vid.size < 6:
                break
            x = deform_points(self.V[vid], self.nodes[vid], self.weights[vid], self.G, R, T)
            c = x.mean(axis=0)
            xc = x - c
            e = x - p
            r_pl = np.einsum("ij,ij->i", e, n)
            ar = np.abs(r_pl)
            psi = cw * np.where(ar <= s.huber_m, 1.0, s.huber_m / np.maximum(ar, 1e-300))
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
            R = Q[None] @ R
            T = (self.G + T - c) @ Q.T + c + delta[3:] - self.G
            if np.abs(delta).max() < s.tol:
                break
        return R, T

    def _rigid_chamfer(self, target: TargetFrame, R, T, iterations: int):
        """Closed-form rigid chamfer ICP (large-motion stage): Kabsch on the nearest pairs in both directions
        between ``points`` deformed source samples and as many target samples, no rejection; the rigid motion
        x ↦ Q x + d is applied on top of the current deformation of every node."""
        s = self.settings
        vid = self._sample(s.points, self.V.shape[0])
        P = deform_points(self.V[vid], self.nodes[vid], self.weights[vid], self.G, R, T)
        Y = target.points[self._sample(s.points, target.num_points)]
        if P.shape[0] < 3 or Y.shape[0] < 3:
            return R, T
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
