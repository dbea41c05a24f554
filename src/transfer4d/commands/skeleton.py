"""``t4d skeleton OUT``: motion skeleton, skinning and skeletal motion from ``OUT/track.npz``.

With ``--from-gt CAPTURE`` the track is built from the synthetic capture's ground truth instead (the source-frame
pixels' true positions over time) and saved as ``OUT/track.npz``, so the folder has the usual layout.
Writes ``OUT/skeleton.npz``, ``OUT/skeleton.bvh`` and ``OUT/skeleton_metrics.json``.
"""

from __future__ import annotations

import logging
import resource
from dataclasses import replace
from pathlib import Path

import click

from transfer4d.artefacts import record_capture_path, recorded_capture_path, write_json
from transfer4d.commands._common import NON_NEGATIVE_INT, POSITIVE, POSITIVE_INT, prepare_out
from transfer4d.errors import ArtefactError, InputError
from transfer4d.progress import progress_bar

log = logging.getLogger(__name__)


def _ground_truth_track(capture, gt, source_frame: int):
    from transfer4d.track.ground_truth import ground_truth_track

    return ground_truth_track(capture, gt, source_frame=source_frame)


def _load_track(path: Path):
    from transfer4d.track.track import load_track

    return load_track(path)


def _gt_for(out: Path, source_frame: int):
    """Ground truth of the capture OUT was made from, per-pixel truth of the source frame only (all the
    skeleton metrics index), or None."""
    from transfer4d.io.ground_truth import find_ground_truth

    try:
        capture = recorded_capture_path(out)
    except ArtefactError:
        return None
    return find_ground_truth(capture, pixel_frames=[source_frame]) if capture.exists() else None


@click.command("skeleton")
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option(
    "--from-gt",
    "from_gt",
    type=click.Path(exists=True, path_type=Path),
    default=None,
    help="Build the track from this synthetic capture's ground truth (writes OUT/track.npz).",
)
@click.option(
    "--source-frame", type=int, default=0, show_default=True, help="With --from-gt: the source frame."
)
@click.option(
    "--fps", type=POSITIVE, default=None, help="Frame rate for skeleton.bvh. Default: the track's (t4d track --fps)."
)
@click.option(
    "--baseline/--no-baseline",
    default=True,
    show_default=True,
    help="Also fit the plain-SSDR baseline with as many bones (re_rel_ssdr_only).",
)
@click.option(
    "--eps-split", type=POSITIVE, default=0.2, show_default=True, help="Motion-based split threshold ε."
)
@click.option("--iterations", type=POSITIVE_INT, default=10, show_default=True, help="SSDR iterations.")
@click.option(
    "--pose-fit-rounds",
    type=NON_NEGATIVE_INT,
    default=0,
    show_default=True,
    help="Rounds of the whole-tree pose fit and skin-weight refit after the top-down fit (0: off). "
    "Halves the skeletal reconstruction error on a real gallop, but stretches transferred targets more on "
    "the quick suite: off by default until that is solved.",
)
@click.option(
    "--pose-fit-max-move",
    type=POSITIVE,
    default=0.5,
    show_default=True,
    help="In the pose fit, a joint moves at most this × its shortest bone from where the skeleton placed it "
    "(a leg's pivot hidden in the body can lie further off).",
)
@click.option(
    "--simplify/--no-simplify",
    default=False,
    show_default=True,
    help="Fold the joints the motion does not need into their parents (skeletal RMS within 10% or "
    "0.1% of the diagonal). Fewer joints and less stretch on a target, but fewer of them embedded: "
    "off by default until that is solved.",
)
@click.option(
    "--min-bone-weight",
    type=click.FloatRange(0.0, 1.0),
    default=0.002,
    show_default=True,
    help="A bone whose vertices carry less skin weight than this fraction of the vertices has no rotation of "
    "its own: its joint follows its parent and is folded into it (0: keep every bone's rotation).",
)
def command(
    out: Path,
    from_gt: Path | None,
    source_frame: int,
    fps: float | None,
    baseline: bool,
    eps_split: float,
    iterations: int,
    pose_fit_rounds: int,
    pose_fit_max_move: float,
    simplify: bool,
    min_bone_weight: float,
) -> None:
    """Motion skeleton, skinning and skeletal motion from OUT/track.npz."""
    from transfer4d.io.bvh import write_bvh
    from transfer4d.skeleton.skeleton import (
        SkeletonSettings,
        save_skeleton,
        save_track,
        skeleton_metrics,
        skeletonize,
    )

    if iterations < 1:
        raise InputError(f"--iterations must be at least 1, got {iterations}")
    if not 0 < eps_split < 1:
        raise InputError(f"--eps-split must be in (0, 1), got {eps_split}")
    prepare_out(out)
    gt = None
    if from_gt is not None:
        from transfer4d.io.capture import read_capture
        from transfer4d.io.ground_truth import find_ground_truth

        capture = read_capture(from_gt)
        if not 0 <= source_frame < capture.num_frames:
            raise InputError(f"--source-frame {source_frame} outside 0..{capture.num_frames - 1}")
        gt = find_ground_truth(from_gt, pixel_frames=[source_frame])
        if gt is None:
            raise InputError(
                f"{from_gt}: no gt.npz beside the capture; --from-gt needs a `t4d synth` capture"
            )
        track = _ground_truth_track(capture, gt, source_frame)
        save_track(out / "track.npz", track)
        record_capture_path(out, from_gt)
    else:
        track_path = out / "track.npz"
        if not track_path.is_file():
            raise InputError(f"{track_path}: not found; run `t4d track` first or pass --from-gt CAPTURE")
        track = _load_track(track_path)
        gt = _gt_for(out, int(track.source_frame))
    settings = replace(
        SkeletonSettings(),
        baseline=baseline,
        eps_split=eps_split,
        ssdr_iterations=iterations,
        pose_fit_rounds=pose_fit_rounds,
        pose_fit_max_move=pose_fit_max_move,
        simplify=simplify,
        min_bone_weight_fraction=min_bone_weight,
    )
    with progress_bar("skeleton") as bar:
        result = skeletonize(track, settings=settings, progress=bar)
    save_skeleton(out / "skeleton.npz", result, settings=settings)
    if fps is None:
        fps = track.fps  # the recording's, kept by the track stage
    write_bvh(out / "skeleton.bvh", result.skeleton, fps=fps)
    metrics = skeleton_metrics(track, result, gt=gt)
    metrics["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    write_json(out / "skeleton_metrics.json", metrics)
    line = (
        f"skeleton: {metrics['joints']} joints, {metrics['bones']} bones, re_rel {metrics['re_rel']:.5f}"
        f" (plain SSDR {metrics.get('re_rel_ssdr_only', float('nan')):.5f})"
    )
    if "p2p_rel" in metrics:
        line += f", p2p_rel {metrics['p2p_rel']:.5f}"
    click.echo(
        f"{line}, {metrics['seconds']:.1f} s → {out}/skeleton.npz, skeleton.bvh, skeleton_metrics.json"
    )
