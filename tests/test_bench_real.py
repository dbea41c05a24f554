"""`t4d bench --suite real`: its layout, the skip where the shared data is absent, and a tiny run end to end
(a hand-made .anime file standing in for the real ones; the real files when ../shared is present)."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import trimesh

from conftest import SHARED_DATA
from transfer4d.bench.suites import REAL_YAWS, SuiteUnavailable, suite
from transfer4d.synth.anime import write_anime


def _fake_shared(root, names=("elephant-gallop", "wolf")):
    """A shared-data folder with small .anime files under the real files' names (a sphere that moves)."""
    anime = root / "real_motion" / "anime"
    anime.mkdir(parents=True)
    m = trimesh.creation.icosphere(3, radius=0.4)
    verts = np.stack([m.vertices * [1.0, 1.0 + 0.05 * t, 1.0] + [0.03 * t, 0, 0] for t in range(6)])
    for name in names:
        write_anime(anime / f"{name}.anime", verts, m.faces)
    return root


def test_real_suite_is_every_file_at_three_viewpoints_and_two_rates(tmp_path, monkeypatch):
    monkeypatch.setenv("T4D_SHARED_DATA", str(_fake_shared(tmp_path / "shared")))
    seqs = suite("real")
    assert len(seqs) == 2 * len(REAL_YAWS) * 2  # no moose_pair in this folder: no moose row
    assert {s.yaw for s in seqs} == set(REAL_YAWS) and {s.step for s in seqs} == {1, 2}
    by_name = {s.name: s for s in seqs}
    assert by_name["real-elephant-gallop-y0-s1"].frames == 48
    assert by_name["real-elephant-gallop-y90-s2"].frames == 24  # every second frame of 48
    wolf = by_name["real-wolf-y45-s2"]
    assert wolf.frames == 3 and wolf.scale == 0.25 and not wolf.skeleton_stage
    assert all(s.kind == "anime" and (s.width, s.height) == (640, 576) for s in seqs)
    rgb = suite("real-color")
    assert [s.name for s in rgb] == [f"{s.name}-rgb" for s in seqs] and all(s.color for s in rgb)


def test_real_suite_skips_with_a_message_where_the_data_is_absent(tmp_path, monkeypatch, capsys):
    from transfer4d.cli import main

    monkeypatch.setenv("T4D_SHARED_DATA", str(tmp_path / "nowhere"))
    with pytest.raises(SuiteUnavailable, match="real_motion"):
        suite("real")
    assert main(["bench", "--suite", "real", "-o", str(tmp_path / "bench")]) == 0
    assert "suite real skipped" in capsys.readouterr().out
    assert not (tmp_path / "bench").exists()


def _run_tiny(tmp_path, only):
    from transfer4d.cli import main

    bench = tmp_path / "bench"
    assert main(["bench", "--suite", "real-tiny", "--only", only, "--jobs", "1", "-o", str(bench)]) == 0
    with open(bench / "results.csv", newline="") as fh:
        rows = {r["name"]: r for r in csv.DictReader(fh)}
    return rows, (bench / "summary.md").read_text()


def test_real_tiny_suite_end_to_end(tmp_path, monkeypatch):
    monkeypatch.setenv("T4D_SHARED_DATA", str(_fake_shared(tmp_path / "shared", names=("cheburashka",))))
    rows, summary = _run_tiny(tmp_path, "cheburashka")
    row = rows["real-cheburashka-y45-s1"]
    assert row["status"] == "ok", row["error"]
    assert float(row["yaw"]) == 45.0 and int(row["step"]) == 1 and int(row["frames"]) == 4
    assert 0.0 < float(row["epe_last_m"]) < 0.1
    diagonal = 0.8 * np.sqrt(3)  # the GT sphere's bounding box in the source frame (radius 0.4 m)
    assert float(row["epe_last_rel"]) == pytest.approx(float(row["epe_last_m"]) / diagonal, rel=0.02)
    assert 0.5 < float(row["iou_vs_oracle"]) < 1.5 and row["poor_frames"] != ""
    assert row["joints"] == ""  # tracking only
    assert float(row["sgd_s_per_frame"]) > 0  # the reference optimiser ran on the same capture
    assert "## Real motion: medians over files × viewpoints, per frame step" in summary
    assert "| 1 | IoU ÷ ceiling |" in summary


