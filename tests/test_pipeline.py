"""t4d run: settings resolution, skip/resume by settings hash, config round trip (one tiny end-to-end run)."""

import json

import click
import numpy as np
import pytest

from conftest import write_capture_with_truth
from transfer4d.cli import main
from transfer4d.errors import InputError
from transfer4d.pipeline import STAGES, RunConfig, resolve_settings, run_pipeline, settings_to_args
from transfer4d.synth.capture import make_synthetic_capture


@pytest.fixture(scope="module")
def tiny_capture(tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    capture, gt = make_synthetic_capture(frames=4, vertices=5000, image_size=(144, 160), noise="none")
    write_capture_with_truth(root / "cap", capture, gt)
    return root


def test_resolve_and_args_round_trip():
    spec = STAGES["track"]
    resolved = resolve_settings(spec, {"sigma": "0.07", "remove_planes": False, "pick": [12, 30]})
    assert resolved["sigma"] == 0.07 and resolved["remove_planes"] is False and resolved["solver"] == "gn"
    assert resolved["pick"] == (12, 30)
    args = settings_to_args(spec, resolved)
    assert "--keep-planes" in args and args[args.index("--sigma") + 1] == "0.07"
    assert args[args.index("--pick") + 1] == "12,30"
    assert resolve_settings(spec, {})["remove_planes"] is True and "--remove-planes" in settings_to_args(
        spec, resolve_settings(spec, {})
    )
    # switches are positive pairs whose config key is the settings field (`retry_poor = false`, not no_retry)
    assert resolve_settings(spec, {})["retry_poor"] is True and resolve_settings(spec, {})["metrics"] is True
    assert "--no-retry" in settings_to_args(spec, resolve_settings(spec, {"retry_poor": False}))
    assert resolve_settings(STAGES["skeleton"], {})["baseline"] is True
    assert resolve_settings(STAGES["transfer"], {})["fill_holes"] is True
    with pytest.raises(InputError, match="unknown setting"):
        resolve_settings(spec, {"sigmaa": 1})
    with pytest.raises(InputError, match="sigma"):
        resolve_settings(spec, {"sigma": "abc"})


def test_run_skip_and_resume(tiny_capture, capsys):
    out = tiny_capture / "out"
    config = RunConfig(
        capture=tiny_capture / "cap", target="gt", out=out, stages={"skeleton": {"baseline": False}}
    )
    first = run_pipeline(config)
    assert [o.status for o in first] == ["ran", "ran", "ran"]
    # a self-transfer of a tracked capture is also scored on the surface the camera saw
    transfer = json.loads((out / "transfer_metrics.json").read_text())
    assert 0 < transfer["seen_area_pct"] < 100 and transfer["seen_points"] > 100
    assert 0 < transfer["lpe_rel_seen"] < 0.05
    for name in ("track.npz", "skeleton.npz", "skeleton.bvh", "result.glb", "config.toml", "run.json"):
        assert (out / name).is_file(), name
    run = json.loads((out / "run.json").read_text())
    assert set(run["stages"]) == {"track", "skeleton", "transfer"} and run["peak_rss_mb"] > 0
    assert "numpy" in run["versions"]
    assert [o.status for o in run_pipeline(config)] == ["skipped"] * 3
    # a changed skeleton setting reruns skeleton and everything after it, not track
    config.stages["skeleton"]["eps_split"] = 0.3
    assert [o.status for o in run_pipeline(config)] == ["skipped", "ran", "ran"]
    assert [o.status for o in run_pipeline(config, from_stage="transfer")] == ["skipped", "skipped", "ran"]
    # the saved config reproduces the run: everything is skipped
    capsys.readouterr()
    assert main(["run", "--config", str(out / "config.toml"), "-o", str(out), "--no-viewer"]) == 0
    assert capsys.readouterr().out.count("unchanged, skipped") == 3


def test_run_errors(tiny_capture, tmp_path, capsys):
    assert main(["run", str(tiny_capture / "nope"), "--target", "gt", "-o", str(tmp_path / "o")]) == 2
    assert "no such capture" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[track]\nsigmaa = 1\n")
    assert (
        main(
            [
                "run",
                str(tiny_capture / "cap"),
                "--target",
                "gt",
                "-o",
                str(tmp_path / "o"),
                "--config",
                str(bad),
            ]
        )
        == 2
    )
    assert "unknown setting" in capsys.readouterr().err
    bad.write_text("[nonsense\n")
    assert main(["run", "--config", str(bad), "-o", str(tmp_path / "o")]) == 2
    assert "invalid TOML" in capsys.readouterr().err


def test_interrupted_rerun_is_never_taken_for_unchanged(tiny_capture, monkeypatch):
    """A rerun with other settings, interrupted after skeleton.npz is replaced but before its metrics are
    written, must not let the original command skip skeleton and transfer (their files would mix two runs)."""
    import transfer4d.commands.skeleton as skeleton_command

    out = tiny_capture / "out_interrupted"
    config = RunConfig(
        capture=tiny_capture / "cap", target="gt", out=out, stages={"skeleton": {"baseline": False}}
    )
    assert [o.status for o in run_pipeline(config)] == ["ran", "ran", "ran"]

    def interrupted(path, obj):
        raise KeyboardInterrupt

    other = RunConfig(
        capture=config.capture, target="gt", out=out,
        stages={"skeleton": {"baseline": False, "eps_split": 0.35}},
    )
    with monkeypatch.context() as patch:
        patch.setattr(skeleton_command, "write_json", interrupted)
        with pytest.raises(click.exceptions.Abort):  # click's form of the Ctrl-C
            run_pipeline(other)
    (out / ".result.glb.a1b2c3d4.tmp").write_bytes(b"left by kill -9")
    assert [o.status for o in run_pipeline(config)] == ["skipped", "ran", "ran"]
    assert not list(out.glob(".*.tmp"))


@pytest.mark.parametrize(
    "toml, message",
    [
        ("track = 5\n", "[track] must be a table of settings, got track = 5"),
        ("capture = 3\n", "capture must be a path (a string), got 3"),
        ("[transfer]\nkeep_largest = \"no\"\n", "[transfer] keep_largest: must be true or false, got 'no'"),
        ("[track]\nframes = 1.7\n", "[track] frames: must be a whole number, got 1.7"),
        ("[track]\nframes = 1e400\n", "[track] frames: must be a finite number, got inf"),
        ("[track]\nsigma = nan\n", "[track] sigma: must be a finite number, got nan"),
        ("[track]\nsigma = true\n", "[track] sigma: must be a number, got True"),
    ],
)
def test_config_values_have_the_settings_types(tiny_capture, tmp_path, capsys, toml, message):
    """A config file's value of the wrong type is one error naming the section and key, before any stage runs."""
    config = tmp_path / "c.toml"
    config.write_text(toml)
    out = tmp_path / "o"
    argv = ["run", str(tiny_capture / "cap"), "--target", "gt", "-o", str(out), "--config", str(config)]
    assert main(argv + ["--no-viewer"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("t4d: error: ") and message in err and err.count("\n") == 1, err
    assert not (out / "track.npz").exists()


def test_the_recording_frame_rate_reaches_every_output(tiny_capture, tmp_path):
    """`t4d run --fps 15`: the rate is kept in track.npz and times skeleton.bvh, the GLB animation and the BVH of
    the result (all were 30 fps whatever the recording before 0.3.0)."""
    import pygltflib

    from transfer4d.artefacts import load_npz
    from transfer4d.io.bvh import read_bvh

    out = tmp_path / "run15"
    assert main(["run", str(tiny_capture / "cap"), "--target", "gt", "-o", str(out), "--fps", "15",
                 "--no-viewer"]) == 0  # fmt: skip
    assert float(load_npz(out / "track.npz")["fps"]) == 15.0
    assert read_bvh(out / "skeleton.bvh", return_fps=True)[1] == pytest.approx(15.0)
    assert read_bvh(out / "result.bvh", return_fps=True)[1] == pytest.approx(15.0)
    assert json.loads((out / "transfer_metrics.json").read_text())["fps"] == 15.0
    gltf = pygltflib.GLTF2().load(str(out / "result.glb"))
    times = gltf.accessors[gltf.animations[0].samplers[0].input]
    frames = load_npz(out / "track.npz")["trajectory"].shape[0]
    assert times.max[0] == pytest.approx((frames - 1) / 15.0, rel=1e-5)


def test_run_keep_planes_and_pick_reach_the_track_stage(tiny_capture, tmp_path):
    """`t4d run --keep-planes --pick R,C` are the track stage's remove_planes = false and pick = [R, C]."""
    out = tmp_path / "kp"
    capture = tiny_capture / "cap"
    from transfer4d.io.ground_truth import load_ground_truth

    rows, cols = np.nonzero(load_ground_truth(capture / "gt.npz").pixel_face[0] >= 0)
    pick = f"{int(np.median(rows))},{int(np.median(cols))}"
    assert main(["run", str(capture), "--target", "gt", "-o", str(out), "--keep-planes", "--pick", pick,
                 "--no-viewer"]) == 0  # fmt: skip
    config = (out / "config.toml").read_text()
    assert "remove_planes = false" in config and f"pick = [{pick.replace(',', ', ')}]" in config
    seg = json.loads((out / "track_metrics.json").read_text())["segmentation"]
    assert seg["rule"] == "pick" and seg["planes"] == []


def test_run_shortcut_flags_override_the_config_only_when_given():
    from transfer4d.commands.run import SHORTCUTS, with_shortcuts
    from transfer4d.pipeline import STAGES, stage_options

    config = {"track": {"remove_planes": False, "sigma": 0.07}, "skeleton": {}, "transfer": {"keep_largest": True}}
    unset = dict.fromkeys(SHORTCUTS)
    assert with_shortcuts(config, unset) == config
    flipped = with_shortcuts(config, {**unset, "remove_planes": True, "keep_largest": False})
    assert flipped["track"] == {"remove_planes": True, "sigma": 0.07} and flipped["transfer"] == {"keep_largest": False}
    assert config["track"]["remove_planes"] is False  # the input is not changed
    # every shortcut is a setting of its stage, under the same name
    for key, stage in SHORTCUTS.items():
        assert key in stage_options(STAGES[stage]), (key, stage)
