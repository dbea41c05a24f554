"""The Track stage: non-rigid registration of the incomplete source mesh through a whole depth video.

Steps: segment the source frame (``source``: its mask, or the object found in the scene: floor and walls removed,
the component that moves, border erosion; ``scene``, ``segment``) → triangulate it (``depth_mesh``) → embedded
deformation graph (``deformation_graph``) → for every other frame, outwards from the source frame: its mask
(``source.segment_tracked``), its image-flow matches from the previous frame (``flow``), and a fit starting from a
constant-velocity prediction from the two neighbouring frames' results, by the strategies of ``frame_fit`` (a local
Gauss–Newton fit, a large-motion retry, or the two fits of a distant frame; the best kept, the strategy recorded
per frame). With ``settings.fusion`` the model then grows with the frame's unexplained surface (``fusion``: new
vertices and nodes, attached in the frames already fitted). Options and solver recipes: ``settings``; metrics:
``evaluate``. Pure function: no I/O.
"""

from __future__ import annotations

import logging
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from transfer4d.records import Capture, GroundTruth, Track
from transfer4d.track.deformation_graph import DeformationGraph, build_deformation_graph
from transfer4d.track.depth_mesh import DepthMesh, build_depth_mesh
from transfer4d.track.evaluate import (
    coverage_summary,
    ground_truth_error,
    oracle_silhouette,
    silhouette_summary,
    source_truth,
)
from transfer4d.track.flow import FlowSettings, confirmed_matches, flow_matches, frame_image, model_image, vertex_grey
from transfer4d.track.frame_fit import FrameFitter, predict_constant_velocity
from transfer4d.track.fusion import Model, extend_motion, grow_model
from transfer4d.track.scene import SceneModel
from transfer4d.track.settings import TrackSettings
from transfer4d.track.source import resolve_source_frame, scene_of, segment_source, segment_tracked
from transfer4d.track.target import TargetFrame

log = logging.getLogger(__name__)

# TrackSettings, resolve_source_frame and ground_truth_error are re-exported: the stage's entry points
__all__ = [
    "TrackOutput",
    "TrackSettings",
    "ground_truth_error",
    "load_track",
    "resolve_source_frame",
    "run_track",
    "save_track",
    "track",
]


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


def _flow_needed(matches, start: np.ndarray, flow: FlowSettings) -> bool:
    """Whether a frame's flow matches say more than its predicted pose (vertices ``start`` (V, 3)): some of them
    (the 90th percentile) lie farther than ``flow.gate_m`` from where the prediction puts their vertices."""
    if matches is None or matches.count == 0:
        return False
    if flow.gate_m <= 0:
        return True
    gap = np.linalg.norm(start[matches.vertex_ids] - matches.points, axis=1)
    return bool(np.percentile(gap, 90) >= flow.gate_m)


def _frame_order(T: int, source: int) -> list[tuple[int, int]]:
    """(frame, initialise-from frame) pairs: forwards from the source frame, then backwards."""
    return [(t, t - 1) for t in range(source + 1, T)] + [(t, t + 1) for t in range(source - 1, -1, -1)]


