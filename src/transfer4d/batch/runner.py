"""Run a batch: every row is ``t4d run`` into ``OUT/<name>/`` (one task per row on the executor), and
``OUT/batch.csv`` says how each went.

A row is resumable like ``t4d run``: its stages' settings hashes decide what reruns, so a finished row is
"skipped" in seconds and a failed one is tried again. A row's error (a user mistake in its capture, or a bug) is
caught in the task and recorded as one line; its output of the run goes to ``OUT/<name>/batch.log``.

Stage-level progress: a row's task writes the stage it is in to ``OUT/<name>/batch_progress.json`` (rows run in
other processes, or on other machines of a Dask cluster that share OUT), and ``run_batch`` watches those files.
"""

from __future__ import annotations

import contextlib
import csv
import io
import logging
import os
import resource
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path

from transfer4d.artefacts import atomic_path, read_json, write_json
from transfer4d.batch.manifest import BatchRow
from transfer4d.errors import InputError

log = logging.getLogger(__name__)

BATCH_CSV = "batch.csv"
ROW_LOG = "batch.log"
ROW_PROGRESS = "batch_progress.json"
#: (column, stage, metric) of batch.csv, after name, status, seconds, peak memory and error.
METRIC_COLUMNS = (
    ("frames", "track", "frames"),
    ("iou_mean", "track", "iou_mean"),
    ("track_err_rel", "track", "track_err_rel"),
    ("joints", "skeleton", "joints"),
    ("re_rel", "skeleton", "re_rel"),
    ("joints_embedded_pct", "transfer", "joints_embedded_pct"),
    ("stretch_p99_worst", "transfer", "stretch_p99_worst"),
)
COLUMNS = ("name", "status", "seconds", "peak_mb", "error", "capture", "target", *(c for c, _, _ in METRIC_COLUMNS))


class PeakMemory:
    """Peak resident memory (MB) of this process while the block runs, sampled every 50 ms (a worker process
    outlives its tasks, so its lifetime peak ``ru_maxrss`` would not be the row's)."""

    def __init__(self):
        self.peak_mb = 0.0
        self._stop = threading.Event()

    @staticmethod
    def _rss_mb() -> float:
        try:
            with open("/proc/self/statm") as fh:
                return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
        except OSError:  # not Linux: the process's lifetime peak is the best there is
            return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    def _sample(self):
        while not self._stop.wait(0.05):
            self.peak_mb = max(self.peak_mb, self._rss_mb())

    def __enter__(self):
        self.peak_mb = self._rss_mb()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak_mb = max(self.peak_mb, self._rss_mb())


def _progress_writer(row_out: Path) -> Callable[[str, str], None]:
    started = time.perf_counter()

    def write(stage: str, state: str) -> None:
        with contextlib.suppress(OSError):  # progress is a courtesy: it must not fail the row
            write_json(row_out / ROW_PROGRESS, {"stage": stage, "state": state,
                                                "row_seconds": time.perf_counter() - started})  # fmt: skip

    return write


