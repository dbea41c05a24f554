"""The Track stage: non-rigid registration of the incomplete source mesh through a whole depth video.

Steps: segment the source frame (mask, or depth range + largest component, optional floor removal, border
erosion) → triangulate it (``depth_mesh``) → embedded deformation graph (``deformation_graph``) → for every
other frame, outwards from the source frame, register the graph to that frame's object points starting from
the neighbouring frame's result (``solver.GraphRegistration``, Gauss–Newton/LM, or ``sgd.SGDRegistration``,
the published reference optimiser). Frames without a mask are segmented by a depth range and image region
around the object as tracked in the neighbouring frame. Pure function: no I/O.
"""

from __future__ import annotations

import logging
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from transfer4d.camera import project
from transfer4d.errors import InputError
from transfer4d.records import Capture, GroundTruth, Track
from transfer4d.track.deformation_graph import DeformationGraph, build_deformation_graph, deform_points
from transfer4d.track.depth_mesh import DepthMesh, build_depth_mesh
from transfer4d.track.segment import segment_frame
from transfer4d.track.sgd import SGDRegistration, SGDSettings
from transfer4d.track.solver import GNSettings, GraphRegistration
from transfer4d.track.target import TargetFrame

log = logging.getLogger(__name__)

__all__ = ["TrackOutput", "TrackSettings", "run_track", "segment_source", "track"]


@dataclass(frozen=True)
class TrackSettings:
    """Options of the track stage (metres, pixels).

    source_frame      : index of the frame whose depth becomes the source mesh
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
    poor_iou          : frames whose silhouette IoU is below this are flagged (metrics and a warning)
    metrics           : render the tracked mesh into every frame for IoU/DIC (off: faster, no IoU)
    seed              : random seed of point sampling
    """

    source_frame: int = 0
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
    poor_iou: float = 0.8
    metrics: bool = True
    seed: int = 0

    def __post_init__(self):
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
    mask = None
    if capture.masks is not None and capture.mask_present[s]:
        mask = capture.masks[s]
    return segment_frame(capture.depth_m[s], capture.K, mask=mask, near_m=settings.near_m, far_m=settings.far_m,
                         remove_floor=settings.remove_floor and mask is None, erode_px=settings.erode_px)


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
    uv, _ = project(previous_vertices, capture.K)
    pad = settings.region_margin_px
    c0, r0 = np.floor(uv.min(axis=0)).astype(int) - pad
    c1, r1 = np.ceil(uv.max(axis=0)).astype(int) + pad
    region = np.zeros((H, W), dtype=bool)
    region[max(r0, 0):max(r1 + 1, 0), max(c0, 0):max(c1 + 1, 0)] = True
    return segment_frame(capture.depth_m[t], capture.K, near_m=near, far_m=max(far, near + 1e-3),
                         remove_floor=settings.remove_floor, erode_px=settings.erode_px, region=region,
                         component_fraction=0.05)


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
    s = settings.source_frame
    if not 0 <= s < T:
        raise InputError(f"--source-frame {s} is out of range: the capture has {T} frames")
    t_start = time.perf_counter()
    source_mask = segment_source(capture, settings)
    mesh: DepthMesh = build_depth_mesh(capture.depth_m[s], source_mask, capture.K, max_edge_m=settings.max_edge_m,
                                       min_component_vertices=settings.min_component_vertices)
    graph = build_deformation_graph(mesh.vertices, mesh.faces, sigma_m=settings.sigma_m)
    N = graph.num_nodes
    if settings.solver == "gn":
        reg = GraphRegistration(mesh.vertices, mesh.normals, graph, settings.gn, seed=settings.seed)
    else:
        reg = SGDRegistration(mesh.vertices, mesh.normals, graph, settings.sgd, seed=settings.seed)
    rotations = np.tile(np.eye(3), (T, N, 1, 1))
    translations = np.zeros((T, N, 3))
    trajectory = np.empty((T, mesh.num_vertices, 3))
    trajectory[s] = mesh.vertices
    masks = np.zeros((T,) + capture.image_size, dtype=bool)
    masks[s] = source_mask
    frame_seconds = np.zeros(T)
    rmse = np.full(T, np.nan)
    inliers = np.zeros(T, dtype=np.int64)
    done = 1
    if progress is not None:
        progress(done, T)
    for t, prev in _frame_order(T, s):
        t0 = time.perf_counter()
        masks[t] = _segment_tracked(capture, t, trajectory[prev], settings)
        target = TargetFrame.from_depth(capture.depth_m[t], masks[t], capture.K, max_step_m=settings.max_edge_m)
        R, Tr, info = reg.register(target, rotations[prev], translations[prev])
        rotations[t], translations[t] = R, Tr
        trajectory[t] = deform_points(mesh.vertices, graph.vertex_nodes, graph.vertex_weights,
                                      graph.node_positions, R, Tr)
        frame_seconds[t] = time.perf_counter() - t0
        rmse[t], inliers[t] = info.rmse_m, info.inliers
        log.debug("frame %d: %d iterations, %d inliers, rmse %.4f m, %.3f s", t, info.iterations, info.inliers,
                  info.rmse_m, frame_seconds[t])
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
        "vertices": int(mesh.num_vertices),
        "faces": int(mesh.faces.shape[0]),
        "nodes": int(N),
        "edges": int(graph.node_edges.shape[0]),
        "sigma_m": float(settings.sigma_m),
        "seconds": float(seconds),
        "seconds_per_frame": float(frame_seconds.sum() / max(T - 1, 1)),
        "rmse_m_per_frame": [None if not np.isfinite(r) else float(r) for r in rmse],
    }
    if settings.metrics:
        metrics.update(silhouette_summary(track, capture, masks, poor_iou=settings.poor_iou))
    if gt is not None:
        metrics.update(ground_truth_error(track, gt))
    metrics["peak_rss_mb"] = float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    log.info("tracked %d frames (%d vertices, %d nodes) in %.1f s (%.3f s/frame)%s", T, mesh.num_vertices, N,
             seconds, metrics["seconds_per_frame"],
             f", IoU {metrics['iou_mean']:.3f}" if "iou_mean" in metrics else "")
    return TrackOutput(track=track, metrics=metrics, graph=graph, masks=masks)