def run_track(
    capture: Capture,
    *,
    settings: TrackSettings = TrackSettings(),
    progress: Callable[[int, int], None] | None = None,
    gt: GroundTruth | None = None,
    scene: SceneModel | None | str = "build",
) -> TrackOutput:
    """Track the source mesh through the capture (see the module docstring).

    capture  : records.Capture
    settings : TrackSettings
    progress : (done, total) callback, once per frame
    gt       : ground truth of a synthetic capture (adds track_err_* to the metrics)
    scene    : ``scene_of(capture, settings)`` where the caller has built it already (0.7 s at 640×576: `t4d
               track` needs the source frame before this, to read that frame's truth alone); "build": built here
    returns  : TrackOutput
    """
    T = capture.num_frames
    auto_source = settings.source_frame == "auto"
    t_select = time.perf_counter()
    scene = scene_of(capture, settings) if isinstance(scene, str) else scene
    settings = replace(settings, source_frame=resolve_source_frame(capture, settings, scene))  # checks the range
    select_seconds = time.perf_counter() - t_select
    s = settings.source_frame
    t_start = time.perf_counter()
    source_choice = segment_source(capture, settings, scene)
    source_mask = source_choice.mask
    mesh: DepthMesh = build_depth_mesh(
        capture.depth_m[s],
        source_mask,
        capture.K,
        max_edge_m=settings.max_edge_m,
        min_component_vertices=settings.min_component_vertices,
        min_component_fraction=settings.min_component_fraction,
    )
    graph = build_deformation_graph(
        mesh.vertices, mesh.faces, sigma_m=settings.sigma_m, bridge_links=settings.bridge_links,
        bridge_weight=settings.bridge_weight,
    )  # fmt: skip
    N = graph.num_nodes
    fitter = FrameFitter(mesh, graph, settings, capture.K)
    model = Model.from_source(mesh, graph, s)
    fuse = settings.fusion and settings.solver == "gn"
    fitted = np.zeros(T, dtype=bool)
    fitted[s] = True
    growth_frames: list[int] = []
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
    quick = np.ones(T)  # quick silhouette check of the kept fit per frame (the source frame counts as 1)
    strategy = ["source" if t == s else "" for t in range(T)]
    tried: dict[int, list[str]] = {}
    # the reference optimiser starts every frame from the previous one, as published
    predict = settings.predict_motion and settings.solver == "gn"
    use_flow = settings.flow and settings.solver == "gn" and settings.gn.match_weight > 0
    match_counts = np.zeros(T, dtype=np.int64)
    feature_counts = np.zeros(T, dtype=np.int64)  # feature matches of frames fitted from them too
    match_kept = np.zeros(T, dtype=np.int64)
    from_model = np.zeros(T, dtype=np.int64)  # matches taken from the rendered model
    flow_used: list[int] = []
    images: dict[int, np.ndarray] = {}  # the flow image of each frame still needed as a previous frame
    if use_flow:
        source_target = TargetFrame.from_depth(
            capture.depth_m[s], source_mask, capture.K, max_step_m=settings.max_edge_m
        )
        images[s] = frame_image(source_target, None if capture.color is None else capture.color[s])
    # colour fixed to the surface: each model vertex keeps the grey it had when it entered the model
    model_flow = use_flow and capture.color is not None and settings.flow_settings.reference == "model"
    grey = vertex_grey(images[s], mesh.vertex_pixel) if model_flow else None
    done = 1
    if progress is not None:
        progress(done, T)
    for t, prev in _frame_order(T, s):
        t0 = time.perf_counter()
        c0 = time.process_time()
        masks[t] = segment_tracked(capture, t, trajectory[prev], settings, scene, source_choice.others)
        target = TargetFrame.from_depth(capture.depth_m[t], masks[t], capture.K, max_step_m=settings.max_edge_m)
        R0, T0 = rotations[prev], translations[prev]
        prev2 = 2 * prev - t  # the frame before ``prev`` in tracking order
        already = (prev2 >= s) if t > s else (prev2 <= s)
        if predict and 0 <= prev2 < T and already:
            R0, T0 = predict_constant_velocity(rotations[prev2], translations[prev2], R0, T0)
        start = fitter.deform(R0, T0) if use_flow else None  # the predicted pose, for the gate and the fitter
        if use_flow:
            images[t] = frame_image(target, None if capture.color is None else capture.color[t])
            flow = settings.flow_settings
            target.matches = flow_matches(
                trajectory[prev], capture.depth_m[prev], masks[prev], images[prev], target, images[t],
                settings=flow, seed=settings.seed + t, color=capture.color is not None,
            )  # fmt: skip
            if grey is not None:  # the model at the predicted pose, rendered with its own colours, as a reference
                rendered = model_image(start, model.mesh.faces, grey, capture.K, capture.image_size)
                drift_free = flow_matches(
                    start, *rendered, target, images[t], settings=flow, seed=settings.seed + t,
                    only=target.matches.vertex_ids, color=True,
                )  # fmt: skip
                target.matches, from_model[t] = confirmed_matches(drift_free, target.matches, flow.consistency_m)
            match_counts[t] = target.matches.count
            if prev != s:  # only the source frame's image is needed again (the backward pass starts there)
                del images[prev]
        # frame-to-frame matches only where the prediction disagrees with them: on gentle motion they would add
        # only their noise; matches confirmed by the model are used every frame, as they keep drift out
        if use_flow and grey is None and not _flow_needed(target.matches, start, settings.flow_settings):
            target.matches = None
        fit, fits = fitter.fit(t, target, masks[t], R0, T0, quick[prev], start)
        if len(fits) > 1:
            tried[int(t)] = [f.strategy for f in fits]
        feature_counts[t] = max(f.matches for f in fits)
        if use_flow and target.matches is not None:
            flow_used.append(int(t))
            # matches the fitted motion explains (within 3 τ): the others were outliers
            r = np.linalg.norm(fit.moved[target.matches.vertex_ids] - target.matches.points, axis=1)
            match_kept[t] = int((r < 3 * settings.gn.match_scale_m).sum())
        rotations[t], translations[t] = fit.rotations, fit.translations
        trajectory[t] = fit.moved
        quick[t], strategy[t] = fit.quick_iou, fit.strategy
        fitted[t] = True
        if fuse:
            growth = grow_model(
                model,
                t,
                target,
                capture.depth_m[t],
                rotations[t],
                translations[t],
                settings=settings.fusion_settings,
                max_edge_m=settings.max_edge_m,
                source_vertices=mesh.num_vertices,
            )
            if growth is not None:
                if grey is not None:
                    added = growth.model.first_pixel[model.num_vertices :]
                    grey = np.concatenate([grey, vertex_grey(images[t], added)])
                rotations, translations, trajectory = extend_motion(
                    growth, model, rotations, translations, trajectory, fitted
                )
                model = growth.model
                fitter = FrameFitter(model.mesh, model.graph, settings, capture.K)
                growth_frames.append(int(t))
        frame_seconds[t] = time.perf_counter() - t0
        frame_cpu[t] = time.process_time() - c0
        rmse[t], inliers[t] = fit.info.rmse_m, fit.info.inliers
        log.debug(
            "frame %d: %s fit, %d iterations, %d inliers, rmse %.4f m, %.3f s",
            t,
            fit.strategy,
            fit.info.iterations,
            fit.info.inliers,
            fit.info.rmse_m,
            frame_seconds[t],
        )
        done += 1
        if progress is not None:
            progress(done, T)
    seconds = time.perf_counter() - t_start

    graph = model.graph
    track = Track(
        vertices=model.mesh.vertices,
        faces=model.mesh.faces,
        normals=model.mesh.normals,
        source_frame=int(s),
        vertex_pixel=model.mesh.vertex_pixel,
        trajectory=trajectory,
        node_positions=graph.node_positions,
        node_edges=graph.node_edges,
        node_rotations=rotations,
        node_translations=translations,
        fps=capture.fps,
        first_seen=model.first_seen,
        first_pixel=model.first_pixel,
    )
    metrics = {
        "solver": settings.solver,
        "frames": int(T),
        "source_frame": int(s),
        "source_frame_auto": bool(auto_source),
        "vertices": int(model.num_vertices),
        "faces": int(model.mesh.faces.shape[0]),
        "nodes": int(graph.num_nodes),
        "edges": int(graph.node_edges.shape[0]),
        "sigma_m": float(settings.sigma_m),
        "seconds": float(seconds),
        "seconds_per_frame": float(frame_seconds.sum() / max(T - 1, 1)),
        "cpu_seconds_per_frame": float(frame_cpu.sum() / max(T - 1, 1)),
        "rmse_m_per_frame": [None if not np.isfinite(r) else float(r) for r in rmse],
        "strategy_per_frame": strategy,
        "retried_frames": [t for t, names in tried.items() if "retry" in names],
        "distant_frames": [t for t, names in tried.items() if "distant-global" in names],
        "distant_local_frames": [t for t in range(T) if strategy[t] == "distant-local"],
        "feature_frames": [t for t, names in tried.items() if "features" in names],
        "feature_matches_per_frame": feature_counts.tolist(),
        "segmentation": {**source_choice.report, **({} if scene is None else scene.summary())},
    }
    metrics["fusion"] = bool(fuse)
    if fuse:
        metrics["vertices_source"] = int(mesh.num_vertices)
        metrics["vertices_added"] = int(model.num_vertices - mesh.num_vertices)
        metrics["nodes_added"] = int(graph.num_nodes - N)
        metrics["growth_frames"] = growth_frames
    if use_flow:
        metrics["flow_image"] = "color" if capture.color is not None else "depth shading"
        metrics["flow_matches_per_frame"] = match_counts.tolist()
        metrics["flow_matches_kept_per_frame"] = match_kept.tolist()
        metrics["flow_reference"] = "model" if grey is not None else "previous"
        if grey is not None:
            metrics["flow_matches_from_model_per_frame"] = from_model.tolist()
        metrics["flow_used_frames"] = flow_used
    if auto_source:
        metrics["source_frame_select_s"] = float(select_seconds)
    if settings.metrics:
        metrics.update(silhouette_summary(track, capture, masks, poor_iou=settings.poor_iou))
    if gt is not None and gt.pixel_face is not None:
        truth = source_truth(track, gt)
        metrics.update(ground_truth_error(track, gt, truth=truth))
        metrics.update(coverage_summary(track, gt, last=metrics["epe_last_frame"]))
        if settings.metrics:
            # the ceiling of the source mesh alone (what a perfect tracker without growth would score)
            source_only = (truth[0], truth[1] & ~track.added)
            metrics.update(oracle_silhouette(track, capture, masks, truth=source_only))
            if metrics.get("iou_oracle_mean"):
                metrics["iou_vs_oracle"] = float(metrics["iou_mean"] / metrics["iou_oracle_mean"])
        del truth
    metrics["peak_rss_mb"] = float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    log.info(
        "tracked %d frames (%d vertices, %d nodes) in %.1f s (%.3f s/frame)%s",
        T,
        model.num_vertices,
        graph.num_nodes,
        seconds,
        metrics["seconds_per_frame"],
        f", IoU {metrics['iou_mean']:.3f}" if "iou_mean" in metrics else "",
    )
    return TrackOutput(track=track, metrics=metrics, graph=graph, masks=masks)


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
        "fps": np.float64(tr.fps),
        "first_seen": tr.first_seen.astype(np.int32),
        "first_pixel": tr.first_pixel.astype(np.int32),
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


