"""Segmentation without masks in a cluttered scene, against the same capture without the clutter.

    .venv/bin/python benchmarks/bench_scene.py                          # every family, walk, 30 frames
    .venv/bin/python benchmarks/bench_scene.py --families quadruped --frames 10
    .venv/bin/python benchmarks/bench_scene.py --real --image docs/real_sensor_pair_mask.png

Synthetic cases: ``make_synthetic_capture`` twice with the same seed and camera, once plain and once with
``room=True, bystander=True`` (floor, back and side wall, a box, a person shifting weight behind the animal),
no masks, Kinect noise, 320×288 px; each tracked with the default settings. Columns: the tracker's masks
against the true object mask (``metrics.tracking.mask_iou``, 2 px border band excluded: median and worst frame),
silhouette IoU, track error ÷ diagonal, s/frame, for both captures, and the cluttered ÷ plain ratios. A control,
the cluttered capture tracked with its *true* masks, separates what segmentation costs from what the clutter does
to the depth itself (the sensor model drops silhouette-edge pixels at depth jumps, which a room changes).

``--real``: ``../shared/data/real_sensor_pair`` (a person with a shirt in front of a wall, a real sensor, no mask):
the scene found (planes), the object chosen, the source mesh's vertex count and the tracking time; ``--image``
writes the two frames with the planes (blue) and the tracker's masks (orange) drawn on the depth.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

FAMILIES = ("quadruped", "biped", "hexapod")
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"  # ../shared beside the checkout


def _track(capture, gt):
    from transfer4d.metrics.tracking import mask_iou
    from transfer4d.track.track import TrackSettings, run_track

    out = run_track(capture, settings=TrackSettings(), gt=gt)
    m = out.metrics
    ious = [mask_iou(out.masks[t], gt.pixel_face[t] >= 0) for t in range(capture.num_frames)]
    return {
        "mask_iou_median": float(np.median(ious)),
        "mask_iou_min": float(np.min(ious)),
        "iou_mean": m["iou_mean"],
        "track_err_rel": m["track_err_rel"],
        "s_per_frame": m["seconds_per_frame"],
        "vertices": m["vertices"],
        "segmentation_rule": m["segmentation"]["rule"],
        "planes": [p["kind"] for p in m["segmentation"].get("planes", [])],
    }


def run_case(family: str, motion: str, args) -> dict:
    from transfer4d.synth.capture import make_synthetic_capture

    common = dict(
        family=family, motion=motion, frames=args.frames, vertices=args.vertices, noise="kinect",
        seed=args.seed, image_size=(args.height, args.width),
    )  # fmt: skip
    row = {"family": family, "motion": motion}
    for name, clutter, masks in (("plain", False, False), ("room", True, False), ("room_true_masks", True, True)):
        capture, gt = make_synthetic_capture(**common, room=clutter, bystander=clutter, masks=masks)
        row[name] = _track(capture, gt)
    for name in ("room", "room_true_masks"):
        row[f"{name}_iou_ratio"] = row[name]["iou_mean"] / row["plain"]["iou_mean"]
        row[f"{name}_track_err_ratio"] = row[name]["track_err_rel"] / row["plain"]["track_err_rel"]
    return row


def real_pair(args) -> dict:
    from transfer4d.io.capture import read_capture
    from transfer4d.track.track import TrackSettings, run_track

    folder = Path(args.shared) / "real_sensor_pair"
    if not folder.is_dir():
        print(f"skipped: {folder} is absent", file=sys.stderr)
        return {}
    capture = read_capture(folder)
    out = run_track(capture, settings=TrackSettings())
    m = out.metrics
    if args.image:
        _draw(capture, out.masks, Path(args.image))
    keys = ("vertices", "nodes", "seconds_per_frame", "iou_per_frame", "strategy_per_frame", "segmentation")
    return {k: m[k] for k in keys}


def _draw(capture, masks, path: Path) -> None:
    """Depth (grey), the scene planes (blue) and the masks (orange) of every frame, side by side."""
    from PIL import Image

    from transfer4d.track.scene import build_scene

    scene = build_scene(capture.depth_m, capture.K)
    panels = []
    for t in range(capture.num_frames):
        d = capture.depth_m[t]
        valid = d > 0
        lo, hi = np.percentile(d[valid], [1, 99])
        grey = np.where(valid, np.clip((d - lo) / (hi - lo), 0, 1), 0.0)
        rgb = np.repeat(grey[..., None], 3, axis=2)
        planes = scene.plane_pixels(d, capture.K)
        rgb[planes] = 0.5 * rgb[planes] + [0.0, 0.0, 0.5]
        rgb[masks[t]] = 0.4 * rgb[masks[t]] + [0.6, 0.3, 0.0]
        panels.append((rgb * 255).astype(np.uint8))
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(panels, axis=1)).save(path)
    print(f"wrote {path}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--families", nargs="+", default=list(FAMILIES))
    parser.add_argument("--motions", nargs="+", default=["walk"])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--vertices", type=int, default=20000)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=288)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--real", action="store_true", help="also the real sensor pair (../shared)")
    parser.add_argument("--shared", default=str(SHARED), help="the shared data folder (for --real)")
    parser.add_argument("--image", default=None, help="with --real: write the masks drawn on the depth here")
    parser.add_argument("--json", default=None, help="write every number to this file")
    args = parser.parse_args(argv)
    rows = []
    print(
        f"{'case':<16} {'mask IoU med/min (plain → room)':>32} {'IoU plain/room':>16} {'err_rel plain/room':>20}"
        "   control: room with true masks, IoU, err_rel (÷ plain)"
    )
    for family in args.families:
        for motion in args.motions:
            r = run_case(family, motion, args)
            rows.append(r)
            p, c = r["plain"], r["room"]
            print(
                f"{family + '/' + motion:<16} "
                f"{p['mask_iou_median']:.3f}/{p['mask_iou_min']:.3f} → "
                f"{c['mask_iou_median']:.3f}/{c['mask_iou_min']:.3f}{'':>6} "
                f"{p['iou_mean']:.3f}/{c['iou_mean']:.3f} ({r['room_iou_ratio']:.3f})"
                f" {p['track_err_rel']:.4f}/{c['track_err_rel']:.4f} ({r['room_track_err_ratio']:.2f})"
                f" {p['s_per_frame']:.2f}/{c['s_per_frame']:.2f}  planes {','.join(c['planes'])}"
                f"   {r['room_true_masks']['iou_mean']:.3f} ({r['room_true_masks_iou_ratio']:.3f}),"
                f" {r['room_true_masks']['track_err_rel']:.4f} ({r['room_true_masks_track_err_ratio']:.2f})",
                flush=True,
            )
    result = {"synthetic": rows}
    if args.real:
        result["real_sensor_pair"] = real_pair(args)
        print(json.dumps(result["real_sensor_pair"], indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
