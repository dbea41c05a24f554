"""One benchmark sequence's job, and the process pool that runs a suite.

Per synthetic sequence, under ``BENCH/seq/<name>/``:

1. ``capture/`` and ``target/`` — ``t4d synth`` (the source capture with ``gt.npz``) and ``t4d synth
--target-of``
   (the cross-creature target with its own GT animation), each in a subprocess so that rendering memory does not
   count in the pipeline's peak;
2. ``run/`` — the pipeline (:func:`transfer4d.pipeline.run_pipeline`) with the main solver and the cross target;
   its transfer metrics are kept as ``run/transfer_cross_metrics.json``;
3. self-transfer: ``t4d transfer run --target gt`` → ``run/transfer_self_metrics.json`` (``run/
   transfer_metrics.json`` is then restored to the cross transfer that ``run.json`` describes);
4. ``gtskel/`` — the GT-skeleton upper bound for embedding: ``t4d transfer gtskel --from-gt capture --target
   target/mesh.obj``;
5. ``sgd/`` — the reference optimiser, ``t4d track capture --solver sgd`` on the first ``sgd_frames`` frames; the
   comparison with the main solver uses the same frames of both: errors from the per-frame errors of both runs,
   seconds per frame from a main-solver run on those frames alone (``gn_same_frames/``, ``--no-metrics``).

An ``.anime`` sequence does steps 1 (``--from-anime``), track + skeleton of 2, and 5. Every sequence runs in its
own worker process (``max_tasks_per_child=1``: a fresh process, so its peak memory is its own). A failing step is
recorded in the row (``status`` = ``failed`` when the main pipeline did not finish, ``partial`` when only a
comparison failed), with its error, and the suite goes on.
"""

from __future__ import annotations

import contextlib
import logging
import resource
import shutil
import subprocess
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import numpy as np

from transfer4d.artefacts import read_json, write_json
from transfer4d.bench.suites import SequenceSpec
from transfer4d.metrics.transfer import load_transfer_metrics

log = logging.getLogger(__name__)

ROW_FILE = "bench_row.json"


class StepError(RuntimeError):
    """A benchmark step failed; the message names the step."""


def _synth(args: list[str], log_file: Path) -> float:
    """Run ``t4d synth ARGS`` in a subprocess; returns its wall seconds; StepError with its stderr tail."""
    t0 = time.perf_counter()
    with open(log_file, "a") as fh:
        fh.write(f"$ t4d synth {' '.join(args)}\n")
        fh.flush()
        proc = subprocess.run(
            [sys.executable, "-m", "transfer4d.cli", "-q", "synth", *args],
            stdout=fh,
            stderr=subprocess.PIPE,
            text=True,
            check=False,
        )
        fh.write(proc.stderr)
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or [f"exit status {proc.returncode}"]
        raise StepError(f"synth: {tail[0]}")
    return time.perf_counter() - t0


def _stage(name: str, args: list[str]) -> None:
    from transfer4d.pipeline import STAGES

    STAGES[name].command.main(args=args, prog_name=f"t4d {name}", standalone_mode=False)


def _settings_args(stage: str, pairs: tuple) -> list[str]:
    from transfer4d.pipeline import STAGES, settings_to_args

    return settings_to_args(STAGES[stage], dict(pairs))


def _tracked_iou(track: dict) -> float | None:
    """Mean IoU over the frames other than the source frame (the source mesh is that frame's pixels: its IoU is
    ≈ 1 and says nothing of the tracking; for a pair of frames this is the tracked frame's IoU)."""
    per_frame = track.get("iou_per_frame") or []
    source = track.get("source_frame")
    tracked = [v for t, v in enumerate(per_frame) if t != source and v is not None]
    return float(np.mean(tracked)) if tracked else None


def _f(d: dict | None, key: str):
    """A scalar metric (float/int/str) from a metrics dict, or None."""
    if not d:
        return None
    value = d.get(key)
    return value if isinstance(value, int | float | str) and not isinstance(value, bool) else None


