"""Reading speed of camera recordings: `t4d import` of an Azure Kinect .mkv (NFOV unbinned 640×576 depth, 720p MJPEG
colour) and a RealSense .bag (640×480 depth and rgb8 colour), depth only and with colour registered to depth.

The files are written by the tests' writers (tests/recorders.py) from the analytic test scene; a few distinct frames
are repeated to make a long recording quickly. Frames/s counts kept depth frames, written as PNGs, over wall time.

    .venv/bin/python benchmarks/bench_recording.py [--frames 300]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from recorders import Rig, k4a_rig, render_color, render_depth_mm, write_k4a_mkv, write_realsense_bag  # noqa: E402
from transfer4d.commands.import_recording import import_recording  # noqa: E402
from transfer4d.io.recording import Selection, read_recording  # noqa: E402

DISTINCT = 6  # rendered frames, repeated


def nfov_unbinned_rig() -> Rig:
    rig = k4a_rig()
    rig.depth_hw = (576, 640)
    rig.depth_K = np.array([[504.8, 0, 326.4], [0, 505.2, 333.8], [0, 0, 1.0]])
    return rig


def realsense_vga_rig() -> Rig:
    return Rig(
        depth_K=np.array([[384.1, 0, 320.5], [0, 384.1, 238.7], [0, 0, 1.0]]), depth_hw=(480, 640),
        depth_coeffs=np.zeros(8),
        color_K=np.array([[615.3, 0, 322.1], [0, 615.1, 241.4], [0, 0, 1.0]]), color_hw=(480, 640),
        color_coeffs=np.zeros(8),
    )  # fmt: skip


def _frames(rig: Rig, count: int):
    distinct = min(DISTINCT, count)
    depth = [render_depth_mm(rig, t) for t in range(distinct)]
    color = [render_color(rig, t) for t in range(distinct)]
    times = [1.0 + i / 30 for i in range(count)]
    return [depth[i % distinct] for i in range(count)], [color[i % distinct] for i in range(count)], times


def _time_import(path: Path, root: Path, color: bool) -> tuple[float, int]:
    out = root / "cap"
    started = time.perf_counter()
    info = import_recording(path, out, selection=Selection(), color=color, overwrite=True)
    seconds = time.perf_counter() - started
    shutil.rmtree(out)
    return seconds, info["frames"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="t4d-bench-rec-"))
    try:
        rows = []
        for name, rig, writer, suffix in (
            ("Azure Kinect .mkv", nfov_unbinned_rig(), write_k4a_mkv, "mkv"),
            ("RealSense .bag", realsense_vga_rig(), write_realsense_bag, "bag"),
        ):
            depth, color, times = _frames(rig, args.frames)
            path = writer(root / f"rec.{suffix}", rig, depth, times, color, times)
            size_mb = path.stat().st_size / 1e6
            started = time.perf_counter()
            capture, _ = read_recording(path, color=False)
            read_s = time.perf_counter() - started
            assert capture.num_frames == args.frames
            for color_on in (False, True):
                seconds, frames = _time_import(path, root, color_on)
                rows.append((name, f"{rig.depth_hw[1]}×{rig.depth_hw[0]}", "with colour" if color_on else "depth only",
                             frames, seconds, frames / seconds, size_mb))  # fmt: skip
            rows.append((name, f"{rig.depth_hw[1]}×{rig.depth_hw[0]}", "read_recording, depth only", args.frames,
                         read_s, args.frames / read_s, size_mb))  # fmt: skip
            path.unlink()
        print(f"{'recording':<18} {'depth':<8} {'what':<27} {'frames':>6} {'s':>7} {'frames/s':>9} {'MB':>7}")
        for name, size, what, frames, seconds, fps, mb in rows:
            print(f"{name:<18} {size:<8} {what:<27} {frames:>6} {seconds:>7.2f} {fps:>9.1f} {mb:>7.0f}")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
