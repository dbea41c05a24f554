"""``t4d batch MANIFEST -o OUT``: ``t4d run`` over every row of a manifest, on Dask or a local process pool."""

from __future__ import annotations

from pathlib import Path

import click

from transfer4d.commands._common import POSITIVE_INT, out_option, prepare_out
from transfer4d.errors import InputError
from transfer4d.progress import progress_bar


@click.command("batch")
@click.argument("manifest", type=click.Path(dir_okay=False, path_type=Path))
@out_option("Output folder: OUT/<name>/ per row (as t4d run writes it) and OUT/batch.csv.")
@click.option(
    "--config",
    "config_file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="TOML with [track]/[skeleton]/[transfer] settings shared by every row (under the manifest's own).",
)
@click.option(
    "--engine",
    type=click.Choice(["auto", "dask", "pool"]),
    default="auto",
    show_default=True,
    help="Dask distributed (auto: when installed) or a local process pool.",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="A running Dask scheduler (tcp://HOST:8786); default: a local cluster on this machine.",
)
@click.option("--workers", type=POSITIVE_INT, default=None, help="Local workers (default: one per core).")
@click.option(
    "--memory-limit",
    default=None,
    metavar="SIZE",
    help="Memory per local worker, e.g. 8GB (default: the machine's memory split between the workers; "
    "the pool: no limit). A row that needs more fails; the others go on.",
)
@click.option("--only", default=None, metavar="NAME,...", help="Run only these rows.")
@click.option("--no-viewer", is_flag=True, help="Do not write OUT/<name>/index.html.")
def command(manifest, out, config_file, engine, scheduler, workers, memory_limit, only, no_viewer) -> None:
    """Run the pipeline over every capture of MANIFEST (.toml or .csv). Rerunning skips finished rows and
    retries failed ones; OUT/batch.csv has every row's status, error, seconds, peak memory and key metrics."""
    from transfer4d.batch import make_executor, read_manifest, run_batch
    from transfer4d.batch.executor import parse_memory
    from transfer4d.pipeline import RunConfig

    shared = RunConfig.from_toml(config_file) if config_file is not None else {}
    if {"capture", "target"} & set(shared):
        raise InputError(f"{config_file}: a shared --config holds settings only (capture and target are per row)")
    rows = read_manifest(manifest, shared=shared)
    if only:
        wanted = [n.strip() for n in only.split(",") if n.strip()]
        missing = sorted(set(wanted) - {r.name for r in rows})
        if missing:
            raise InputError(f"--only: no row named {', '.join(missing)} in {manifest}")
        rows = [r for r in rows if r.name in wanted]
    limit = parse_memory(memory_limit)
    prepare_out(out)
    executor = make_executor(engine, scheduler=scheduler, workers=workers, memory_limit=limit)
    click.echo(f"batch: {len(rows)} row(s) on {executor.describe()} → {out}")
    try:
        with progress_bar("batch") as progress:
            finished = []

            def done(result: dict) -> None:
                finished.append(result)
                progress(len(finished), len(rows))
                detail = result["error"] if result["status"] == "error" else f"{float(result['seconds']):.1f} s"
                click.echo(f"  {result['name']}: {result['status']} ({detail})")

            def stage(name: str, stage: str, state: str) -> None:
                if state == "running":
                    click.echo(f"  {name}: {stage}…")

            results = run_batch(rows, out, executor, viewer=not no_viewer, on_done=done, on_stage=stage)
    finally:
        executor.close()
    counts = {status: sum(r["status"] == status for r in results) for status in ("done", "skipped", "error")}
    click.echo(f"{counts['done']} done, {counts['skipped']} skipped (unchanged), {counts['error']} error(s): "
               f"{out / 'batch.csv'}")  # fmt: skip
    if counts["error"]:
        raise click.exceptions.Exit(1)
