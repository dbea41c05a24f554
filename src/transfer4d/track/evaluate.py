"""Metrics of a track: the silhouette agreement in every frame and, with ground truth, the tracking error and the
IoU ceiling (a perfect tracker of the same incomplete source mesh)."""

from __future__ import annotations

import logging

import numpy as np

from transfer4d.errors import InputError
from transfer4d.kinematics import bbox_diagonal
from transfer4d.records import Capture, GroundTruth, Track

log = logging.getLogger(__name__)

__all__ = [
    "coverage",
    "coverage_summary",
    "ground_truth_error",
    "oracle_silhouette",
    "silhouette_summary",
    "source_truth",
]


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
    """True trajectory of every model vertex: the GT face and barycentrics of its pixel in the frame it was first
    seen in (``track.first_seen`` / ``first_pixel``: the source frame for the source mesh) moved with
    ``gt.vertices``. Added vertices whose frame's per-pixel truth was not loaded have none (a warning says so).

    returns : truth (T, V, 3) float64 metres (NaN rows where the pixel has no GT face), has_truth (V,) bool
    """
    from transfer4d.metrics.tracking import true_trajectory
    from transfer4d.records import FrameNotLoadedError

    if gt.num_frames != track.trajectory.shape[0]:
        raise InputError(f"ground truth has {gt.num_frames} frames but the track has {track.trajectory.shape[0]}")
    s = track.source_frame
    added = track.added
    if not added.any():
        return true_trajectory(track.vertex_pixel, gt.pixel_face[s], gt.pixel_bary[s], gt.faces, gt.vertices)
    traj = np.full(track.trajectory.shape, np.nan)
    ok = np.zeros(added.size, dtype=bool)
    frames = np.where(added, track.first_seen, s)
    missing = []
    for f in np.unique(frames):
        ids = np.flatnonzero(frames == f)
        try:
            face, bary = gt.pixel_face[f], gt.pixel_bary[f]
        except FrameNotLoadedError:
            missing.append(int(f))
            continue
        traj[:, ids], ok[ids] = true_trajectory(track.first_pixel[ids], face, bary, gt.faces, gt.vertices)
    if missing:
        log.warning("no per-pixel truth loaded for frames %s: their added vertices have no GT error", missing)
    return traj, ok


def coverage(points: np.ndarray, gt_vertices: np.ndarray, gt_faces: np.ndarray, *, radius_m: float = 0.01) -> float:
    """Share of a GT surface (area-weighted by its vertices: a third of each incident face's area) within
    ``radius_m`` of a point set.

    points : (n, 3) metres; gt_vertices : (Vgt, 3); gt_faces : (F, 3); returns float in [0, 1]
    """
    from scipy.spatial import cKDTree

    P = np.asarray(points, dtype=np.float64)
    P = P[np.isfinite(P).all(axis=1)]
    tri = gt_vertices[gt_faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    weight = np.bincount(gt_faces.ravel(), weights=np.repeat(area / 3.0, 3), minlength=gt_vertices.shape[0])
    if P.shape[0] == 0 or weight.sum() <= 0:
        return 0.0
    d, _ = cKDTree(P).query(gt_vertices, k=1, distance_upper_bound=radius_m)
    return float(weight[np.isfinite(d)].sum() / weight.sum())


def coverage_summary(track: Track, gt: GroundTruth, *, last: int, radius_m: float = 0.01) -> dict:
    """How much of the GT surface the model covers: ``coverage_source`` (the source mesh at the source frame),
    ``coverage_final`` (the whole model at frame ``last``, the end of tracking) and ``coverage_final_source``
    (the source mesh alone at that frame: what tracking without growth would hold there)."""
    s = track.source_frame
    added = track.added
    gt_faces = np.asarray(gt.faces, dtype=np.int64)
    return {
        "coverage_source": coverage(track.trajectory[s][~added], gt.vertices[s], gt_faces, radius_m=radius_m),
        "coverage_final": coverage(track.trajectory[last], gt.vertices[last], gt_faces, radius_m=radius_m),
        "coverage_final_source": coverage(
            track.trajectory[last][~added], gt.vertices[last], gt_faces, radius_m=radius_m
        ),
        "coverage_radius_m": float(radius_m),
    }


def ground_truth_error(track: Track, gt: GroundTruth, *, truth: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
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
    diag = bbox_diagonal(Vs)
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
        **_added_error(track, traj, ok, diag),
    }


def _added_error(track: Track, truth: np.ndarray, has_truth: np.ndarray, diag: float) -> dict:
    """track_err_*_added: the error of the vertices added to the model (fusion), {} if none has truth."""
    from transfer4d.metrics.tracking import tracking_error

    added = track.added & has_truth
    if not added.any():
        return {}
    err = tracking_error(track.trajectory[:, added], truth[:, added], bbox_diag_m=diag)
    return {
        "track_err_mean_m_added": err["track_err_mean_m"],
        "track_err_rel_added": err["track_err_rel"],
        "gt_vertices_added_with_truth": int(added.sum()),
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