@pytest.mark.skipif(
    not (SHARED_DATA / "real_motion" / "anime" / "wolf.anime").is_file(),
    reason=f"{SHARED_DATA / 'real_motion'} not present (shared data beside the checkout)",
)
def test_real_tiny_suite_on_the_real_wolf(tmp_path, monkeypatch):
    monkeypatch.delenv("T4D_SHARED_DATA", raising=False)
    rows, _ = _run_tiny(tmp_path, "wolf")
    row = rows["real-wolf-y45-s1"]
    assert row["status"] == "ok", row["error"]
    assert float(row["iou_mean"]) > 0.3 and np.isfinite(float(row["epe_last_rel"]))


def test_real_motion_table_does_not_count_an_iou_above_its_ceiling_as_a_win():
    from transfer4d.bench.report import summary_markdown

    def row(name, ratio, error):
        return {"name": name, "kind": "anime", "status": "ok", "step": 1, "iou_vs_oracle": ratio,
                "track_err_rel": error, "epe_last_rel": error, "poor_frames": 1, "per_frame": {}}  # fmt: skip

    honest = summary_markdown([row("a", 0.99, 0.008), row("b", 0.985, 0.009)], {}, [])
    assert "| 1 | IoU ÷ ceiling | 0.988 | 0.985 | 0.990 | 2 | ≥ 0.980 | yes |" in honest
    assert "| 1 | tracking error / diagonal | 0.0085 |" in honest and "whatever the IoU says: 0." in honest
    stretched = summary_markdown([row("a", 0.99, 0.008), row("b", 1.3, 0.05)], {}, [])
    assert "≥ 0.980 | no (distorted rows, below) |" in stretched
    assert "a failure whatever the IoU says: 1 (b)." in stretched
    assert "Frames flagged poor (IoU < 0.8) over all real-motion rows: 2." in stretched


def test_the_moose_pair_is_judged_on_its_tracked_frame_not_the_mean_with_its_source():
    from transfer4d.bench.report import summary_markdown
    from transfer4d.bench.runner import _tracked_iou

    # the real pair from 0015 (index 1) to 0009: the source frame's own IoU (0.988) lifted the mean to 0.951
    track = {"iou_per_frame": [0.913, 0.988], "source_frame": 1}
    assert _tracked_iou(track) == pytest.approx(0.913)
    assert _tracked_iou({"iou_per_frame": [0.9], "source_frame": 0}) is None
    anime = {"name": "a", "kind": "anime", "status": "ok", "step": 1, "iou_vs_oracle": 0.99, "track_err_rel": 0.008,
             "epe_last_rel": 0.008, "poor_frames": 0, "per_frame": {}}  # fmt: skip
    moose = {"name": "real-moose-0015-to-0009", "kind": "capture", "status": "ok", "iou_mean": 0.951,
             "iou_tracked_mean": 0.913, "per_frame": {}}  # fmt: skip
    summary = summary_markdown([anime, moose], {}, [])
    assert "| pair | real-moose-0015-to-0009: IoU of the tracked frame | 0.913 | | | 1 | ≥ 0.930 | no |" in summary


def test_real_transfer_suite_drives_the_real_targets_from_every_viewpoint(tmp_path, monkeypatch):
    shared = _fake_shared(tmp_path / "shared", names=("elephant-gallop", "chickenCrossing", "wolf"))
    monkeypatch.setenv("T4D_SHARED_DATA", str(shared))
    with pytest.raises(SuiteUnavailable, match="real_motion/targets"):
        suite("real-transfer")
    targets = shared / "real_motion" / "targets"
    targets.mkdir()
    for name in ("wolf", "cat", "elephant", "cheburashka"):
        (targets / f"{name}.obj").write_text("")
    seqs = {s.name: s for s in suite("real-transfer")}
    assert sorted(seqs) == sorted(f"xfer-{f}-y{y:.0f}-s1-rgb" for f in ("elephant-gallop", "chickenCrossing")
                                  for y in REAL_YAWS)  # fmt: skip
    gallop, chicken = seqs["xfer-elephant-gallop-y0-s1-rgb"], seqs["xfer-chickenCrossing-y90-s1-rgb"]
    assert all(s.skeleton_stage and s.color and s.step == 1 for s in seqs.values())
    assert [(p.split("/")[-1], m) for p, m in gallop.transfer_targets] == [
        ("wolf.obj", False), ("cat.obj", False), ("elephant.obj", False)]  # fmt: skip
    assert [(p.split("/")[-1], m) for p, m in chicken.transfer_targets] == [
        ("cheburashka.obj", False), ("wolf.obj", True)]  # fmt: skip
    tiny = suite("real-transfer-tiny")
    assert [s.name for s in tiny] == ["xfer-elephant-gallop-y45-s1-rgb"] and tiny[0].frames == 4
    assert [p.split("/")[-1] for p, _ in tiny[0].transfer_targets] == ["cat.obj"]


