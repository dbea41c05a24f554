"""Benchmark report: ``BENCH/results.csv``, ``BENCH/summary.md`` and ``BENCH/report.html`` (inline SVG plots).

The published figures (Transfer4D paper, 80 DeformingThings4D sequences) are a reference column, never a claim of
equality: our numbers are on synthetic captures. Where the authors' per-sequence CSVs are available
(``../shared/data/published_scores``), their means are computed from them.
"""

from __future__ import annotations

import csv
import math
import statistics
from pathlib import Path

import numpy as np

from transfer4d.bench.published import PUBLISHED, default_published_dir, published_means
from transfer4d.bench.svg import PALETTE, esc, svg_lines, svg_stacked_bars, svg_strip

# Columns of results.csv, in order (any other scalar key of a row is appended after these).
CSV_COLUMNS = (
    "name", "kind", "family", "preset", "motion", "target_preset", "frames", "yaw", "step", "color", "image", "seed",
    "bear_scale", "status", "error",
    "vertices", "nodes", "iou_mean", "iou_oracle_mean", "iou_vs_oracle", "iou_tracked_mean", "dic_mean",
    "track_err_rel",
    "epe_last_m", "epe_last_rel", "poor_frames", "distant_frames", "retried_frames", "feature_frames",
    "feature_kept_frames", "track_s",
    "track_s_per_frame", "track_peak_mb",
    "sgd_frames", "main_s_per_frame_same_frames", "sgd_s_per_frame", "sgd_iou_mean", "sgd_track_err_rel",
    "main_track_err_rel_same_frames",
    "sgd_time_ratio", "sgd_err_ratio",
    "joints", "bones", "re_rel", "re_rel_ssdr_only", "skel_vs_ssdr", "p2p_rel", "joint_err_rel", "joints_inside_gt_pct",
    "skeleton_s", "skeleton_peak_mb",
    "self_pje", "self_re_rel", "self_lpe_rel", "self_lpe_rel_seen", "self_seen_area_pct", "self_s",
    "cross_pje", "cross_re_rel", "cross_lpe_rel", "cross_s", "embed_s", "weights_s", "retarget_s",
    "transfer_peak_mb",
    "gtskel_cross_pje", "gtskel_cross_re_rel", "gtskel_cross_lpe_rel", "gtskel_cross_s", "pje_vs_gtskel",
    "synth_s", "track_stage_s", "pipeline_s", "total_s", "peak_rss_mb",
)  # fmt: skip

# Aggregated metrics: (key, label, format).
AGGREGATE = (
    ("iou_mean", "tracking IoU (mean over frames)", ".3f"),
    ("iou_oracle_mean", "tracking IoU ceiling: the source mesh moved by the true motion", ".3f"),
    ("iou_vs_oracle", "tracking IoU ÷ that ceiling", ".3f"),
    ("dic_mean", "tracking DIC (1/m²)", ".2e"),
    ("track_err_rel", "tracking error / GT diagonal", ".4f"),
    ("epe_last_rel", "end-point error at the last frame / GT diagonal", ".4f"),
    ("coverage_source", "GT surface within 1 cm of the source mesh, source frame", ".3f"),
    ("coverage_final", "GT surface within 1 cm of the whole model, last frame", ".3f"),
    ("poor_frames", "frames flagged poor (IoU < 0.8) per sequence", ".1f"),
    ("track_s_per_frame", "tracking s / frame", ".2f"),
    ("joints", "skeleton joints", ".0f"),
    ("bones", "skeleton bones", ".0f"),
    ("re_rel", "skeleton RE (RMS / diagonal)", ".2e"),
    ("re_rel_ssdr_only", "plain SSDR RE (same bones, no skeleton)", ".2e"),
    ("p2p_rel", "skeleton P2P / diagonal", ".2e"),
    ("joint_err_rel", "joint error / diagonal", ".3f"),
    ("joints_inside_gt_pct", "skeleton joints inside the true body at the source frame, %", ".1f"),
    ("self_pje", "self-transfer PJE %", ".1f"),
    ("self_re_rel", "self-transfer RE", ".3f"),
    ("self_lpe_rel", "self-transfer LPE", ".3f"),
    ("self_lpe_rel_seen", "self-transfer LPE on the surface the camera saw (source frame)", ".3f"),
    ("self_stretch_p99", "self-transfer edge stretch p99, worst frame (×)", ".2f"),
    ("cross_pje", "cross-creature PJE %", ".1f"),
    ("cross_re_rel", "cross-creature RE", ".3f"),
    ("cross_lpe_rel", "cross-creature LPE", ".3f"),
    ("cross_stretch_p99", "cross-creature edge stretch p99, worst frame (×)", ".2f"),
    ("gtskel_cross_pje", "GT skeleton → cross target PJE % (upper bound)", ".1f"),
    ("gtskel_cross_lpe_rel", "GT skeleton → cross target LPE", ".3f"),
    ("gtskel_cross_stretch_p99", "GT skeleton → cross target stretch p99 (×)", ".2f"),
    ("peak_rss_mb", "peak memory per sequence (MB)", ".0f"),
)

