"""``t4d skeleton OUT --from-gt CAPTURE`` on a short synthetic capture, and its error paths."""

from __future__ import annotations

import json

import numpy as np

from transfer4d.artefacts import recorded_capture_path
from transfer4d.cli import main
from transfer4d.io.bvh import read_bvh
from transfer4d.skeleton.skeleton import load_motion_skeleton, load_track


def test_skeleton_from_gt_on_a_short_capture(tmp_path, capsys):
    cap = tmp_path / "cap"
    assert (
        main(
            [
                "synth",
                "-o",
                str(cap),
                "--frames",
                "5",
                "--vertices",
                "4000",
                "--noise",
                "none",
                "--width",
                "160",
                "--height",
                "144",
            ]
        )
        == 0
    )
    out = tmp_path / "out"
    assert main(["skeleton", str(out), "--from-gt", str(cap), "--iterations", "3"]) == 0
    stdout = capsys.readouterr().out
    assert "skeleton:" in stdout and "re_rel" in stdout
    for name in ("track.npz", "skeleton.npz", "skeleton.bvh", "skeleton_metrics.json", "capture.json"):
        assert (out / name).is_file(), name
    assert recorded_capture_path(out) == cap.resolve()
    track = load_track(out / "track.npz")
    ms = load_motion_skeleton(out / "skeleton.npz")
    assert ms.local_rotations.shape[0] == 5 == track.trajectory.shape[0]
    assert np.allclose(ms.local_rotations[0], np.eye(3))
    bvh = read_bvh(out / "skeleton.bvh")
    assert bvh.joint_names == ms.joint_names
    assert np.allclose(bvh.joint_positions, ms.joint_positions, atol=1e-5)
    metrics = json.loads((out / "skeleton_metrics.json").read_text())
    for key in (
        "re_rel",
        "re_m",
        "re_rel_ssdr_only",
        "p2p_rel",
        "joint_err_rel",
        "joints",
        "bones",
        "seconds",
        "peak_rss_mb",
        "limbs_visible",
        "limbs_missing",
        "joints_unsupported_folded",
    ):
        assert key in metrics, key
    assert metrics["diagonal_from"] == "ground_truth"
    assert metrics["re_rel"] < 0.01
    assert 50.0 <= metrics["joints_inside_gt_pct"] <= 100.0  # a GT track's joints lie mostly inside the creature
    # A second run reads OUT/track.npz and finds the GT through capture.json.
    assert main(["skeleton", str(out), "--iterations", "2", "--no-baseline"]) == 0
    again = json.loads((out / "skeleton_metrics.json").read_text())
    assert "p2p_rel" in again and "re_rel_ssdr_only" not in again


def test_missing_track_is_one_line_exit_2(tmp_path, capsys):
    assert main(["skeleton", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "track.npz" in err[0]


def test_bad_options_exit_2(tmp_path, capsys):
    assert main(["skeleton", str(tmp_path), "--iterations", "0"]) == 2
    assert main(["skeleton", str(tmp_path), "--eps-split", "1.5"]) == 2
    assert main(["skeleton", str(tmp_path), "--min-bone-weight", "2"]) == 2
    assert main(["skeleton", str(tmp_path / "o"), "--from-gt", str(tmp_path)]) == 2
