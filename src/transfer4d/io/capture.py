"""Read a depth capture: a folder ``depth/*.png`` (16-bit, sensor units, 0 = no reading) + intrinsics
(+ optional ``mask/`` and ``color/`` registered to depth, and ``capture.json`` with the depth unit and frame rate, as
``t4d import`` writes it), a single ``.npz`` / ``.npy`` depth stack, or a camera's recording (``.bag``, ``.mkv``:
``io/recording.py``).

Frames are ordered by the last number in their file name (``frame_2.png`` before ``frame_10.png``).
Masks are matched to depth frames by that number (or, failing it, by file stem); a mask may exist for only some frames.
"""

from __future__ import annotations

import logging
import re
import warnings
import zipfile
import zlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from transfer4d.errors import InputError
from transfer4d.io.intrinsics import find_intrinsics, read_intrinsics
from transfer4d.records import Capture

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png",)
DEFAULT_DEPTH_SCALE = 0.001  # metres per depth unit (millimetres)
DEFAULT_FPS = 30.0


def frame_number(path: Path) -> int | None:
    """The last integer in a file stem, used to order frames and pair masks with depth."""
    numbers = re.findall(r"\d+", path.stem)
    return int(numbers[-1]) if numbers else None


def sorted_frames(folder: Path) -> list[Path]:
    broken = [p for p in folder.iterdir() if p.is_symlink() and not p.exists()]
    if broken:
        raise InputError(f"{broken[0]}: broken link (its target does not exist)")
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    return sorted(files, key=lambda p: (frame_number(p) is None, frame_number(p) or 0, p.name))


def _open_image(path: Path) -> Image.Image:
    try:
        image = Image.open(path)
        image.load()
    except Image.DecompressionBombError:
        raise InputError(f"{path}: the header claims an implausibly large image; not a depth or colour frame") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise InputError(f"{path}: unreadable image ({exc})") from None
    return image


def read_depth_png(path: Path) -> np.ndarray:
    """(H, W) uint16 raw depth units. 8-bit, colour or palette images are rejected with a clear message."""
    image = _open_image(path)
    mode = image.mode
    if mode in ("I;16", "I;16B", "I;16L"):
        return np.asarray(image, dtype=np.uint16)
    if mode == "I":  # some writers store 16-bit greyscale as 32-bit 'I'; accept it if the values fit
        raw = np.asarray(image)
        if raw.min() < 0 or raw.max() > 65535:
            raise InputError(f"{path}: 32-bit depth values outside 0–65535; depth frames must be 16-bit")
        return raw.astype(np.uint16)
    if mode in ("L", "P", "1", "LA"):
        raise InputError(f"{path}: {mode} 8-bit image; depth frames must be 16-bit single-channel PNGs (millimetres)")
    if mode in ("RGB", "RGBA", "CMYK", "YCbCr"):
        raise InputError(f"{path}: {mode} colour image; depth frames must be 16-bit single-channel PNGs")
    raise InputError(f"{path}: unsupported image mode {mode}; depth frames must be 16-bit single-channel PNGs")


def read_mask_png(path: Path) -> np.ndarray:
    """(H, W) bool: any non-zero channel is object."""
    raw = np.asarray(_open_image(path))
    return raw.any(axis=-1) if raw.ndim == 3 else raw != 0


def _read_folder_depth(depth_dir: Path, depth_scale: float) -> tuple[np.ndarray, list[Path]]:
    frames = sorted_frames(depth_dir)
    if not frames:
        raise InputError(f"{depth_dir}: no depth frames (*.png) found")
    with ThreadPoolExecutor(max_workers=4) as pool:  # PNG decoding releases the GIL
        raw = list(pool.map(read_depth_png, frames))
    first_shape = raw[0].shape
    for path, image in zip(frames, raw, strict=True):
        if image.shape != first_shape:
            raise InputError(
                f"{path}: frame size {image.shape[1]}×{image.shape[0]} differs from "
                f"{frames[0].name} ({first_shape[1]}×{first_shape[0]})"
            )
    depth = np.stack(raw).astype(np.float32) * np.float32(depth_scale)
    return depth, frames


