"""Benchmark report: ``BENCH/results.csv``, ``BENCH/summary.md`` and ``BENCH/report.html`` (inline SVG plots).

The published figures (Transfer4D paper, 80 DeformingThings4D sequences) are a reference column, never a claim of
equality: our numbers are on synthetic captures. Where the authors' per-sequence CSVs are available
(``../shared/data/published_scores``), their means are computed from them.
"""

from __future__ import annotations

import csv
import html
import math
import statistics
from pathlib import Path

import numpy as np

# Columns of results.csv, in order (any other scalar key of a row is appended after these).
CSV_COLUMNS = (
    "name", "kind", "family", "preset", "motion", "target_preset", "frames", "yaw", "step", "color", "image", "seed",
    "bear_scale", "status", "error",
    "vertices", "nodes", "iou_mean", "iou_oracle_mean", "iou_vs_oracle", "dic_mean", "track_err_rel",
    "epe_last_m", "epe_last_rel", "poor_frames", "distant_frames", "retried_frames", "track_s",
    "track_s_per_frame", "track_peak_mb",
    "sgd_frames", "main_s_per_frame_same_frames", "sgd_s_per_frame", "sgd_iou_mean", "sgd_track_err_rel",
    "main_track_err_rel_same_frames",
    "sgd_time_ratio", "sgd_err_ratio",
    "joints", "bones", "re_rel", "re_rel_ssdr_only", "skel_vs_ssdr", "p2p_rel", "joint_err_rel", "skeleton_s",
    "skeleton_peak_mb",
    "self_pje", "self_re_rel", "self_lpe_rel", "self_s",
    "cross_pje", "cross_re_rel", "cross_lpe_rel", "cross_s", "embed_s", "weights_s", "retarget_s",
    "transfer_peak_mb",
    "gtskel_cross_pje", "gtskel_cross_re_rel", "gtskel_cross_lpe_rel", "gtskel_cross_s", "pje_vs_gtskel",
    "synth_s", "track_stage_s", "pipeline_s", "total_s", "peak_rss_mb",
)  # fmt: skip

# Published reference figures (paper): metric key → (value, note).
PUBLISHED = {
    "iou_mean": (0.90, "paper IoU"),
    "dic_mean": (5.90e-3, "paper DIC"),
    "cross_pje": (84.0, "paper PJE %"),
    "track_s": (3630.0, "bear→cow, 120 frames, GPU"),
    "skeleton_s": (265.0, "bear→cow, 120 frames"),
    "embed_s": (45.0, "bear→cow, 120 frames"),
    "retarget_s": (16.0, "bear→cow, 120 frames"),
}

# Per-sequence CSVs of the authors: (file, column, our metric it corresponds to, scale to our units, label).
PUBLISHED_CSVS = (
    ("NICP.csv", "silh", "iou_mean", 1.0, "IoU (NICP tracker, the published method)"),
    ("NICP.csv", "depth", "dic_mean", 1.0, "DIC (NICP tracker)"),
    ("Lepard+NICP.csv", "silh", None, 1.0, "IoU (Lepard+NICP ablation)"),
    ("OcclusionFusion.csv", "silh", None, 1.0, "IoU (OcclusionFusion)"),
    ("Skeleton-Embedding-Joints.csv", "ours", "cross_pje", 100.0, "PJE % (Transfer4D)"),
    ("Skeleton-Embedding-Joints.csv", "ssdr", None, 100.0, "PJE % (SSDR skeleton)"),
    ("Skeleton-Embedding-Reconstruction.csv", "ours", None, 1.0, "RE (Transfer4D; paper's normalisation)"),
    ("Skeleton-Embedding-Reconstruction.csv", "ssdr", None, 1.0, "RE (SSDR; paper's normalisation)"),
    ("Skeleton-Embedding-LocalPose.csv", "ours", None, 1.0, "LPE (Transfer4D; paper's normalisation)"),
    ("Skeleton-Embedding-LocalPose.csv", "ssdr", None, 1.0, "LPE (SSDR; paper's normalisation)"),
)

