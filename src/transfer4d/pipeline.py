"""``t4d run``: the stages in order, each one its own subcommand run in-process with resolved settings.

Why through the subcommands: a stage's flags are its settings, and the subcommand already validates them,
reads its inputs and writes its artefacts atomically. The pipeline adds what a whole run needs:
- settings from a TOML file and/or flags, resolved against every option's default and saved to OUT/config.toml;
- a settings hash per stage (stage settings + a fingerprint of its inputs, chained through upstream hashes),
  stored in the stage's ``*_metrics.json``; an unchanged stage whose artefacts exist is skipped;
- ``--from STAGE`` to force a restart there; a summary table; OUT/run.json with metrics, timings, memory, versions.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import logging
import math
import platform
import resource
import sys
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import click

from transfer4d import __version__
from transfer4d.artefacts import read_json, remove_stale_temporaries, write_json
from transfer4d.errors import ArtefactError, InputError

log = logging.getLogger(__name__)

STAGE_ORDER = ("track", "skeleton", "transfer")


@dataclass(frozen=True)
class StageSpec:
    """A pipeline stage: its subcommand, the options the pipeline sets itself, and its artefacts."""

    name: str
    module: str
    plumbing: tuple[str, ...]  # option names set by the pipeline, not by the user's settings
    artefacts: tuple[str, ...]
    key_metrics: tuple[str, ...]

    @property
    def command(self) -> click.Command:
        return importlib.import_module(self.module).command


STAGES = {
    "track": StageSpec(
        "track",
        "transfer4d.commands.track",
        ("capture_path", "out"),
        ("track.npz", "track_metrics.json"),
        ("frames", "vertices", "nodes", "seconds_per_frame", "iou_mean", "track_err_rel"),
    ),
    "skeleton": StageSpec(
        "skeleton",
        "transfer4d.commands.skeleton",
        ("out", "from_gt", "source_frame"),
        ("skeleton.npz", "skeleton.bvh", "skeleton_metrics.json"),
        ("joints", "bones", "re_rel", "re_rel_ssdr_only", "p2p_rel", "joint_err_rel"),
    ),
    "transfer": StageSpec(
        "transfer",
        "transfer4d.commands.transfer",
        ("out", "target", "output", "from_gt", "source_frame"),
        ("result.glb", "transfer_metrics.json"),
        ("joints_embedded_pct", "stretch_p99_worst", "re_rel", "lpe_rel", "lpe_rel_seen"),
    ),
}


def _flag_name(option: click.Option) -> str:
    """Config key of an option: its longest positive flag without dashes (``--max-edge`` → ``max_edge``)."""
    return max(option.opts, key=len).lstrip("-").replace("-", "_")


def stage_options(spec: StageSpec) -> dict[str, click.Option]:
    """User-settable options of a stage, by config key."""
    return {
        _flag_name(p): p
        for p in spec.command.params
        if isinstance(p, click.Option) and p.name not in spec.plumbing and p.name != "help"
    }


def _check_setting_type(stage: str, key: str, option: click.Option, value) -> None:
    """A setting from a config file has the option's type exactly: true/false for a flag, a whole number for an
    integer, a finite number for a float (click alone would take "no" as true and 1.7 as 1)."""
    where = f"[{stage}] {key}"
    if option.is_flag:
        if not isinstance(value, bool):
            raise InputError(f"{where}: must be true or false, got {value!r}")
        return
    kind = getattr(option.type, "name", "")
    if isinstance(value, list | tuple) and kind != "ROW,COL":
        raise InputError(f"{where}: must be a single value, got the list {value!r}")
    if isinstance(option.type, click.Path | click.Choice) and not isinstance(value, str):
        what = "a path (a string)" if isinstance(option.type, click.Path) else "one of the choices (a string)"
        raise InputError(f"{where}: must be {what}, got {value!r}")
    if isinstance(value, bool) and kind in ("integer", "float", "integer range", "float range"):
        raise InputError(f"{where}: must be a number, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"{where}: must be a finite number, got {value!r}")
    if kind in ("integer", "integer range") and isinstance(value, float) and not value.is_integer():
        raise InputError(f"{where}: must be a whole number, got {value!r}")


def resolve_settings(spec: StageSpec, overrides: dict) -> dict:
    """Every user-settable option of ``spec`` with its value (override, else default); unknown keys are errors."""
    options = stage_options(spec)
    unknown = sorted(set(overrides) - set(options))
    if unknown:
        raise InputError(
            f"[{spec.name}] unknown setting(s) {', '.join(unknown)}; known: {', '.join(options)}"
        )
    ctx = click.Context(spec.command)
    resolved = {}
    for key, option in options.items():
        if key in overrides:
            _check_setting_type(spec.name, key, option, overrides[key])
        value = overrides[key] if key in overrides else option.get_default(ctx, call=True)
        if not isinstance(value, str | int | float | bool | Path | tuple | list | None):
            value = None  # click's "unset" sentinel
        if value is not None and option.type is not None and not option.is_flag:
            try:
                value = option.type.convert(value, option, None)
            except click.BadParameter as exc:
                raise InputError(f"[{spec.name}] {key}: {exc.message}") from None
            except (TypeError, ValueError, OSError) as exc:  # a value of a type the option's converter cannot take
                raise InputError(f"[{spec.name}] {key}: not a valid value ({value!r}: {exc})") from None
        resolved[key] = str(value) if isinstance(value, Path) else value
    return resolved


def settings_to_args(spec: StageSpec, settings: dict) -> list[str]:
    """CLI arguments that reproduce ``settings`` for the stage's subcommand."""
    options = stage_options(spec)
    args: list[str] = []
    for key, value in settings.items():
        option = options[key]
        if value is None:
            continue
        if option.is_flag:
            if option.secondary_opts:  # --x/--no-x
                args.append(max(option.opts, key=len) if value else max(option.secondary_opts, key=len))
            elif value:
                args.append(max(option.opts, key=len))
        elif isinstance(value, tuple | list):  # ROW,COL
            args += [max(option.opts, key=len), ",".join(str(v) for v in value)]
        else:
            args += [max(option.opts, key=len), str(value)]
    return args


