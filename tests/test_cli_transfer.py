"""`t4d transfer`: from-GT self-transfer, a cross-creature mesh with gt.npz beside it, and user errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from transfer4d.cli import main


@pytest.fixture(scope="module")
def capture_dir(tmp_path_factory):
    """A capture folder with only gt.npz (all that --from-gt needs) and a cow target folder beside it."""
    import trimesh

    from transfer4d.io.ground_truth import save_ground_truth
    from transfer4d.synth.capture import make_synthetic_capture
    from transfer4d.synth.target import target_ground_truth

    root = tmp_path_factory.mktemp("cli")
    _, gt = make_synthetic_capture(
        family="quadruped", motion="nod", frames=6, vertices=2500, image_size=(72, 80)
    )
    (root / "cap").mkdir()
    save_ground_truth(root / "cap" / "gt.npz", gt)
    cow, cow_gt = target_ground_truth(gt, preset="cow", vertices=2500)
    (root / "cow").mkdir()
    trimesh.Trimesh(cow.rest_vertices, cow.faces, process=False).export(root / "cow" / "mesh.obj")
    save_ground_truth(root / "cow" / "gt.npz", cow_gt)
    return root


def test_self_transfer_cli(capture_dir, capsys):
    out = capture_dir / "out"
    rc = main(
        [
            "transfer",
            str(out),
            "--from-gt",
            str(capture_dir / "cap"),
            "--target",
            "gt",
            "-o",
            str(capture_dir / "self.glb"),
            "--mesh-sequence",
            str(capture_dir / "seq"),
        ]
    )
    assert rc == 0
    line = capsys.readouterr().out
    assert "100.0% joints embedded" in line and "(self)" in line
    m = json.loads((out / "transfer_metrics.json").read_text())
    assert m["protocol"] == "self" and m["lpe_rel"] < 0.01 and m["joints_embedded_pct"] == 100.0
    assert set(m["seconds"]) == {"prepare", "embed", "weights", "retarget", "export"}
    assert m["peak_rss_mb"] > 0 and m["frames"] == 6
    assert (capture_dir / "self.glb").stat().st_size > 1000 and (capture_dir / "self.bvh").is_file()
    assert len(list((capture_dir / "seq").glob("frame_*.obj"))) == 6
    assert (out / "capture.json").is_file()
    # second run: OUT remembers the capture, so --target gt needs no --from-gt only with a skeleton.npz;
    # without one the error says what to do
    rc = main(["transfer", str(out), "--target", "gt", "-o", str(capture_dir / "again.glb")])
    assert rc == 2
    assert "skeleton.npz" in capsys.readouterr().err


def test_cross_creature_cli_reads_gt_beside_mesh(capture_dir, capsys):
    out = capture_dir / "out_cow"
    rc = main(
        [
            "transfer",
            str(out),
            "--from-gt",
            str(capture_dir / "cap"),
            "--target",
            str(capture_dir / "cow" / "mesh.obj"),
            "-o",
            str(capture_dir / "cow.glb"),
            "--no-bvh",
        ]
    )
    assert rc == 0
    assert "(cross)" in capsys.readouterr().out
    m = json.loads((out / "transfer_metrics.json").read_text())
    assert m["protocol"] == "cross" and m["lpe_rel"] < 0.04
    assert not (capture_dir / "cow.bvh").exists()
    from transfer4d.io.gltf import read_glb_summary

    s = read_glb_summary(capture_dir / "cow.glb")
    assert s["joint_count"] == 28 and s["frame_count"] == 6
    assert np.allclose(s["weights"].sum(1), 1.0, atol=1e-6)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--target", "missing.obj"], "missing.obj: mesh file not found"),
        (["--target", "gt", "--rotate", "spin"], "--rotate"),
        (["--target", "gt", "--up", "sideways"], "--up"),
        (["--target", "gt", "--scale", "-1"], "--scale"),
    ],
)
def test_user_errors_are_one_line(capture_dir, capsys, args, message):
    rc = main(
        [
            "transfer",
            str(capture_dir / "out_err"),
            "--from-gt",
            str(capture_dir / "cap"),
            "-o",
            str(capture_dir / "x.glb"),
            *args,
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1


def test_bad_output_suffix_and_broken_mesh(capture_dir, capsys):
    rc = main(
        [
            "transfer",
            str(capture_dir / "o"),
            "--from-gt",
            str(capture_dir / "cap"),
            "--target",
            "gt",
            "-o",
            str(capture_dir / "x.fbx"),
        ]
    )
    assert rc == 2 and ".glb" in capsys.readouterr().err
    bad = capture_dir / "sheet.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")
    rc = main(
        [
            "transfer",
            str(capture_dir / "o"),
            "--from-gt",
            str(capture_dir / "cap"),
            "--target",
            str(bad),
            "-o",
            str(capture_dir / "x.glb"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "sheet.obj" in err and "no inside" in err


def test_rest_frame_option(capture_dir, capsys):
    """--rest-frame N re-bases the motion at N: the self target is the capture's mesh at N, reproduced there;
    --source-frame N is its old spelling; a frame outside the motion is a one-line error."""
    base = ["transfer", str(capture_dir / "out_rest"), "--from-gt", str(capture_dir / "cap"), "--target", "gt",
            "-o", str(capture_dir / "rest.glb"), "--no-bvh"]  # fmt: skip
    for extra, frame in ((["--rest-frame", "3"], 3), (["--source-frame", "2"], 2), ([], None)):
        assert main([*base, *extra]) == 0
        m = json.loads((capture_dir / "out_rest" / "transfer_metrics.json").read_text())
        assert m["source_frame"] == 0 and m["lpe_rel"] < 0.01 and m["target"] == "gt (rest frame)"
        assert m["rest_frame"] == (0 if frame is None else frame)  # auto with --from-gt: the truth's rest pose
    capsys.readouterr()
    for extra, message in ((["--rest-frame", "6"], "--rest-frame 6 outside 0..5"),
                           (["--rest-frame", "first"], "auto, source or a frame number"),
                           (["--rest-frame", "1", "--source-frame", "2"], "old name of --rest-frame")):  # fmt: skip
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1


def test_the_seen_surface_score_is_skipped_when_the_track_does_not_fit_the_capture(tmp_path, caplog):
    from types import SimpleNamespace

    from transfer4d.commands.transfer import _seen_surface

    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    truth = np.stack([quad, quad + [0, 0, 0.1]])
    gt = SimpleNamespace(vertices=truth, faces=faces, pixel_face=np.zeros((2, 4, 4), dtype=np.int32),
                         pixel_bary=np.full((2, 4, 4, 3), 1 / 3, dtype=np.float32))  # fmt: skip
    pixels = np.array([[r, c] for r in range(4) for c in range(4)])
    np.savez(tmp_path / "track.npz", vertex_pixel=pixels)
    seen = _seen_surface(tmp_path, truth, np.arange(4), gt, 0, diagonal=1.0)
    assert seen["seen_points"] == 16 and seen["lpe_rel_seen"] < 1e-12
    np.savez(tmp_path / "track.npz", vertex_pixel=pixels * 2)  # a track of another, larger capture
    assert _seen_surface(tmp_path, truth, np.arange(4), gt, 0, diagonal=1.0) == {}
    assert "outside the capture" in caplog.text
