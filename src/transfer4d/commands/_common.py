"""Options and helpers shared by subcommands."""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import click

from transfer4d.errors import InputError


class SourceFrameType(click.ParamType):
    """``--source-frame``: a frame index (≥ 0) or ``auto``. A bad value is an ``InputError`` (one line, exit 2);
    whether the index exists is checked against the capture later."""

    name = "INTEGER|auto"

    def convert(self, value, param, ctx):
        if isinstance(value, str) and value.strip().lower() == "auto":
            return "auto"
        try:
            frame = value if isinstance(value, int) and not isinstance(value, bool) else int(str(value).strip())
        except ValueError:
            raise InputError(f"--source-frame must be a frame index or 'auto', got {value!r}") from None
        if frame < 0:
            raise InputError(f"--source-frame must be a frame index ≥ 0 or 'auto', got {frame}")
        return frame


SOURCE_FRAME = SourceFrameType()


class PixelType(click.ParamType):
    """``--pick ROW,COL``: a pixel (two whole numbers ≥ 0). Whether it lies in the image is checked later."""

    name = "ROW,COL"

    def convert(self, value, param, ctx):
        if isinstance(value, tuple | list) and len(value) == 2:
            parts = [str(v) for v in value]
        else:
            parts = str(value).replace(" ", "").split(",")
        try:
            row, col = (int(p) for p in parts)
        except ValueError:
            raise InputError(f"--pick must be ROW,COL (two whole numbers, e.g. 240,320), got {value!r}") from None
        if row < 0 or col < 0:
            raise InputError(f"--pick must be ROW,COL with both ≥ 0, got {value!r}")
        return row, col


PIXEL = PixelType()


class FiniteFloat(click.ParamType):
    """A finite number (no nan/inf), above ``minimum`` (or at least it, with ``inclusive``). click's own FLOAT
    takes "inf" and "nan", which the stages then turn into a 1-node graph or a NaN in the metrics."""

    name = "float"

    def __init__(self, minimum: float | None = 0.0, *, inclusive: bool = False, maximum: float | None = None):
        self.minimum, self.inclusive, self.maximum = minimum, inclusive, maximum

    def convert(self, value, param, ctx):
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        if self.minimum is not None:
            below = number < self.minimum if self.inclusive else number <= self.minimum
            if below:
                self.fail(f"{number:g} must be {'≥' if self.inclusive else '>'} {self.minimum:g}", param, ctx)
        if self.maximum is not None and number > self.maximum:
            self.fail(f"{number:g} must be ≤ {self.maximum:g}", param, ctx)
        return number


POSITIVE = FiniteFloat(0.0)  # > 0, finite
NON_NEGATIVE = FiniteFloat(0.0, inclusive=True)
FRACTION = FiniteFloat(0.0, inclusive=True, maximum=1.0)  # in [0, 1]
POSITIVE_INT = click.IntRange(min=1)
NON_NEGATIVE_INT = click.IntRange(min=0)


def out_option(help: str, *, default: Path | None = None):
    """The commands' ``-o/--out`` output-folder option (required unless a default is given)."""
    extra = {"default": default, "show_default": True} if default is not None else {"required": True}
    return click.option(
        "-o", "--out", "out", type=click.Path(file_okay=False, path_type=Path), help=help, **extra
    )


def capture_options(func):
    """``--intrinsics FILE`` and ``--depth-scale S`` for commands that read a capture."""
    func = click.option(
        "--depth-scale",
        type=POSITIVE,
        default=None,
        help="Metres per depth unit. Default: the recording's own (.bag/.mkv) or capture.json's, else 0.001 "
        "(millimetres).",
    )(func)
    func = click.option(
        "--intrinsics",
        type=click.Path(dir_okay=False, path_type=Path),
        default=None,
        help="Intrinsics file (3×3 / 4×4 text matrix or JSON with fx, fy, cx, cy, width, height). "
        "Default: found in the capture folder (a .bag/.mkv recording carries its own calibration).",
    )(func)
    return func


def prepare_out(folder: Path) -> Path:
    """Create the output folder (and its parents) now, before any work: a folder that cannot be created or written
    is one error at the start, not after a whole stage ran."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise InputError(f"{folder}: cannot be an output folder (a file is in the way)") from None
    except OSError as exc:
        raise InputError(f"{folder}: cannot create the output folder ({exc.strerror})") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{folder}: output folder is not writable")
    return folder


@contextmanager
def atomic_directory(target: Path, *, overwrite: bool):
    """Yield a temporary folder beside ``target``; on success it replaces ``target`` (never half-written)."""
    target = Path(target)
    if target.exists() and any(target.iterdir()) and not overwrite:
        raise InputError(f"{target}: folder exists and is not empty; pass --overwrite to replace it")
    prepare_out(target.parent)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if target.exists():
        old = target.with_name(f".{target.name}.old-{os.getpid()}")
        os.replace(target, old)
        os.replace(tmp, target)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, target)