STAGE_TIMES = (
    ("synth_s", "render (t4d synth, capture + target)"),
    ("track_s", "track (solver only)"),
    ("track_stage_s", "track stage (incl. metrics rendering, I/O)"),
    ("skeleton_s", "skeleton"),
    ("embed_s", "transfer: embedding"),
    ("weights_s", "transfer: bone-heat weights"),
    ("retarget_s", "transfer: retarget + export"),
    ("cross_s", "transfer total"),
    ("pipeline_s", "pipeline (t4d run)"),
    ("total_s", "sequence total (incl. baselines)"),
)

PER_SEQUENCE = (
    ("status", "status", "s"),
    ("frames", "frames", "d"),
    ("iou_mean", "IoU", ".3f"),
    ("iou_oracle_mean", "IoU ceil", ".3f"),
    ("iou_vs_oracle", "IoU÷ceil", ".3f"),
    ("dic_mean", "DIC", ".2e"),
    ("track_err_rel", "trk err", ".4f"),
    ("epe_last_rel", "EPE end", ".4f"),
    ("poor_frames", "poor", "d"),
    ("track_s_per_frame", "s/frame", ".2f"),
    ("sgd_time_ratio", "sgd t×", ".2f"),
    ("sgd_err_ratio", "sgd err×", ".1f"),
    ("joints", "joints", ".0f"),
    ("re_rel", "RE", ".1e"),
    ("re_rel_ssdr_only", "SSDR RE", ".1e"),
    ("p2p_rel", "P2P", ".1e"),
    ("self_pje", "self PJE", ".0f"),
    ("self_lpe_rel", "self LPE", ".3f"),
    ("cross_pje", "cross PJE", ".0f"),
    ("cross_lpe_rel", "cross LPE", ".3f"),
    ("cross_stretch_p99", "cross str×", ".2f"),
    ("gtskel_cross_pje", "GT-skel PJE", ".0f"),
    ("track_s", "track s", ".1f"),
    ("skeleton_s", "skel s", ".1f"),
    ("embed_s", "embed s", ".1f"),
    ("peak_rss_mb", "peak MB", ".0f"),
)


def _num(value) -> float | None:
    if isinstance(value, bool) or value is None or value == "":
        return None
    try:
        value = float(value)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _values(rows: list[dict], key: str, *, where=None) -> list[float]:
    return [
        v
        for r in rows
        if r.get("status") in ("ok", "partial") and (where is None or where(r))
        for v in [_num(r.get(key))]
        if v is not None
    ]


def _fmt(value, spec: str) -> str:
    if value is None or value == "":
        return "—"
    if spec == "s":
        return str(value)
    if spec == "d":
        return str(int(value))
    return format(float(value), spec)


def write_csv(path: Path, rows: list[dict]) -> list[str]:
    """``results.csv``: one row per sequence, scalar columns (``CSV_COLUMNS`` first); returns the header."""
    extra = sorted(
        {k for r in rows for k, v in r.items() if k not in CSV_COLUMNS and not isinstance(v, dict | list)}
    )
    header = list(CSV_COLUMNS) + extra
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=header, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in header})
    return header


def _agg_line(label: str, values: list[float], spec: str, published: str = "") -> str:
    if not values:
        return f"| {label} | — | — | 0 | {published} |"
    return (
        f"| {label} | {format(statistics.fmean(values), spec)} | {format(statistics.median(values), spec)} "
        f"| {len(values)} | {published} |"
    )