def _mean(values) -> float | None:
    arr = np.asarray([v for v in values if v is not None], dtype=np.float64)
    return float(arr.mean()) if arr.size else None


def _ratio(a, b) -> float | None:
    return float(a) / float(b) if a is not None and b not in (None, 0) else None


def _transfer_fields(prefix: str, m) -> dict:
    """Bench columns of a ``metrics.transfer.TransferMetrics``."""
    gt = m.ground_truth
    return {
        f"{prefix}_pje": m.joints_embedded_pct,
        f"{prefix}_re_rel": None if gt is None else gt.re_rel,
        f"{prefix}_lpe_rel": None if gt is None else gt.lpe_rel,
        f"{prefix}_lpe_rel_seen": None if gt is None else gt.lpe_rel_seen,
        f"{prefix}_seen_area_pct": None if gt is None else gt.seen_area_pct,
        f"{prefix}_stretch_p99": m.plausibility.stretch_p99_worst,
        f"{prefix}_stretch_max": m.plausibility.stretch_max,
        f"{prefix}_s": m.total_seconds if m.seconds else None,
    }


def _real_transfers(spec: SequenceSpec, run_out: Path, row: dict, errors: list[str]) -> None:
    """The estimated skeleton onto each of ``spec.transfer_targets`` and onto the capture's own GT mesh (self):
    columns ``xfer_<target>_{pje,stretch_p99,stretch_max,s}``, ``xfer_<target>_mismatch`` and ``self_*``; each
    transfer's metrics kept as ``run/transfer_<target>_metrics.json``."""
    for path, mismatch in (*spec.transfer_targets, ("gt", False)):
        name = "self" if path == "gt" else f"xfer_{Path(path).stem}"
        label = "self" if path == "gt" else Path(path).stem
        try:
            _stage("transfer", [str(run_out), "--target", path, "--output", str(run_out / f"{label}.glb"), "--no-bvh"])
            kept = run_out / f"transfer_{label}_metrics.json"
            shutil.copyfile(run_out / "transfer_metrics.json", kept)
            fields = _transfer_fields(name, load_transfer_metrics(kept))
            row.update(fields if path == "gt" else {k: v for k, v in fields.items() if v is not None})
            if path != "gt":
                row[f"{name}_mismatch"] = bool(mismatch)
        except Exception as exc:  # noqa: BLE001 — recorded, the other targets go on
            errors.append(f"transfer onto {label}: {type(exc).__name__}: {exc}")


def _spec_fields(spec: SequenceSpec) -> dict:
    return {
        "name": spec.name,
        "kind": spec.kind,
        "family": spec.family,
        "preset": spec.preset or "",
        "motion": spec.motion,
        "target_preset": spec.target_preset or "",
        "frames": spec.frames,
        "yaw": spec.yaw,
        "step": spec.step,
        "color": spec.color,
        "image": f"{spec.width}x{spec.height}",
        "seed": spec.fixed_seed,
        "bear_scale": spec.bear_scale,
    }


def _synth_steps(spec: SequenceSpec, seq: Path, log_file: Path) -> tuple[Path, Path | None, float]:
    capture, target = seq / "capture", seq / "target"
    common = [
        "--frames", str(spec.frames), "--seed", str(spec.fixed_seed), "--noise", spec.noise,
        "--width", str(spec.width), "--height", str(spec.height), "--overwrite",
    ]  # fmt: skip
    if spec.kind == "capture":
        return Path(spec.capture_path), None, 0.0
    if spec.color:
        common.append("--color")
    if spec.kind == "anime":
        args = ["-o", str(capture), "--from-anime", str(spec.anime_path), *common]
        args += ["--step", str(spec.step), "--scale", str(spec.scale)]
        if spec.yaw is not None:
            args += ["--yaw", str(spec.yaw)]
        return capture, None, _synth(args, log_file)
    if spec.yaw is not None:
        common += ["--yaw", str(spec.yaw)]
    args = ["-o", str(capture), "--creature", spec.family, "--motion", spec.motion, *common]
    if spec.preset:
        args += ["--preset", spec.preset]
    if spec.vertices:
        args += ["--vertices", str(spec.vertices)]
    seconds = _synth(args, log_file)
    if spec.target_preset:
        targs = [
            "--target-of",
            str(capture),
            "--preset",
            spec.target_preset,
            "-o",
            str(target),
            "--overwrite",
        ]
        if spec.target_vertices:
            targs += ["--vertices", str(spec.target_vertices)]
        seconds += _synth(targs, log_file)
    return capture, (target if spec.target_preset else None), seconds