def test_real_transfer_table_counts_the_targets_and_leaves_the_mismatch_out():
    from transfer4d.bench.report import summary_markdown

    def row(name, joints, skeletal, self_lpe, **pairs):
        out = {"name": name, "kind": "anime", "status": "ok", "joints": joints, "skeletal_vs_ssdr": skeletal,
               "self_pje": 80.0, "self_lpe_rel": self_lpe, "self_lpe_rel_seen": self_lpe / 3,
               "self_seen_area_pct": 25.0, "per_frame": {}}  # fmt: skip
        for target, (pje, stretch, mismatch) in pairs.items():
            out.update({f"xfer_{target}_pje": pje, f"xfer_{target}_stretch_p99": stretch,
                        f"xfer_{target}_mismatch": mismatch})  # fmt: skip
        return out

    rows = [row("g", 24, 1.5, 0.03, wolf=(96.0, 1.4, False), cat=(90.0, 2.0, False)),
            row("c", 53, 3.5, 0.01, cheburashka=(97.0, 1.3, False), wolf=(10.0, 9.0, True))]  # fmt: skip
    text = summary_markdown(rows, {}, [])
    assert "## Real shapes: the estimated skeleton transferred onto real targets" in text
    assert "| g | 24 | 1.5 | wolf 96.0 / 1.40; cat 90.0 / 2.00 | 80.0 / 0.0300 / 0.0100 (25%) |" in text
    assert "cheburashka 97.0 / 1.30; wolf × 10.0 / 9.00" in text
    assert "| PJE % (≥ 95) | 96.0 | 2 of 3 |" in text  # the mismatch (10%) is left out
    assert "| worst-frame stretch p99 (≤ 1.5×) | 1.40 | 2 of 3 |" in text
    assert "| self lpe_rel (≤ 0.02) | 0.0200 | 1 of 2 |" in text
    assert "| self lpe_rel on the surface the camera saw (≤ 0.02) | 0.0067 | 2 of 2 |" in text
    assert "| joints (≤ 40) | 38 | 1 of 2 |" in text and "(≤ 2) | 2.5 | 1 of 2 |" in text
    assert "Real shapes" not in summary_markdown([row("n", 24, 1.5, 0.03)], {}, [])


@pytest.mark.skipif(
    not (SHARED_DATA / "real_motion" / "targets" / "cat.obj").is_file(),
    reason=f"{SHARED_DATA / 'real_motion'} not present (shared data beside the checkout)",
)
def test_real_transfer_tiny_suite_on_the_real_gallop_and_cat(tmp_path, monkeypatch):
    from transfer4d.cli import main

    monkeypatch.delenv("T4D_SHARED_DATA", raising=False)
    bench = tmp_path / "bench"
    assert main(["bench", "--suite", "real-transfer-tiny", "--jobs", "1", "-o", str(bench)]) == 0
    with open(bench / "results.csv", newline="") as fh:
        row = next(csv.DictReader(fh))
    assert row["status"] == "ok", row["error"]
    assert 0 < float(row["xfer_cat_pje"]) <= 100 and float(row["xfer_cat_stretch_p99"]) >= 1.0
    assert row["xfer_cat_mismatch"] == "False" and float(row["self_lpe_rel"]) > 0 and int(row["joints"]) >= 2
    assert (bench / "seq" / row["name"] / "run" / "transfer_cat_metrics.json").is_file()
    assert "| xfer-elephant-gallop-y45-s1-rgb |" in (bench / "summary.md").read_text()
