"""Each quick benchmark script runs end to end on a tiny configuration (a script that crashes is found here, not
by the person who needs its figures). The figures themselves are reported by running the scripts, not tested."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.mark.parametrize(
    "script, args, expect",
    [
        # the bear case used to crash when it cut the capture to the reference optimiser's frames
        ("bench_track.py", ["bear", "--frames", "3", "--sgd-frames", "2", "--height", "144", "--width", "160",
                            "--vertices", "4000"], "SGD, published setting"),
        ("bench_render.py", ["--faces", "2000", "--repeats", "1", "--frames", "2"], "ms/frame"),
        ("bench_creatures.py", ["--vertices", "5000", "--repeats", "1"], "hexapod"),
        ("bench_scene.py", ["--families", "hexapod", "--frames", "3", "--width", "160", "--height", "144",
                            "--vertices", "5000"], "hexapod/walk"),
        ("bench_recording.py", ["--frames", "2"], "RealSense .bag"),
        ("bench_skeleton.py", ["--families", "hexapod", "--motions", "walk", "--frames", "4", "--vertices", "4000",
                               "--height", "144", "--width", "160"], "limbs with a bone"),
        ("bench_transfer.py", ["--quick", "--only", "self"], "Self-transfer"),
    ],  # fmt: skip
    ids=["bench_track-bear", "bench_render", "bench_creatures", "bench_scene", "bench_recording", "bench_skeleton",
         "bench_transfer"],
)
def test_benchmark_script_runs(script, args, expect):
    proc = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *args], capture_output=True, text=True, timeout=300, check=False
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert expect in proc.stdout, proc.stdout[-2000:]


def test_pinocchio_benchmark_skips_without_the_peer(tmp_path):
    """Without ../shared/peers/pinocchio (a plain clone) the side-by-side benchmark says so and exits 0."""
    import os

    env = {**os.environ, "T4D_SHARED_DATA": str(tmp_path / "data")}
    proc = subprocess.run(
        [sys.executable, str(BENCHMARKS / "bench_pinocchio.py"), str(tmp_path)], capture_output=True, text=True,
        timeout=120, check=False, env=env,
    )  # fmt: skip
    assert proc.returncode == 0 and "skipped: the Pinocchio peer needs" in proc.stderr, proc.stderr[-2000:]
