"""``t4d demo -o DIR``: the main job on built-in data — a synthetic bear walking, retargeted onto a cow."""

from __future__ import annotations

import json
import time
from pathlib import Path

import click

from transfer4d.commands._common import out_option
from transfer4d.commands.run import execute_run, print_summary

DEMO = {
    "creature": "quadruped",
    "preset": "bear",
    "motion": "walk",
    "frames": 60,
    "seed": 0,
    "noise": "kinect",
}
TARGET_PRESET = "cow"


def _synth_args(out: Path) -> list[str]:
    return [
        "-o",
        str(out),
        "--creature",
        DEMO["creature"],
        "--preset",
        DEMO["preset"],
        "--motion",
        DEMO["motion"],
        "--frames",
        str(DEMO["frames"]),
        "--seed",
        str(DEMO["seed"]),
        "--noise",
        DEMO["noise"],
        "--overwrite",
    ]


def _capture_is_current(capture: Path) -> bool:
    """True if ``capture`` holds the demo capture already (so a rerun does not re-render it)."""
    import numpy as np

    gt = capture / "gt.npz"
    if not gt.is_file():
        return False
    with np.load(gt) as data:
        meta = json.loads(str(data["metadata_json"]))
    return (
        all(meta.get(k) == v for k, v in DEMO.items() if k != "creature")
        and meta.get("family") == "quadruped"
    )


@click.command("demo")
@out_option("Output folder.", default=Path("demo-output"))
@click.option(
    "--from",
    "from_stage",
    type=click.Choice(["track", "skeleton", "transfer"]),
    default=None,
    help="Rerun from this stage.",
)
def command(out: Path, from_stage: str | None) -> None:
    """Synthesise a bear capture (60 frames, Kinect noise) and a cow, then `t4d run` the bear's walk onto the cow."""
    from transfer4d.commands.synth import command as synth

    start = time.perf_counter()
    capture, cow = out / "capture", out / "cow"
    if not _capture_is_current(capture):
        synth.main(args=_synth_args(capture), prog_name="t4d synth", standalone_mode=False)
    if (
        not (cow / "mesh.obj").is_file()
        or not (cow / "gt.npz").is_file()
        or (cow / "gt.npz").stat().st_mtime < (capture / "gt.npz").stat().st_mtime
    ):
        synth.main(
            args=["--target-of", str(capture), "--preset", TARGET_PRESET, "-o", str(cow), "--overwrite"],
            prog_name="t4d synth",
            standalone_mode=False,
        )
    outcomes = execute_run(
        capture, str(cow / "mesh.obj"), out, config_file=None, from_stage=from_stage, shortcuts={}
    )
    print_summary(outcomes, out)
    click.echo(f"demo finished in {time.perf_counter() - start:.0f} s")
    click.echo(f"result: {out / 'result.glb'} (opens in Blender / three.js)")
    click.echo(f"viewer: open {out / 'index.html'} in a browser, or run `.venv/bin/t4d view {out}`")
