"""Benchmark of the skeleton stage on ground-truth trajectories of synthetic captures.

    .venv/bin/python benchmarks/bench_skeleton.py                      # every family × motion (30 frames)
    .venv/bin/python benchmarks/bench_skeleton.py --families quadruped --motions walk
    .venv/bin/python benchmarks/bench_skeleton.py --bear     # bear-scale timing (≈70k vertices × 120 frames)

Quality cases: ``make_synthetic_capture`` (no sensor noise) → ``ground_truth_track`` (the source-frame pixels'
true positions) → ``skeletonize`` → ``skeleton_metrics``. Prints one row per case and the medians; ``--json``
writes all numbers. The bear-scale run times the stage alone in a fresh subprocess (so peak RSS is the
stage's, not the renderer's).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

FAMILIES = ("quadruped", "biped", "hexapod")
MOTIONS = ("walk", "nod", "jump", "turn")


def make_track(
    family: str, motion: str, *, frames: int, vertices: int, image_size: tuple[int, int], seed: int = 0
):
    from transfer4d.synth.capture import make_synthetic_capture
    from transfer4d.track.ground_truth import ground_truth_track

    capture, gt = make_synthetic_capture(
        family=family, motion=motion, frames=frames, vertices=vertices, noise="none", seed=seed,
        image_size=image_size,
    )  # fmt: skip
    return ground_truth_track(capture, gt, source_frame=0), gt


def run_case(family: str, motion: str, args) -> dict:
    from transfer4d.skeleton.skeleton import SkeletonSettings, skeleton_metrics, skeletonize

    track, gt = make_track(
        family, motion, frames=args.frames, vertices=args.vertices, image_size=args.image_size
    )
    result = skeletonize(track, settings=SkeletonSettings())
    m = skeleton_metrics(track, result, gt=gt)
    m.update(family=family, preset=gt.metadata.get("preset"), motion=motion)
    return m


def bear_scale(args) -> dict:
    """Make a ≈70k-vertex track (624×696 px: the bear fills the view), then time the stage alone in a subprocess."""
    from transfer4d.skeleton.skeleton import save_track

    track, gt = make_track(
        "quadruped", "walk", frames=args.bear_frames, vertices=30000, image_size=(624, 696)
    )
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "track.npz"
        save_track(path, track)
        # Peak memory from VmHWM, not ru_maxrss: after fork + exec Linux keeps the parent's (the renderer's)
        # high-water mark in the child's ru_maxrss.
        code = (
            "import json, resource, time, sys\n"
            "from transfer4d.skeleton.skeleton import load_track, skeletonize, SkeletonSettings\n"
            f"tr = load_track({str(path)!r})\n"
            "t = time.perf_counter(); c = time.process_time()\n"
            "r = skeletonize(tr, settings=SkeletonSettings(baseline=False))\n"
            "s = time.perf_counter() - t; cpu = time.process_time() - c\n"
            "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]\n"
            "print(json.dumps({'seconds': s, 'cpu_seconds': cpu, 'steps': r.seconds,\n"
            "  'bones': r.tree.num_bones,\n"
            "  'joints': len(r.skeleton.joint_names), 're_m': r.ssdr.rmse_m,\n"
            "  'peak_rss_mb': int(hwm) / 1024}))\n"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    diag = float(np.linalg.norm(gt.vertices.reshape(-1, 3).max(0) - gt.vertices.reshape(-1, 3).min(0)))
    res.update(
        vertices=int(track.vertices.shape[0]),
        frames=int(track.trajectory.shape[0]),
        re_rel=res["re_m"] / diag,
    )
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--families", nargs="*", default=list(FAMILIES))
    ap.add_argument("--motions", nargs="*", default=list(MOTIONS))
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--vertices", type=int, default=20000, help="complete-mesh vertices of the creature")
    ap.add_argument("--height", type=int, default=288)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--bear", action="store_true", help="only the bear-scale timing run")
    ap.add_argument("--bear-frames", type=int, default=120)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    args.image_size = (args.height, args.width)
    if args.bear:
        res = bear_scale(args)
        print(json.dumps(res, indent=2))
        if args.json:
            args.json.write_text(json.dumps(res, indent=2))
        return
    rows = []
    hdr = (f"{'case':28s} {'V':>6s} {'re_rel':>8s} {'ssdr_only':>9s} {'skeletal':>8s} {'p2p_rel':>8s} "
           f"{'jerr_rel':>8s} {'J':>3s} {'B':>3s} {'s':>5s}  missing limbs")  # fmt: skip
    print(hdr)
    for fam in args.families:
        for mot in args.motions:
            t = time.perf_counter()
            m = run_case(fam, mot, args)
            m["wall_s"] = time.perf_counter() - t
            rows.append(m)
            print(
                f"{fam + '/' + str(m['preset']) + ' ' + mot:28s} {m['vertices']:6d} {m['re_rel']:8.5f} "
                f"{m.get('re_rel_ssdr_only', float('nan')):9.5f} {m['re_rel_skeletal']:8.5f} "
                f"{m['p2p_rel']:8.5f} "
                f"{m['joint_err_rel']:8.4f} {m['joints']:3d} {m['bones']:3d} {m['seconds']:5.1f}  "
                f"{','.join(m['limbs_missing']) or '-'}  (visible {len(m['limbs_visible'])})",
                flush=True,
            )
    keys = ("re_rel", "re_rel_ssdr_only", "re_rel_skeletal", "p2p_rel", "joint_err_rel", "seconds")
    med = {k: float(np.median([r[k] for r in rows])) for k in keys}
    missing = sum(len(r["limbs_missing"]) for r in rows)
    visible = sum(len(r["limbs_visible"]) for r in rows)
    print("median " + "  ".join(f"{k} {v:.5f}" for k, v in med.items()))
    print(f"limbs with a bone: {visible - missing}/{visible} visible limbs")
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS {rss_mb:.0f} MB (whole benchmark process)")
    if args.json:
        args.json.write_text(json.dumps({"cases": rows, "median": med}, indent=2, default=str))


if __name__ == "__main__":
    main()
