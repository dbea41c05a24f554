"""``t4d import REC -o CAPTURE``: a camera's recording (``.bag``, ``.mkv``) as a capture folder to inspect, trim and
add masks to."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import click
import cv2
import numpy as np

from transfer4d.commands._common import NON_NEGATIVE_INT, POSITIVE, POSITIVE_INT, atomic_directory
from transfer4d.errors import InputError
from transfer4d.io.recording import RecordingReader, Selection, frame_name, is_recording
from transfer4d.progress import progress_bar

#: zlib level of the written PNGs: 1 is 4× faster than PIL's default and ~10% larger on depth frames.
PNG_COMPRESSION = 1


def _write_png(path: Path, image: np.ndarray) -> None:
    # OpenCV writes 16-bit PNGs and releases the GIL while compressing, so frames are written in parallel
    pixels = image if image.ndim == 2 else image[..., ::-1]  # RGB → OpenCV's BGR
    if not cv2.imwrite(str(path), pixels, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION]):
        raise InputError(f"{path}: cannot write the frame")


def import_recording(
    recording: Path,
    out: Path,
    *,
    selection: Selection,
    depth_scale: float | None = None,
    color: bool = True,
    overwrite: bool = False,
    progress=None,
) -> dict:
    """Write the kept frames of ``recording`` to the capture folder ``out`` (atomically); returns capture.json."""
    from transfer4d.artefacts import write_json
    from transfer4d.io.intrinsics import write_intrinsics_json

    reader = RecordingReader(recording, selection, depth_scale=depth_scale, color=color)
    expected = reader.expected_frames()
    with atomic_directory(out, overwrite=overwrite) as tmp, ThreadPoolExecutor(max_workers=4) as pool:
        (tmp / "depth").mkdir()
        if reader.color:
            (tmp / "color").mkdir()
        pending, written, with_color = [], 0, 0
        for frame in reader.frames():
            name = frame_name(frame.index)
            pending.append(pool.submit(_write_png, tmp / "depth" / f"{name}.png", frame.depth))
            if frame.color is not None:
                pending.append(pool.submit(_write_png, tmp / "color" / f"{name}.png", frame.color))
                with_color += 1
            written += 1
            if progress is not None:
                progress(written, max(expected, written) if expected else None)
            if len(pending) > 32:  # bounded memory: wait for the oldest writes
                for done in pending[:16]:
                    done.result()
                pending = pending[16:]
        for done in pending:
            done.result()
        if written == 0:
            raise InputError(f"{recording}: the frame range keeps no frame of the recording")
        if reader.color and with_color == 0:
            (tmp / "color").rmdir()
        lens = reader.file.calibration.depth_lens
        write_intrinsics_json(tmp / "intrinsics.json", lens.K, lens.image_size)
        report = reader.report()
        info = {
            "source": str(Path(recording).resolve()),
            "format": report.format_name,
            "device": report.device,
            "depth_scale": reader.depth_scale,
            "fps": reader.fps,
            "frames": written,
            "frames_with_color": with_color,
            "selection": {"start": selection.start, "end": selection.end, "step": selection.step},
            "skipped_without_depth": report.skipped_without_depth,
            "frame_times_s": report.frame_times_s,
            "streams": report.streams,
            "depth_distortion": {
                "model": lens.model,
                "coeffs": lens.coeffs.tolist(),
                "note": "the depth PNGs are as recorded (not undistorted); tracking uses the pinhole K",
            },
            "color_registration": report.color_offset_s,
        }
        write_json(tmp / "capture.json", info)
    return info


@click.command("import")
@click.argument("recording", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "-o",
    "--out",
    "out",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Capture folder to write (depth/, color/, intrinsics.json, capture.json).",
)
@click.option(
    "--start",
    type=NON_NEGATIVE_INT,
    default=0,
    show_default=True,
    help="First depth frame to keep (counted from the first frame with depth).",
)
@click.option("--end", type=POSITIVE_INT, default=None, help="Keep frames before this one (default: to the last).")
@click.option("--step", type=POSITIVE_INT, default=1, show_default=True, help="Keep every N-th frame.")
@click.option(
    "--color/--no-color", default=True, show_default=True, help="Write the colour stream registered to depth (color/)."
)
@click.option(
    "--depth-scale",
    type=POSITIVE,
    default=None,
    help="Metres per depth unit, overriding the recording's own (as stored in capture.json).",
)
@click.option("--overwrite", is_flag=True, help="Replace an existing capture folder.")
def command(recording, out, start, end, step, color, depth_scale, overwrite) -> None:
    """Convert a RealSense .bag or Azure Kinect .mkv into a capture folder: depth PNGs exactly as recorded, colour
    registered to depth, intrinsics.json and capture.json (source, streams, frame times). No vendor SDK needed."""
    if not is_recording(recording):
        raise InputError(f"{recording}: t4d import reads RealSense .bag and Azure Kinect .mkv recordings")
    selection = Selection(start, end, step)
    with progress_bar("import") as progress:
        info = import_recording(
            recording,
            out,
            selection=selection,
            depth_scale=depth_scale,
            color=color,
            overwrite=overwrite,
            progress=progress,
        )
    colour = f", {info['frames_with_color']} with colour" if color else ""
    skipped = info["skipped_without_depth"]
    click.echo(
        f"imported {info['frames']} frames{colour} ({info['fps']:.2f} fps) from {recording} to {out}"
        + (f"; skipped {skipped} leading frame(s) without depth" if skipped else "")
    )
