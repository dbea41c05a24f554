"""The Track stage: non-rigid registration of the incomplete source mesh through a whole depth video.

Steps: segment the source frame (mask, or depth range + largest component, optional floor removal, border
erosion) → triangulate it (``depth_mesh``) → embedded deformation graph (``deformation_graph``) → for every
other frame, outwards from the source frame, register the graph to that frame's object points starting from
a constant-velocity prediction from the two neighbouring frames' results (``solver.GraphRegistration``,
Gauss–Newton/LM, or ``sgd.SGDRegistration``, the published reference optimiser). A frame whose quick
silhouette check fails is registered again with a large-motion stage and the better fit kept; a frame whose
silhouette barely overlaps its starting pose ("distant": frames far apart) is fitted twice, globally (rigid
chamfer ICP, stiffness-annealed chamfer levels on a coarser graph, silhouette terms) and locally, and the better
fit kept. Frames without a mask are segmented by a depth range and image region around the object as tracked in
the neighbouring frame.
Pure function: no I/O.
"""

from __future__ import annotations

import logging
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from transfer4d.errors import InputError
from transfer4d.records import Capture, GroundTruth, Track
from transfer4d.track.deformation_graph import DeformationGraph, build_deformation_graph, deform_points
from transfer4d.track.depth_mesh import DepthMesh, build_depth_mesh
from transfer4d.track.flow import FlowSettings, flow_matches
from transfer4d.track.segment import segment_frame
from transfer4d.track.sgd import SGDRegistration, SGDSettings
from transfer4d.track.solver import GNSettings, GraphRegistration
from transfer4d.track.target import TargetFrame

log = logging.getLogger(__name__)

__all__ = [
    "TrackOutput",
    "TrackSettings",
    "ground_truth_error",
    "oracle_silhouette",
    "resolve_source_frame",
    "run_track",
    "segment_source",
    "silhouette_summary",
    "track",
]

# ``source_frame="auto"``: at most this many frames are segmented on a regular grid (then refined)
AUTO_SOURCE_GRID = 30


@dataclass(frozen=True)
class TrackSettings:
    """Options of the track stage (metres, pixels).

    source_frame      : index of the frame whose depth becomes the source mesh, or "auto": the frame whose
                        segmented object silhouette is largest (see ``resolve_source_frame``)
    near_m, far_m     : depth range for frames without a mask (None: auto from the source frame)
    remove_floor      : remove a dominant plane (RANSAC) from masks made by depth range
    erode_px          : mask border erosion (removes flying pixels)
    max_edge_m        : longest triangle edge of the depth mesh
    min_component_vertices : smaller connected pieces of the depth mesh are dropped
    sigma_m           : deformation graph node spacing and skinning width
    solver            : "gn" (Gauss–Newton/LM) or "sgd" (published reference optimiser)
    gn, sgd           : settings of either solver
    range_margin_m    : depth margin around the tracked object for frames without a mask
    region_margin_px  : image margin around the tracked object's projection for frames without a mask
    region_grow       : the object may extend beyond that region (whole depth-range pieces touching it are
                        kept) by up to this fraction of the region's larger side (0: cut at the region), so
                        that an object far from its predicted place (frames far apart) is not cut off
    poor_iou          : frames whose silhouette IoU is below this are flagged (metrics and a warning)
    retry_poor        : (gn) a frame whose quick silhouette check (projected vertices vs mask) falls below
                        ``poor_iou`` is registered again with a large-motion stage of ``coarse_iterations``
                        first (see ``GNSettings.coarse_iterations``); the better of the two fits is kept.
                        Only a sudden drop (by more than ``retry_drop`` from the neighbouring frame) is retried
    predict_motion    : (gn) initialise each frame by constant-velocity extrapolation of the two previous
                        frames' node transforms (instead of the previous frame's), which removes most of the
                        lag of ICP-type trackers along weakly observed directions (sliding along a body)
    large_motion      : (gn) register every frame with the large-motion settings (for frames far apart)
    distant_iou       : (gn) a frame whose silhouette overlaps its initial pose's (quick check) less than
                        this is registered with ``distant_frame_settings`` (and ``local_distant_settings``, see
                        ``distant_local``) at once (frames far apart; no flag needed); 0 = off
    coarse_sigma_factor : (gn) distant frames run their large-motion stage on a coarser deformation graph
                        (node spacing ``coarse_sigma_factor`` × ``sigma_m``, built on the first such frame) whose
                        fit initialises the fine graph; ≤ 1 = on the fine graph itself
    distant_local     : (gn) register a distant frame a second time with ``local_distant_settings`` (a stiff
                        chamfer stage from the initial pose, no rigid jump) and keep whichever fit has the better
                        quick silhouette check: the global fit can reach a far pose, but where the start was
                        closer than the silhouettes suggest (thin legs off their predicted place, surface not in
                        the source mesh) its rigid chamfer jump can land worse than a local fit
    flow              : (gn) add image-flow matches from the previous frame to each frame's registration (see
                        ``track.flow``; their weight is ``gn.match_weight``), on the capture's colour where it
                        has ``color/``, else on a shading of the depth
    flow_settings     : options of those matches
    metrics           : render the tracked mesh into every frame for IoU/DIC (off: faster, no IoU)
    seed              : random seed of point sampling
    """

    source_frame: int | str = 0
    near_m: float | None = None
    far_m: float | None = None
    remove_floor: bool = False
    erode_px: int = 1
    max_edge_m: float = 0.05
    min_component_vertices: int = 50
    sigma_m: float = 0.05
    solver: str = "gn"
    gn: GNSettings = field(default_factory=GNSettings)
    sgd: SGDSettings = field(default_factory=SGDSettings)
    range_margin_m: float = 0.15
    region_margin_px: int = 12
    region_grow: float = 0.5
    poor_iou: float = 0.8
    retry_poor: bool = True
    retry_drop: float = 0.05
    predict_motion: bool = True
    large_motion: bool = False
    coarse_iterations: int = 40
    distant_iou: float = 0.5
    coarse_sigma_factor: float = 2.0
    distant_local: bool = True
    flow: bool = True
    flow_settings: FlowSettings = field(default_factory=FlowSettings)
    metrics: bool = True
    seed: int = 0

    def __post_init__(self):
        sf = self.source_frame
        if isinstance(sf, str):
            if sf != "auto":
                raise InputError(f"--source-frame must be a frame index or 'auto', got {sf!r}")
        elif isinstance(sf, bool) or not isinstance(sf, int | np.integer) or sf < 0:
            raise InputError(f"--source-frame must be a frame index ≥ 0 or 'auto', got {sf!r}")
        if self.solver not in ("gn", "sgd"):
            raise InputError(f"--solver must be 'gn' or 'sgd', got {self.solver!r}")
        if not self.sigma_m > 0:
            raise InputError(f"--sigma must be > 0 m, got {self.sigma_m}")
        if self.near_m is not None and self.far_m is not None and not self.far_m > self.near_m:
            raise InputError(f"--near ({self.near_m} m) must be smaller than --far ({self.far_m} m)")