def load_track(path, *, trajectory_dtype=np.float64) -> Track:
    """Read ``track.npz`` into a ``records.Track`` (float64 / int64 in memory; ``trajectory_dtype=np.float32``
    keeps the bulk trajectory as stored, for readers that only show it).

    ``ArtefactError`` names the file on a missing key or inconsistent shapes.
    """
    from transfer4d.artefacts import load_npz
    from transfer4d.errors import ArtefactError, ShapeError

    a = load_npz(path, required=TRACK_KEYS)
    try:
        track = Track(
            vertices=np.asarray(a["vertices"], dtype=np.float64),
            faces=np.asarray(a["faces"], dtype=np.int64),
            normals=np.asarray(a["normals"], dtype=np.float64),
            source_frame=int(a["source_frame"]),
            vertex_pixel=np.asarray(a["vertex_pixel"], dtype=np.int64),
            trajectory=np.asarray(a["trajectory"], dtype=trajectory_dtype),
            node_positions=np.asarray(a["node_positions"], dtype=np.float64),
            node_edges=np.asarray(a["node_edges"], dtype=np.int64),
            node_rotations=np.asarray(a["node_rotations"], dtype=np.float64),
            node_translations=np.asarray(a["node_translations"], dtype=np.float64),
            fps=float(a["fps"]) if "fps" in a else 30.0,  # written since 0.3.0
            # written since fusion (after 0.3.0); older tracks are the source mesh alone
            first_seen=np.asarray(a["first_seen"], dtype=np.int64) if "first_seen" in a else None,
            first_pixel=np.asarray(a["first_pixel"], dtype=np.int64) if "first_pixel" in a else None,
        )
    except ShapeError as exc:
        raise ArtefactError(f"{path}: inconsistent track arrays ({exc})") from None
    _check_track_values(track, path)
    return track