# The real moose pair's target (issue 12): the IoU of frame 0009 tracked from 0015 (not the mean with the source frame)
MOOSE_IOU_MIN = 0.93

# Targets of the real-motion suite (issue 12), per frame step: (key, label, format, target, "≥" or "≤").
REAL_TARGETS = {
    1: (
        ("iou_vs_oracle", "IoU ÷ ceiling", ".3f", 0.98, "≥"),
        ("track_err_rel", "tracking error / diagonal", ".4f", 0.01, "≤"),
        ("epe_last_rel", "end-point error at the last frame / diagonal", ".4f", 0.01, "≤"),
        ("track_s_per_frame", "s / frame", ".2f", None, ""),
    ),
    2: (
        ("iou_vs_oracle", "IoU ÷ ceiling", ".3f", 0.95, "≥"),
        ("track_err_rel", "tracking error / diagonal", ".4f", 0.015, "≤"),
        ("epe_last_rel", "end-point error at the last frame / diagonal", ".4f", None, ""),
        ("track_s_per_frame", "s / frame", ".2f", None, ""),
    ),
}


def _step(row: dict) -> int:
    return int(_num(row.get("step")) or 1)


def _distorted(row: dict) -> bool:
    """Above its IoU ceiling (÷ > 1.02) with a tracking error above target: the mesh was stretched to fill the
    silhouettes, a failure whatever the IoU says."""
    error_target = REAL_TARGETS.get(_step(row), REAL_TARGETS[2])[1][3]
    return (_num(row.get("iou_vs_oracle")) or 0) > 1.02 and (_num(row.get("track_err_rel")) or 0) > error_target