@dataclass(frozen=True)
class TrackOutput:
    """Everything the stage produces: the record, its metrics, and the intermediate graph and masks.

    track   : records.Track
    metrics : dict (JSON-able)
    graph   : DeformationGraph of the source mesh
    masks   : (T, H, W) bool — the object masks the frames were registered to
    """

    track: Track
    metrics: dict
    graph: DeformationGraph
    masks: np.ndarray


def segment_source(capture: Capture, settings: TrackSettings) -> np.ndarray:
    """(H, W) bool object mask of the source frame (capture mask where present, else depth range)."""
    s = settings.source_frame
    if s == "auto":
        s = resolve_source_frame(capture, settings)
    mask = None
    if capture.masks is not None and capture.mask_present[s]:
        mask = capture.masks[s]
    return segment_frame(
        capture.depth_m[s],
        capture.K,
        mask=mask,
        near_m=settings.near_m,
        far_m=settings.far_m,
        remove_floor=settings.remove_floor and mask is None,
        erode_px=settings.erode_px,
    )


def resolve_source_frame(capture: Capture, settings: TrackSettings) -> int:
    """The source frame of ``settings``: its index, or for ``"auto"`` the frame whose object silhouette is largest.

    A frame's silhouette is ``segment_source`` with that frame as the source (its mask where the capture has
    one, else the depth range search; ~40 ms a frame at 640×576), counted in pixels. With more than
    ``AUTO_SOURCE_GRID`` frames only a regular grid of at most that many frames is segmented, then the best
    grid frame is refined by bisection (the frames half a grid step either side of the best so far, then a
    quarter, … down to 1): exact for ≤ ``AUTO_SOURCE_GRID`` frames, otherwise the largest silhouette near the
    grid's best (≤ 30 + 2·log2(T / 30) frames segmented). Ties go to the earliest frame; a frame that cannot be
    segmented (no depth) counts as empty.

    returns : int in [0, T)
    """
    T = capture.num_frames
    if settings.source_frame != "auto":
        if not 0 <= settings.source_frame < T:
            raise InputError(f"--source-frame {settings.source_frame} is out of range: the capture has {T} frames")
        return int(settings.source_frame)
    t0 = time.perf_counter()
    sizes: dict[int, int] = {}

    def size(t: int) -> int:
        if t not in sizes:
            try:
                sizes[t] = int(np.count_nonzero(segment_source(capture, replace(settings, source_frame=t))))
            except InputError:
                sizes[t] = 0
        return sizes[t]

    step = -(-T // AUTO_SOURCE_GRID)  # ceil
    for t in range(0, T, step):
        size(t)

    def best_of(frames) -> int:
        return max(frames, key=lambda t: (sizes[t], -t))

    best = best_of(sizes)
    half = step
    while half > 1:
        half = (half + 1) // 2
        around = [t for t in (best - half, best, best + half) if 0 <= t < T]
        for t in around:
            size(t)
        best = best_of(around)
    log.info(
        "source frame auto: frame %d (%d object pixels; %d of %d frames segmented in %.2f s)",
        best,
        sizes[best],
        len(sizes),
        T,
        time.perf_counter() - t0,
    )
    return best


def _segment_tracked(capture: Capture, t: int, previous_vertices: np.ndarray, settings: TrackSettings):
    """Mask of frame t: its own mask if present, else depth range + image region around the tracked object."""
    if capture.masks is not None and capture.mask_present[t]:
        return segment_frame(capture.depth_m[t], capture.K, mask=capture.masks[t], erode_px=settings.erode_px)
    z = previous_vertices[:, 2]
    near = float(z.min() - settings.range_margin_m)
    far = float(z.max() + settings.range_margin_m)
    if settings.near_m is not None:
        near = max(near, settings.near_m)
    if settings.far_m is not None:
        far = min(far, settings.far_m)
    H, W = capture.image_size
    uv, _ = _project(previous_vertices, capture.K)
    pad = settings.region_margin_px
    c0, r0 = np.floor(uv.min(axis=0)).astype(int) - pad
    c1, r1 = np.ceil(uv.max(axis=0)).astype(int) + pad
    region = np.zeros((H, W), dtype=bool)
    region[max(r0, 0) : max(r1 + 1, 0), max(c0, 0) : max(c1 + 1, 0)] = True
    grow = None
    if settings.region_grow > 0:
        g = max(pad, int(np.ceil(settings.region_grow * max(r1 - r0, c1 - c0))))
        grow = np.zeros((H, W), dtype=bool)
        grow[max(r0 - g, 0) : max(r1 + g + 1, 0), max(c0 - g, 0) : max(c1 + g + 1, 0)] = True
    return segment_frame(
        capture.depth_m[t],
        capture.K,
        near_m=near,
        far_m=max(far, near + 1e-3),
        remove_floor=settings.remove_floor,
        erode_px=settings.erode_px,
        region=region,
        grow_region=grow,
        component_fraction=0.05,
    )


def large_motion_settings(gn: GNSettings, coarse_iterations: int) -> GNSettings:
    """GN settings for a frame that moved too far for the default fit.

    A chamfer-like coarse stage (``GNSettings.coarse_iterations``), then a refinement that keeps ARAP soft
    (× 0.03), point-to-point pulls in both directions, correspondences within 0.1 m and LM damping 0.1 (the
    default, stiffer refinement pulls a strongly deformed pose back towards the source shape).
    """
    return replace(
        gn,
        coarse_iterations=coarse_iterations,
        iterations=max(gn.iterations, 30),
        max_distance_m=0.1,
        lambda_arap=0.03 * gn.lambda_arap,
        backward_weight=2.0,
        backward_point=1.0,
        lambda_point=1.0,
        rigid_iterations=0,
        damping=0.1,
        huber_m=1.0,
    )


def local_distant_settings(gn: GNSettings, coarse_iterations: int = 100) -> GNSettings:
    """GN settings of the local fit of a distant frame (``TrackSettings.distant_local``): the large-motion
    settings with a longer coarse stage, a stiff graph in that stage (ARAP 10 × the refinement's) and a longer
    refinement (60 iterations); no rigid jump, no annealing, no silhouette terms.
    """
    lm = large_motion_settings(gn, coarse_iterations)
    return replace(lm, coarse_arap=10.0, iterations=max(lm.iterations, 60))


def distant_frame_settings(gn: GNSettings, coarse_iterations: int = 100) -> GNSettings:
    """GN settings of the global fit of a distant frame (silhouettes barely overlap at the start, e.g. a pair of
    frames of a video far apart): the large-motion settings with an annealed coarse stage and silhouette terms in
    the refinement.

    Coarse stage (``gn.points // 2`` samples per iteration): a closed-form rigid chamfer ICP (40 iterations),
    then ``coarse_iterations`` chamfer iterations over 5 levels whose ARAP weight falls from the default
    tracker's (``gn.lambda_arap``) to the refinement's (× 0.03) and whose rejection distance falls from 1 m to
    the refinement's 0.1 m; ``run_track`` runs it on the coarse graph of ``TrackSettings.coarse_sigma_factor``.
    Without the rigid start the nearest-point pulls fold a limb onto its neighbour (a moose's far hind leg onto
    the near one) while the body is still moving into place; a stiff graph first moves the body and leaves the
    limbs to the softer levels. The refinement (30 iterations) adds the silhouette (weight 2) and coverage
    (weight 8) terms: source points that project off the mask are pulled back in, and mask pixels that nothing
    covers (thin legs, antlers) pull the nearest vertex out. Coverage assumes the source mesh can cover the
    frame's silhouette; where it cannot (surface the source frame did not see) it stretches the mesh, which is
    why ``run_track`` also runs ``local_distant_settings`` and keeps the better fit.
    """
    lm = large_motion_settings(gn, coarse_iterations)
    return replace(
        lm,
        coarse_rigid_iterations=40,
        coarse_levels=5,
        coarse_arap=gn.lambda_arap / lm.lambda_arap,
        coarse_points=max(gn.points // 2, 500),
        silhouette_weight=2.0,
        coverage_weight=8.0,
    )


def _project(points: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of (n, 3) points with z > 0 → uv (n, 2) (column, row), z (n,); no skew handling
    beyond K[0, 1]. A lean version of ``camera.project`` for the per-frame loop."""
    z = points[:, 2]
    inv_z = 1.0 / np.where(z > 0, z, np.inf)
    x = points[:, 0] * inv_z
    y = points[:, 1] * inv_z
    uv = np.empty((points.shape[0], 2))
    uv[:, 0] = K[0, 0] * x + K[0, 1] * y + K[0, 2]
    uv[:, 1] = K[1, 1] * y + K[1, 2]
    return uv, z


def quick_iou(vertices: np.ndarray, mask: np.ndarray, K: np.ndarray) -> float:
    """Silhouette IoU of projected vertices (one pixel each) against a mask: a cheap fit check.

    vertices : (V, 3) camera frame, metres; mask : (H, W) bool; returns float in [0, 1]
    """
    H, W = mask.shape
    uv, z = _project(vertices, K)
    col = np.rint(uv[:, 0])
    row = np.rint(uv[:, 1])
    ok = (z > 0) & (col >= 0) & (col < W) & (row >= 0) & (row < H)
    splat = np.zeros((H, W), dtype=bool)
    splat[row[ok].astype(np.int64), col[ok].astype(np.int64)] = True
    union = np.count_nonzero(splat | mask)
    return 1.0 if union == 0 else float(np.count_nonzero(splat & mask) / union)


def predict_constant_velocity(R2: np.ndarray, T2: np.ndarray, R1: np.ndarray, T1: np.ndarray):
    """Node transforms at the next frame if each node keeps its last relative motion.

    With node maps M(x) = R(x − g) + g + T at the two previous frames (2 = older, 1 = newer), the relative
    motion M1 ∘ M2⁻¹ applied once more gives R = Q R1 and T = T1 + Q (T1 − T2) with Q = R1 R2ᵀ.

    R2, R1 : (N, 3, 3); T2, T1 : (N, 3); returns R (N, 3, 3), T (N, 3)
    """
    Q = R1 @ np.swapaxes(R2, -1, -2)
    # re-orthonormalise (products of many rotations drift)
    U, _, Vt = np.linalg.svd(Q @ R1)
    R = U @ Vt
    flip = np.linalg.det(R) < 0
    if flip.any():
        U[flip, :, 2] *= -1
        R[flip] = U[flip] @ Vt[flip]
    return R, T1 + np.einsum("nab,nb->na", Q, T1 - T2)


def _frame_order(T: int, source: int) -> list[tuple[int, int]]:
    """(frame, initialise-from frame) pairs: forwards from the source frame, then backwards."""
    return [(t, t - 1) for t in range(source + 1, T)] + [(t, t + 1) for t in range(source - 1, -1, -1)]


def run_track(
    capture: Capture,
    *,
    settings: TrackSettings = TrackSettings(),
    progress: Callable[[int, int], None] | None = None,
    gt: GroundTruth | None = None,
) -> TrackOutput:
    """Track the source mesh through the capture (see the module docstring).

    capture  : records.Capture
    settings : TrackSettings
    progress : (done, total) callback, once per frame
    gt       : ground truth of a synthetic capture (adds track_err_* to the metrics)
    returns  : TrackOutput
    """
    T = capture.num_frames
    auto_source = settings.source_frame == "auto"
    t_select = time.perf_counter()
    settings = replace(settings, source_frame=resolve_source_frame(capture, settings))  # checks the range
    select_seconds = time.perf_counter() - t_select
    s = settings.source_frame
    t_start = time.perf_counter()
    source_mask = segment_source(capture, settings)
    mesh: DepthMesh = build_depth_mesh(
        capture.depth_m[s],
        source_mask,
        capture.K,
        max_edge_m=settings.max_edge_m,
        min_component_vertices=settings.min_component_vertices,
    )
    graph = build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=settings.sigma_m)
    N = graph.num_nodes
    if settings.solver == "gn":
        gn = large_motion_settings(settings.gn, settings.coarse_iterations) if settings.large_motion else settings.gn
        reg = GraphRegistration(mesh.vertices, mesh.normals, graph, gn, seed=settings.seed)
    else:
        reg = SGDRegistration(mesh.vertices, mesh.normals, graph, settings.sgd, seed=settings.seed)
    rotations = np.tile(np.eye(3), (T, N, 1, 1))
    translations = np.zeros((T, N, 3))
    trajectory = np.empty((T, mesh.num_vertices, 3))
    trajectory[s] = mesh.vertices
    masks = np.zeros((T,) + capture.image_size, dtype=bool)
    masks[s] = source_mask
    frame_seconds = np.zeros(T)
    frame_cpu = np.zeros(T)
    rmse = np.full(T, np.nan)
    inliers = np.zeros(T, dtype=np.int64)
    retried: list[int] = []
    distant_frames: list[int] = []
    quick = np.ones(T)  # quick silhouette check per tracked frame (the source frame counts as 1)
    q2 = 0.0
    coarse_graph: DeformationGraph | None = None  # built on the first distant frame
    local_kept: list[int] = []  # distant frames whose local fit was kept
    # the reference optimiser starts every frame from the previous one, as published
    predict = settings.predict_motion and settings.solver == "gn"
    use_flow = settings.flow and settings.solver == "gn" and settings.gn.match_weight > 0
    match_counts = np.zeros(T, dtype=np.int64)
    match_kept = np.zeros(T, dtype=np.int64)
    done = 1
    if progress is not None:
        progress(done, T)
    for t, prev in _frame_order(T, s):
        t0 = time.perf_counter()
        c0 = time.process_time()
        masks[t] = _segment_tracked(capture, t, trajectory[prev], settings)
        target = TargetFrame.from_depth(capture.depth_m[t], masks[t], capture.K, max_step_m=settings.max_edge_m)
        if use_flow:
            target.matches = flow_matches(
                trajectory[prev],
                capture.depth_m[prev],
                masks[prev],
                target,
                capture.depth_m[t],
                settings=settings.flow_settings,
                previous_color=None if capture.color is None else capture.color[prev],
                color=None if capture.color is None else capture.color[t],
                seed=settings.seed + t,
            )
            match_counts[t] = target.matches.count
        R0, T0 = rotations[prev], translations[prev]
        prev2 = 2 * prev - t  # the frame before ``prev`` in tracking order
        already = (prev2 >= s) if t > s else (prev2 <= s)
        if predict and 0 <= prev2 < T and already:
            R0, T0 = predict_constant_velocity(rotations[prev2], translations[prev2], R0, T0)
        distant = False
        if settings.solver == "gn" and not settings.large_motion and settings.distant_iou > 0:
            start = deform_points(
                mesh.vertices, graph.vertex_nodes, graph.vertex_weights, graph.node_positions, R0, T0
            )
            q0 = quick_iou(start, masks[t], capture.K)
            distant = q0 < settings.distant_iou
        if distant:
            log.info("frame %d: silhouette overlap at start %.3f: registered as a distant frame", t, q0)
            distant_frames.append(int(t))
            if coarse_graph is None and settings.coarse_sigma_factor > 1:
                coarse_graph = build_deformation_graph(
                    mesh.vertices, mesh.faces, sigma_m=settings.coarse_sigma_factor * settings.sigma_m
                )
            hypotheses = [(distant_frame_settings(settings.gn), coarse_graph)]
            if settings.distant_local:
                hypotheses.append((local_distant_settings(settings.gn), None))
            scores = []
            for k, (gn_h, coarse_h) in enumerate(hypotheses):
                far = GraphRegistration(
                    mesh.vertices, mesh.normals, graph, gn_h, seed=settings.seed + t, coarse_graph=coarse_h
                )
                R_h, Tr_h, info_h = far.register(target, R0, T0)
                moved_h = deform_points(
                    mesh.vertices, graph.vertex_nodes, graph.vertex_weights, graph.node_positions, R_h, Tr_h
                )
                scores.append(quick_iou(moved_h, masks[t], capture.K))
                if scores[-1] >= max(scores):
                    R, Tr, info, moved, chosen = R_h, Tr_h, info_h, moved_h, k
            if chosen == 1:
                local_kept.append(int(t))
            log.info("frame %d: distant-frame fits (global, local) quick IoU %s", t, np.round(scores, 3).tolist())
        else:
            R, Tr, info = reg.register(target, R0, T0)
            moved = deform_points(
                mesh.vertices, graph.vertex_nodes, graph.vertex_weights, graph.node_positions, R, Tr
            )
        retry_ok = not settings.large_motion and not distant and settings.coarse_iterations > 0
        if settings.solver == "gn" and settings.retry_poor and retry_ok:
            q = quick_iou(moved, masks[t], capture.K)
            # retry only on a sudden drop: a slow decline is the incomplete source mesh not covering newly
            # seen surface (e.g. a leg hidden in the source frame), which a re-fit cannot mend
            if q < settings.poor_iou and q < quick[prev] - settings.retry_drop:
                retry = GraphRegistration(
                    mesh.vertices,
                    mesh.normals,
                    graph,
                    large_motion_settings(settings.gn, settings.coarse_iterations),
                    seed=settings.seed + t,
                )
                R2, Tr2, info2 = retry.register(target, R0, T0)
                moved2 = deform_points(
                    mesh.vertices, graph.vertex_nodes, graph.vertex_weights, graph.node_positions, R2, Tr2
                )
                q2 = quick_iou(moved2, masks[t], capture.K)
                log.info("frame %d: quick IoU %.3f, large-motion retry %.3f", t, q, q2)
                retried.append(int(t))
                if q2 > q:
                    R, Tr, info, moved = R2, Tr2, info2, moved2
            quick[t] = max(q, q2) if t in retried else q
        if use_flow and target.matches.count:
            # matches the fitted motion explains (within 3 τ): the others were outliers
            r = np.linalg.norm(moved[target.matches.vertex_ids] - target.matches.points, axis=1)
            match_kept[t] = int((r < 3 * settings.gn.match_scale_m).sum())
        rotations[t], translations[t] = R, Tr
        trajectory[t] = moved
        frame_seconds[t] = time.perf_counter() - t0
        frame_cpu[t] = time.process_time() - c0
        rmse[t], inliers[t] = info.rmse_m, info.inliers
        log.debug(
            "frame %d: %d iterations, %d inliers, rmse %.4f m, %.3f s",
            t,
            info.iterations,
            info.inliers,
            info.rmse_m,
            frame_seconds[t],
        )
        done += 1
        if progress is not None:
            progress(done, T)
    seconds = time.perf_counter() - t_start

    track = Track(
        vertices=mesh.vertices,
        faces=mesh.faces,
        normals=mesh.normals,
        source_frame=int(s),
        vertex_pixel=mesh.vertex_pixel,
        trajectory=trajectory,
        node_positions=graph.node_positions,
        node_edges=graph.node_edges,
        node_rotations=rotations,
        node_translations=translations,
    )
    metrics = {
        "solver": settings.solver,
        "frames": int(T),
        "source_frame": int(s),
        "source_frame_auto": bool(auto_source),
        "vertices": int(mesh.num_vertices),
        "faces": int(mesh.faces.shape[0]),
        "nodes": int(N),
        "edges": int(graph.node_edges.shape[0]),
        "sigma_m": float(settings.sigma_m),
        "seconds": float(seconds),
        "seconds_per_frame": float(frame_seconds.sum() / max(T - 1, 1)),
        "cpu_seconds_per_frame": float(frame_cpu.sum() / max(T - 1, 1)),
        "rmse_m_per_frame": [None if not np.isfinite(r) else float(r) for r in rmse],
        "retried_frames": retried,
        "distant_frames": distant_frames,
        "distant_local_frames": local_kept,
    }
    if use_flow:
        metrics["flow_image"] = "color" if capture.color is not None else "depth shading"
        metrics["flow_matches_per_frame"] = match_counts.tolist()
        metrics["flow_matches_kept_per_frame"] = match_kept.tolist()
    if auto_source:
        metrics["source_frame_select_s"] = float(select_seconds)
    if settings.metrics:
        metrics.update(silhouette_summary(track, capture, masks, poor_iou=settings.poor_iou))
    if gt is not None and gt.pixel_face is not None:
        truth = source_truth(track, gt)
        metrics.update(ground_truth_error(track, gt, truth=truth))
        if settings.metrics:
            metrics.update(oracle_silhouette(track, capture, masks, truth=truth))
            if metrics.get("iou_oracle_mean"):
                metrics["iou_vs_oracle"] = float(metrics["iou_mean"] / metrics["iou_oracle_mean"])
        del truth
    metrics["peak_rss_mb"] = float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    log.info(
        "tracked %d frames (%d vertices, %d nodes) in %.1f s (%.3f s/frame)%s",
        T,
        mesh.num_vertices,
        N,
        seconds,
        metrics["seconds_per_frame"],
        f", IoU {metrics['iou_mean']:.3f}" if "iou_mean" in metrics else "",
    )
    return TrackOutput(track=track, metrics=metrics, graph=graph, masks=masks)


def silhouette_summary(track: Track, capture: Capture, masks: np.ndarray, *, poor_iou: float = 0.8) -> dict:
    """Render the tracked mesh into every frame; IoU and DIC against the frame masks, poor frames flagged."""
    from transfer4d.metrics.tracking import render_sequence_masks, silhouette_metrics

    H, W = capture.image_size
    depth_r, mask_r = render_sequence_masks(track.trajectory, track.faces, capture.K, H, W)
    iou, dic = silhouette_metrics(depth_r, mask_r, capture.depth_m, masks)
    poor = [int(t) for t in np.flatnonzero(iou < poor_iou)]
    if poor:
        log.warning(
            "%d of %d frames fit poorly (silhouette IoU < %.2f): %s",
            len(poor),
            len(iou),
            poor_iou,
            ", ".join(str(t) for t in poor[:20]) + (" …" if len(poor) > 20 else ""),
        )
    return {
        "iou_mean": float(iou.mean()),
        "iou_min": float(iou.min()),
        "dic_mean": float(dic.mean()),
        "dic_units": "1/m^2",
        "iou_per_frame": iou.tolist(),
        "dic_per_frame": dic.tolist(),
        "poor_frames": poor,
        "poor_iou_threshold": float(poor_iou),
    }


def source_truth(track: Track, gt: GroundTruth) -> tuple[np.ndarray, np.ndarray]:
    """True trajectory of every tracked vertex: its source-frame pixel's GT face and barycentrics moved with
    ``gt.vertices`` (uses the source frame's pixel correspondence only).

    returns : truth (T, V, 3) float64 metres (NaN rows where the pixel has no GT face), has_truth (V,) bool
    """
    from transfer4d.metrics.tracking import true_trajectory

    if gt.num_frames != track.trajectory.shape[0]:
        raise InputError(f"ground truth has {gt.num_frames} frames but the track has {track.trajectory.shape[0]}")
    s = track.source_frame
    return true_trajectory(track.vertex_pixel, gt.pixel_face[s], gt.pixel_bary[s], gt.faces, gt.vertices)


def ground_truth_error(
    track: Track, gt: GroundTruth, *, truth: tuple[np.ndarray, np.ndarray] | None = None
) -> dict:
    """track_err_* of a track against the ground truth (see ``transfer4d.metrics.tracking``), and the end-point
    error ``epe_last_m`` (mean over vertices with truth, metres; ``epe_last_rel`` ÷ the GT diagonal) at frame
    ``epe_last_frame``: the last frame, or frame 0 when the source frame is nearer the end.

    truth : ``source_truth(track, gt)`` if already computed
    """
    from transfer4d.metrics.tracking import tracking_error

    if gt.pixel_face is None:
        return {}
    traj, ok = source_truth(track, gt) if truth is None else truth
    Vs = gt.vertices[track.source_frame]
    diag = float(np.linalg.norm(Vs.max(axis=0) - Vs.min(axis=0)))
    # vertices without truth have NaN rows, which tracking_error skips: no (T, V, 3) subset copies
    err = tracking_error(track.trajectory, traj, bbox_diag_m=diag)
    # end-point error at the frame farthest from the source in tracking order (the last one, unless the source
    # is the last): drift accumulates along the sequence, so the end is where it shows
    T = track.trajectory.shape[0]
    last = T - 1 if T - 1 - track.source_frame >= track.source_frame else 0
    epe_last = err["per_frame"][last] if err["per_frame"] else float("nan")
    return {
        "epe_last_m": epe_last,
        "epe_last_frame": int(last),
        "epe_last_rel": epe_last / diag if diag > 0 else float("nan"),
        "track_err_mean_m": err["track_err_mean_m"],
        "track_err_median_m": err["track_err_median_m"],
        "track_err_rel": err["track_err_rel"],
        "bbox_diag_m": err["bbox_diag_m"],
        "track_err_per_frame_m": err["per_frame"],
        "gt_vertices_with_truth": int(ok.sum()),
    }


def oracle_silhouette(
    track: Track, capture: Capture, masks: np.ndarray, *, truth: tuple[np.ndarray, np.ndarray]
) -> dict:
    """The silhouette IoU a perfect tracker of this source mesh would score (the ceiling of ``iou_mean``).

    The tracked mesh is the source frame's incomplete depth mesh: surface hidden in the source frame is never
    rendered, whatever the tracker does. Here the same mesh is moved with the TRUE motion (``truth``, from the
    source frame's pixel correspondence; vertices without a GT point are dropped with their faces, as in
    ``ground_truth.ground_truth_track``) and rendered into every frame, one frame at a time, against the same
    masks the tracker was scored on.

    masks   : (T, H, W) bool — the frames' object masks (``TrackOutput.masks``)
    truth   : ``source_truth(track, gt)``
    returns : iou_oracle_mean, iou_oracle_min, iou_oracle_per_frame (T,); {} if no vertex has truth
    """
    from transfer4d.metrics.tracking import render_sequence_masks, silhouette_iou

    traj, ok = truth
    if not ok.any():
        log.warning("no tracked vertex has a ground-truth point: no oracle IoU")
        return {}
    remap = np.full(ok.size, -1, dtype=np.int64)
    remap[ok] = np.arange(int(ok.sum()))
    faces = remap[track.faces]
    faces = faces[(faces >= 0).all(axis=1)]
    H, W = capture.image_size
    T = traj.shape[0]
    iou = np.empty(T)
    for t in range(T):  # one frame at a time: no (T, H, W) render buffers
        _, rendered = render_sequence_masks(traj[t][ok][None], faces, capture.K, H, W)
        iou[t] = silhouette_iou(rendered[0], masks[t])
    return {
        "iou_oracle_mean": float(iou.mean()),
        "iou_oracle_min": float(iou.min()),
        "iou_oracle_per_frame": iou.tolist(),
    }


def track(
    capture: Capture,
    *,
    settings: TrackSettings = TrackSettings(),
    progress: Callable[[int, int], None] | None = None,
    gt: GroundTruth | None = None,
) -> tuple[Track, dict]:
    """Track stage: (records.Track, metrics dict). See ``run_track``."""
    out = run_track(capture, settings=settings, progress=progress, gt=gt)
    return out.track, out.metrics


TRACK_KEYS = (
    "vertices",
    "faces",
    "normals",
    "source_frame",
    "vertex_pixel",
    "node_positions",
    "node_edges",
    "node_rotations",
    "node_translations",
    "trajectory",
)


def track_arrays(tr: Track, graph: DeformationGraph | None = None) -> dict[str, np.ndarray]:
    """The ``track.npz`` payload (bulk arrays as float32; graph skinning added when ``graph`` is given)."""
    arrays = {
        "vertices": tr.vertices.astype(np.float64),
        "faces": tr.faces.astype(np.int64),
        "normals": tr.normals.astype(np.float64),
        "source_frame": np.int64(tr.source_frame),
        "vertex_pixel": tr.vertex_pixel.astype(np.int32),
        "node_positions": tr.node_positions.astype(np.float64),
        "node_edges": tr.node_edges.astype(np.int64),
        "node_rotations": tr.node_rotations.astype(np.float32),
        "node_translations": tr.node_translations.astype(np.float32),
        "trajectory": tr.trajectory.astype(np.float32),
    }
    if graph is not None:
        arrays["vertex_nodes"] = graph.vertex_nodes.astype(np.int32)
        arrays["vertex_weights"] = graph.vertex_weights.astype(np.float32)
        arrays["sigma_m"] = np.float64(graph.sigma_m)
    return arrays


def save_track(path, tr: Track, *, graph: DeformationGraph | None = None):
    """Write ``track.npz`` atomically (see ``track_arrays``); returns the path."""
    from transfer4d.artefacts import save_npz

    return save_npz(path, track_arrays(tr, graph))


def load_track(path) -> Track:
    """Read ``track.npz`` into a ``records.Track`` (float64 / int64 in memory).

    ``ArtefactError`` names the file on a missing key or inconsistent shapes.
    """
    from transfer4d.artefacts import load_npz
    from transfer4d.errors import ArtefactError, ShapeError

    a = load_npz(path, required=TRACK_KEYS)
    try:
        return Track(
            vertices=np.asarray(a["vertices"], dtype=np.float64),
            faces=np.asarray(a["faces"], dtype=np.int64),
            normals=np.asarray(a["normals"], dtype=np.float64),
            source_frame=int(a["source_frame"]),
            vertex_pixel=np.asarray(a["vertex_pixel"], dtype=np.int64),
            trajectory=np.asarray(a["trajectory"], dtype=np.float64),
            node_positions=np.asarray(a["node_positions"], dtype=np.float64),
            node_edges=np.asarray(a["node_edges"], dtype=np.int64),
            node_rotations=np.asarray(a["node_rotations"], dtype=np.float64),
            node_translations=np.asarray(a["node_translations"], dtype=np.float64),
        )
    except ShapeError as exc:
        raise ArtefactError(f"{path}: inconsistent track arrays ({exc})") from None