_TRACK_EXTRA_KEYS = ("vertex_nodes", "vertex_weights", "first_seen", "first_pixel")  # optional bulk arrays


def read_track_vertex_pixels(path) -> np.ndarray:
    """(V, 2) int64 ``vertex_pixel`` of ``track.npz`` (row, column in the source frame; −1: not from it), without
    reading the other arrays."""
    from transfer4d.artefacts import load_npz

    bulk = tuple(k for k in TRACK_KEYS if k != "vertex_pixel") + _TRACK_EXTRA_KEYS
    return np.asarray(load_npz(path, required=("vertex_pixel",), skip=bulk)["vertex_pixel"], dtype=np.int64)


def read_track_timing(path) -> tuple[int, float]:
    """(source frame, frames per second) of ``track.npz``, without reading its bulk arrays."""
    from transfer4d.artefacts import load_npz
    from transfer4d.errors import ArtefactError

    bulk = tuple(k for k in TRACK_KEYS if k not in ("source_frame", "fps")) + _TRACK_EXTRA_KEYS
    a = load_npz(path, required=("source_frame",), skip=bulk)
    fps = float(a["fps"]) if "fps" in a else 30.0  # written since 0.3.0
    if not (np.isfinite(fps) and fps > 0) or int(a["source_frame"]) < 0:
        raise ArtefactError(f"{path}: fps {fps} or source_frame {int(a['source_frame'])} is not valid")
    return int(a["source_frame"]), fps