def _sequence_body(spec: SequenceSpec, seq: Path, row: dict, per_frame: dict, errors: list[str]) -> None:
    from transfer4d.pipeline import RunConfig, run_pipeline

    log_file = seq / "log.txt"
    t0 = time.perf_counter()
    capture, target, row["synth_s"] = _synth_steps(spec, seq, log_file)
    run_out = seq / "run"
    # --- main pipeline (main solver, cross target) ----------------------------------------------------------
    t1 = time.perf_counter()
    try:
        if spec.kind != "synth" or target is None:
            run_out.mkdir(parents=True, exist_ok=True)
            _stage("track", [str(capture), "--out", str(run_out), *_settings_args("track", spec.track)])
            if spec.skeleton_stage:
                _stage("skeleton", [str(run_out), *_settings_args("skeleton", spec.skeleton)])
        else:
            config = RunConfig(
                capture=capture,
                target=str(target / "mesh.obj"),
                out=run_out,
                stages={"track": dict(spec.track), "skeleton": dict(spec.skeleton)},
            )
            outcomes = run_pipeline(config, echo=log.info)
            row["track_stage_s"] = outcomes[0].seconds
            shutil.copyfile(run_out / "transfer_metrics.json", run_out / "transfer_cross_metrics.json")
    except Exception as exc:
        raise StepError(f"pipeline: {type(exc).__name__}: {exc}") from exc
    row["pipeline_s"] = time.perf_counter() - t1
    track = read_json(run_out / "track_metrics.json")
    skel = read_json(run_out / "skeleton_metrics.json") if spec.skeleton_stage else None
    cross = load_transfer_metrics(run_out / "transfer_cross_metrics.json") if target is not None else None
    row.update(
        vertices=_f(track, "vertices"),
        nodes=_f(track, "nodes"),
        iou_mean=_f(track, "iou_mean"),
        iou_tracked_mean=_tracked_iou(track),
        iou_oracle_mean=_f(track, "iou_oracle_mean"),
        iou_vs_oracle=_f(track, "iou_vs_oracle"),
        dic_mean=_f(track, "dic_mean"),
        track_err_rel=_f(track, "track_err_rel"),
        epe_last_m=_f(track, "epe_last_m"),
        epe_last_rel=_f(track, "epe_last_rel"),
        coverage_source=_f(track, "coverage_source"),
        coverage_final=_f(track, "coverage_final"),
        vertices_added=_f(track, "vertices_added"),
        track_err_rel_added=_f(track, "track_err_rel_added"),
        poor_frames=len(track.get("poor_frames") or []),
        distant_frames=len(track.get("distant_frames") or []),
        retried_frames=len(track.get("retried_frames") or []),
        feature_frames=len(track.get("feature_frames") or []),
        feature_kept_frames=sum(1 for name in track.get("strategy_per_frame") or [] if name == "features"),
        track_s=_f(track, "seconds"),
        track_s_per_frame=_f(track, "seconds_per_frame"),
        track_peak_mb=_f(track, "peak_rss_mb"),
        joints=_f(skel, "joints"),
        bones=_f(skel, "bones"),
        re_rel=_f(skel, "re_rel"),
        re_rel_ssdr_only=_f(skel, "re_rel_ssdr_only"),
        re_rel_skeletal=_f(skel, "re_rel_skeletal"),
        p2p_rel=_f(skel, "p2p_rel"),
        joint_err_rel=_f(skel, "joint_err_rel"),
        joints_inside_gt_pct=_f(skel, "joints_inside_gt_pct"),
        skeleton_s=_f(skel, "seconds"),
        skeleton_peak_mb=_f(skel, "peak_rss_mb"),
    )
    row["skel_vs_ssdr"] = _ratio(row["re_rel"], row["re_rel_ssdr_only"])
    row["skeletal_vs_ssdr"] = _ratio(row["re_rel_skeletal"], row["re_rel_ssdr_only"])
    per_frame["iou"] = list(track.get("iou_per_frame") or [])
    per_frame["iou_oracle"] = list(track.get("iou_oracle_per_frame") or [])
    per_frame["track_err_m"] = list(track.get("track_err_per_frame_m") or [])
    if cross is not None:
        row.update(_transfer_fields("cross", cross))
        steps = cross.seconds
        row["embed_s"] = steps.get("embed")
        row["weights_s"] = steps.get("weights")
        row["retarget_s"] = (
            None if not steps else float(steps.get("retarget", 0.0) + steps.get("export", 0.0))
        )
        row["transfer_peak_mb"] = cross.peak_rss_mb
        # --- self-transfer (target = the capture's own GT mesh) ---------------------------------------------
        try:
            _stage(
                "transfer",
                [str(run_out), "--target", "gt", "--output", str(run_out / "self.glb"), "--no-bvh"],
            )
            shutil.copyfile(run_out / "transfer_metrics.json", run_out / "transfer_self_metrics.json")
            row.update(_transfer_fields("self", load_transfer_metrics(run_out / "transfer_self_metrics.json")))
        except Exception as exc:  # noqa: BLE001 — recorded, the sequence goes on
            errors.append(f"self-transfer: {type(exc).__name__}: {exc}")
        finally:
            shutil.copyfile(run_out / "transfer_cross_metrics.json", run_out / "transfer_metrics.json")
        # --- GT-skeleton upper bound for embedding ----------------------------------------------------------
        gtskel = seq / "gtskel"
        try:
            gtskel.mkdir(parents=True, exist_ok=True)
            _stage(
                "transfer",
                [str(gtskel), "--from-gt", str(capture), "--target", str(target / "mesh.obj"),
                 "--output", str(gtskel / "cross.glb"), "--no-bvh"],
            )  # fmt: skip
            row.update(_transfer_fields("gtskel_cross", load_transfer_metrics(gtskel / "transfer_metrics.json")))
        except Exception as exc:  # noqa: BLE001
            errors.append(f"gt-skeleton transfer: {type(exc).__name__}: {exc}")
        row["pje_vs_gtskel"] = _ratio(row.get("cross_pje"), row.get("gtskel_cross_pje"))
    if spec.transfer_targets and spec.skeleton_stage:
        _real_transfers(spec, run_out, row, errors)
    # --- reference optimiser on the same capture ------------------------------------------------------------
    sgd_out = seq / "sgd"
    try:
        n = spec.sgd_frames or spec.frames
        args = [str(capture), "--out", str(sgd_out), "--solver", "sgd", "--frames", str(n)]
        _stage("track", args + _settings_args("track", spec.track + spec.sgd_track))
        sgd = read_json(sgd_out / "track_metrics.json")
        sgd_err = list(sgd.get("track_err_per_frame_m") or [])
        main_err = per_frame["track_err_m"][: len(sgd_err)]
        diag = _f(track, "bbox_diag_m")
        main_spf = _f(track, "seconds_per_frame")
        if n < spec.frames:
            # time the main solver on the same first n frames (errors: the main run's first n frames)
            same = seq / "gn_same_frames"
            args = [str(capture), "--out", str(same), "--solver", "gn", "--frames", str(n), "--no-metrics"]
            _stage("track", args + _settings_args("track", spec.track))
            main_spf = _f(read_json(same / "track_metrics.json"), "seconds_per_frame")
        row.update(
            main_s_per_frame_same_frames=main_spf,
            sgd_frames=_f(sgd, "frames"),
            sgd_s_per_frame=_f(sgd, "seconds_per_frame"),
            sgd_iou_mean=_f(sgd, "iou_mean"),
            sgd_track_err_rel=_ratio(_mean(sgd_err), diag),
            main_track_err_rel_same_frames=_ratio(_mean(main_err), diag),
        )
        row["sgd_time_ratio"] = _ratio(row["sgd_s_per_frame"], row["main_s_per_frame_same_frames"])
        row["sgd_err_ratio"] = _ratio(row["sgd_track_err_rel"], row["main_track_err_rel_same_frames"])
        per_frame["sgd_track_err_m"] = sgd_err
    except Exception as exc:  # noqa: BLE001
        errors.append(f"sgd track: {type(exc).__name__}: {exc}")
    row["total_s"] = time.perf_counter() - t0


