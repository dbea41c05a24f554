"""``t4d transfer OUT --target MESH -o RESULT.glb``: the captured motion on any mesh.

Source: ``OUT/skeleton.npz`` (from ``t4d skeleton``), or with ``--from-gt CAPTURE`` the synthetic capture's
ground-truth skeleton and motion. Either is re-based to ``--rest-frame`` (default ``auto``: the pose medoid,
``transfer.rest_frame``), the frame the target's bind pose stands for. Target: a mesh file (OBJ, PLY, OFF, STL,
GLB/GLTF), or ``gt`` = the capture's own complete ground-truth mesh at the rest frame (self-transfer).
A ``gt.npz`` beside a target mesh file (``t4d synth --target-of``) is its ground-truth animation: metrics
compare against it. Writes RESULT.glb, RESULT.bvh (unless ``--no-bvh``), ``--mesh-sequence DIR`` (one mesh per
frame) and ``OUT/transfer_metrics.json``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from pathlib import Path

import click
import numpy as np

from transfer4d.artefacts import record_capture_path, recorded_capture_path, write_json
from transfer4d.commands._common import POSITIVE, prepare_out
from transfer4d.errors import ArtefactError, InputError

log = logging.getLogger(__name__)


def _target_up(up: str | None, target: str, rotate: str | None):
    """The target file's up axis for the orientation search: +y unless told (None: search every orientation).

    Unconstrained, the search turned real artists' meshes upside down in 2 of 6 real-capture transfers (a cat
    lying on its back, a wolf left in its file frame); files are nearly always +y up (glTF requires it).
    """
    from transfer4d.transfer.prepare import parse_axis

    axis = None if (up or "").strip().lower() == "any" else parse_axis(up or "+y")  # checked even if unused
    return None if target == "gt" or rotate else axis


def _source_skeleton(out: Path, from_gt: Path | None, *, source_pixels: bool = False):
    """(MotionSkeleton, its own rest frame (the track's source frame; 0 for the ground truth), capture path or
    None, GroundTruth of the capture or None, frames per second: the ground truth's, else the track's
    (``track.npz`` since 0.3.0), else 30).

    source_pixels : also read the capture's per-pixel truth at the track's source frame (a self-transfer's
                    ``lpe_rel_seen``); otherwise transfer uses the GT meshes and skeleton only and skips it
    """
    from transfer4d.io.ground_truth import find_ground_truth, motion_skeleton_from_gt

    if from_gt is not None:
        gt = find_ground_truth(from_gt, pixel_frames=[])
        if gt is None:
            raise InputError(
                f"{from_gt}: no gt.npz beside the capture; --from-gt needs a `t4d synth` capture"
            )
        fps = float(gt.metadata.get("fps", 30.0))
        return motion_skeleton_from_gt(gt, rest_frame=0), 0, Path(from_gt), gt, fps
    path = out / "skeleton.npz"
    if not path.is_file():
        raise InputError(f"{path}: not found; run `t4d skeleton` first or pass --from-gt CAPTURE")
    from transfer4d.skeleton.skeleton import load_motion_skeleton

    skeleton = load_motion_skeleton(path)
    frame, fps = 0, 30.0
    if (out / "track.npz").is_file():
        from transfer4d.track.track import read_track_timing

        frame, fps = read_track_timing(out / "track.npz")
    try:
        capture = recorded_capture_path(out)
    except ArtefactError:
        capture = None
    pixel_frames = [int(frame)] if source_pixels else []
    gt = find_ground_truth(capture, pixel_frames=pixel_frames) if capture is not None and capture.exists() else None
    return skeleton, int(frame), capture, gt, fps


def _seen_surface(out: Path, pred: np.ndarray, kept: np.ndarray, capture_gt, source_frame: int, diagonal: float):
    """``metrics.transfer.seen_surface_error`` of a self-transfer, or {} without the track's source pixels."""
    from transfer4d.metrics.transfer import seen_surface_error
    from transfer4d.records import FrameNotLoadedError
    from transfer4d.track.track import read_track_vertex_pixels

    track = out / "track.npz"
    if not track.is_file() or capture_gt.pixel_face is None or capture_gt.pixel_bary is None:
        return {}
    try:
        pixel_face, pixel_bary = capture_gt.pixel_face[source_frame], capture_gt.pixel_bary[source_frame]
    except FrameNotLoadedError:
        return {}
    vertex_pixel = read_track_vertex_pixels(track)
    if vertex_pixel.size and (vertex_pixel.max(axis=0) >= np.asarray(pixel_face.shape)).any():
        log.warning("%s: its pixels lie outside the capture's %s frames; no lpe_rel_seen", track, pixel_face.shape)
        return {}
    T = pred.shape[0]
    full = np.full((T, capture_gt.vertices.shape[1], 3), np.nan)
    full[:, kept] = pred
    return seen_surface_error(
        full, capture_gt.vertices[:T], capture_gt.faces, vertex_pixel, pixel_face, pixel_bary, diagonal=diagonal
    )


def _rest_frame(skeleton, own_rest_frame: int, rest_frame: str | None, source_frame: int | None, from_gt: bool):
    """(the skeleton re-based to the transfer's rest frame, that frame); ``--source-frame N`` is the old spelling
    of ``--rest-frame N``. ``auto`` with ``--from-gt`` is the ground truth's own rest pose (frame 0 of a `t4d
    synth` capture, whose motions start from rest): the pose medoid is a guess at it, not needed there."""
    from transfer4d.transfer.rest_frame import at_rest_frame

    if source_frame is not None:
        if rest_frame not in (None, "auto", str(source_frame)):
            raise InputError("--source-frame is the old name of --rest-frame: give one of them")
        rest_frame = str(source_frame)
    if from_gt and rest_frame in (None, "auto"):
        rest_frame = "source"
    return at_rest_frame(skeleton, rest_frame, own_rest_frame)


def _target(spec: str, capture_gt, rest_frame: int):
    """(vertices, faces, name, ground-truth vertices (T, V, 3) in file order or None, protocol)."""
    from transfer4d.io.ground_truth import load_ground_truth
    from transfer4d.io.mesh_io import read_mesh

    if spec == "gt":
        if capture_gt is None:
            raise InputError(
                "--target gt needs the capture's gt.npz (pass --from-gt CAPTURE, or run on an OUT "
                "folder made from a `t4d synth` capture)"
            )
        return (
            capture_gt.vertices[rest_frame],
            capture_gt.faces,
            "gt (rest frame)",
            capture_gt.vertices,
            "self",
        )
    path = Path(spec)
    vertices, faces = read_mesh(path)
    beside = path.parent / "gt.npz"
    if beside.is_file():
        gt = load_ground_truth(beside, pixel_frames=[])
        if gt.vertices.shape[1] != vertices.shape[0]:
            log.warning(
                "%s: %d vertices but %s has %d; no ground-truth metrics",
                path,
                vertices.shape[0],
                beside,
                gt.vertices.shape[1],
            )
            return vertices, faces, str(path), None, None
        return vertices, faces, str(path), gt.vertices, "cross"
    return vertices, faces, str(path), None, None


@click.command("transfer")
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--target",
    "target",
    required=True,
    help="Target mesh file (OBJ, PLY, OFF, STL, GLB, GLTF), or 'gt' for the capture's own GT mesh.",
)
@click.option(
    "-o",
    "--output",
    "output",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Result .glb (skinned mesh + animation).",
)
@click.option(
    "--from-gt",
    "from_gt",
    type=click.Path(exists=True, path_type=Path),
    default=None,
    help="Use this synthetic capture's ground-truth skeleton and motion instead of OUT/skeleton.npz.",
)
@click.option(
    "--rest-frame",
    default="auto",
    show_default=True,
    help="Frame of the motion that the target's bind pose stands for: auto (the pose nearest on average to "
    "every other, e.g. a gait's mid-stance; with --from-gt the ground truth's rest pose), source (the track's "
    "source frame), or a frame number.",
)
@click.option("--source-frame", type=int, default=None, hidden=True, help="Old name of --rest-frame N.")
@click.option("--bvh/--no-bvh", default=True, show_default=True, help="Also write RESULT.bvh.")
@click.option(
    "--mesh-sequence",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Also write one mesh per frame into this folder.",
)
@click.option("--sequence-format", type=click.Choice(["obj", "ply"]), default="obj", show_default=True)
@click.option("--keep-largest", is_flag=True, help="Keep only the target's largest connected component.")
@click.option(
    "--fill-holes/--no-fill-holes", default=True, show_default=True, help="Close holes in the target first."
)
@click.option(
    "--rotate",
    default=None,
    help="Rotation of the target into the source frame, e.g. 'x-90' or 'x90,y180' (degrees). "
    "Default: found automatically.",
)
@click.option(
    "--up",
    default=None,
    help="The target file's up axis: +y (the default: glTF's, and Blender's OBJ export), +z, -y, …, or 'any' to "
    "search every orientation. Not used with --target gt or --rotate.",
)
@click.option(
    "--scale",
    "unit_scale",
    type=float,
    default=None,
    help="Multiply the target's coordinates by this (default: 1, or automatic if wildly off in size).",
)
@click.option(
    "--retarget",
    type=click.Choice(["delta", "absolute"]),
    default="delta",
    show_default=True,
    help="delta: the target keeps its own rest shape and takes the source's rotations from its rest pose; "
    "absolute: the target's bones are turned to point where the source's do (its rest pose is lost).",
)
@click.option(
    "--merge-unembedded/--no-merge-unembedded",
    default=True,
    show_default=True,
    help="Fold joints the target cannot host into their nearest embedded ancestor (else they stay where "
    "the embedding left them, possibly outside the mesh).",
)
@click.option(
    "--fps", type=POSITIVE, default=None, help="Frame rate of the animation (default: the track's: t4d track --fps)."
)
def command(
    out: Path,
    target: str,
    output: Path,
    from_gt: Path | None,
    rest_frame: str,
    source_frame: int | None,
    bvh: bool,
    mesh_sequence: Path | None,
    sequence_format: str,
    keep_largest: bool,
    fill_holes: bool,
    rotate: str | None,
    up: str | None,
    unit_scale: float | None,
    retarget: str,
    merge_unembedded: bool,
    fps: float | None,
) -> None:
    """Embed the captured skeleton into a target mesh, skin it, retarget the motion, export glTF + BVH."""
    from transfer4d.io.bvh import write_bvh
    from transfer4d.io.mesh_io import write_mesh_sequence
    from transfer4d.metrics.transfer import (
        STRETCH_WARN,
        GroundTruthComparison,
        TransferMetrics,
        joints_embedded_pct,
        peak_rss_mb,
    )
    from transfer4d.progress import progress_bar
    from transfer4d.transfer.prepare import parse_rotation
    from transfer4d.transfer.transfer import TransferSettings, transfer

    if output.suffix.lower() != ".glb":
        raise InputError(f"{output}: -o must name a .glb file")
    if unit_scale is not None and not unit_scale > 0:
        raise InputError(f"--scale must be > 0, got {unit_scale}")
    settings = TransferSettings(
        keep_largest=keep_largest,
        fill_holes=fill_holes,
        rotate=parse_rotation(rotate) if rotate else None,
        up=_target_up(up, target, rotate),
        unit_scale=unit_scale,
        retarget=retarget,
        merge_unembedded=merge_unembedded,
        in_place=target == "gt",  # the capture's own mesh is in the source frame already, in metres
    )
    prepare_out(out)
    skeleton, own_rest, capture, capture_gt, stored_fps = _source_skeleton(
        out, from_gt, source_pixels=target == "gt" and from_gt is None
    )
    skeleton, frame = _rest_frame(skeleton, own_rest, rest_frame, source_frame, from_gt is not None)
    if from_gt is not None and not (out / "capture.json").is_file():
        record_capture_path(out, from_gt)
    vertices, faces, name, gt_vertices, protocol = _target(target, capture_gt, frame)
    if fps is None:
        fps = stored_fps

    with progress_bar("transfer") as bar:
        result = transfer(skeleton, vertices, faces, settings=settings, name=name, progress=bar)

    t0 = time.perf_counter()
    result.write_glb(output, fps=fps)
    written = [output]
    if bvh:
        written.append(write_bvh(output.with_suffix(".bvh"), result.motion, fps=fps))
    if mesh_sequence is not None:
        write_mesh_sequence(mesh_sequence, result.vertices, result.faces, fmt=sequence_format)
        written.append(mesh_sequence)
    seconds = {**result.seconds, "export": time.perf_counter() - t0}

    comparison = None
    if gt_vertices is not None:
        pred, kept = result.vertices_in_file_order()
        T = min(pred.shape[0], gt_vertices.shape[0])
        if pred.shape[0] != gt_vertices.shape[0]:
            log.warning(
                "motion has %d frames, ground truth %d: comparing the first %d",
                pred.shape[0],
                gt_vertices.shape[0],
                T,
            )
        comparison = GroundTruthComparison.of(pred[:T], np.asarray(gt_vertices)[:T, kept], protocol)
        if protocol == "self" and from_gt is None:
            seen = _seen_surface(out, pred[:T], kept, capture_gt, own_rest, comparison.gt_diagonal_m)
            comparison = replace(comparison, **seen)
    plausibility = result.plausibility()
    metrics = TransferMetrics(
        joints_embedded_pct=joints_embedded_pct(result.embedding.embedded),
        seconds=seconds,
        plausibility=plausibility,
        ground_truth=comparison,
        peak_rss_mb=peak_rss_mb(),
        target=name,
        result=str(output),
        fps=float(fps),
        source_frame=int(own_rest),
        rest_frame=int(frame),
        joints=len(skeleton.joint_names),
        frames=int(result.vertices.shape[0]),
        retarget=retarget,
        report=result.report(),
    )
    write_json(out / "transfer_metrics.json", metrics.to_json())
    line = f"transfer: {metrics.joints_embedded_pct:.1f}% joints embedded"
    if comparison is not None:
        line += f", re_rel {comparison.re_rel:.4f}, lpe_rel {comparison.lpe_rel:.4f} ({protocol})"
        if comparison.lpe_rel_seen is not None:
            line += (
                f"; on the surface the camera saw ({comparison.seen_area_pct:.0f}% of the area at the source "
                f"frame) {comparison.lpe_rel_seen:.4f}"
            )
    missing = metrics.report["embedding"]["not_embedded_names"]
    if missing:
        line += f"; not embedded: {', '.join(missing)}"
    fallback = result.heat.fallback_vertices
    if fallback:
        line += f"; {fallback} vertices used the nearest-bone fallback"
    line += f"; stretch p99 {plausibility.stretch_p99_worst:.2f}× (worst frame)"
    if plausibility.stretch_p99_worst > STRETCH_WARN:
        joints = ", ".join(f"{n} ({c} vertices)" for n, c in plausibility.stretch_worst_joints.items())
        log.warning(
            "%s: the animated target is stretched %.2f× (p99 of edge length, frame %d; max %.1f×); "
            "most spiked vertices follow %s",
            name,
            plausibility.stretch_p99_worst,
            plausibility.stretch_worst_frame,
            plausibility.stretch_max,
            joints or "no single joint",
        )
    total = sum(seconds.values())
    click.echo(f"{line}; {total:.1f} s → {', '.join(str(p) for p in written)}, {out}/transfer_metrics.json")