def _check_track_values(tr: Track, path) -> None:
    """What shapes cannot say: indices within range and finite positions (a NaN would surface seconds later as
    'SVD did not converge' in the skeleton stage)."""
    from transfer4d.errors import ArtefactError

    V, T = tr.vertices.shape[0], tr.trajectory.shape[0]
    N = tr.node_positions.shape[0]
    if tr.faces.size and (tr.faces.min() < 0 or tr.faces.max() >= V):
        raise ArtefactError(f"{path}: faces index vertices outside 0..{V - 1}")
    if tr.node_edges.size and (tr.node_edges.min() < 0 or tr.node_edges.max() >= N):
        raise ArtefactError(f"{path}: node_edges index nodes outside 0..{N - 1}")
    if not 0 <= tr.source_frame < T:
        raise ArtefactError(f"{path}: source_frame {tr.source_frame} outside 0..{T - 1}")
    if V and (tr.first_seen.min() < 0 or tr.first_seen.max() >= T):
        raise ArtefactError(f"{path}: first_seen holds frames outside 0..{T - 1}")
    for name in ("vertices", "trajectory", "node_positions", "node_rotations", "node_translations"):
        values = getattr(tr, name)
        if not np.isfinite(values).all():
            raise ArtefactError(f"{path}: {name} contains NaN or infinite values")
