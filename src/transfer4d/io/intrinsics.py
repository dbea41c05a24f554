"""Camera intrinsics files: a 3×3 or 4×4 matrix as text, or JSON with fx, fy, cx, cy, width, height.

Public datasets use both text conventions (DeformingThings4D / Transfer4D ship ``cam1intr.txt`` as 3×3, fusion
codebases ``intrinsics.txt`` as 4×4); JSON is what RealSense / Azure Kinect export scripts usually write.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from transfer4d.errors import InputError

#: Names looked for in a capture folder, in the order they are reported.
INTRINSICS_PATTERNS = ("intrinsics.txt", "intrinsics.json", "cam_intr.txt", "*intr*.txt", "*intr*.json")


@dataclass(frozen=True)
class Intrinsics:
    """K (3, 3) float64 and, when the file states it, the image size (height, width) in pixels."""

    K: np.ndarray
    image_size: tuple[int, int] | None
    path: Path


def _validate(K: np.ndarray, path: Path) -> np.ndarray:
    if not np.all(np.isfinite(K)):
        raise InputError(f"{path}: intrinsics contain non-finite numbers")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{path}: focal lengths must be positive (fx={K[0, 0]:g}, fy={K[1, 1]:g})")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[1, 0] != 0:
        raise InputError(f"{path}: not an intrinsic matrix (last row must be 0 0 1): {K.tolist()}")
    return K


def _read_text(path: Path) -> Intrinsics:
    text = path.read_text(errors="replace")
    try:
        numbers = [float(tok) for tok in re.split(r"[\s,;\[\]]+", text.strip()) if tok]
    except ValueError:
        raise InputError(f"{path}: intrinsics text must hold only numbers (a 3×3 or 4×4 matrix)") from None
    if len(numbers) == 9:
        K = np.array(numbers, dtype=np.float64).reshape(3, 3)
    elif len(numbers) == 16:
        M = np.array(numbers, dtype=np.float64).reshape(4, 4)
        K = M[:3, :3].copy()
    else:
        raise InputError(
            f"{path}: expected a 3×3 (9 numbers) or 4×4 (16 numbers) intrinsic matrix, found {len(numbers)} numbers"
        )
    return Intrinsics(_validate(K, path), None, path)


def _read_json(path: Path) -> Intrinsics:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a UTF-8 text file (intrinsics JSON must be UTF-8)") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: invalid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object with fx, fy, cx, cy, width, height")
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in data]
    if missing:
        raise InputError(f"{path}: missing {', '.join(missing)} (need fx, fy, cx, cy, width, height)")
    numbers = {k: data[k] for k in ("fx", "fy", "cx", "cy", "width", "height") if k in data}
    for key, value in numbers.items():
        # bool is an int in Python, and json reads 1e400 as inf: neither is an intrinsic
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
            raise InputError(f"{path}: {key} must be a finite number, got {value!r}")
    for key in ("width", "height"):
        if key in numbers and (numbers[key] <= 0 or numbers[key] != int(numbers[key])):
            raise InputError(f"{path}: {key} must be a positive whole number of pixels, got {numbers[key]!r}")
    fx, fy, cx, cy = (float(numbers[k]) for k in ("fx", "fy", "cx", "cy"))
    size = (int(numbers["height"]), int(numbers["width"])) if "width" in numbers and "height" in numbers else None
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return Intrinsics(_validate(K, path), size, path)


def read_intrinsics(path: str | Path) -> Intrinsics:
    """Read an intrinsics file (``.json`` or text). Raises ``InputError`` naming the file on any problem."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: intrinsics file not found")
    try:
        return _read_json(path) if path.suffix.lower() == ".json" else _read_text(path)
    except OSError as exc:
        raise InputError(f"{path}: cannot read intrinsics ({exc.strerror})") from None


def find_intrinsics(folder: str | Path) -> Path:
    """Find the one intrinsics file in a capture folder; an absent or ambiguous one is an ``InputError``."""
    folder = Path(folder)
    found: list[Path] = []
    for pattern in INTRINSICS_PATTERNS:
        for p in sorted(folder.glob(pattern)):
            if p.is_file() and p not in found:
                found.append(p)
    looked_for = ", ".join(INTRINSICS_PATTERNS)
    if not found:
        raise InputError(f"{folder}: no intrinsics file found (looked for {looked_for}); pass --intrinsics FILE")
    if len(found) > 1:
        names = ", ".join(p.name for p in found)
        raise InputError(f"{folder}: ambiguous intrinsics ({names}); pass --intrinsics FILE to choose one")
    return found[0]


def write_intrinsics_txt(path: str | Path, K: np.ndarray) -> None:
    """Write K as a 3×3 text matrix (the format ``t4d synth`` produces)."""
    np.savetxt(Path(path), np.asarray(K, dtype=np.float64), fmt="%.10g")


def write_intrinsics_json(path: str | Path, K: np.ndarray, image_size: tuple[int, int]) -> None:
    """Write K and the image size (height, width) as JSON with fx, fy, cx, cy, width, height."""
    K = np.asarray(K, dtype=np.float64)
    data = {
        "fx": K[0, 0],
        "fy": K[1, 1],
        "cx": K[0, 2],
        "cy": K[1, 2],
        "width": int(image_size[1]),
        "height": int(image_size[0]),
    }
    Path(path).write_text(json.dumps({k: float(v) if k[0] in "fc" else v for k, v in data.items()}, indent=2) + "\n")
