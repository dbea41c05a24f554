"""``t4d run CAPTURE --target MESH -o OUT``: track → skeleton → transfer → viewer, resumable."""

from __future__ import annotations

from pathlib import Path

import click

from transfer4d.commands._common import POSITIVE, POSITIVE_INT, SOURCE_FRAME, out_option, prepare_out
from transfer4d.errors import InputError
from transfer4d.pipeline import STAGE_ORDER, RunConfig, run_pipeline, summary_rows

# Flags of `t4d run` that are shortcuts for the stage settings that matter most on real data.
SHORTCUTS = {
    "solver": "track",
    "frames": "track",
    "source_frame": "track",
    "near": "track",
    "far": "track",
    "remove_planes": "track",
    "background": "track",
    "pick": "track",
    "sigma": "track",
    "intrinsics": "track",
    "depth_scale": "track",
    "fps": "track",
    "rotate": "transfer",
    "up": "transfer",
    "keep_largest": "transfer",
    "rest_frame": "transfer",
}


def print_summary(outcomes, out: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"t4d run → {out}")
    for column in ("stage", "status", "seconds", "key metrics"):
        table.add_column(column)
    for row in summary_rows(outcomes):
        table.add_row(*row)
    Console(stderr=False).print(table)


def with_shortcuts(stages: dict[str, dict], shortcuts: dict) -> dict[str, dict]:
    """The stage settings with the run's shortcut flags over them; a flag not given (None) leaves the config
    file's value, or the default. Every shortcut is named after its stage's setting."""
    merged = {name: dict(settings) for name, settings in stages.items()}
    for key, value in shortcuts.items():
        if value is not None:
            merged[SHORTCUTS[key]][key] = value
    return merged


def execute_run(
    capture: Path | None,
    target: str | None,
    out: Path,
    *,
    config_file: Path | None,
    from_stage: str | None,
    shortcuts: dict,
    viewer: bool = True,
) -> list:
    """Resolve the run's settings (config file, then flags) and run it; returns the stage outcomes."""
    data = RunConfig.from_toml(config_file) if config_file is not None else {}
    capture = capture or (Path(data["capture"]) if "capture" in data else None)
    target = target or data.get("target")
    if capture is None:
        raise InputError("no CAPTURE given (argument or `capture = ...` in --config)")
    if target is None:
        raise InputError("no target mesh given (--target MESH, 'gt', or `target = ...` in --config)")
    stages = with_shortcuts({name: data.get(name, {}) for name in STAGE_ORDER}, shortcuts)
    config = RunConfig(capture=Path(capture), target=str(target), out=out, stages=stages)
    prepare_out(out)
    outcomes = run_pipeline(config, from_stage=from_stage)
    if viewer:
        from transfer4d.viewer.page import write_viewer

        write_viewer(out)
    return outcomes


@click.command("run")
@click.argument("capture", type=click.Path(path_type=Path), required=False)
@click.option(
    "--target", default=None, help="Target mesh (OBJ/PLY/OFF/STL/GLB/GLTF) or 'gt' (self-transfer)."
)
@out_option("Output folder for every stage's artefacts, result.glb and index.html.")
@click.option(
    "--config",
    "config_file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="TOML file with capture, target and [track]/[skeleton]/[transfer] settings.",
)
@click.option(
    "--from",
    "from_stage",
    type=click.Choice(STAGE_ORDER),
    default=None,
    help="Rerun from this stage even if its settings are unchanged.",
)
@click.option("--solver", type=click.Choice(["gn", "sgd"]), default=None, help="Tracking solver.")
@click.option("--frames", type=POSITIVE_INT, default=None, help="Use only the first N frames.")
@click.option(
    "--source-frame",
    type=SOURCE_FRAME,
    default=None,
    help="Frame that becomes the source mesh, or 'auto' (the default: the medoid of the silhouettes, or frame 0 "
    "if about as good).",
)
@click.option("--near", type=POSITIVE, default=None, help="Near depth limit (m) for segmentation.")
@click.option("--far", type=POSITIVE, default=None, help="Far depth limit (m) for segmentation.")
@click.option(
    "--remove-planes/--keep-planes",
    "remove_planes",
    default=None,
    help="Remove (default) or keep the floor and walls found in the scene.",
)
@click.option(
    "--background",
    type=click.Path(path_type=Path),
    default=None,
    help="A recording of the empty scene (depth PNG or folder), same camera.",
)
@click.option("--pick", default=None, help="ROW,COL of a pixel on the animal in the source frame.")
@click.option("--sigma", type=POSITIVE, default=None, help="Deformation graph node spacing (m).")
@click.option(
    "--intrinsics",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Intrinsics file (default: found in the capture folder).",
)
@click.option(
    "--depth-scale", type=POSITIVE, default=None, help="Metres per depth unit (default: the recording's, else 0.001)."
)
@click.option("--fps", type=POSITIVE, default=None, help="Frames per second (default: the recording's, else 30).")
@click.option("--rotate", default=None, help="Target rotation into the source frame, e.g. 'x-90'.")
@click.option("--up", default=None, help="The target file's up axis (default +y), or 'any'.")
@click.option(
    "--keep-largest/--keep-all",
    "keep_largest",
    default=None,
    help="Keep only the target's largest connected piece, or all of them (default).",
)
@click.option(
    "--rest-frame",
    default=None,
    help="Frame of the motion that the target's bind pose stands for: auto (the default: the pose nearest on "
    "average to every other), source (the track's source frame) or a frame number.",
)
@click.option("--no-viewer", is_flag=True, help="Do not write OUT/index.html.")
def command(capture, target, out, config_file, from_stage, no_viewer, **shortcuts) -> None:
    """Run segmentation → track → skeleton → transfer on CAPTURE and write OUT/result.glb + OUT/index.html.

    A rerun skips stages whose inputs and settings are unchanged; settings come from --config and flags and
    are saved, resolved, to OUT/config.toml.
    """
    outcomes = execute_run(
        capture,
        target,
        out,
        config_file=config_file,
        from_stage=from_stage,
        shortcuts={k: (str(v) if isinstance(v, Path) else v) for k, v in shortcuts.items()},
        viewer=not no_viewer,
    )
    print_summary(outcomes, out)
    click.echo(f"result: {out / 'result.glb'}   viewer: {out / 'index.html'}  (or `t4d view {out}`)")
