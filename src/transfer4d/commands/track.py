"""``t4d track CAPTURE -o OUT``: non-rigid tracking of the source mesh through the depth video."""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from pathlib import Path

import click

from transfer4d.artefacts import record_capture_path, write_json
from transfer4d.commands._common import (
    FRACTION,
    NON_NEGATIVE,
    NON_NEGATIVE_INT,
    PIXEL,
    POSITIVE,
    POSITIVE_INT,
    SOURCE_FRAME,
    capture_options,
    out_option,
    prepare_out,
)
from transfer4d.errors import InputError
from transfer4d.progress import progress_bar

log = logging.getLogger(__name__)

# The track stage's finer settings, one flag each (named after its TrackSettings field, so the config key is the
# field's name less its unit), with the field's default (tests/test_cli_track.py checks they agree).
EXPERT_OPTIONS = (
    ("--min-component-vertices", "min_component_vertices", POSITIVE_INT, 50,
     "Smaller connected pieces of the source mesh are dropped."),
    ("--min-component-fraction", "min_component_fraction", FRACTION, 0.01,
     "So are pieces with less than this share of its vertices (they have few nodes to hold them)."),
    ("--bridge-links", "bridge_links", NON_NEGATIVE_INT, 3,
     "Node pairs joining two pieces of the source mesh in the deformation graph (0: pieces move alone)."),
    ("--bridge-weight", "bridge_weight", POSITIVE, 0.1,
     "ARAP weight of those bridges, relative to the graph's other edges."),
    ("--range-margin", "range_margin_m", POSITIVE, 0.15,
     "Frames without a mask: depth margin (m) around the tracked object."),
    ("--region-margin", "region_margin_px", NON_NEGATIVE_INT, 12,
     "Frames without a mask: image margin (px) around the tracked object's projection."),
    ("--region-grow", "region_grow", NON_NEGATIVE, 0.5,
     "The object may reach beyond that region by this share of its size (0: cut at the region)."),
    ("--poor-iou", "poor_iou", FRACTION, 0.8, "Frames whose silhouette IoU is below this are flagged."),
    ("--retry-drop", "retry_drop", FRACTION, 0.05,
     "A poor frame is retried only if its quick IoU dropped by more than this from the previous frame."),
    ("--retry-agreement", "retry_agreement", FRACTION, 0.85,
     "…and only if less of its local fit than this lies on the frame's depth (else new surface; 1: always)."),
    ("--predict-motion/--no-predict-motion", "predict_motion", None, True,
     "Start each frame from a constant-velocity prediction of the two before."),
    ("--coarse-iterations", "coarse_iterations", NON_NEGATIVE_INT, 40,
     "Iterations of the large-motion stage of a retried frame."),
    ("--distant-iou", "distant_iou", FRACTION, 0.5,
     "A frame overlapping its start pose less than this is registered as a distant frame (0: never)."),
    ("--distant-agreement", "distant_agreement", FRACTION, 0.3,
     "…and only if less of its start pose than this lies on the frame's depth (else: new surface, not motion)."),
    ("--coarse-sigma-factor", "coarse_sigma_factor", NON_NEGATIVE, 2.0,
     "Distant frames: node spacing of the coarse graph ÷ --sigma (≤ 1: the fine graph)."),
    ("--distant-local/--no-distant-local", "distant_local", None, True,
     "Distant frames: also try a stiff local fit and keep the better."),
    ("--features/--no-features", "features", None, True,
     "Distant, retried, dropped frames: also fit from matches of local shape (FPFH), which need no near start."),
    ("--feature-agreement", "feature_agreement", FRACTION, 0.85,
     "…and a frame left poor whose fit lies on the depth less than this (new surface, not a lost pose, above)."),
    ("--feature-margin", "feature_margin", FRACTION, 0.03,
     "The shape-match fit is kept only if its quick IoU beats the others' by more than this."),
    ("--feature-patience", "feature_patience", NON_NEGATIVE_INT, 2,
     "After this many poor frames in a row not mended by shape matches, poor frames are not tried again."),
    ("--stretch-cost", "stretch_cost", NON_NEGATIVE, 1.0,
     "A retried, distant or shape-match fit must beat the quick IoU by this × the median edge stretch it adds."),
    ("--agreement-facing/--agreement-all", "agreement_facing", None, False,
     "The depth-agreement tests count only the vertices facing the camera."),
    ("--fusion/--no-fusion", "fusion", None, False,
     "Grow the model with the surface later frames see (the far side after a turn, a far leg)."),
)  # fmt: skip


