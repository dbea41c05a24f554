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


def test_render_transfer_draws_a_rest_frame_it_names(tmp_path):
    """benchmarks/render_transfer.py re-runs the transfer as `t4d transfer` does, rest frame included."""
    import numpy as np
    import trimesh

    from transfer4d.artefacts import save_npz
    from transfer4d.io.ground_truth import motion_skeleton_from_gt
    from transfer4d.skeleton.skeleton import SKELETON_KEYS
    from transfer4d.synth.capture import make_synthetic_capture

    _, gt = make_synthetic_capture(family="quadruped", motion="walk", frames=4, vertices=2500, image_size=(72, 80))
    skeleton = motion_skeleton_from_gt(gt, rest_frame=2)  # as if tracked from frame 2 (no track.npz: own rest 0)
    save_npz(tmp_path / "skeleton.npz", {**{k: getattr(skeleton, k) for k in SKELETON_KEYS},
                                          "joint_names": np.asarray(skeleton.joint_names)})  # fmt: skip
    trimesh.Trimesh(gt.vertices[2], gt.faces, process=False).export(tmp_path / "target.obj")
    png = tmp_path / "r.png"
    proc = subprocess.run(
        [sys.executable, str(BENCHMARKS / "render_transfer.py"), str(tmp_path), "--target",
         str(tmp_path / "target.obj"), "-o", str(png), "--frames", "0,3", "--rest-frame", "2"],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert png.stat().st_size > 1000 and "'frames': [0, 3]" in proc.stdout and "'rest_frame': 2" in proc.stdout
    # the target is the mesh at frame 2, so at its rest frame the animated target is its bind pose
    assert "'stretch_p99_rest': 1.0" in proc.stdout


def test_pinocchio_benchmark_drives_a_rig_equal_to_ours_exactly_as_ours(tmp_path):
    """bench_pinocchio.peer_stretch moves a peer rig by our animation: a peer rig that *is* ours (same joints,
    our weights on the bones they move) must give our animated target, hence our stretch and pose change."""
    import importlib.util
    from types import SimpleNamespace

    import numpy as np
    import trimesh

    from transfer4d.kinematics import forward_kinematics
    from transfer4d.records import MotionSkeleton
    from transfer4d.transfer.bone_heat import bone_heat_weights
    from transfer4d.transfer.retarget import deform
    from transfer_fixtures import bend_motion, chain_skeleton, tube_mesh

    spec = importlib.util.spec_from_file_location("bench_pinocchio", BENCHMARKS / "bench_pinocchio.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    V, F = tube_mesh(max_edge=0.1)
    P, parents = chain_skeleton(joints=4)
    local = bend_motion(6, 4, joint=1, max_angle=0.8) @ bend_motion(6, 4, joint=2, max_angle=-0.5)
    root = np.tile(P[0], (6, 1)) + np.linspace(0, 0.3, 6)[:, None]
    positions = forward_kinematics(parents, P, local, root)[..., :3, 3]
    motion = MotionSkeleton(tuple(f"j{i}" for i in range(4)), parents, P, local, root, positions)
    W = bone_heat_weights(V, F, P, parents).weights  # (V, 4): joint j moves bone j → j + 1
    animated = deform(motion, V, W)
    mesh = tmp_path / "tube.obj"
    trimesh.Trimesh(V, F, process=False).export(mesh)
    result = SimpleNamespace(
        aligned=SimpleNamespace(source_from_file=np.eye(4)), motion=motion,
        vertices_in_file_order=lambda: (animated, np.arange(V.shape[0])),
    )  # fmt: skip
    rig = (P, parents, W[:, :3])  # peer bone i (joint i + 1's) is moved by our joint i
    out = bench.peer_stretch(result, rig, mesh)
    assert out["ours_stretch_p99"] > 1.05  # the bends stretch the tube: the comparison is not 1 = 1
    assert np.isclose(out["peer_stretch_p99"], out["ours_stretch_p99"], rtol=1e-9)
    assert np.isclose(out["peer_pose_change"], out["ours_pose_change"], rtol=1e-9)