# Aggregated metrics: (key, label, format).
AGGREGATE = (
    ("iou_mean", "tracking IoU (mean over frames)", ".3f"),
    ("iou_oracle_mean", "tracking IoU ceiling: the source mesh moved by the true motion", ".3f"),
    ("iou_vs_oracle", "tracking IoU ÷ that ceiling", ".3f"),
    ("dic_mean", "tracking DIC (1/m²)", ".2e"),
    ("track_err_rel", "tracking error / GT diagonal", ".4f"),
    ("epe_last_rel", "end-point error at the last frame / GT diagonal", ".4f"),
    ("poor_frames", "frames flagged poor (IoU < 0.8) per sequence", ".1f"),
    ("track_s_per_frame", "tracking s / frame", ".2f"),
    ("joints", "skeleton joints", ".0f"),
    ("bones", "skeleton bones", ".0f"),
    ("re_rel", "skeleton RE (RMS / diagonal)", ".2e"),
    ("re_rel_ssdr_only", "plain SSDR RE (same bones, no skeleton)", ".2e"),
    ("p2p_rel", "skeleton P2P / diagonal", ".2e"),
    ("joint_err_rel", "joint error / diagonal", ".3f"),
    ("self_pje", "self-transfer PJE %", ".1f"),
    ("self_re_rel", "self-transfer RE", ".3f"),
    ("self_lpe_rel", "self-transfer LPE", ".3f"),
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


def default_published_dir() -> Path | None:
    """``<repo>/../shared/data/published_scores`` if present (the shared data beside the checkout)."""
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent.parent / "shared" / "data" / "published_scores"
        if (parent / "pyproject.toml").is_file() and candidate.is_dir():
            return candidate
    return None


def published_means(directory: Path | None) -> list[dict]:
    """Mean, median and n of the authors' per-sequence scores, one dict per (file, column) listed."""
    if directory is None:
        return []
    out = []
    for file, column, key, scale, label in PUBLISHED_CSVS:
        path = Path(directory) / file
        if not path.is_file():
            continue
        with open(path, newline="") as fh:
            values = [float(r[column]) * scale for r in csv.DictReader(fh) if r.get(column) not in (None, "")]
        if values:
            out.append(
                {
                    "file": file,
                    "column": column,
                    "key": key,
                    "label": label,
                    "n": len(values),
                    "mean": statistics.fmean(values),
                    "median": statistics.median(values),
                }
            )
    return out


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
    # --- stage times ---------------------------------------------------------------------------------------
    bear = [r for r in ok if str(r.get("bear_scale")) in ("True", "true", "1")]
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


# ----------------------------------------------------------------------------------------------------------
# SVG plots (hand-made: no plotting library)
# ----------------------------------------------------------------------------------------------------------
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf")  # fmt: skip


def _ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if hi <= lo:
        hi = lo + (abs(lo) or 1.0)
    step = 10 ** math.floor(math.log10((hi - lo) / n))
    for mult in (1, 2, 5, 10):
        if (hi - lo) / (step * mult) <= n:
            step *= mult
            break
    start = math.ceil(lo / step) * step
    return [start + i * step for i in range(int((hi - start) / step + 1e-9) + 1)]


def _tick_label(v: float) -> str:
    if v == 0:
        return "0"
    return f"{v:.3g}" if 1e-3 <= abs(v) < 1e4 else f"{v:.1e}"


def _esc(text) -> str:
    return html.escape(str(text))


def svg_strip(
    title: str,
    values: list[tuple[str, float]],
    *,
    reference: float | None = None,
    reference_label: str = "published",
    colors: dict[str, str] | None = None,
) -> str:
    """Distribution of one metric: a dot per sequence on a horizontal axis, the median as a bar.

    ``values``: (sequence name, value) pairs; ``reference``: a value drawn as a dashed red line, labelled
    ``reference_label``; ``colors``: dot colour per sequence name (default: by position).
    """
    w, h, left, right = 560, 90, 20, 20
    xs = [v for _, v in values] + ([reference] if reference is not None else [])
    lo, hi = (min(xs), max(xs)) if xs else (0.0, 1.0)
    pad = (hi - lo) * 0.08 or abs(hi) * 0.1 or 1.0
    lo, hi = lo - pad, hi + pad

    def sx(v):
        return left + (v - lo) / (hi - lo) * (w - left - right)

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" '
        f'font-family="sans-serif" font-size="11">',
        f'<text x="{left}" y="14" font-weight="bold">{_esc(title)}</text>',
        f'<line x1="{left}" y1="55" x2="{w - right}" y2="55" stroke="#333"/>',
    ]
    for t in _ticks(lo, hi):
        parts.append(f'<line x1="{sx(t):.1f}" y1="55" x2="{sx(t):.1f}" y2="59" stroke="#333"/>')
        parts.append(f'<text x="{sx(t):.1f}" y="72" text-anchor="middle">{_tick_label(t)}</text>')
    if values:
        med = statistics.median(v for _, v in values)
        parts.append(
            f'<line x1="{sx(med):.1f}" y1="28" x2="{sx(med):.1f}" y2="52" stroke="#000" stroke-width="2">'
            f"<title>median {med:.4g}</title></line>"
        )
    for i, (name, v) in enumerate(values):
        y = 34 + (i % 4) * 5
        color = (colors or {}).get(name, PALETTE[i % len(PALETTE)])
        parts.append(
            f'<circle cx="{sx(v):.1f}" cy="{y}" r="4" fill="{color}" fill-opacity="0.8">'
            f"<title>{_esc(name)}: {v:.4g}</title></circle>"
        )
    if reference is not None:
        parts.append(
            f'<line x1="{sx(reference):.1f}" y1="22" x2="{sx(reference):.1f}" y2="55" stroke="#d62728" '
            f'stroke-dasharray="4 3"><title>{_esc(reference_label)} {reference:.4g}</title></line>'
        )
        parts.append(
            f'<text x="{sx(reference):.1f}" y="86" text-anchor="middle" fill="#d62728">'
            f"{_esc(reference_label)}</text>"
        )
    parts.append("</svg>")
    return "".join(parts)


