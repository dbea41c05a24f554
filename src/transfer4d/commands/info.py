"""``t4d info CAPTURE``: check a recording before processing it."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import click
import numpy as np

from transfer4d.commands._common import PIXEL, SOURCE_FRAME, atomic_directory, capture_options
from transfer4d.io.capture import read_capture, with_background
from transfer4d.io.ground_truth import ground_truth_summary
from transfer4d.io.recording import is_recording, read_recording
from transfer4d.progress import progress_bar


def summarise_capture(capture, gt: dict | None = None) -> list[str]:
    """Human-readable summary lines of a capture (``gt``: ``ground_truth_summary`` of its gt.npz)."""
    T = capture.num_frames
    H, W = capture.image_size
    K = capture.K
    valid = capture.depth_m > 0
    per_frame = valid.reshape(T, -1).sum(axis=1)
    lines = [
        f"capture     {capture.source}",
        f"frames      {T}  ({capture.frame_names[0]} … {capture.frame_names[-1]})",
        f"image size  {W} × {H} px",
        f"intrinsics  fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f}",
    ]
    if valid.any():
        d = capture.depth_m[valid]
        p1, p50, p99 = np.percentile(d, [1, 50, 99])
        lines.append(
            f"depth range {d.min():.3f} – {d.max():.3f} m  (1% {p1:.3f}, median {p50:.3f}, 99% {p99:.3f})"
        )
    else:
        lines.append("depth range no valid pixels in any frame")
    lines.append(
        f"valid px    per frame min {per_frame.min()}, mean {per_frame.mean():.0f}, max {per_frame.max()} "
        f"({100.0 * per_frame.mean() / (H * W):.1f}% of the image)"
    )
    empty = np.flatnonzero(per_frame == 0)
    if empty.size:
        lines.append(
            f"warning     {empty.size} frame(s) without any depth: {', '.join(map(str, empty[:10]))}"
        )
    if capture.masks is None:
        lines.append("masks       none (the object is found in the scene, below)")
    else:
        object_px = capture.masks.reshape(T, -1).sum(axis=1)[capture.mask_present]
        lines.append(
            f"masks       {int(capture.mask_present.sum())} of {T} frames; object px mean {object_px.mean():.0f}"
        )
    if gt is not None:
        what = f"{gt.get('family', '?')}/{gt.get('preset', '?')} {gt.get('motion', '')}".strip()
        if gt.get("source") == "anime":
            what = f"rendered from {gt.get('path')}"
        skeleton = f"{gt['joints']} joints" if gt["joints"] else "no skeleton"
        lines.append(f"truth       gt.npz: {what}, {gt['mesh_vertices']} mesh vertices, {skeleton}")
    return lines


def summarise_scene(scene, choice, frame: int) -> list[str]:
    """Lines on the scene (``track.scene``) and the object chosen in the source frame (``ObjectChoice``)."""
    background = "estimated from the capture (still camera)" if not scene.given else f"given: {scene.source}"
    planes = ", ".join(f"{p.kind} at {-p.offset_m:.2f} m ({p.pixels} px)" for p in scene.planes) or "none found"
    r = choice.report
    lo, hi = r["depth_range_m"]
    lines = [
        f"background  {background}",
        f"planes      {planes}",
        f"object      frame {frame}: {r['pixels']} px, depth {lo:.2f}–{hi:.2f} m, chosen by {r['rule']}"
        + (f" ({r['moving_px']} moving px)" if r["rule"] == "moving" else ""),
    ]
    for other in r.get("rejected", [])[:3]:
        lo, hi = other["depth_range_m"]
        lines.append(f"  not it    {other['pixels']} px at {lo:.2f}–{hi:.2f} m: {other['reason']}")
    return lines


@click.command("info")
@click.argument("capture", type=click.Path(path_type=Path))
@capture_options
@click.option(
    "--segment",
    "segment_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Write the object mask of every frame, as the tracker would find it, to this folder (PNG, 0/255, "
    "named as the depth frames): check them, correct them, and copy them to CAPTURE/mask/ to use them.",
)
@click.option("--source-frame", type=SOURCE_FRAME, default="auto", show_default=True, help="As for `t4d track`.")
@click.option("--remove-planes/--keep-planes", default=True, show_default=True, help="As for `t4d track`.")
@click.option("--background", type=click.Path(path_type=Path), default=None, help="As for `t4d track`.")
@click.option("--pick", type=PIXEL, default=None, help="As for `t4d track`.")
@click.option("--overwrite", is_flag=True, help="Replace an existing --segment folder.")
def command(
    capture: Path,
    intrinsics: Path | None,
    depth_scale: float,
    segment_dir: Path | None,
    source_frame,
    remove_planes: bool,
    background: Path | None,
    pick,
    overwrite: bool,
) -> None:
    """Summarise a capture: frames, image size, intrinsics, depth range, valid pixels, masks; and, for frames
    without a mask, the scene (floor, walls) and the object that tracking would take."""
    from transfer4d.track.settings import TrackSettings
    from transfer4d.track.source import resolve_source_frame, scene_of, segment_source

    recording_lines = []
    if is_recording(capture) and intrinsics is None:
        with progress_bar("read") as progress:
            cap, report = read_recording(capture, depth_scale=depth_scale, progress=progress)
        cap = with_background(cap, background, report.depth_scale)
        recording_lines = report.lines()
    else:
        cap = read_capture(capture, intrinsics=intrinsics, depth_scale=depth_scale, background=background)
    gt = ground_truth_summary(capture)
    lines = summarise_capture(cap, gt) + recording_lines
    settings = TrackSettings(source_frame=source_frame, remove_planes=remove_planes, pick=pick)
    scene = scene_of(cap, settings)
    if scene is not None:
        settings = replace(settings, source_frame=resolve_source_frame(cap, settings, scene))
        lines += summarise_scene(scene, segment_source(cap, settings, scene), settings.source_frame)
    click.echo("\n".join(lines))
    if segment_dir is not None:
        _write_masks(cap, settings, scene, segment_dir, overwrite)


def _write_masks(capture, settings, scene, folder: Path, overwrite: bool) -> None:
    from PIL import Image

    from transfer4d.track.source import segment_sequence

    with progress_bar("segment") as progress:
        masks, reports = segment_sequence(capture, settings, scene, progress=progress)
    with atomic_directory(folder, overwrite=overwrite) as tmp:
        for name, mask in zip(capture.frame_names, masks, strict=True):
            Image.fromarray(mask.astype(np.uint8) * 255).save(tmp / f"{name}.png")
    empty = [capture.frame_names[t] for t, r in enumerate(reports) if r.get("rule") == "none"]
    missing = f"; no object found in {', '.join(empty[:5])}" if empty else ""
    click.echo(f"wrote {len(masks)} masks to {folder}{missing}")
