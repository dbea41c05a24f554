"""Benchmark of the track stage against the issue's targets (run by hand; not a test).

    .venv/bin/python benchmarks/bench_track.py bear [--frames 120] [--sgd-frames 30]
    .venv/bin/python benchmarks/bench_track.py families [--frames 60] [--height 576 --width 640]
    .venv/bin/python benchmarks/bench_track.py moose

- ``bear``: bear-scale synthetic capture (quadruped/bear walk, Kinect noise, 640×576, camera at 2.1 m so the
  source mesh has ~70k vertices, σ chosen for ~900 graph nodes); the Gauss–Newton tracker, then the published
  SGD setting on the same capture (its first ``--sgd-frames`` frames, for time) and GN on those same frames.
- ``families``: every creature family × every motion, noise on; median IoU and track_err_rel.
- ``moose``: ``/work/shared/data/moose_pair``, source frame cam1_0015 → cam1_0009 (no masks: depth range;
  the target frame's mask is the whole moose: it is ~100 px right of the source's, see ``region_grow``). The
  target is a distant frame (``TrackSettings.distant_iou``): the issue's target is its IoU ≥ 0.9 (GN).

Results are printed as a table and written as JSON (``--json``). Timings are wall-clock on whatever else the
machine is doing: run on an idle machine for figures you quote.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from transfer4d.track.track import TrackSettings, run_track

MOOSE = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "moose_pair"


def _first(capture, gt, n):
    from transfer4d.commands.track import _first_frames, _first_gt_frames

    return _first_frames(capture, n), _first_gt_frames(gt, min(n, capture.num_frames))


def _summary(metrics: dict) -> dict:
    keys = (
        "solver",
        "frames",
        "vertices",
        "nodes",
        "seconds",
        "seconds_per_frame",
        "cpu_seconds_per_frame",
        "iou_mean",
        "iou_min",
        "dic_mean",
        "track_err_mean_m",
        "track_err_median_m",
        "track_err_rel",
        "bbox_diag_m",
        "peak_rss_mb",
        "poor_frames",
        "retried_frames",
        "distant_frames",
        "distant_local_frames",
    )
    return {k: metrics[k] for k in keys if k in metrics}


def _row(name: str, m: dict) -> str:
    def f(key, fmt):
        return format(m[key], fmt) if key in m and m[key] is not None else "—"

    return (
        f"| {name} | {m.get('solver', '')} | {m.get('frames', '')} | {m.get('vertices', '')} | "
        f"{m.get('nodes', '')} | {f('seconds_per_frame', '.3f')} | {f('cpu_seconds_per_frame', '.3f')} | "
        f"{f('iou_mean', '.3f')} | "
        f"{f('track_err_mean_m', '.4f')} | {f('track_err_rel', '.4f')} | {f('peak_rss_mb', '.0f')} |"
    )


HEADER = (
    "| case | solver | frames | vertices | nodes | s/frame (wall) | s/frame (CPU) | IoU | track err (m) "
    "| err rel | peak MB |\n|---|---|---|---|---|---|---|---|---|---|---|"
)


def bench_bear(args) -> list[tuple[str, dict]]:
    from transfer4d.synth.capture import make_synthetic_capture

    t0 = time.perf_counter()
    capture, gt = make_synthetic_capture(
        family="quadruped",
        preset="bear",
        motion="walk",
        frames=args.frames,
        vertices=args.vertices or 30000,
        noise="kinect",
        distance_m=2.1,
        seed=args.seed,
        image_size=(args.height, args.width),
    )
    print(f"synthesised {args.frames} frames in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    settings = TrackSettings(sigma_m=args.sigma)
    rows = []
    if not args.sgd_only:
        out = run_track(capture, settings=settings, gt=gt)
        rows.append(("bear walk (GN)", _summary(out.metrics)))
    if args.sgd_frames > 0:
        cap_s, gt_s = _first(capture, gt, args.sgd_frames)
        if not args.sgd_only:
            out_g = run_track(cap_s, settings=settings, gt=gt_s)
            rows.append((f"bear walk, first {args.sgd_frames} (GN)", _summary(out_g.metrics)))
        out_s = run_track(cap_s, settings=replace(settings, solver="sgd"), gt=gt_s)
        rows.append((f"bear walk, first {args.sgd_frames} (SGD, published setting)", _summary(out_s.metrics)))
    return rows


def bench_families(args) -> list[tuple[str, dict]]:
    from transfer4d.synth.capture import make_synthetic_capture
    from transfer4d.synth.creatures import FAMILIES
    from transfer4d.synth.motions import MOTIONS

    rows = []
    for family in FAMILIES:
        for motion in MOTIONS:
            capture, gt = make_synthetic_capture(
                family=family,
                motion=motion,
                frames=args.frames,
                vertices=args.vertices or 20000,
                noise="kinect",
                seed=args.seed,
                image_size=(args.height, args.width),
            )
            out = run_track(capture, settings=TrackSettings(sigma_m=args.sigma), gt=gt)
            rows.append((f"{family} {motion}", _summary(out.metrics)))
            print(_row(f"{family} {motion}", rows[-1][1]), file=sys.stderr, flush=True)
    ious = [m["iou_mean"] for _, m in rows]
    errs = [m["track_err_rel"] for _, m in rows]
    rows.append(
        (
            "MEDIAN over families × motions",
            {
                "iou_mean": float(np.median(ious)),
                "track_err_rel": float(np.median(errs)),
                "frames": args.frames,
            },
        )
    )
    return rows


def bench_moose(args) -> list[tuple[str, dict]]:
    from transfer4d.io.capture import read_capture

    capture = read_capture(MOOSE)
    source = capture.frame_names.index("cam1_0015")
    rows = []
    for solver in ("gn", "sgd"):
        out = run_track(
            capture, settings=TrackSettings(source_frame=source, solver=solver, sigma_m=args.sigma)
        )
        m = _summary(out.metrics)
        target = capture.frame_names.index("cam1_0009")
        m["iou_target_frame"] = out.metrics["iou_per_frame"][target]
        m["target_mask_pixels"] = int(out.masks[target].sum())
        rows.append((f"moose 0015→0009 ({solver}; target-frame IoU {m['iou_target_frame']:.3f})", m))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("what", choices=["bear", "families", "moose"])
    p.add_argument("--frames", type=int, default=None)
    p.add_argument("--sgd-frames", type=int, default=30)
    p.add_argument("--sigma", type=float, default=None)
    p.add_argument("--sgd-only", action="store_true", help="bear: only the SGD reference run")
    p.add_argument("--vertices", type=int, default=None, help="complete-mesh vertices (bear 30000, else 20000)")
    p.add_argument("--height", type=int, default=576)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if args.frames is None:
        args.frames = {"bear": 120, "families": 60, "moose": 2}[args.what]
    if args.sigma is None:
        args.sigma = {"bear": 0.032, "families": 0.05, "moose": 0.05}[args.what]
    t0 = time.perf_counter()
    rows = {"bear": bench_bear, "families": bench_families, "moose": bench_moose}[args.what](args)
    print(HEADER)
    for name, m in rows:
        print(_row(name, m))
    print(
        f"\ntotal {time.perf_counter() - t0:.0f} s, peak RSS "
        f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB",
        file=sys.stderr,
    )
    if args.json is not None:
        args.json.write_text(json.dumps({name: m for name, m in rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
