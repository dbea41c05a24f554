"""Atomic artefact files: ``.npz`` archives and ``*_metrics.json``.

Every stage writes through these so a crash or Ctrl-C never leaves a half-written artefact: data goes to a
temporary name in the same folder, then ``os.replace`` renames it (atomic on POSIX).
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import zipfile
import zlib
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from transfer4d.errors import ArtefactError

SCHEMA_VERSION = 1


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``, on any error removed.

    Every artefact writer goes through this, so a crash or Ctrl-C never leaves a half-written file. The
    temporary gets the permissions a plain ``open`` would give (``mkstemp`` alone uses 0600).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporaries that ``atomic_path`` leaves only when its process is killed (``kill -9``).

    Only names of its own form (``.NAME.XXXXXXXX.tmp``) are removed; returns what was removed.
    """
    removed = []
    for tmp in Path(folder).glob(".*.tmp"):
        if tmp.is_file() and tmp.name.count(".") >= 3:
            tmp.unlink(missing_ok=True)
            removed.append(tmp)
    return removed


def save_npz(path: str | os.PathLike, arrays: Mapping[str, np.ndarray], *, compress: bool = True) -> Path:
    """Write ``arrays`` (plus ``schema_version``) to ``path`` atomically, as a standard ``.npz``.

    Compression uses zlib level 1: bulk artefacts (per-pixel truth, trajectories) are mostly zeros or smooth,
    and level 1 writes them several times faster than numpy's default for a few percent more bytes.
    """
    path = Path(path)
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    payload = {"schema_version": np.int64(SCHEMA_VERSION), **arrays}
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", compression=method,
                                                    compresslevel=1 if compress else None) as archive:
        for key, value in payload.items():
            with archive.open(f"{key}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)
    return path


def load_npz(
    path: str | os.PathLike, required: tuple[str, ...] = (), *, skip: tuple[str, ...] = ()
) -> dict[str, np.ndarray]:
    """Read an artefact; raise ``ArtefactError`` naming the file if it is missing or lacks a key.

    skip : keys not to read (a caller that streams them itself); a required key is checked even if skipped
    """
    path = Path(path)
    if not path.is_file():
        raise ArtefactError(f"{path}: file not found")
    try:
        with np.load(path, allow_pickle=False) as data:
            present = set(data.files)
            arrays = {k: data[k] for k in data.files if k not in skip}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        reason = str(exc) or type(exc).__name__
        raise ArtefactError(f"{path}: not a readable .npz archive ({reason})") from None
    missing = [k for k in required if k not in present]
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
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        json.dump(obj, fh, indent=2, default=_jsonable, allow_nan=True)
        fh.write("\n")
    return path


def read_json(path: str | os.PathLike):
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ArtefactError(f"{path}: file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ArtefactError(f"{path}: invalid JSON ({exc})") from None
    except OSError as exc:
        raise ArtefactError(f"{path}: unreadable ({exc.strerror})") from None


def record_capture_path(
    out_dir: str | os.PathLike,
    capture_path: str | os.PathLike,
    *,
    intrinsics: str | os.PathLike | None = None,
    depth_scale: float | None = None,
) -> Path:
    """Remember in ``OUT/capture.json`` which capture an output folder came from, and how it was read (so later
    stages and the viewer need no path or flags)."""
    info = {"capture": str(Path(capture_path).resolve())}
    if intrinsics is not None:
        info["intrinsics"] = str(Path(intrinsics).resolve())
    if depth_scale is not None:
        info["depth_scale"] = float(depth_scale)
    return write_json(Path(out_dir) / "capture.json", info)


def recorded_capture_path(out_dir: str | os.PathLike) -> Path:
    """The capture folder recorded in ``OUT/capture.json``; ``ArtefactError`` if none was recorded."""
    path = Path(out_dir) / "capture.json"
    info = read_json(path)
    if not isinstance(info, dict) or not isinstance(info.get("capture"), str):
        raise ArtefactError(f'{path}: expected a JSON object with "capture": "<folder>", got {str(info)[:60]}')
    return Path(info["capture"])