def expert_options(func):
    """Add ``EXPERT_OPTIONS`` to a command."""
    for flags, name, kind, default, help_text in reversed(EXPERT_OPTIONS):
        extra = {} if kind is None else {"type": kind}
        func = click.option(flags, name, default=default, show_default=True, help=help_text, **extra)(func)
    return func


@click.command("track")
@click.argument("capture_path", metavar="CAPTURE", type=click.Path(exists=True, path_type=Path))
@out_option("Output folder (track.npz, track_metrics.json, capture.json).")
@capture_options
@click.option(
    "--solver",
    type=click.Choice(["gn", "sgd"]),
    default="gn",
    show_default=True,
    help="gn: Gauss–Newton/LM (fast); sgd: the published gradient-descent setting (reference).",
)
@click.option(
    "--source-frame",
    type=SOURCE_FRAME,
    default="auto",
    show_default=True,
    help="Frame that becomes the source mesh, or 'auto': the frame whose silhouette is most like the other "
    "frames' (the medoid), or frame 0 where it is within 0.01 mean IoU of that.",
)
@click.option(
    "--near", "near_m", type=POSITIVE, default=None, help="Near depth limit (m) where there is no mask."
)
@click.option("--far", "far_m", type=POSITIVE, default=None, help="Far depth limit (m) where there is no mask.")
@click.option(
    "--sigma",
    "sigma_m",
    type=POSITIVE,
    default=0.05,
    show_default=True,
    help="Deformation graph node spacing (m).",
)
@click.option(
    "--max-edge",
    "max_edge_m",
    type=POSITIVE,
    default=0.05,
    show_default=True,
    help="Longest triangle edge of the source mesh (m).",
)
@click.option(
    "--remove-planes/--keep-planes",
    default=True,
    show_default=True,
    help="Frames without a mask: find the floor and the walls (RANSAC) and leave them out of the object.",
)
@click.option(
    "--background",
    type=click.Path(path_type=Path),
    default=None,
    help="A recording of the empty scene (a depth PNG, a folder of them, or a capture folder), same camera: "
    "what is in front of it is the object. Default: the background is estimated from the capture itself.",
)
@click.option(
    "--pick",
    type=PIXEL,
    default=None,
    help="ROW,COL of a pixel on the animal in the source frame, frame 0 unless --source-frame names another "
    "(default: the component that moves most; see `t4d info --segment`).",
)
@click.option(
    "--erode", "erode_px", type=NON_NEGATIVE_INT, default=1, show_default=True, help="Mask border erosion (px)."
)
@click.option(
    "--iterations", type=POSITIVE_INT, default=None, help="Solver iterations per frame (default: per solver)."
)
@click.option("--points", type=POSITIVE_INT, default=None, help="Points sampled per iteration (default: per solver).")
@click.option("--frames", "max_frames", type=POSITIVE_INT, default=None, help="Track only the first N frames.")
@click.option(
    "--large-motion",
    is_flag=True,
    help="Frames far apart (e.g. a pair): register every frame with a chamfer-like coarse stage first.",
)
@click.option(
    "--retry-poor/--no-retry",
    "retry_poor",
    default=True,
    show_default=True,
    help="Re-register poorly fitting frames with the large-motion stage.",
)
@click.option(
    "--flow/--no-flow",
    default=True,
    show_default=True,
    help="Add image-flow matches from the previous frame (found from the images, not the previous pose) to "
    "each frame's fit: helps where parts move more than their own width per frame.",
)
@click.option(
    "--flow-reference",
    type=click.Choice(["model", "previous"]),
    default="model",
    show_default=True,
    help="On a capture with colour: also flow from the model rendered at the predicted pose with the colours it "
    "was first seen with (no drift from frame to frame), used where the frame-to-frame flow confirms it; "
    "previous: the frame-to-frame flow alone.",
)
@click.option(
    "--metrics/--no-metrics", default=True, show_default=True, help="Render the track into every frame for IoU/DIC."
)
@click.option("--seed", type=int, default=0, show_default=True, help="Point sampling seed.")
@click.option(
    "--fps",
    type=POSITIVE,
    default=None,
    help="Frames per second of the recording, kept in track.npz for the animation's timing downstream. "
    "Default: the recording's (.bag/.mkv timestamps, capture.json), else the capture's ground truth's "
    "(t4d synth), else 30.",
)
@expert_options
def command(
    capture_path,
    out,
    intrinsics,
    depth_scale,
    solver,
    source_frame,
    near_m,
    far_m,
    sigma_m,
    max_edge_m,
    remove_planes,
    background,
    pick,
    erode_px,
    iterations,
    points,
    max_frames,
    large_motion,
    retry_poor,
    flow,
    flow_reference,
    metrics,
    seed,
    fps,
    **expert,
) -> None:
    """Track the incomplete source mesh through every frame of CAPTURE."""
    from transfer4d.io.capture import read_capture, states_frame_rate
    from transfer4d.io.ground_truth import find_ground_truth
    from transfer4d.track.flow import FlowSettings
    from transfer4d.track.source import scene_of
    from transfer4d.track.track import TrackSettings, resolve_source_frame, run_track, save_track

    auto_source = source_frame == "auto"

    capture = read_capture(capture_path, intrinsics=intrinsics, depth_scale=depth_scale, background=background)
    prepare_out(out)
    if max_frames is not None:
        capture = _first_frames(capture, max_frames)
    settings = TrackSettings(
        source_frame=source_frame,
        near_m=near_m,
        far_m=far_m,
        sigma_m=sigma_m,
        max_edge_m=max_edge_m,
        remove_planes=remove_planes,
        pick=pick,
        erode_px=erode_px,
        solver=solver,
        metrics=metrics,
        large_motion=large_motion,
        retry_poor=retry_poor,
        flow=flow,
        flow_settings=FlowSettings(reference=flow_reference),
        seed=seed,
        **expert,
    )
    overrides = {k: v for k, v in (("iterations", iterations), ("points", points)) if v is not None}
    if overrides:
        settings = replace(settings, **{solver: replace(getattr(settings, solver), **overrides)})
    select_s = time.perf_counter()
    scene = scene_of(capture, settings)  # built once: the source frame's choice and the tracking share it
    settings = replace(settings, source_frame=resolve_source_frame(capture, settings, scene))  # checks the range
    select_s = time.perf_counter() - select_s
    # the error metrics need the per-pixel truth of the source frame only (read just that frame of it), and with
    # fusion that of the frames the model grows in, which are not known yet: all of it
    gt = find_ground_truth(capture_path, pixel_frames=None if settings.fusion else [settings.source_frame])
    if fps is None and gt is not None and not states_frame_rate(capture_path):
        fps = float(gt.metadata.get("fps", capture.fps))  # a synthetic capture's
    fps = fps or capture.fps  # the recording's (its timestamps, capture.json), else 30
    capture = replace(capture, fps=fps)
    if gt is not None and max_frames is not None:
        gt = _first_gt_frames(gt, capture.num_frames)
    with progress_bar("track") as progress:
        result = run_track(capture, settings=settings, progress=progress, gt=gt, scene=scene)
    if auto_source:  # resolved above (the ground truth is read for that frame only)
        result.metrics.update(source_frame_auto=True, source_frame_select_s=float(select_s))
    save_track(out / "track.npz", result.track, graph=result.graph)
    write_json(out / "track_metrics.json", result.metrics)
    record_capture_path(out, capture_path, intrinsics=intrinsics, depth_scale=depth_scale)
    m = result.metrics
    line = (
        f"tracked {m['frames']} frames: {m['vertices']} vertices, {m['nodes']} nodes, "
        f"{m['seconds']:.1f} s ({m['seconds_per_frame']:.3f} s/frame, {solver})"
    )
    if "iou_mean" in m:
        line += f", IoU {m['iou_mean']:.3f}"
    if "track_err_rel" in m:
        line += f", track error {1000 * m['track_err_mean_m']:.1f} mm ({m['track_err_rel']:.4f} of bbox)"
    click.echo(line)
    click.echo(f"wrote {out / 'track.npz'} and {out / 'track_metrics.json'}")


def _first_frames(capture, n: int):
    if n < 1:
        raise InputError(f"--frames must be ≥ 1, got {n}")
    n = min(n, capture.num_frames)
    return replace(
        capture,
        depth_m=capture.depth_m[:n],
        frame_names=capture.frame_names[:n],
        masks=None if capture.masks is None else capture.masks[:n],
        mask_present=None if capture.mask_present is None else capture.mask_present[:n],
        color=None if capture.color is None else capture.color[:n],
    )


def _first_gt_frames(gt, n: int):
    """The ground truth's first n frames (every per-frame field)."""
    return replace(
        gt,
        vertices=gt.vertices[:n],
        pixel_face=None if gt.pixel_face is None else gt.pixel_face[:n],
        pixel_bary=None if gt.pixel_bary is None else gt.pixel_bary[:n],
        joint_positions=None if gt.joint_positions is None else gt.joint_positions[:n],
        joint_transforms=None if gt.joint_transforms is None else gt.joint_transforms[:n],
        local_rotations=None if gt.local_rotations is None else gt.local_rotations[:n],
        root_translations=None if gt.root_translations is None else gt.root_translations[:n],
    )
