"""``t4d synth``: synthetic captures with ground truth (creatures, or a DeformingThings4D ``.anime`` file)."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import click
import numpy as np

from transfer4d.commands._common import (
    POSITIVE,
    POSITIVE_INT,
    FiniteFloat,
    atomic_directory,
    out_option,
    prepare_out,
)
from transfer4d.errors import InputError
from transfer4d.io.capture import write_capture_folder
from transfer4d.io.ground_truth import GT_FILENAME, load_ground_truth, save_ground_truth
from transfer4d.progress import progress_bar

log = logging.getLogger(__name__)


def _motion_names() -> list[str]:
    from transfer4d.synth.motions import MOTIONS

    return list(MOTIONS)


def _write_target(out: Path, target_of: Path, preset: str, vertices: int | None, overwrite: bool) -> None:
    import trimesh

    from transfer4d.synth.target import target_ground_truth

    gt_path = target_of / GT_FILENAME
    if not gt_path.is_file():
        raise InputError(f"{target_of}: no {GT_FILENAME}; --target-of needs a folder written by `t4d synth`")
    source_gt = load_ground_truth(gt_path)
    target, gt = target_ground_truth(source_gt, preset=preset, vertices=vertices or 20000)
    with atomic_directory(out, overwrite=overwrite) as tmp:
        mesh = trimesh.Trimesh(target.rest_vertices, target.faces, process=False)
        mesh.export(tmp / "mesh.obj")
        save_ground_truth(tmp / GT_FILENAME, gt)
    click.echo(
        f"wrote {out}/mesh.obj ({len(target.rest_vertices)} vertices, {len(target.faces)} faces, "
        f"rest pose, creature frame +y up) and {out}/{GT_FILENAME}"
    )


@click.command("synth")
@out_option("Output capture folder.")
@click.option(
    "--creature",
    default="quadruped",
    show_default=True,
    help="Creature family (quadruped, biped, ...; see --list).",
)
@click.option("--preset", default=None, help="Family member (e.g. bear, cow). Default: the family's first.")
@click.option("--motion", default="walk", show_default=True, help="walk, nod, jump, turn or spin (see --list).")
@click.option("--frames", type=POSITIVE_INT, default=60, show_default=True, help="Number of frames (30 fps).")
@click.option("--seed", type=int, default=0, show_default=True, help="Proportion jitter and noise seed.")
@click.option(
    "--vertices",
    type=POSITIVE_INT,
    default=None,
    help="Complete-mesh vertex count (≈5k–100k). Default 30000 (20000 with --target-of).",
)
@click.option(
    "--noise",
    type=click.Choice(["kinect", "none"]),
    default="kinect",
    show_default=True,
    help="Depth sensor noise model.",
)
@click.option(
    "--distance",
    "distance_m",
    type=POSITIVE,
    default=None,
    help="Camera-to-object distance in metres. Default: auto-framed (fills ~80% of the image).",
)
@click.option(
    "--yaw",
    "yaw_deg",
    type=FiniteFloat(None),
    default=20.0,
    show_default=True,
    help="Degrees the object is turned about its up axis away from a pure side view.",
)
@click.option("--masks", is_flag=True, help="Also write mask/ (real recordings rarely have masks).")
@click.option(
    "--color",
    "write_color",
    is_flag=True,
    help="Also write color/: RGB registered to depth, a procedural albedo fixed to the surface (no shading).",
)
@click.option("--floor", is_flag=True, help="Render a ground plane under the creature.")
@click.option(
    "--room",
    is_flag=True,
    help="Render a room around the creature: floor, back wall, side wall and a box (not object in the truth).",
)
@click.option(
    "--bystander",
    is_flag=True,
    help="Add a standing person who shifts weight, behind the creature (not object in the truth).",
)
@click.option("--width", type=int, default=640, show_default=True, help="Image width (px).")
@click.option("--height", type=int, default=576, show_default=True, help="Image height (px).")
@click.option(
    "--target-of",
    type=click.Path(file_okay=False, exists=True, path_type=Path),
    default=None,
    help="Make another member of this capture's family (under the same motion) as a transfer target.",
)
@click.option(
    "--from-anime",
    type=click.Path(dir_okay=False, exists=True, path_type=Path),
    default=None,
    help="Render a DeformingThings4D .anime file instead of a creature.",
)
@click.option("--up", default="y", show_default=True, help="With --from-anime: the file's up axis.")
@click.option(
    "--scale", type=POSITIVE, default=1.0, show_default=True, help="With --from-anime: metres per file unit."
)
@click.option(
    "--step",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="With --from-anime: keep every STEP-th frame of the file (STEP× the motion per frame).",
)
@click.option("--overwrite", is_flag=True, help="Replace an existing output folder.")
@click.option("--list", "list_only", is_flag=True, help="List families, presets and motions, then exit.")
def command(
    out,
    creature,
    preset,
    motion,
    frames,
    seed,
    vertices,
    noise,
    distance_m,
    yaw_deg,
    masks,
    write_color,
    floor,
    room,
    bystander,
    width,
    height,
    target_of,
    from_anime,
    up,
    scale,
    step,
    overwrite,
    list_only,
) -> None:
    """Write a synthetic capture folder (depth/, intrinsics.txt, optional mask/) and its gt.npz."""
    if list_only:
        from transfer4d.synth.creatures import FAMILIES

        for family, presets in FAMILIES.items():
            click.echo(f"{family}: presets {', '.join(presets)}")
        click.echo(f"motions: {', '.join(_motion_names())}")
        return
    prepare_out(out.parent)  # before rendering: a folder that cannot be written fails now, not after the work
    if target_of is not None:
        if preset is None:
            raise InputError("--target-of needs --preset (the other family member, e.g. --preset cow)")
        _write_target(out, target_of, preset, vertices, overwrite)
        return
    if step != 1 and from_anime is None:
        raise InputError("--step only applies to --from-anime (a creature's motion is rendered at 30 fps)")
    start = time.perf_counter()
    image_size = (height, width)
    if width < 16 or height < 16:
        raise InputError(f"image size {width}×{height} is too small")
    with progress_bar("render") as progress:
        if from_anime is not None:
            from transfer4d.synth.anime import render_anime_capture

            capture, gt = render_anime_capture(
                from_anime,
                up=up,
                yaw_deg=yaw_deg,
                distance_m=distance_m,
                scale=scale,
                image_size=image_size,
                noise=noise,
                seed=seed,
                masks=masks,
                max_frames=frames,
                frame_step=step,
                floor=floor,
                room=room,
                bystander=bystander,
                progress=progress,
            )
        else:
            from transfer4d.synth.capture import make_synthetic_capture

            capture, gt = make_synthetic_capture(
                family=creature,
                preset=preset,
                motion=motion,
                frames=frames,
                vertices=vertices or 30000,
                noise=noise,
                seed=seed,
                distance_m=distance_m,
                yaw_deg=yaw_deg,
                image_size=image_size,
                masks=masks,
                floor=floor,
                room=room,
                bystander=bystander,
                progress=progress,
            )
    if write_color:
        from dataclasses import replace

        from transfer4d.synth.texture import color_frames, vertex_colors

        albedo = vertex_colors(gt.rest_vertices, seed=seed)
        capture = replace(capture, color=color_frames(gt, albedo, noise=0.0 if noise == "none" else 2.0, seed=seed))
    render_s = time.perf_counter() - start
    with atomic_directory(out, overwrite=overwrite) as tmp:
        write_capture_folder(tmp, capture)
        save_ground_truth(tmp / GT_FILENAME, gt)
    object_px = (gt.pixel_face[0] >= 0).sum()
    what = (
        f"{gt.metadata.get('family')}/{gt.metadata.get('preset')} {motion}"
        if from_anime is None
        else from_anime
    )
    click.echo(
        f"wrote {out}: {capture.num_frames} frames {width}×{height} of {what}, "
        f"{gt.vertices.shape[1]} mesh vertices, {object_px} object pixels in frame 0, "
        f"render {render_s:.1f} s, total {time.perf_counter() - start:.1f} s"
    )
    log.debug("object pixels per frame: %s", np.asarray((gt.pixel_face >= 0).sum(axis=(1, 2))))
