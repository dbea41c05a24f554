"""t4d batch: manifests, the two executors, resumable rows, one failing row among others."""

import csv
import tomllib

import numpy as np
import pytest

from conftest import write_capture_with_truth
from transfer4d.batch import PoolExecutor, make_executor, read_manifest, run_batch
from transfer4d.batch.executor import dask_available, parse_memory
from transfer4d.cli import main
from transfer4d.errors import InputError

requires_dask = pytest.mark.skipif(not dask_available(), reason="Dask (transfer4d[cluster]) is not installed")


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    """Two tiny synthetic captures with truth and one broken capture (a depth 'PNG' that is not one)."""
    from transfer4d.synth.capture import make_synthetic_capture

    root = tmp_path_factory.mktemp("batch")
    for name, seed in (("walk0", 0), ("walk1", 1)):
        capture, gt = make_synthetic_capture(frames=3, vertices=3000, image_size=(144, 160), noise="none", seed=seed)
        write_capture_with_truth(root / name, capture, gt)
    (root / "broken" / "depth").mkdir(parents=True)
    (root / "broken" / "depth" / "0.png").write_bytes(b"not a png")
    np.savetxt(root / "broken" / "intrinsics.txt", np.array([[100.0, 0, 80], [0, 100.0, 72], [0, 0, 1]]))
    manifest = root / "manifest.toml"
    manifest.write_text(
        '[track]\nmetrics = true\n\n'
        '[[row]]\ncapture = "walk0"\ntarget = "gt"\n\n'
        '[[row]]\ncapture = "walk1"\ntarget = "gt"\ntrack = { sigma = 0.06 }\n\n'
        '[[row]]\nname = "bad"\ncapture = "broken"\ntarget = "gt"\n'
    )  # fmt: skip
    return root, manifest


def test_manifest_toml_and_csv(captures, tmp_path):
    root, manifest = captures
    rows = read_manifest(manifest, shared={"skeleton": {"baseline": False}, "track": {"metrics": False}})
    assert [r.name for r in rows] == ["walk0", "walk1", "bad"]
    assert rows[0].capture == str(root / "walk0") and rows[0].target == "gt"
    assert rows[1].stages["track"] == {"metrics": True, "sigma": 0.06}  # the manifest's shared over --config's
    assert rows[0].stages["skeleton"] == {"baseline": False}
    table = tmp_path / "m.csv"
    table.write_text("capture,target,track.sigma,track.remove_planes\n/data/a,gt,0.05,false\nb,mesh.obj,,\n")
    a, b = read_manifest(table)
    assert a.name == "a" and a.stages["track"] == {"sigma": 0.05, "remove_planes": False}
    assert b.capture == str(tmp_path / "b") and b.target == str(tmp_path / "mesh.obj") and b.stages["track"] == {}