def run_sequence(spec: SequenceSpec, bench_dir: Path) -> dict:
    """Run one benchmark sequence into ``bench_dir/seq/<name>/``; never raises for a failing step.

    Returns
    -------
    dict
        The result row: the spec's fields, ``status`` (``ok``/``partial``/``failed``), ``error`` and the metrics
        (None where not measured), plus ``per_frame`` (lists per frame: ``iou``, ``iou_oracle``, ``track_err_m``
        in metres, ``sgd_track_err_m``). Also written to ``seq/<name>/bench_row.json``.
    """
    seq = Path(bench_dir) / "seq" / spec.name
    seq.mkdir(parents=True, exist_ok=True)
    row: dict = {**_spec_fields(spec), "status": "ok", "error": ""}
    per_frame: dict = {}
    errors: list[str] = []
    handler = logging.FileHandler(seq / "log.txt")
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    old_level = root.level
    root.setLevel(logging.INFO)
    try:
        with (
            open(seq / "log.txt", "a") as out,
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(out),
        ):
            _sequence_body(spec, seq, row, per_frame, errors)
    except Exception as exc:  # noqa: BLE001 — a failing sequence is a row, not the end of the suite
        row["status"] = "failed"
        errors.insert(0, str(exc) if isinstance(exc, StepError) else f"{type(exc).__name__}: {exc}")
        (seq / "error.txt").write_text(traceback.format_exc())
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)
        handler.close()
    if errors and row["status"] == "ok":
        row["status"] = "partial"
    row["error"] = "; ".join(e.replace("\n", " ") for e in errors)
    row["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    row["per_frame"] = per_frame
    write_json(seq / ROW_FILE, row)
    return row


def _failed_row(spec: SequenceSpec, error: str) -> dict:
    return {**_spec_fields(spec), "status": "failed", "error": error, "per_frame": {}}


def _run_sequence_task(task: tuple[SequenceSpec, Path]) -> dict:
    return run_sequence(*task)


def run_suite(
    specs: list[SequenceSpec],
    bench_dir: Path,
    *,
    jobs: int = 1,
    executor=None,
    on_done: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Run every sequence on ``executor`` (``batch.executor``; default: a local pool of ``jobs`` processes, a
    fresh one per sequence); rows in ``specs`` order. A sequence whose worker dies (killed, out of memory) gets a
    ``failed`` row; the others go on."""
    from transfer4d.batch.executor import PoolExecutor

    bench_dir = Path(bench_dir)
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError("benchmark sequence names must be unique")
    executor = executor or PoolExecutor(workers=jobs)
    rows: dict[str, dict] = {}
    for (spec, _), row in executor.map_unordered(_run_sequence_task, [(spec, bench_dir) for spec in specs]):
        if isinstance(row, BaseException):
            row = _failed_row(spec, f"worker: {type(row).__name__}: {row}")
        rows[spec.name] = row
        if on_done is not None:
            on_done(row)
    return [rows[s.name] for s in specs]