def _read_masks(mask_dir: Path, frames: list[Path], image_hw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    mask_files = sorted_frames(mask_dir)
    by_number = {frame_number(p): p for p in mask_files if frame_number(p) is not None}
    by_stem = {p.stem: p for p in mask_files}
    masks = np.zeros((len(frames), *image_hw), dtype=bool)
    present = np.zeros(len(frames), dtype=bool)
    for t, frame in enumerate(frames):
        number = frame_number(frame)
        path = by_number.get(number) if number is not None else None
        path = path or by_stem.get(frame.stem)
        if path is None:
            continue
        mask = read_mask_png(path)
        if mask.shape != image_hw:
            raise InputError(
                f"{path}: mask size {mask.shape[1]}×{mask.shape[0]} differs from its depth frame "
                f"{frame.name} ({image_hw[1]}×{image_hw[0]})"
            )
        masks[t] = mask
        present[t] = True
    if not present.any():
        log.warning("%s: no mask file matches a depth frame; masks ignored", mask_dir)
    return masks, present


COLOR_SUFFIXES = (".png", ".jpg", ".jpeg")


def read_color_image(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a colour frame (any 8-bit mode is converted)."""
    image = _open_image(path)
    if image.mode not in ("RGB", "RGBA", "L", "P", "CMYK", "YCbCr"):
        raise InputError(f"{path}: {image.mode} image; colour frames must be 8-bit RGB (PNG or JPEG)")
    return np.asarray(image.convert("RGB"), dtype=np.uint8)


def _read_colors(color_dir: Path, frames: list[Path], image_hw: tuple[int, int]) -> np.ndarray | None:
    """The colour frame of every depth frame (matched by number, else stem); None, with a warning naming what is
    missing, unless every depth frame has one (the flow pairs consecutive frames)."""
    files = sorted(p for p in color_dir.iterdir() if p.suffix.lower() in COLOR_SUFFIXES and p.is_file())
    by_number = {frame_number(p): p for p in files if frame_number(p) is not None}
    by_stem = {p.stem: p for p in files}
    paths = []
    for frame in frames:
        number = frame_number(frame)
        path = (by_number.get(number) if number is not None else None) or by_stem.get(frame.stem)
        if path is None:
            log.warning("%s: no colour frame for %s; colour ignored", color_dir, frame.name)
            return None
        paths.append(path)
    with ThreadPoolExecutor(max_workers=4) as pool:
        images = list(pool.map(read_color_image, paths))
    for path, image in zip(paths, images, strict=True):
        if image.shape[:2] != image_hw:
            raise InputError(
                f"{path}: colour size {image.shape[1]}×{image.shape[0]} differs from the depth frames "
                f"({image_hw[1]}×{image_hw[0]}); colour must be registered to depth"
            )
    return np.stack(images)


def _read_stack(path: Path, depth_scale: float) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        if path.suffix.lower() == ".npy":
            array, K = np.load(path, allow_pickle=False), None
        else:
            with np.load(path, allow_pickle=False) as data:
                keys = list(data.files)
                key = "depth" if "depth" in keys else (keys[0] if len(keys) == 1 else None)
                if key is None:
                    raise InputError(f"{path}: .npz depth stack needs a 'depth' array (found {', '.join(keys)})")
                array = data[key]
                K = next((data[k] for k in ("K", "intrinsics") if k in keys), None)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        reason = str(exc) or type(exc).__name__
        raise InputError(f"{path}: unreadable depth stack ({reason}; not a NumPy .npy/.npz file?)") from None
    if array.ndim == 2:
        array = array[None]
    if array.ndim != 3 or 0 in array.shape:
        raise InputError(f"{path}: depth stack must be (T, H, W) or (H, W), got shape {array.shape}")
    if np.issubdtype(array.dtype, np.integer):
        depth = array.astype(np.float32) * np.float32(depth_scale)
    elif np.issubdtype(array.dtype, np.floating):
        depth = np.nan_to_num(array.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)  # floats are metres
    else:
        raise InputError(f"{path}: depth stack has dtype {array.dtype}; expected integers (sensor units) or metres")
    if K is not None:
        K = np.asarray(K, dtype=np.float64)
        K = K[:3, :3] if K.shape == (4, 4) else K
        if K.shape != (3, 3):
            raise InputError(f"{path}: intrinsics array must be 3×3 or 4×4, got {K.shape}")
    return depth, K


def read_background(path: str | Path, *, depth_scale: float, image_hw: tuple[int, int]) -> np.ndarray:
    """Depth of the empty scene from a recording without the object: one depth PNG, a folder of them, a capture
    folder (its ``depth/``) or a ``.bag``/``.mkv`` (in its own depth unit). Several frames give their per-pixel
    median (of the pixels with a reading).

    returns : (H, W) float32 metres, 0 = no reading in any frame
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such background frame or folder")
    from transfer4d.io.recording import is_recording, read_recording

    if path.is_file() and is_recording(path):
        depth = read_recording(path, color=False)[0].depth_m
    elif path.is_file():
        if path.suffix.lower() not in IMAGE_SUFFIXES:
            raise InputError(f"{path}: a background is a 16-bit depth PNG, a folder of them, or a recording")
        depth = read_depth_png(path)[None].astype(np.float32) * np.float32(depth_scale)
    else:
        folder = path / "depth" if (path / "depth").is_dir() else path
        depth, _ = _read_folder_depth(folder, depth_scale)
    if depth.shape[1:] != tuple(image_hw):
        raise InputError(
            f"{path}: background frames are {depth.shape[2]}×{depth.shape[1]} but the capture's are "
            f"{image_hw[1]}×{image_hw[0]}"
        )
    stack = np.where(depth > 0, depth, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels: no reading in any frame
        median = np.nanmedian(stack, axis=0)
    if not np.isfinite(median).any():
        raise InputError(f"{path}: the background has no depth readings")
    return np.nan_to_num(median, nan=0.0).astype(np.float32)


CAPTURE_INFO = "capture.json"


def read_capture_info(folder: Path) -> dict:
    """``capture.json`` of a capture folder (``t4d import`` writes it): ``depth_scale`` (metres per PNG unit) and
    ``fps`` are used; the rest describes where the frames came from. ``{}`` when the folder has none."""
    path = Path(folder) / CAPTURE_INFO
    if not path.is_file():
        return {}
    from transfer4d.artefacts import read_json

    info = read_json(path)
    if not isinstance(info, dict):
        raise InputError(f"{path}: expected a JSON object (with depth_scale, fps)")
    for key in ("depth_scale", "fps"):
        value = info.get(key)
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value) or value <= 0
        ):
            raise InputError(f"{path}: {key} must be a positive number, got {value!r}")
    return info


def states_frame_rate(path: str | Path) -> bool:
    """Whether a capture says its own frame rate: a recording's timestamps, or ``capture.json``'s ``fps``."""
    from transfer4d.io.recording import is_recording

    path = Path(path)
    return is_recording(path) or (path.is_dir() and read_capture_info(path).get("fps") is not None)


def read_capture(
    path: str | Path,
    *,
    intrinsics: str | Path | None = None,
    depth_scale: float | None = None,
    background: str | Path | None = None,
) -> Capture:
    """Read a capture folder, depth stack or recording into a ``Capture`` (depth in metres = raw × ``depth_scale``;
    default: the recording's or ``capture.json``'s unit, else millimetres).

    Raises ``InputError`` (one line, naming the file) for every user mistake: missing folder, no frames,
    8-bit/colour PNGs, frames of different sizes, a mask of the wrong size, missing/ambiguous/malformed
    intrinsics, intrinsics whose stated image size differs from the frames, a damaged recording.
    """
    path = Path(path)
    if depth_scale is not None and not depth_scale > 0:
        raise InputError(f"--depth-scale must be positive, got {depth_scale}")
    if not path.exists():
        raise InputError(f"{path}: no such capture folder or file")
    from transfer4d.io.recording import is_recording, read_recording

    if path.is_file() and is_recording(path):
        if intrinsics is not None:
            raise InputError(f"{path}: a recording carries its own calibration; --intrinsics is for capture folders")
        capture, report = read_recording(path, depth_scale=depth_scale)
        return with_background(capture, background, report.depth_scale)
    masks = present = color = None
    fps = DEFAULT_FPS
    if path.is_file():
        if path.suffix.lower() not in (".npz", ".npy"):
            raise InputError(
                f"{path}: a capture is a folder with depth/, a .npz/.npy depth stack, or a .bag/.mkv recording"
            )
        depth_scale = depth_scale or DEFAULT_DEPTH_SCALE
        depth, K = _read_stack(path, depth_scale)
        names = tuple(f"frame_{t:06d}" for t in range(depth.shape[0]))
        folder = path.parent
    else:
        depth_dir = path / "depth"
        if not depth_dir.is_dir():
            raise InputError(f"{path}: no depth/ folder (a capture folder holds depth/*.png and an intrinsics file)")
        info = read_capture_info(path)
        depth_scale = depth_scale or info.get("depth_scale") or DEFAULT_DEPTH_SCALE
        fps = float(info.get("fps") or DEFAULT_FPS)
        depth, frames = _read_folder_depth(depth_dir, depth_scale)
        names = tuple(p.stem for p in frames)
        if (path / "mask").is_dir():
            masks, present = _read_masks(path / "mask", frames, depth.shape[1:])
            if not present.any():
                masks = present = None
        if (path / "color").is_dir():
            color = _read_colors(path / "color", frames, depth.shape[1:])
        K, folder = None, path
    if intrinsics is not None or K is None:
        info = read_intrinsics(intrinsics if intrinsics is not None else find_intrinsics(folder))
        if info.image_size is not None and info.image_size != depth.shape[1:]:
            raise InputError(
                f"{info.path}: intrinsics are for {info.image_size[1]}×{info.image_size[0]} images "
                f"but the depth frames are {depth.shape[2]}×{depth.shape[1]}"
            )
        K = info.K
    else:
        K = _valid_stack_intrinsics(K, path)
    log.info("read %d frames of %d×%d from %s", depth.shape[0], depth.shape[2], depth.shape[1], path)
    capture = Capture(
        depth_m=depth,
        K=K,
        frame_names=names,
        masks=masks,
        mask_present=present,
        source=str(path),
        color=color,
        fps=fps,
    )
    return with_background(capture, background, depth_scale)


def with_background(capture: Capture, background: str | Path | None, depth_scale: float) -> Capture:
    """The capture with ``--background`` read (PNGs in ``depth_scale`` metres per unit, as the capture's)."""
    if background is None:
        return capture
    background_m = read_background(background, depth_scale=depth_scale, image_hw=capture.image_size)
    return replace(capture, background_m=background_m, background_source=str(background))


def _valid_stack_intrinsics(K: np.ndarray, path: Path) -> np.ndarray:
    """A depth stack's own K: finite, positive focal lengths, last row 0 0 1 (the checks of an intrinsics file)."""
    if not np.all(np.isfinite(K)):
        raise InputError(f"{path}: the stack's K contains non-finite numbers")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{path}: the stack's K needs positive focal lengths (fx={K[0, 0]:g}, fy={K[1, 1]:g})")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise InputError(f"{path}: the stack's K is not an intrinsic matrix (last row must be 0 0 1)")
    return K


def write_capture_folder(folder: str | Path, capture: Capture, *, depth_scale: float = DEFAULT_DEPTH_SCALE) -> Path:
    """Write a capture in the folder format ``read_capture`` reads: ``depth/<name>.png`` (16-bit, units of
    ``depth_scale``), ``intrinsics.txt`` (3×3), and, if the capture has them, ``mask/<name>.png`` (0/255) and
    ``color/<name>.png`` (RGB registered to depth)."""
    from transfer4d.io.intrinsics import write_intrinsics_txt

    folder = Path(folder)
    (folder / "depth").mkdir(parents=True, exist_ok=True)
    raw = np.rint(capture.depth_m / depth_scale)
    if raw.max(initial=0) > 65535:
        raise InputError(f"{folder}: depth beyond {65535 * depth_scale:g} m cannot be stored as 16-bit")
    raw = raw.astype(np.uint16)
    for name, frame in zip(capture.frame_names, raw, strict=True):
        Image.fromarray(frame).save(folder / "depth" / f"{name}.png")
    if capture.masks is not None:
        (folder / "mask").mkdir(exist_ok=True)
        for name, mask, present in zip(capture.frame_names, capture.masks, capture.mask_present, strict=True):
            if present:
                Image.fromarray(mask.astype(np.uint8) * 255).save(folder / "mask" / f"{name}.png")
    if capture.color is not None:
        (folder / "color").mkdir(exist_ok=True)
        for name, image in zip(capture.frame_names, capture.color, strict=True):
            Image.fromarray(image).save(folder / "color" / f"{name}.png")
    write_intrinsics_txt(folder / "intrinsics.txt", capture.K)
    return folder
