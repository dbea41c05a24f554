"""Render tracks of one synthetic capture side by side, each vertex coloured by its distance to its truth:
docs/spin_stretch_cost.png.

Run: ``.venv/bin/python benchmarks/render_track_error.py CAPTURE OUT.png RUN=LABEL [RUN=LABEL ...] [--frames 20 23 26]``

CAPTURE is a ``t4d synth`` folder (its ``gt.npz`` gives the truth); each RUN is a ``t4d track`` output folder of it.
One row per run, one tile per frame: the object's depth pixels in grey, and every tracked source vertex splatted at
its projected pixel, far ones first, green at 0 and red at ``--red-mm`` or more from its true position.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from transfer4d.io.capture import read_capture
from transfer4d.io.ground_truth import find_ground_truth
from transfer4d.track.evaluate import source_truth
from transfer4d.track.kernels import pixels
from transfer4d.track.track import load_track


def tile(depth: np.ndarray, K: np.ndarray, vertices: np.ndarray, error_m: np.ndarray, red_m: float) -> np.ndarray:
    """(H, W, 3) uint8: depth pixels grey, vertices (V, 3) coloured by error (V,) metres, nearest on top."""
    H, W = depth.shape
    image = np.full((H, W, 3), 255, np.uint8)
    image[depth > 0] = (215, 215, 215)
    row, col, z = pixels(vertices, K)
    on = (row >= 0) & (row < H) & (col >= 0) & (col < W)
    order = np.argsort(-z[on])  # far first: nearer vertices overwrite them
    f = np.clip(error_m[on][order] / red_m, 0.0, 1.0)
    image[row[on][order], col[on][order]] = np.stack([255 * f, 180 * (1 - f), np.full_like(f, 40)], 1).astype(np.uint8)
    return image


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("capture", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("runs", nargs="+", help="RUN_DIR=LABEL")
    p.add_argument("--frames", type=int, nargs="+", default=[20, 23, 26])
    p.add_argument("--red-mm", type=float, default=100.0)
    a = p.parse_args()
    capture = read_capture(a.capture)
    rows = []
    for spec in a.runs:
        run, _, label = spec.partition("=")
        track = load_track(Path(run) / "track.npz")
        gt = find_ground_truth(a.capture, pixel_frames=[track.source_frame])
        truth, _ = source_truth(track, gt)
        tiles = []
        for t in a.frames:
            error = np.linalg.norm(track.trajectory[t] - truth[t], axis=1)
            im = Image.fromarray(tile(capture.depth_m[t], capture.K, track.trajectory[t], error, a.red_mm / 1000))
            text = f"{label or run}, frame {t}: median error {1000 * np.nanmedian(error):.0f} mm"
            ImageDraw.Draw(im).text((8, 8), text, fill=(0, 0, 0))
            tiles.append(np.asarray(im))
            print(text)
        rows.append(np.concatenate(tiles, axis=1))
    Image.fromarray(np.concatenate(rows, axis=0)).save(a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
