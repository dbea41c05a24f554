"""A perfect track from ground truth: the source-frame depth mesh moved with the true surface motion.

Each source vertex comes from a pixel of the source frame; the GT face and barycentrics under that pixel
(``gt.pixel_face`` / ``gt.pixel_bary``) name a point of the complete GT mesh, and the same face and
barycentrics on ``gt.vertices[t]`` give the vertex's true position at frame t. Vertices whose pixel has no GT
face (sensor noise, background) are dropped, with the faces that use them. The graph fields are empty (N = 0).
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

from transfer4d.errors import InputError
from transfer4d.metrics.tracking import true_trajectory
from transfer4d.records import Capture, GroundTruth, Track
from transfer4d.track.depth_mesh import build_depth_mesh, vertex_normals
from transfer4d.track.settings import TrackSettings

log = logging.getLogger(__name__)

__all__ = ["ground_truth_track"]


def ground_truth_track(
    capture: Capture,
    gt: GroundTruth,
    *,
    source_frame: int = 0,
    mask: np.ndarray | None = None,
    settings: TrackSettings = TrackSettings(),
) -> Track:
    """Track of the source-frame depth mesh with the TRUE trajectory of every vertex.

    capture      : records.Capture
    gt           : records.GroundTruth with pixel_face / pixel_bary
    source_frame : frame whose depth becomes the mesh
    mask         : (H, W) bool object mask of the source frame (default: segmented as the track stage does)
    settings     : the track stage's settings (segmentation and depth mesh; ``source_frame`` is the argument's)
    returns      : records.Track with trajectory (T, V, 3) = true positions, N = 0 graph fields
    """
    from transfer4d.track.source import segment_source

    if gt.pixel_face is None or gt.pixel_bary is None:
        raise InputError("ground truth has no pixel correspondence (pixel_face / pixel_bary)")
    T = capture.num_frames
    if gt.num_frames != T:
        raise InputError(f"ground truth has {gt.num_frames} frames but the capture has {T}")
    if not 0 <= source_frame < T:
        raise InputError(f"--source-frame {source_frame} is out of range: the capture has {T} frames")
    settings = replace(settings, source_frame=source_frame)
    if mask is None:
        mask = segment_source(capture, settings).mask
    mesh = build_depth_mesh(
        capture.depth_m[source_frame],
        mask,
        capture.K,
        max_edge_m=settings.max_edge_m,
        min_component_vertices=settings.min_component_vertices,
        min_component_fraction=settings.min_component_fraction,
    )
    traj, ok = true_trajectory(
        mesh.vertex_pixel, gt.pixel_face[source_frame], gt.pixel_bary[source_frame], gt.faces, gt.vertices
    )
    if not ok.any():
        raise InputError("no source-frame pixel of the object has a ground-truth face")
    remap = np.full(ok.size, -1, dtype=np.int64)
    remap[ok] = np.arange(int(ok.sum()))
    faces = remap[mesh.faces]
    faces = faces[(faces >= 0).all(axis=1)]
    vertices = mesh.vertices[ok]
    normals = vertex_normals(vertices, faces)
    no_face = np.linalg.norm(normals, axis=1) == 0
    normals[no_face] = mesh.normals[ok][no_face]
    flip = np.einsum("ij,ij->i", normals, vertices) > 0
    normals[flip] *= -1.0
    log.info("ground-truth track: %d of %d source vertices have a GT point", int(ok.sum()), ok.size)
    return Track(
        vertices=vertices,
        faces=faces,
        normals=normals,
        source_frame=int(source_frame),
        vertex_pixel=mesh.vertex_pixel[ok],
        trajectory=traj[:, ok],
        node_positions=np.zeros((0, 3)),
        node_edges=np.zeros((0, 2), dtype=np.int64),
        node_rotations=np.zeros((T, 0, 3, 3)),
        node_translations=np.zeros((T, 0, 3)),
        fps=float(gt.metadata.get("fps", capture.fps)),
    )