def svg_stacked_bars(title: str, rows: list[tuple[str, list[float]]], labels: list[str]) -> str:
    """Horizontal stacked bars: one bar per sequence, one segment per stage (seconds)."""
    bar_h, gap, left, right, top = 16, 6, 230, 60, 40
    w = 820
    h = top + len(rows) * (bar_h + gap) + 40
    total_max = max([sum(v) for _, v in rows] + [1e-9])

    def sx(v):
        return left + v / total_max * (w - left - right)

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" '
        f'font-family="sans-serif" font-size="11">',
        f'<text x="10" y="14" font-weight="bold">{_esc(title)}</text>',
    ]
    x = left
    for j, label in enumerate(labels):
        parts.append(f'<rect x="{x}" y="20" width="10" height="10" fill="{PALETTE[j % len(PALETTE)]}"/>')
        parts.append(f'<text x="{x + 14}" y="29">{_esc(label)}</text>')
        x += 14 + 6 * len(label) + 12
    for i, (name, values) in enumerate(rows):
        y = top + i * (bar_h + gap)
        parts.append(f'<text x="{left - 6}" y="{y + 12}" text-anchor="end">{_esc(name)}</text>')
        acc = 0.0
        for j, v in enumerate(values):
            parts.append(
                f'<rect x="{sx(acc):.1f}" y="{y}" width="{max(sx(acc + v) - sx(acc), 0):.1f}" '
                f'height="{bar_h}" '
                f'fill="{PALETTE[j % len(PALETTE)]}"><title>{_esc(name)} {_esc(labels[j])}: {v:.1f} s</title>'
                "</rect>"
            )
            acc += v
        parts.append(f'<text x="{sx(acc) + 4:.1f}" y="{y + 12}">{acc:.0f} s</text>')
    y_axis = top + len(rows) * (bar_h + gap) + 4
    parts.append(f'<line x1="{left}" y1="{y_axis}" x2="{w - right}" y2="{y_axis}" stroke="#333"/>')
    for t in _ticks(0.0, total_max):
        parts.append(f'<text x="{sx(t):.1f}" y="{y_axis + 14}" text-anchor="middle">{_tick_label(t)}</text>')
    parts.append("</svg>")
    return "".join(parts)