def _real_motion_lines(ok: list[dict]) -> list[str]:
    """Medians of the real-motion (``.anime``) rows per frame step, against the targets; [] if there are none."""
    anime = [r for r in ok if r.get("kind") == "anime"]
    if not anime:
        return []
    lines = [
        "",
        "## Real motion: medians over files × viewpoints, per frame step",
        "",
        "| frame step | metric | median | min | max | n | target | met |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for step in sorted({_step(r) for r in anime}):
        rows = [r for r in anime if _step(r) == step]
        for key, label, spec, target, sense in REAL_TARGETS.get(step, REAL_TARGETS[2]):
            v = _values(rows, key)
            med = statistics.median(v) if v else None
            if target is None or med is None:
                met = ""
            else:
                met = "yes" if (med >= target if sense == "≥" else med <= target) else "no"
                if key == "iou_vs_oracle" and any(_distorted(r) for r in rows):
                    met = "no (distorted rows, below)"
            lines.append(
                f"| {step} | {label} | {_fmt(med, spec)} | {_fmt(min(v) if v else None, spec)} | "
                f"{_fmt(max(v) if v else None, spec)} | {len(v)} | "
                f"{'' if target is None else f'{sense} {format(target, spec)}'} | {met} |"
            )
    for pair in (r for r in ok if r.get("kind") == "capture" and "moose" in r.get("name", "")):
        iou = _num(pair.get("iou_tracked_mean"))
        met = "" if iou is None else ("yes" if iou >= MOOSE_IOU_MIN else "no")
        lines.append(f"| pair | {pair['name']}: IoU of the tracked frame | {_fmt(iou, '.3f')} | | | 1 | "
                     f"≥ {MOOSE_IOU_MIN:.3f} | {met} |")  # fmt: skip
    poor = sum(int(_num(r.get("poor_frames")) or 0) for r in anime)
    distorted = [r["name"] for r in anime if _distorted(r)]
    lines += [
        "",
        f"Frames flagged poor (IoU < 0.8) over all real-motion rows: {poor}.",
        "Rows above their IoU ceiling (÷ > 1.02) with a tracking error above target — the mesh stretched to fill "
        f"the silhouettes, a failure whatever the IoU says: {len(distorted)}"
        + (f" ({', '.join(distorted)})" if distorted else "")
        + ".",
    ]
    return lines


# issue 13's targets for the estimated pipeline on real shapes
XFER_PJE_MIN, XFER_STRETCH_MAX, XFER_SELF_LPE_MAX, XFER_JOINTS_MAX, XFER_SKELETAL_MAX = 95.0, 1.5, 0.02, 40, 2.0


def _xfer_targets(row: dict) -> list[str]:
    """The real targets a row was transferred onto (``xfer_<target>_pje`` columns), in column order."""
    return [k[len("xfer_") : -len("_pje")] for k in row if k.startswith("xfer_") and k.endswith("_pje")]


def _is_true(value) -> bool:
    return value is True or str(value).lower() in ("true", "1")


def _real_transfer_lines(ok: list[dict]) -> list[str]:
    """Per capture and over its pairs, the estimated pipeline onto real shapes against issue 13's targets; [] if
    no row was transferred onto a real target."""
    rows = [r for r in ok if _xfer_targets(r)]
    if not rows:
        return []
    lines = [
        "",
        "## Real shapes: the estimated skeleton transferred onto real targets",
        "",
        "Cells: PJE % / worst-frame stretch p99 (× = the deliberate mismatch). Self: onto the capture's own "
        "ground-truth mesh, PJE % / lpe_rel / lpe_rel on the surface the camera saw (`lpe_rel_seen`, the "
        "share of the animal's area seen at the source frame in brackets).",
        "",
        "| capture | joints | skeletal ÷ SSDR-only | targets | self |",
        "|---|---|---|---|---|",
    ]
    pairs = []  # (PJE, stretch) of the pairs that are not the mismatch
    for r in rows:
        cells = []
        for t in _xfer_targets(r):
            pje, stretch = _num(r.get(f"xfer_{t}_pje")), _num(r.get(f"xfer_{t}_stretch_p99"))
            mismatch = _is_true(r.get(f"xfer_{t}_mismatch"))
            cells.append(f"{t}{' ×' if mismatch else ''} {_fmt(pje, '.1f')} / {_fmt(stretch, '.2f')}")
            if not mismatch and pje is not None and stretch is not None:
                pairs.append((pje, stretch))
        self_cell = (
            f"{_fmt(_num(r.get('self_pje')), '.1f')} / {_fmt(_num(r.get('self_lpe_rel')), '.4f')} / "
            f"{_fmt(_num(r.get('self_lpe_rel_seen')), '.4f')} ({_fmt(_num(r.get('self_seen_area_pct')), '.0f')}%)"
        )
        lines.append(
            f"| {r['name']} | {_fmt(_num(r.get('joints')), 'd')} | {_fmt(_num(r.get('skeletal_vs_ssdr')), '.1f')} | "
            f"{'; '.join(cells)} | {self_cell} |"
        )

    joints, skeletal = _values(rows, "joints"), _values(rows, "skeletal_vs_ssdr")
    checks = (  # label, values, format, meets the target
        (f"PJE % (≥ {XFER_PJE_MIN:.0f})", [p for p, _ in pairs], ".1f", lambda v: v >= XFER_PJE_MIN),
        (f"worst-frame stretch p99 (≤ {XFER_STRETCH_MAX}×)", [st for _, st in pairs], ".2f",
         lambda v: v <= XFER_STRETCH_MAX),
        (f"self lpe_rel (≤ {XFER_SELF_LPE_MAX})", _values(rows, "self_lpe_rel"), ".4f",
         lambda v: v <= XFER_SELF_LPE_MAX),
        (f"self lpe_rel on the surface the camera saw (≤ {XFER_SELF_LPE_MAX})", _values(rows, "self_lpe_rel_seen"),
         ".4f", lambda v: v <= XFER_SELF_LPE_MAX),
        (f"joints (≤ {XFER_JOINTS_MAX})", joints, ".0f", lambda v: v <= XFER_JOINTS_MAX),
        (f"re_rel_skeletal ÷ re_rel_ssdr_only (≤ {XFER_SKELETAL_MAX:.0f})", skeletal, ".1f",
         lambda v: v <= XFER_SKELETAL_MAX),
    )  # fmt: skip
    lines += ["", "| over the captures' pairs (mismatch left out) | median | meets the target |", "|---|---|---|"]
    for label, values, spec, meets in checks:
        median = statistics.median(values) if values else None
        lines.append(f"| {label} | {_fmt(median, spec)} | {sum(1 for v in values if meets(v))} of {len(values)} |")
    return lines


def summary_markdown(rows: list[dict], meta: dict, published: list[dict]) -> str:
    """The ``summary.md`` text: header, aggregated tables with a published column, per-sequence table."""
    pub_csv = {p["key"]: p for p in published if p["key"]}
    ok = [r for r in rows if r.get("status") in ("ok", "partial")]
    failed = [r for r in rows if r.get("status") == "failed"]
    not_run = sum(r.get("status") == "not run" for r in rows)
    lines = [
        f"# transfer4d benchmark — suite `{meta.get('suite', '?')}`",
        "",
        f"- Command: `{meta.get('command', 't4d bench')}`",
        f"- Date: {meta.get('date', '?')}",
        f"- Machine: {meta.get('machine', '?')}",
        f"- Suite: {meta.get('description', '')}",
        f"- Sequences: {len(rows)} ({sum(r.get('status') == 'ok' for r in rows)} ok, "
        f"{sum(r.get('status') == 'partial' for r in rows)} partial, {len(failed)} failed"
        + (f", {not_run} not run" if not_run else "")
        + "); "
        f"--jobs {meta.get('jobs', 1)}; wall time {meta.get('wall_s', 0):.0f} s",
        "- Timings are wall-clock seconds on a machine shared with other work (and with the other `--jobs` "
        "workers), so they are noisy; ratios (sgd/main) are measured in the same process on the same data.",
        "- Data: synthetic captures (`t4d synth`, Kinect noise model), not the paper's DeformingThings4D "
        "sequences; the published column is a reference, not a like-for-like comparison.",
        "",
        "## Aggregate (sequences that finished: ok or partial)",
        "",
        "| metric | mean | median | n | published |",
        "|---|---|---|---|---|",
    ]
    for key, label, spec in AGGREGATE:
        pub = ""
        if key in PUBLISHED:
            value, note = PUBLISHED[key]
            pub = f"{format(value, spec)} ({note})"
            if key in pub_csv:
                p = pub_csv[key]
                pub += f"; CSV mean {format(p['mean'], spec)} of {p['n']}"
        lines.append(_agg_line(label, _values(ok, key), spec, pub))
    # --- side by side --------------------------------------------------------------------------------------
    lines += [
        "",
        "## Side by side, same data, same run",
        "",
        "| comparison | mean | median | min | max | n | published |",
        "|---|---|---|---|---|---|---|",
    ]
    pub_by = {(p["file"], p["column"]): p for p in published}

    def pub_ratio(file, a, b):
        pa, pb = pub_by.get((file, a)), pub_by.get((file, b))
        return f"{pa['mean'] / pb['mean']:.2f} (means of {file})" if pa and pb else ""

    side = (
        ("sgd_time_ratio", "tracking: reference optimiser s/frame ÷ main solver s/frame", ".2f", ""),
        ("sgd_err_ratio", "tracking: reference optimiser error ÷ main solver error (same frames)", ".2f", ""),
        ("sgd_iou_mean", "tracking: reference optimiser IoU (its frames)", ".3f", ""),
        ("skel_vs_ssdr", "skeleton RE ÷ plain-SSDR RE", ".2f",
         pub_ratio("Skeleton-Embedding-Reconstruction.csv", "ours", "ssdr")),
        ("pje_vs_gtskel", "cross PJE: captured skeleton ÷ GT skeleton", ".2f", ""),
    )  # fmt: skip
    for key, label, spec, pub in side:
        v = _values(ok, key)
        if v:
            lines.append(
                f"| {label} | {format(statistics.fmean(v), spec)} | {format(statistics.median(v), spec)} | "
                f"{format(min(v), spec)} | {format(max(v), spec)} | {len(v)} | {pub} |"
            )
        else:
            lines.append(f"| {label} | — | — | — | — | 0 | {pub} |")
    lines += _real_motion_lines(ok)
    lines += _real_transfer_lines(ok)
    # --- stage times ---------------------------------------------------------------------------------------
    bear = [r for r in ok if _is_true(r.get("bear_scale"))]
    bear_name = bear[0]["name"] if bear else None
    lines += [
        "",
        "## Stage times (s) and memory",
        "",
        f"| stage | mean | median | bear-scale case{f' ({bear_name})' if bear_name else ''} | "
        "published (bear→cow, 120 frames) |",
        "|---|---|---|---|---|",
    ]
    for key, label in STAGE_TIMES + (("peak_rss_mb", "peak memory (MB)"),):
        v = _values(ok, key)
        b = _num(bear[0].get(key)) if bear else None
        pub = f"{PUBLISHED[key][0]:,.0f}" if key in PUBLISHED and key.endswith("_s") else ""
        lines.append(
            f"| {label} | {_fmt(statistics.fmean(v) if v else None, '.1f')} | "
            f"{_fmt(statistics.median(v) if v else None, '.1f')} | {_fmt(b, '.1f')} | {pub} |"
        )
    if bear:
        r = bear[0]
        lines.append("")
        lines.append(
            f"Bear-scale case: {r.get('frames')} frames, {r.get('image')} px, {_fmt(r.get('vertices'), 'd')} "
            f"tracked vertices, {_fmt(r.get('nodes'), 'd')} graph nodes, {_fmt(r.get('joints'), 'd')} "
            f"joints; "
            f"track {_fmt(r.get('track_s_per_frame'), '.2f')} s/frame (published: 3,630 s / 120 frames = "
            f"{PUBLISHED['track_s'][0] / 120:.1f} s/frame, on a GPU)."
        )
    # --- per sequence --------------------------------------------------------------------------------------
    lines += [
        "",
        "## Per sequence",
        "",
        "| sequence | " + " | ".join(label for _, label, _ in PER_SEQUENCE) + " |",
        "|---|" + "---|" * len(PER_SEQUENCE),
    ]
    for r in rows:
        cells = [_fmt(r.get(k), spec) for k, _, spec in PER_SEQUENCE]
        lines.append(f"| {r.get('name')} | " + " | ".join(cells) + " |")
    errors = [r for r in rows if r.get("error")]
    if errors:
        lines += ["", "## Failures and partial results", ""]
        for r in errors:
            lines.append(f"- `{r.get('name')}` ({r.get('status')}): {r.get('error')}")
    if published:
        lines += [
            "",
            "## Published per-sequence scores (authors' CSVs, DeformingThings4D)",
            "",
            "| score | file, column | n | mean | median |",
            "|---|---|---|---|---|",
        ]
        for p in published:
            lines.append(
                f"| {p['label']} | {p['file']}, `{p['column']}` | {p['n']} | {p['mean']:.4g} | "
                f"{p['median']:.4g} |"
            )
        lines += [
            "",
            "RE and LPE in the authors' CSVs use the paper's own normalisation, not ours (RMS / GT "
            "diagonal), so "
            "only their ratios (ours ÷ SSDR) are set beside ours above.",
        ]
    lines += [
        "",
        "Columns: IoU/DIC as `t4d track` (DIC in 1/m²); IoU ceil (`iou_oracle_mean`) = the IoU of a perfect "
        "tracker: the same incomplete source-frame mesh moved with the true motion and scored against the same "
        "masks, so surface hidden in the source frame keeps it below 1 and IoU ÷ ceiling (`iou_vs_oracle`) "
        "is the share of the reachable IoU the tracker gets; trk err = mean vertex error / GT bounding-box "
        "diagonal; "
        "sgd t×/err× = reference optimiser (`--solver sgd`) ÷ main solver, seconds per frame and error on "
        "the "
        "same frames; RE/P2P relative to the GT diagonal; PJE = % of source joints embedded; LPE = local "
        "pose "
        "error after per-frame Procrustes, relative to the GT diagonal; GT-skel = the capture's GT skeleton "
        "embedded into the cross target (upper bound for embedding).",
    ]
    return "\n".join(lines) + "\n"


def report_html(rows: list[dict], meta: dict, summary_md: str) -> str:
    """``report.html``: the plots as inline SVG, then the summary (as preformatted markdown)."""
    ok = [r for r in rows if r.get("status") in ("ok", "partial")]
    sections = []
    colors = {r["name"]: PALETTE[i % len(PALETTE)] for i, r in enumerate(ok)}
    legend = " ".join(
        f'<span style="color:{c}">&#9679;</span>&nbsp;{esc(name)}' for name, c in colors.items()
    )
    dists = []
    for key, label, _ in AGGREGATE:
        vals = [(r["name"], v) for r in ok for v in [_num(r.get(key))] if v is not None]
        if vals:
            ref = PUBLISHED[key][0] if key in PUBLISHED else None
            dists.append(svg_strip(label, vals, reference=ref, colors=colors))
    ratios = (
        ("sgd_time_ratio", "sgd ÷ main: s/frame"),
        ("sgd_err_ratio", "sgd ÷ main: error"),
        ("skel_vs_ssdr", "skeleton RE ÷ plain SSDR RE"),
    )
    for key, label in ratios:
        vals = [(r["name"], v) for r in ok for v in [_num(r.get(key))] if v is not None]
        if vals:
            dists.append(svg_strip(label, vals, reference=1.0, reference_label="ratio 1", colors=colors))
    sections.append(
        "<h2>Per-metric distributions</h2><p>One dot per sequence; black bar: median; red dashed: "
        f"published value (or 1 for ratios).</p><p>{legend}</p><div style='display:flex;flex-wrap:wrap'>"
        + "".join(f"<div>{d}</div>" for d in dists)
        + "</div>"
    )
    stage_keys = ("synth_s", "track_stage_s", "skeleton_s", "cross_s", "self_s", "gtskel_cross_s")
    stage_labels = [
        "render",
        "track",
        "skeleton",
        "transfer",
        "self-transfer",
        "GT-skel transfer",
        "sgd + other",
    ]
    bars = []
    for r in ok:
        vals = [_num(r.get(k)) or 0.0 for k in stage_keys]
        total = _num(r.get("total_s")) or sum(vals)
        bars.append((r["name"], vals + [max(total - sum(vals), 0.0)]))
    if bars:
        sections.append(
            "<h2>Time per stage</h2>" + svg_stacked_bars("wall seconds per sequence", bars, stage_labels)
        )
    err_series, iou_series = [], []
    for r in ok:
        pf = r.get("per_frame") or {}
        if pf.get("track_err_m"):
            err_series.append(
                (r["name"], [1000.0 * v if v is not None else None for v in pf["track_err_m"]], False)
            )
            if pf.get("sgd_track_err_m"):
                err_series.append((f"{r['name']} (sgd)", [1000.0 * v for v in pf["sgd_track_err_m"]], True))
        if pf.get("iou"):
            iou_series.append((r["name"], list(pf["iou"]), False))
    if err_series:
        sections.append(
            "<h2>Error over frame index</h2><p>Solid: main solver; dashed: reference optimiser (sgd, its "
            "frames).</p>" + svg_lines("tracking error (mean over vertices)", err_series, ylabel="mm")
        )
    if iou_series:
        sections.append(svg_lines("silhouette IoU", iou_series, ylabel="IoU"))
    return (
        "<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>transfer4d benchmark "
        f"{esc(meta.get('suite', ''))}</title>"
        "<style>body{font-family:sans-serif;max-width:1200px;margin:auto}"
        "pre{white-space:pre-wrap;font-size:12px}</style></head><body>"
        f"<h1>transfer4d benchmark — suite {esc(meta.get('suite', ''))}</h1>"
        f"<p>{esc(meta.get('date', ''))} · {esc(meta.get('machine', ''))}</p>"
        + "".join(sections)
        + "<h2>Summary</h2><pre>"
        + esc(summary_md)
        + "</pre></body></html>\n"
    )


def write_report(bench_dir: Path, rows: list[dict], meta: dict, *, published_dir: Path | None = None) -> dict:
    """Write results.csv, summary.md and report.html into ``bench_dir``; returns their paths."""
    bench_dir = Path(bench_dir)
    published = published_means(published_dir if published_dir is not None else default_published_dir())
    write_csv(bench_dir / "results.csv", rows)
    summary = summary_markdown(rows, meta, published)
    (bench_dir / "summary.md").write_text(summary)
    (bench_dir / "report.html").write_text(report_html(rows, meta, summary))
    return {name: bench_dir / name for name in ("results.csv", "summary.md", "report.html")}


def aggregate(rows: list[dict], key: str) -> dict:
    """Mean, median and count of ``key`` over the rows that did not fail (for callers and tests)."""
    v = np.asarray(_values(rows, key), dtype=np.float64)
    if not v.size:
        return {"mean": None, "median": None, "n": 0}
    return {"mean": float(v.mean()), "median": float(np.median(v)), "n": int(v.size)}
