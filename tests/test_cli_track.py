"""``t4d track`` on a short synthetic capture folder: artefacts, keys, dtypes, metrics, errors."""

import json

import numpy as np
import pytest

from conftest import write_capture_with_truth
from test_track import every_nth_frame
from transfer4d.artefacts import load_npz, recorded_capture_path
from transfer4d.cli import main


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory):
    from transfer4d.synth.capture import make_synthetic_capture

    capture, gt = make_synthetic_capture(
        family="quadruped", motion="walk", frames=7, vertices=5000, image_size=(144, 160), noise="none"
    )
    capture, gt = every_nth_frame(capture, gt, 2)
    return write_capture_with_truth(tmp_path_factory.mktemp("cap"), capture, gt)


def test_cli_track_writes_artefacts(capture_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["track", str(capture_dir), "-o", str(out), "--iterations", "4"]) == 0
    printed = capsys.readouterr().out
    assert "tracked 4 frames" in printed and "IoU" in printed and "track error" in printed
    data = load_npz(
        out / "track.npz",
        required=(
            "vertices",
            "faces",
            "normals",
            "source_frame",
            "vertex_pixel",
            "node_positions",
            "node_edges",
            "node_rotations",
            "node_translations",
            "trajectory",
            "vertex_nodes",
            "vertex_weights",
        ),
    )
    V = data["vertices"].shape[0]
    N = data["node_positions"].shape[0]
    assert data["trajectory"].shape == (4, V, 3) and data["trajectory"].dtype == np.float32
    assert data["vertex_pixel"].dtype == np.int32 and data["vertex_pixel"].shape == (V, 2)
    assert data["node_rotations"].shape == (4, N, 3, 3) and data["node_translations"].shape == (4, N, 3)
    assert data["faces"].dtype == np.int64
    assert data["vertex_nodes"].shape == (V, 4)
    np.testing.assert_allclose(data["vertex_weights"].sum(axis=1), 1.0, atol=1e-6)
    metrics = json.loads((out / "track_metrics.json").read_text())
    assert metrics["frames"] == 4 and metrics["solver"] == "gn" and 0.8 < metrics["iou_mean"] <= 1.0
    assert int(data["source_frame"]) == metrics["source_frame"] and metrics["source_frame_auto"]
    assert metrics["track_err_rel"] < 0.02 and metrics["dic_units"] == "1/m^2"
    assert recorded_capture_path(out) == capture_dir.resolve()


def test_cli_track_options(capture_dir, tmp_path):
    out = tmp_path / "sgd"
    args = [
        "track",
        str(capture_dir),
        "-o",
        str(out),
        "--solver",
        "sgd",
        "--iterations",
        "5",
        "--points",
        "500",
        "--frames",
        "2",
        "--source-frame",
        "1",
        "--no-metrics",
        "--sigma",
        "0.08",
    ]
    assert main(args) == 0
    metrics = json.loads((out / "track_metrics.json").read_text())
    assert metrics["solver"] == "sgd" and metrics["frames"] == 2 and metrics["source_frame"] == 1
    assert "iou_mean" not in metrics


def test_cli_track_user_errors(capture_dir, tmp_path, capsys):
    assert main(["track", str(capture_dir), "-o", str(tmp_path / "x"), "--source-frame", "9"]) == 2
    assert "out of range" in capsys.readouterr().err
    assert main(["track", str(capture_dir), "-o", str(tmp_path / "y"), "--near", "3", "--far", "1"]) == 2
    assert "--near" in capsys.readouterr().err


def test_cli_track_large_motion(capture_dir, tmp_path):
    out = tmp_path / "lm"
    assert (
        main(["track", str(capture_dir), "-o", str(out), "--frames", "2", "--large-motion", "--no-retry"])
        == 0
    )
    metrics = json.loads((out / "track_metrics.json").read_text())
    assert metrics["frames"] == 2 and metrics["retried_frames"] == [] and metrics["iou_mean"] > 0.8


def test_load_track_round_trip(capture_dir, tmp_path):
    from transfer4d.errors import ArtefactError
    from transfer4d.track.track import load_track

    out = tmp_path / "rt"
    assert main(["track", str(capture_dir), "-o", str(out), "--iterations", "2", "--no-metrics"]) == 0
    tr = load_track(out / "track.npz")
    data = load_npz(out / "track.npz")
    np.testing.assert_allclose(tr.trajectory, data["trajectory"])
    assert tr.vertex_pixel.dtype == np.int64 and tr.trajectory.dtype == np.float64
    with pytest.raises(ArtefactError):
        load_track(tmp_path / "missing.npz")


def test_every_track_setting_has_a_flag_whose_default_is_the_fields():
    """Each flat TrackSettings field can be set from the command line and from a config file, under the field's
    name less its unit suffix, and each flag's default is the field's default."""
    import dataclasses

    from transfer4d.commands.track import EXPERT_OPTIONS
    from transfer4d.pipeline import STAGES, resolve_settings, stage_options
    from transfer4d.track.settings import TrackSettings

    defaults = TrackSettings()
    for _flags, name, _kind, default, _help in EXPERT_OPTIONS:
        assert getattr(defaults, name) == default, name
    keys = set(stage_options(STAGES["track"]))
    # reached through --iterations/--points and the solver recipes; fusion_settings and feature_settings through the
    # Python API
    nested = {"gn", "sgd", "flow_settings", "fusion_settings", "feature_settings"}
    for field in dataclasses.fields(TrackSettings):
        key = field.name
        for unit in ("_m", "_px"):
            key = key.removesuffix(unit)
        assert field.name in nested or key in keys or field.name in keys, field.name
    resolved = resolve_settings(STAGES["track"], {"poor_iou": 0.7, "predict_motion": False, "region_margin": 20})
    assert resolved["poor_iou"] == 0.7 and resolved["predict_motion"] is False and resolved["region_margin"] == 20


@pytest.mark.parametrize("args", [["--poor-iou", "1.5"], ["--poor-iou", "nan"], ["--range-margin", "0"],
                                  ["--region-margin", "-1"], ["--distant-iou", "inf"],
                                  ["--distant-agreement", "1.5"]])  # fmt: skip
def test_track_setting_flags_reject_out_of_range_values(capture_dir, tmp_path, capsys, args):
    assert main(["track", str(capture_dir), "-o", str(tmp_path / "x"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("t4d: error:") and "\n" not in err, err
