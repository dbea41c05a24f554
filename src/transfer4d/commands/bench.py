"""``t4d bench [--suite quick|full|tiny|real|real-color|real-tiny|real-transfer] [--anime-dir DIR] [--jobs N]
[--engine dask] [--scheduler ADDRESS] -o BENCH``: the evaluation protocol.

Runs every sequence of the suite (each in its own process, ``--jobs`` at a time, or on Dask: ``batch.executor``)
into ``BENCH/seq/<name>/`` and
writes ``BENCH/results.csv``, ``BENCH/summary.md``, ``BENCH/report.html`` and ``BENCH/bench.json``.
"""

from __future__ import annotations

import datetime
import os
import platform
import shlex
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import click

from transfer4d.artefacts import read_json, write_json
from transfer4d.commands._common import out_option, prepare_out
from transfer4d.errors import ArtefactError, InputError


def machine_description() -> str:
    """``N cores (nproc), CPU model (lscpu), memory (/proc/meminfo), OS`` — as far as the system tells."""
    parts = [f"{os.cpu_count()} cores (nproc {len(os.sched_getaffinity(0))})"]
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False, timeout=10).stdout
        model = next(
            (ln.split(":", 1)[1].strip() for ln in out.splitlines() if ln.startswith("Model name")), None
        )
        if model:
            parts.append(model)
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        with open("/proc/meminfo") as fh:
            kb = next(int(ln.split()[1]) for ln in fh if ln.startswith("MemTotal"))
        parts.append(f"{kb / 1024**2:.1f} GiB memory")
    except (OSError, StopIteration, ValueError):
        pass
    parts.append(f"{platform.system()} {platform.release()}, Python {platform.python_version()}")
    return ", ".join(parts)


@click.command("bench")
@click.option(
    "--suite",
    "suite_name",
    type=click.Choice(
        ["quick", "full", "tiny", "real", "real-color", "real-tiny", "real-transfer", "real-transfer-tiny", "none"]
    ),
    default="quick",
    show_default=True,
    help="Sequence list (real: ../shared/data/real_motion at three viewpoints and two frame rates, plus the "
    "moose pair; real-color: the same renders with a registered colour stream; real-transfer: the gallop and the "
    "chicken tracked, skeletonised and transferred onto the real targets; none: only --anime-dir).",
)
@click.option(
    "--anime-dir",
    type=click.Path(file_okay=False, exists=True, path_type=Path),
    default=None,
    help="Also render and track every *.anime file in this folder (track + skeleton metrics only).",
)
@click.option("--anime-frames", type=int, default=60, show_default=True, help="Frames per .anime sequence.")
@click.option(
    "--jobs",
    type=int,
    default=None,
    help="Sequences run in parallel, each in its own process. Default: number of CPU cores.",
)
@click.option(
    "--engine",
    type=click.Choice(["pool", "dask"]),
    default="pool",
    show_default=True,
    help="Where sequences run: local processes, or Dask distributed (a local cluster of --jobs workers, or "
    "--scheduler).",
)
@click.option("--scheduler", default=None, metavar="ADDRESS", help="A running Dask scheduler (tcp://HOST:8786).")
@click.option(
    "--only",
    default=None,
    help="Run only sequences whose name contains one of these (comma-separated) texts.",
)
@click.option(
    "--report-only",
    is_flag=True,
    help="Do not run anything: rebuild the report from BENCH/seq/*/bench_row.json.",
)
@click.option(
    "--fusion",
    is_flag=True,
    help="Track every sequence with `t4d track --fusion` (the model grows with the surface later frames see).",
)
@out_option("Benchmark folder (results.csv, summary.md, report.html, seq/<name>/).")
def command(suite_name, anime_dir, anime_frames, jobs, engine, scheduler, only, report_only, fusion, out) -> None:
    """Run the benchmark suite and write BENCH/results.csv, BENCH/summary.md and BENCH/report.html."""
    from transfer4d.bench.report import write_report
    from transfer4d.bench.runner import ROW_FILE, run_suite
    from transfer4d.bench.suites import SUITE_DESCRIPTIONS, SuiteUnavailable, anime_sequences, suite

    try:
        specs = [] if suite_name == "none" else suite(suite_name)
    except SuiteUnavailable as exc:
        click.echo(f"bench: suite {suite_name} skipped: {exc}")
        return
    description = SUITE_DESCRIPTIONS.get(suite_name, "")
    if anime_dir is not None:
        anime = anime_sequences(anime_dir, frames=anime_frames)
        specs += anime
        description += f"; plus {len(anime)} .anime sequence(s) from {anime_dir} ({anime_frames} frames)"
    if only:
        wanted = [w.strip() for w in only.split(",") if w.strip()]
        specs = [s for s in specs if any(w in s.name for w in wanted)]
    if fusion:
        specs = [replace(s, track=s.track + (("fusion", True),)) for s in specs]
    if not specs:
        raise InputError("nothing to run: the suite is empty (give --suite or --anime-dir, check --only)")
    if jobs is not None and jobs < 1:
        raise InputError(f"--jobs must be ≥ 1, got {jobs}")
    jobs = jobs or os.cpu_count() or 1
    prepare_out(out)
    start = time.perf_counter()
    argv = ["t4d", "bench", *sys.argv[2:]] if len(sys.argv) > 1 and sys.argv[1] == "bench" else None
    meta = {
        "suite": suite_name,
        "description": description,
        "command": shlex.join(argv) if argv else f"t4d bench --suite {suite_name} --jobs {jobs} -o {out}",
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "machine": machine_description(),
        "jobs": jobs,
    }
    if report_only:
        rows = []
        for spec in specs:
            try:
                rows.append(read_json(out / "seq" / spec.name / ROW_FILE))
            except ArtefactError:
                rows.append({"name": spec.name, "status": "not run", "error": "", "per_frame": {}})
        try:
            old = read_json(out / "bench.json").get("meta", {})
            meta.update({k: old[k] for k in ("date", "machine", "jobs", "wall_s", "command") if k in old})
        except ArtefactError:
            pass
    else:
        from transfer4d.batch.executor import make_executor

        executor = make_executor("dask" if scheduler else engine, scheduler=scheduler, workers=jobs)
        meta["engine"] = executor.describe()
        click.echo(f"bench: {len(specs)} sequence(s) on {executor.describe()} → {out}")

        def done(row: dict) -> None:
            extra = f" — {row.get('error')}" if row.get("error") else ""
            click.echo(f"  {row['name']}: {row['status']} ({row.get('total_s') or 0:.0f} s){extra}")

        try:
            rows = run_suite(specs, out, executor=executor, on_done=done)
        finally:
            executor.close()
        meta["wall_s"] = time.perf_counter() - start
    meta.setdefault("wall_s", 0.0)
    write_json(out / "bench.json", {"meta": meta, "rows": rows})
    paths = write_report(out, rows, meta)
    finished = sum(r.get("status") in ("ok", "partial") for r in rows)
    click.echo(
        f"bench: {finished}/{len(rows)} sequences finished in {meta['wall_s']:.0f} s; "
        f"{paths['summary.md']}, {paths['results.csv']}, {paths['report.html']}"
    )