def fingerprint(path: Path) -> list:
    """Cheap identity of an input file or folder tree: (relative name, size, mtime) of every file."""
    path = Path(path)
    if path.is_file():
        st = path.stat()
        return [[path.name, st.st_size, st.st_mtime_ns]]
    if not path.exists():
        return []
    return [
        [str(p.relative_to(path)), p.stat().st_size, p.stat().st_mtime_ns]
        for p in sorted(path.rglob("*"))
        if p.is_file()
    ]


def stage_hash(name: str, settings: dict, inputs: list) -> str:
    blob = json.dumps(
        {"stage": name, "settings": settings, "inputs": inputs, "version": __version__},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _stored_hash(out: Path, spec: StageSpec) -> str | None:
    if not all((out / a).is_file() for a in spec.artefacts):
        return None
    try:
        return read_json(out / f"{spec.name}_metrics.json").get("settings_hash")
    except ArtefactError:
        return None


def _versions() -> dict:
    versions = {
        "transfer4d": __version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
    }
    for module in ("numpy", "scipy", "trimesh", "numba", "pygel3d", "igl", "pygltflib"):
        try:
            versions[module] = getattr(importlib.import_module(module), "__version__", "?")
        except Exception:  # noqa: BLE001 — a missing optional module is just reported as such
            versions[module] = "not installed"
    return versions


@dataclass
class RunConfig:
    """A run: capture, target, output folder and the per-stage setting overrides."""

    capture: Path
    target: str
    out: Path
    stages: dict[str, dict] = field(default_factory=dict)

    @classmethod
    def from_toml(cls, path: Path) -> dict:
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise InputError(f"{path}: config file not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"{path}: invalid TOML ({exc})") from None
        unknown = sorted(set(data) - {"capture", "target", *STAGE_ORDER})
        if unknown:
            raise InputError(f"{path}: unknown section(s) or key(s) {', '.join(unknown)}")
        for name in STAGE_ORDER:
            if name in data and not isinstance(data[name], dict):
                raise InputError(f"{path}: [{name}] must be a table of settings, got {name} = {data[name]!r}")
        for key in ("capture", "target"):
            if key in data and not isinstance(data[key], str):
                raise InputError(f"{path}: {key} must be a path (a string), got {data[key]!r}")
        return data


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(str(value))  # a JSON string is a valid TOML basic string


def write_config_toml(path: Path, config: RunConfig, resolved: dict[str, dict]) -> None:
    """OUT/config.toml: the fully resolved settings (``null`` defaults are written as comments)."""
    lines = [
        "# transfer4d run settings (resolved); rerun with: t4d run --config config.toml",
        "",
        f"capture = {_toml_value(config.capture)}",
        f"target = {_toml_value(config.target)}",
    ]
    for stage, settings in resolved.items():
        lines += ["", f"[{stage}]"]
        for key, value in settings.items():
            lines.append(
                f"# {key} = (default: automatic)" if value is None else f"{key} = {_toml_value(value)}"
            )
    path.write_text("\n".join(lines) + "\n")


@dataclass
class StageOutcome:
    name: str
    status: str  # "ran" | "skipped"
    seconds: float
    metrics: dict


def run_pipeline(
    config: RunConfig,
    *,
    from_stage: str | None = None,
    echo: Callable[[str], None] = click.echo,
    on_stage: Callable[[str, str], None] | None = None,
) -> list[StageOutcome]:
    """Run (or skip) every stage; returns what happened per stage. Writes config.toml and run.json.

    on_stage : called with (stage, "running" | "ran" | "skipped") as each stage starts and ends
    """
    note = on_stage or (lambda stage, state: None)
    if from_stage is not None and from_stage not in STAGE_ORDER:
        raise InputError(f"--from must be one of {', '.join(STAGE_ORDER)}, got {from_stage!r}")
    if not config.capture.exists():
        raise InputError(f"{config.capture}: no such capture")
    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    for stale in remove_stale_temporaries(out):
        log.info("removed %s (left by an interrupted run)", stale.name)
    resolved = {name: resolve_settings(STAGES[name], config.stages.get(name, {})) for name in STAGE_ORDER}
    write_config_toml(out / "config.toml", config, resolved)
    forced = STAGE_ORDER.index(from_stage) if from_stage else len(STAGE_ORDER)
    target_path = Path(config.target)
    inputs = {"track": fingerprint(config.capture)}
    if resolved["track"].get("background"):  # an empty-scene recording is an input of the track stage too
        inputs["track"] = inputs["track"] + fingerprint(Path(resolved["track"]["background"]))
    outcomes: list[StageOutcome] = []
    upstream = ""
    started = time.perf_counter()
    for index, name in enumerate(STAGE_ORDER):
        spec = STAGES[name]
        stage_inputs = inputs.get(name, []) + [upstream]
        if name == "transfer":
            stage_inputs.append(config.target if config.target == "gt" else fingerprint(target_path))
        digest = stage_hash(name, resolved[name], stage_inputs)
        if index < forced and _stored_hash(out, spec) == digest:
            metrics = read_json(out / f"{name}_metrics.json")
            outcomes.append(StageOutcome(name, "skipped", 0.0, metrics))
            echo(f"{name}: unchanged, skipped (settings hash {digest})")
            note(name, "skipped")
            upstream = digest
            continue
        forced = min(forced, index)  # everything after a rerun stage reruns too
        # The settings hash is the stage's commit mark: drop it (here and downstream) before any artefact is
        # replaced and write it back only once all of them are, so an interrupted rerun is never "unchanged".
        for later in STAGE_ORDER[index:]:
            (out / f"{later}_metrics.json").unlink(missing_ok=True)
        args = _plumbing_args(name, config) + settings_to_args(spec, resolved[name])
        log.info("t4d %s %s", name, " ".join(args))
        note(name, "running")
        t0 = time.perf_counter()
        spec.command.main(args=args, prog_name=f"t4d {name}", standalone_mode=False)
        seconds = time.perf_counter() - t0
        metrics_path = out / f"{name}_metrics.json"
        metrics = read_json(metrics_path)
        metrics["settings_hash"] = digest
        write_json(metrics_path, metrics)
        outcomes.append(StageOutcome(name, "ran", seconds, metrics))
        note(name, "ran")
        upstream = digest
    _write_run_json(out, config, resolved, outcomes, time.perf_counter() - started)
    return outcomes


def _plumbing_args(name: str, config: RunConfig) -> list[str]:
    out = str(config.out)
    if name == "track":
        return [str(config.capture), "--out", out]
    if name == "skeleton":
        return [out]
    return [out, "--target", config.target, "--output", str(config.out / "result.glb")]


def _write_run_json(
    out: Path, config: RunConfig, resolved: dict, outcomes: list[StageOutcome], total_s: float
):
    write_json(
        out / "run.json",
        {
            "capture": str(config.capture),
            "target": config.target,
            "settings": resolved,
            "stages": {
                o.name: {"status": o.status, "seconds": o.seconds, "metrics": o.metrics} for o in outcomes
            },
            "total_seconds": total_s,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "versions": _versions(),
            "command": sys.argv,
        },
    )


def summary_rows(outcomes: list[StageOutcome]) -> list[tuple[str, str, str, str]]:
    """(stage, status, seconds, key metrics) per stage, for the end-of-run table."""
    rows = []
    for o in outcomes:
        shown = []
        for key in STAGES[o.name].key_metrics:
            value = o.metrics.get(key)
            if isinstance(value, float):
                shown.append(f"{key} {value:.4g}")
            elif value is not None:
                shown.append(f"{key} {value}")
        seconds = o.metrics.get("seconds")
        seconds_text = f"{o.seconds:.1f}" if o.status == "ran" else "skipped"
        if isinstance(seconds, int | float) and o.status == "skipped":
            seconds_text = f"skipped ({seconds:.1f} before)"
        rows.append((o.name, o.status, seconds_text, ", ".join(shown)))
    return rows
