"""Inline SVG plots for the benchmark report (no plotting dependency): strip plots, stacked bars, line series."""

from __future__ import annotations

import html
import math
import statistics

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


def esc(text) -> str:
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
        f'<text x="{left}" y="14" font-weight="bold">{esc(title)}</text>',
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
            f"<title>{esc(name)}: {v:.4g}</title></circle>"
        )
    if reference is not None:
        parts.append(
            f'<line x1="{sx(reference):.1f}" y1="22" x2="{sx(reference):.1f}" y2="55" stroke="#d62728" '
            f'stroke-dasharray="4 3"><title>{esc(reference_label)} {reference:.4g}</title></line>'
        )
        parts.append(
            f'<text x="{sx(reference):.1f}" y="86" text-anchor="middle" fill="#d62728">'
            f"{esc(reference_label)}</text>"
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
        f'<text x="10" y="14" font-weight="bold">{esc(title)}</text>',
    ]
    x = left
    for j, label in enumerate(labels):
        parts.append(f'<rect x="{x}" y="20" width="10" height="10" fill="{PALETTE[j % len(PALETTE)]}"/>')
        parts.append(f'<text x="{x + 14}" y="29">{esc(label)}</text>')
        x += 14 + 6 * len(label) + 12
    for i, (name, values) in enumerate(rows):
        y = top + i * (bar_h + gap)
        parts.append(f'<text x="{left - 6}" y="{y + 12}" text-anchor="end">{esc(name)}</text>')
        acc = 0.0
        for j, v in enumerate(values):
            parts.append(
                f'<rect x="{sx(acc):.1f}" y="{y}" width="{max(sx(acc + v) - sx(acc), 0):.1f}" '
                f'height="{bar_h}" '
                f'fill="{PALETTE[j % len(PALETTE)]}"><title>{esc(name)} {esc(labels[j])}: {v:.1f} s</title>'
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
        f'<text x="10" y="14" font-weight="bold">{esc(title)}</text>',
        f'<line x1="{left}" y1="{h - bottom}" x2="{w - right}" y2="{h - bottom}" stroke="#333"/>',
        f'<line x1="{left}" y1="{top}" x2="{left}" y2="{h - bottom}" stroke="#333"/>',
        f'<text x="{(left + w - right) / 2}" y="{h - 4}" text-anchor="middle">frame index</text>',
        f'<text x="12" y="{(top + h - bottom) / 2}" transform="rotate(-90 12 {(top + h - bottom) / 2})" '
        f'text-anchor="middle">{esc(ylabel)}</text>',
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
            f"<title>{esc(label)}</title></polyline>"
        )
        ly = top + 10 + k * 14
        parts.append(
            f'<line x1="{w - right + 10}" y1="{ly}" x2="{w - right + 30}" y2="{ly}" stroke="{color}"{dash}/>'
        )
        parts.append(f'<text x="{w - right + 34}" y="{ly + 4}">{esc(label[:40])}</text>')
    parts.append("</svg>")
    return "".join(parts)
