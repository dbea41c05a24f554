"""`t4d bench`: suites, report pieces, and the tiny suite end to end (with a sequence that must fail)."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET

import pytest

from transfer4d.bench import published, report, svg
from transfer4d.bench.suites import FAMILY_PRESETS, MOTIONS, SUITES, SequenceSpec, anime_sequences, suite
from transfer4d.errors import InputError


def test_suites_cover_the_protocol_with_fixed_seeds():
    quick = suite("quick")
    synth = [s for s in quick if not s.bear_scale]
    assert {s.family for s in synth} == set(FAMILY_PRESETS)
    assert {s.motion for s in synth} == set(MOTIONS)
    assert sum(s.bear_scale for s in quick) == 1
    full = suite("full")
    assert len(full) == len(FAMILY_PRESETS) * len(MOTIONS) * 2 + 1
    bear = [s for s in full if s.bear_scale]
    assert len(bear) == 1 and bear[0].frames == 120 and (bear[0].width, bear[0].height) == (640, 576)
    for s in full:
        assert s.target_preset != s.preset and s.noise == "kinect"
        assert 60 <= s.frames <= 120
    # fixed seeds: the same list twice, and seeds differ between sequences
    assert [s.fixed_seed for s in suite("full")] == [s.fixed_seed for s in full]
    assert len({s.fixed_seed for s in full}) > len(full) // 2
    with pytest.raises(InputError):
        suite("huge")


def test_anime_sequences(tmp_path):
    with pytest.raises(InputError):
        anime_sequences(tmp_path)
    (tmp_path / "b.anime").write_bytes(b"")
    (tmp_path / "a.anime").write_bytes(b"")
    seqs = anime_sequences(tmp_path, frames=12)
    assert [s.name for s in seqs] == ["anime-a", "anime-b"]
    assert all(s.kind == "anime" and s.frames == 12 for s in seqs)


def test_published_means_and_summary(tmp_path):
    (tmp_path / "NICP.csv").write_text("Sample,silh,depth,point_to_plane\na,0.8,0.004,\nb,1.0,0.006,\n")
    pub = published.published_means(tmp_path)
    silh = next(p for p in pub if p["column"] == "silh")
    assert silh["n"] == 2 and silh["mean"] == pytest.approx(0.9)
    rows = [
        {"name": "s1", "status": "ok", "iou_mean": 0.9, "sgd_time_ratio": 4.0, "per_frame": {}},
        {"name": "s2", "status": "ok", "iou_mean": 0.7, "sgd_time_ratio": 2.0, "per_frame": {}},
        {"name": "s3", "status": "failed", "error": "synth: boom", "iou_mean": 0.1, "per_frame": {}},
    ]
    agg = report.aggregate(rows, "iou_mean")
    assert agg == {"mean": pytest.approx(0.8), "median": pytest.approx(0.8), "n": 2}  # failed row left out
    text = report.summary_markdown(rows, {"suite": "x"}, pub)
    assert (
        "| tracking IoU (mean over frames) | 0.800 | 0.800 | 2 | 0.900 (paper IoU); CSV mean 0.900 of 2 |"
        in text
    )
    assert "synth: boom" in text


def test_svg_plots_are_well_formed():
    svgs = [
        svg.svg_strip("m", [("a", 1.0), ("b", 3.0)], reference=2.0),
        svg.svg_strip("empty", []),
        svg.svg_stacked_bars("t", [("a", [1.0, 2.0]), ("b", [0.5, 0.0])], ["x", "y"]),
        svg.svg_lines("e", [("a", [1.0, 2.0, 3.0], False), ("a (sgd)", [2.0, 4.0], True)], ylabel="mm"),
    ]
    for text in svgs:
        root = ET.fromstring(text)
        assert root.tag.endswith("svg")
    assert svgs[0].count("<circle") == 2


def test_tiny_suite_end_to_end_with_a_failing_sequence(tmp_path, monkeypatch):
    from transfer4d.cli import main

    original = SUITES["tiny"]
    bad = SequenceSpec("tiny-broken", family="no-such-family", frames=2, width=32, height=32)
    monkeypatch.setitem(SUITES, "tiny", lambda: original() + [bad])
    bench = tmp_path / "bench"
    assert main(["bench", "--suite", "tiny", "--jobs", "1", "-o", str(bench)]) == 0
    for name in ("results.csv", "summary.md", "report.html", "bench.json"):
        assert (bench / name).is_file(), name
    with open(bench / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    header = rows[0].keys()
    expected = (
        "iou_mean", "dic_mean", "track_err_rel", "re_rel", "re_rel_ssdr_only", "p2p_rel", "joints",
        "self_pje", "self_lpe_rel", "cross_pje", "cross_re_rel", "cross_lpe_rel", "gtskel_cross_pje",
        "sgd_time_ratio", "sgd_err_ratio", "track_s", "skeleton_s", "embed_s", "peak_rss_mb",
        "cross_stretch_p99", "cross_stretch_max", "self_stretch_p99",
    )  # fmt: skip
    for column in expected:
        assert column in header, column
    by_name = {r["name"]: r for r in rows}
    good, broken = by_name["tiny-quadruped-bear-walk"], by_name["tiny-broken"]
    assert good["status"] == "ok", good["error"]
    assert 0.5 < float(good["iou_mean"]) <= 1.0
    assert 0.5 < float(good["iou_oracle_mean"]) <= 1.0  # the IoU ceiling (perfect tracker of the same mesh)
    assert float(good["iou_vs_oracle"]) == pytest.approx(float(good["iou_mean"]) / float(good["iou_oracle_mean"]))
    assert float(good["joints"]) >= 2 and 0.0 <= float(good["cross_pje"]) <= 100.0
    assert 1.0 <= float(good["cross_stretch_p99"]) <= float(good["cross_stretch_max"])
    assert float(good["track_s"]) > 0 and float(good["peak_rss_mb"]) > 50
    assert broken["status"] == "failed" and "synth" in broken["error"]
    summary = (bench / "summary.md").read_text()
    assert "tiny-broken" in summary and "published" in summary and "3,630" in summary
    html_text = (bench / "report.html").read_text()
    assert html_text.count("<svg") >= 4
    stored = json.loads((bench / "bench.json").read_text())
    assert len(stored["rows"][0]["per_frame"]["track_err_m"]) == 3
    # the report can be rebuilt from the per-sequence rows without running anything
    (bench / "summary.md").unlink()
    assert main(["bench", "--suite", "tiny", "--report-only", "-o", str(bench)]) == 0
    assert "tiny-broken" in (bench / "summary.md").read_text()


def _is_timing(column: str) -> bool:
    return column.endswith(("_s", "_mb", "s_per_frame", "_same_frames")) or column in ("sgd_time_ratio",)


def test_same_command_gives_the_same_table(tmp_path):
    """Seeds fixed and the curve skeleton reproducible: every column but times and memory repeats exactly."""
    from transfer4d.cli import main

    tables = []
    for run in ("a", "b"):
        assert main(["bench", "--suite", "tiny", "--jobs", "1", "-o", str(tmp_path / run)]) == 0
        with open(tmp_path / run / "results.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        tables.append([{k: v for k, v in r.items() if not _is_timing(k)} for r in rows])
    assert tables[0] == tables[1]
    assert any(v not in ("", None) for v in tables[0][0].values() if v)  # compared something
