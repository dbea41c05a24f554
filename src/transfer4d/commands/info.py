"""``t4d info CAPTURE``: check a recording before processing it."""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from transfer4d.commands._common import capture_options
from transfer4d.io.capture import read_capture
from transfer4d.io.ground_truth import ground_truth_summary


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
        lines.append("masks       none (segmentation will use a depth range)")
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


@click.command("info")
@click.argument("capture", type=click.Path(path_type=Path))
@capture_options
def command(capture: Path, intrinsics: Path | None, depth_scale: float) -> None:
    """Summarise a capture: frames, image size, intrinsics, depth range, valid pixels, masks."""
    cap = read_capture(capture, intrinsics=intrinsics, depth_scale=depth_scale)
    gt = ground_truth_summary(capture)
    click.echo("\n".join(summarise_capture(cap, gt)))
