"""Settings of the Gauss–Newton / LM registration (``solver.GraphRegistration``); see the solver's docstring for
the energy they weigh."""

from __future__ import annotations

from dataclasses import dataclass

from transfer4d.errors import InputError

__all__ = ["GNSettings"]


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
