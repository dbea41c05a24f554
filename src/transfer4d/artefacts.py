"""Atomic artefact files: ``.npz`` archives and ``*_metrics.json``.

Every stage writes through these so a crash or Ctrl-C never leaves a half-written artefact: data goes to a
temporary name in the same folder, then ``os.replace`` renames it (atomic on POSIX).
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from transfer4d.errors import ArtefactError

SCHEMA_VERSION = 1


def _atomic_target(path: Path) -> tuple[int, str]:
    path.parent.mkdir(parents=True, exist_ok=True)
    return tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)


def save_npz(path: str | os.PathLike, arrays: Mapping[str, np.ndarray], *, compress: bool = True) -> Path:
    """Write ``arrays`` (plus ``schema_version``) to ``path`` atomically."""
    path = Path(path)
    fd, tmp = _atomic_target(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            payload = {"schema_version": np.int64(SCHEMA_VERSION), **arrays}
            (np.savez_compressed if compress else np.savez)(fh, **payload)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_npz(path: str | os.PathLike, required: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Read an artefact; raise ``ArtefactError`` naming the file if it is missing or lacks a key."""
    path = Path(path)
    if not path.is_file():
        raise ArtefactError(f"{path}: file not found")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise ArtefactError(f"{path}: not a readable .npz archive ({exc})") from None
    missing = [k for k in required if k not in arrays]
    if missing:
        raise ArtefactError(f"{path}: missing keys {', '.join(missing)}")
    return arrays


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value)}")


def write_json(path: str | os.PathLike, obj) -> Path:
    """Write ``obj`` as indented JSON atomically (numpy scalars and arrays are converted)."""
    path = Path(path)
    fd, tmp = _atomic_target(path)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, indent=2, default=_jsonable, allow_nan=True)
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_json(path: str | os.PathLike):
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ArtefactError(f"{path}: file not found") from None
    except json.JSONDecodeError as exc:
        raise ArtefactError(f"{path}: invalid JSON ({exc})") from None


def record_capture_path(out_dir: str | os.PathLike, capture_path: str | os.PathLike) -> Path:
    """Remember in ``OUT/capture.json`` which capture an output folder came from (so later stages need no path)."""
    return write_json(Path(out_dir) / "capture.json", {"capture": str(Path(capture_path).resolve())})


def recorded_capture_path(out_dir: str | os.PathLike) -> Path:
    """The capture folder recorded in ``OUT/capture.json``; ``ArtefactError`` if none was recorded."""
    info = read_json(Path(out_dir) / "capture.json")
    return Path(info["capture"])