class ProgressWatcher:
    """Polls the running rows' ``batch_progress.json`` every ``interval_s`` and calls ``on_stage(row, stage,
    state)`` for each change; ``finished(row)`` stops watching a row."""

    def __init__(self, row_dirs: dict[str, Path], on_stage: Callable[[str, str, str], None], interval_s=0.5):
        self._dirs = dict(row_dirs)
        self._seen: dict[str, tuple] = {}
        self._on_stage, self._interval = on_stage, interval_s
        self._lock = threading.Lock()
        self._stop = threading.Event()
        for folder in self._dirs.values():  # an earlier batch's last state is not this one's
            with contextlib.suppress(OSError):
                (folder / ROW_PROGRESS).unlink(missing_ok=True)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def poll(self) -> None:
        with self._lock:
            for name, folder in list(self._dirs.items()):
                try:
                    state = read_json(folder / ROW_PROGRESS)
                    key = (state["stage"], state["state"])
                except (InputError, OSError, KeyError, TypeError):  # not written yet, or being replaced
                    continue
                if self._seen.get(name) != key:
                    self._seen[name] = key
                    self._on_stage(name, *key)

    def finished(self, name: str) -> None:
        with self._lock:
            self._dirs.pop(name, None)

    def _run(self) -> None:
        while not self._stop.wait(self._interval):
            self.poll()

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def run_row(task: tuple[BatchRow, str, bool]) -> dict:
    """One row, as a task: ``t4d run`` of it into ``out_root/<name>``; never raises (the error is the result)."""
    row, out_root, viewer = task
    from transfer4d.pipeline import run_pipeline

    config = row.config(Path(out_root))
    result = {"name": row.name, "capture": row.capture, "target": row.target, "error": ""}
    started = time.perf_counter()
    with PeakMemory() as memory:
        try:
            config.out.mkdir(parents=True, exist_ok=True)
            with open(config.out / ROW_LOG, "w") as log_file, contextlib.redirect_stdout(log_file), \
                    contextlib.redirect_stderr(log_file):  # fmt: skip
                outcomes = run_pipeline(
                    config, echo=lambda line: print(line, file=log_file), on_stage=_progress_writer(config.out)
                )
                if viewer:
                    from transfer4d.viewer.page import write_viewer

                    write_viewer(config.out)
            result["status"] = "skipped" if all(o.status == "skipped" for o in outcomes) else "done"
            metrics = {o.name: o.metrics for o in outcomes}
            for column, stage, key in METRIC_COLUMNS:
                result[column] = metrics.get(stage, {}).get(key, "")
        except InputError as exc:
            result.update(status="error", error=" ".join(str(exc).split()))
        except Exception as exc:  # noqa: BLE001 — a bug fails its row, not the batch; the traceback is kept
            result.update(status="error", error=f"{type(exc).__name__}: {exc} (traceback in {ROW_LOG})")
            with contextlib.suppress(OSError), open(config.out / ROW_LOG, "a") as log_file:
                traceback.print_exc(file=log_file)
    result.update(seconds=time.perf_counter() - started, peak_mb=memory.peak_mb)
    return result


def read_batch_csv(path: Path) -> dict[str, dict]:
    """The rows of an existing batch.csv by name ({} when there is none or it is unreadable)."""
    try:
        with open(path, newline="") as fh:
            return {row["name"]: row for row in csv.DictReader(fh) if row.get("name")}
    except (OSError, csv.Error, KeyError, UnicodeDecodeError):
        return {}


def write_batch_csv(path: Path, results: list[dict]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for result in results:
        writer.writerow({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in result.items()})
    with atomic_path(path) as tmp:
        Path(tmp).write_text(buffer.getvalue())


def run_batch(
    rows: list[BatchRow],
    out: Path,
    executor,
    *,
    viewer: bool = True,
    on_done: Callable[[dict], None] | None = None,
    on_stage: Callable[[str, str, str], None] | None = None,
) -> list[dict]:
    """Run every row on ``executor`` (``batch.executor``); ``OUT/batch.csv`` is rewritten as each row finishes
    (an interrupted batch leaves the rows done so far), rows in manifest order.

    on_done  : called with each row's result as it finishes
    on_stage : called with (row, stage, "running" | "ran" | "skipped") as the rows' stages start and end
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    running = {r.name for r in rows}
    # rows of an earlier batch into this folder that are not run now keep their line (``--only`` runs a few)
    results: dict[str, dict] = {k: v for k, v in read_batch_csv(out / BATCH_CSV).items() if k not in running}
    order = [*results, *(r.name for r in rows)]
    tasks = [(row, str(out), viewer) for row in rows]
    watcher = ProgressWatcher({r.name: out / r.name for r in rows}, on_stage or (lambda *a: None))
    with watcher:
        _collect(executor.map_unordered(run_row, tasks), results, order, out, watcher, on_done)
    return [results[r.name] for r in rows]


def _collect(finished, results: dict, order: list[str], out: Path, watcher: ProgressWatcher, on_done) -> None:
    for (row, _, _), result in finished:
        if isinstance(result, BaseException):  # the task itself was lost: its worker died (out of memory?)
            result = {"name": row.name, "capture": row.capture, "target": row.target, "status": "error",
                      "error": f"worker lost ({type(result).__name__}: {result}); out of memory?",
                      "seconds": "", "peak_mb": ""}  # fmt: skip
        watcher.poll()  # the row's last stage change is reported before the row itself
        watcher.finished(row.name)
        results[row.name] = result
        write_batch_csv(out / BATCH_CSV, [results[name] for name in order if name in results])
        if on_done is not None:
            on_done(result)