def svg_lines(title: str, series: list[tuple[str, list[float], bool]], *, ylabel: str) -> str:
    """Line plot over frame index; ``series``: (label, values per frame, dashed)."""
    w, h, left, right, top, bottom = 880, 300, 60, 270, 24, 36
    all_v = [v for _, vals, _ in series for v in vals if v is not None and math.isfinite(v)]
    n = max([len(vals) for _, vals, _ in series] + [2])
    lo, hi = (min(all_v), max(all_v)) if all_v else (0.0, 1.0)
    pad = (hi - lo) * 0.05 or abs(hi) * 0.1 or 1.0
    lo, hi = lo - pad, hi + pad

    def sx(i):
        return left + i / max(n - 1, 1) * (w - left - right)

    def sy(v):
        return top + (hi - v) / (hi - lo) * (h - top - bottom)

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" '
        f'font-family="sans-serif" font-size="11">',
        f'<text x="10" y="14" font-weight="bold">{_esc(title)}</text>',
        f'<line x1="{left}" y1="{h - bottom}" x2="{w - right}" y2="{h - bottom}" stroke="#333"/>',
        f'<line x1="{left}" y1="{top}" x2="{left}" y2="{h - bottom}" stroke="#333"/>',
        f'<text x="{(left + w - right) / 2}" y="{h - 4}" text-anchor="middle">frame index</text>',
        f'<text x="12" y="{(top + h - bottom) / 2}" transform="rotate(-90 12 {(top + h - bottom) / 2})" '
        f'text-anchor="middle">{_esc(ylabel)}</text>',
    ]
    for t in _ticks(lo, hi):
        parts.append(f'<line x1="{left - 4}" y1="{sy(t):.1f}" x2="{left}" y2="{sy(t):.1f}" stroke="#333"/>')
        parts.append(f'<text x="{left - 6}" y="{sy(t) + 4:.1f}" text-anchor="end">{_tick_label(t)}</text>')
    for t in _ticks(0, n - 1):
        if t == int(t):
            parts.append(f'<text x="{sx(t):.1f}" y="{h - bottom + 14}" text-anchor="middle">{int(t)}</text>')
    bases: dict[str, int] = {}
    for k, (label, vals, dashed) in enumerate(series):
        base = label.split(" (")[0]
        color = PALETTE[bases.setdefault(base, len(bases)) % len(PALETTE)]
        pts = " ".join(f"{sx(i):.1f},{sy(v):.1f}" for i, v in enumerate(vals) if v is not None)
        dash = ' stroke-dasharray="5 3"' if dashed else ""
        parts.append(
            f'<polyline points="{pts}" fill="none" stroke="{color}" stroke-width="1.5"{dash}>'
            f"<title>{_esc(label)}</title></polyline>"
        )
        ly = top + 10 + k * 14
        parts.append(
            f'<line x1="{w - right + 10}" y1="{ly}" x2="{w - right + 30}" y2="{ly}" stroke="{color}"{dash}/>'
        )
        parts.append(f'<text x="{w - right + 34}" y="{ly + 4}">{_esc(label[:40])}</text>')
    parts.append("</svg>")
    return "".join(parts)


def report_html(rows: list[dict], meta: dict, summary_md: str) -> str:
    """``report.html``: the plots as inline SVG, then the summary (as preformatted markdown)."""
    ok = [r for r in rows if r.get("status") in ("ok", "partial")]
    sections = []
    colors = {r["name"]: PALETTE[i % len(PALETTE)] for i, r in enumerate(ok)}
    legend = " ".join(
        f'<span style="color:{c}">&#9679;</span>&nbsp;{_esc(name)}' for name, c in colors.items()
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
        f"{_esc(meta.get('suite', ''))}</title>"
        "<style>body{font-family:sans-serif;max-width:1200px;margin:auto}"
        "pre{white-space:pre-wrap;font-size:12px}</style></head><body>"
        f"<h1>transfer4d benchmark — suite {_esc(meta.get('suite', ''))}</h1>"
        f"<p>{_esc(meta.get('date', ''))} · {_esc(meta.get('machine', ''))}</p>"
        + "".join(sections)
        + "<h2>Summary</h2><pre>"
        + _esc(summary_md)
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