@pytest.mark.parametrize(
    "text, message",
    [
        ('[[row]]\ncapture = "a"\n', "`target` must be given"),
        ('[[row]]\ncapture = "a"\ntarget = "gt"\ntrack = { sigmaa = 1 }\n', r"row 1 \[track\].*sigmaa"),
        ('[[row]]\ncapture = "a"\ntarget = "gt"\n[[row]]\ncapture = "x/a"\ntarget = "gt"\n', "repeated: a"),
        ('[[row]]\ncapture = "a"\ntarget = "gt"\nname = "../up"\n', "names a folder"),
        ('[[row]]\ncapture = "a"\ntarget = "gt"\ncolour = 1\n', "unknown key"),
        ("[tracking]\nsigma = 1\n", "unknown section"),
        ("", "no rows"),
        ("[[row]\n", "invalid TOML"),
    ],
)
def test_manifest_mistakes_are_one_line_naming_the_file(tmp_path, text, message):
    path = tmp_path / "m.toml"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        read_manifest(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def _statuses(results):
    return {r["name"]: r["status"] for r in results}


def _run_twice(executor, captures, out):
    """The batch, then a rerun after the broken capture was repaired: finished rows skip, the broken one runs."""
    root, manifest = captures
    rows = read_manifest(manifest)
    events: list[tuple] = []
    first = run_batch(
        rows, out, executor, viewer=False, on_stage=lambda *e: events.append(e), on_done=lambda r: events.append(r)
    )
    assert _statuses(first) == {"walk0": "done", "walk1": "done", "bad": "error"}
    # stage-level progress: each row's stage changes come before the row's result, the last one is where it ended
    for name, last in (("walk0", ("transfer", "ran")), ("walk1", ("transfer", "ran")), ("bad", ("track", "running"))):
        done_at = next(i for i, e in enumerate(events) if isinstance(e, dict) and e["name"] == name)
        stages = [e[1:] for e in events[:done_at] if isinstance(e, tuple) and e[0] == name]
        assert stages and stages[-1] == last, (name, stages)
        assert not any(isinstance(e, tuple) and e[0] == name for e in events[done_at:])
    bad = next(r for r in first if r["name"] == "bad")
    assert "0.png: unreadable image" in bad["error"] and "\n" not in bad["error"]
    with open(out / "batch.csv", newline="") as fh:
        table = {row["name"]: row for row in csv.DictReader(fh)}
    assert table["walk0"]["status"] == "done" and float(table["walk0"]["iou_mean"]) > 0.9
    assert float(table["walk1"]["peak_mb"]) > 50 and float(table["walk1"]["seconds"]) > 0
    assert tomllib.loads((out / "walk1" / "config.toml").read_text())["track"]["sigma"] == 0.06
    repaired = [r if r.name != "bad" else type(r)("bad", str(root / "walk0"), "gt", r.stages) for r in rows]
    events.clear()
    second = run_batch(repaired, out, executor, viewer=False, on_stage=lambda *e: events.append(e))
    assert _statuses(second) == {"walk0": "skipped", "walk1": "skipped", "bad": "done"}
    assert ("walk0", "transfer", "skipped") in events and ("bad", "transfer", "ran") in events


def test_batch_on_the_process_pool(captures, tmp_path):
    _run_twice(PoolExecutor(workers=2), captures, tmp_path / "out")


@requires_dask
def test_batch_on_a_local_dask_cluster(captures, tmp_path):
    executor = make_executor("dask", workers=2, memory_limit=parse_memory("3GB"))
    try:
        assert "LocalCluster, 2 worker(s), 3.0 GB each" in executor.describe()
        _run_twice(executor, captures, tmp_path / "out")
    finally:
        executor.close()


def test_cli_batch_exit_status_only_and_errors(captures, tmp_path, capsys):
    _, manifest = captures
    out = tmp_path / "out"
    assert main(["batch", str(manifest), "-o", str(out), "--engine", "pool", "--only", "bad", "--no-viewer"]) == 1
    printed = capsys.readouterr().out
    assert "bad: error" in printed and "0 done, 0 skipped (unchanged), 1 error(s)" in printed
    assert "bad: track…" in printed  # the stage it was in
    assert main(["batch", str(manifest), "-o", str(out), "--only", "nope"]) == 2
    assert main(["batch", str(manifest), "-o", str(out), "--engine", "pool", "--scheduler", "tcp://h:1"]) == 2
    assert main(["batch", str(manifest), "-o", str(out), "--memory-limit", "lots"]) == 2
    assert "--memory-limit must be a size" in capsys.readouterr().err


def test_memory_sizes():
    assert parse_memory("8GB") == 8 * 10**9 and parse_memory("1.5GiB") == 3 * 2**29 and parse_memory("2KiB") == 2048
    assert parse_memory(None) is None
    with pytest.raises(InputError):
        parse_memory("0")


def test_pool_fallback_without_dask_says_how_to_get_it(monkeypatch, caplog):
    import transfer4d.batch.executor as executor_module

    monkeypatch.setattr(executor_module, "dask_available", lambda: False)
    executor = make_executor("auto", workers=1)
    assert executor.name == "pool" and "transfer4d[cluster]" in caplog.text
    with pytest.raises(InputError, match=r"transfer4d\[cluster\]"):
        make_executor("dask")


def test_a_task_that_kills_its_process_fails_alone():
    """A row whose worker dies (as out of memory would) is an error; the others finish."""
    results = dict(PoolExecutor(workers=2).map_unordered(_die_on_two, [1, 2, 3]))
    assert results[1] == 2 and results[3] == 6 and isinstance(results[2], BaseException)


def _die_on_two(x):
    import os

    if x == 2:
        os._exit(9)
    return 2 * x


@requires_dask
def test_a_row_over_its_dask_memory_limit_fails_alone():
    executor = make_executor("dask", workers=2, memory_limit=parse_memory("700MB"))
    try:
        results = dict(executor.map_unordered(_hog_on_two, [1, 2, 3]))
    finally:
        executor.close()
    assert results[1] == 2 and results[3] == 6
    assert isinstance(results[2], BaseException) and "KilledWorker" in type(results[2]).__name__


def _hog_on_two(x):
    import time

    if x == 2:
        hog = np.ones(int(2e8))  # 1.6 GB, past the worker's limit: its nanny restarts it
        time.sleep(5)
        return float(hog[0])
    return 2 * x


def test_path_settings_are_relative_to_the_manifest(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text(
        '[track]\nbackground = "empty"\n\n[[row]]\ncapture = "a"\ntarget = "gt"\ntrack = { intrinsics = "/k.txt" }\n'
    )
    (row,) = read_manifest(path)
    assert row.stages["track"] == {"background": str(tmp_path / "empty"), "intrinsics": "/k.txt"}