def silhouette_summary(track: Track, capture: Capture, masks: np.ndarray, *, poor_iou: float = 0.8) -> dict:
    """Render the tracked mesh into every frame; IoU and DIC against the frame masks, poor frames flagged."""
    from transfer4d.metrics.tracking import render_sequence_masks, silhouette_metrics

    H, W = capture.image_size
    depth_r, mask_r = render_sequence_masks(track.trajectory, track.faces, capture.K, H, W)
    iou, dic = silhouette_metrics(depth_r, mask_r, capture.depth_m, masks)
    poor = [int(t) for t in np.flatnonzero(iou < poor_iou)]
    if poor:
        log.warning("%d of %d frames fit poorly (silhouette IoU < %.2f): %s", len(poor), len(iou), poor_iou,
                    ", ".join(str(t) for t in poor[:20]) + (" …" if len(poor) > 20 else ""))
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


def ground_truth_error(track: Track, gt: GroundTruth) -> dict:
    """track_err_* of a track against the ground truth (see ``transfer4d.metrics.tracking``)."""
    from transfer4d.metrics.tracking import tracking_error, true_trajectory

    if gt.pixel_face is None:
        return {}
    if gt.num_frames != track.trajectory.shape[0]:
        raise InputError(f"ground truth has {gt.num_frames} frames but the track has {track.trajectory.shape[0]}")
    s = track.source_frame
    truth, ok = true_trajectory(track.vertex_pixel, gt.pixel_face[s], gt.pixel_bary[s], gt.faces, gt.vertices)
    Vs = gt.vertices[s]
    diag = float(np.linalg.norm(Vs.max(axis=0) - Vs.min(axis=0)))
    err = tracking_error(track.trajectory[:, ok], truth[:, ok], bbox_diag_m=diag)
    return {
        "track_err_mean_m": err["track_err_mean_m"],
        "track_err_median_m": err["track_err_median_m"],
        "track_err_rel": err["track_err_rel"],
        "bbox_diag_m": err["bbox_diag_m"],
        "track_err_per_frame_m": err["per_frame"],
        "gt_vertices_with_truth": int(ok.sum()),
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
