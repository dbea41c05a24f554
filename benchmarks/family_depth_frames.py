"""Render one noisy depth frame of every synthetic family to docs/depth_<family>.png and print timings.

.venv/bin/python benchmarks/family_depth_frames.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from PIL import Image

from transfer4d.render.colorize import depth_to_rgb
from transfer4d.synth.capture import make_synthetic_capture
from transfer4d.synth.creatures import FAMILIES

DOCS = Path(__file__).resolve().parents[1] / "docs"


def main() -> None:
    tiles = []
    for family, presets in FAMILIES.items():
        start = time.perf_counter()
        capture, gt = make_synthetic_capture(
            family=family, preset=presets[0], motion="walk", frames=12, vertices=30000, noise="kinect"
        )
        seconds = time.perf_counter() - start
        depth = capture.depth_m[-1]
        rgb = depth_to_rgb(depth)
        Image.fromarray(rgb).save(DOCS / f"depth_{family}.png")
        tiles.append(rgb)
        print(
            f"{family:10s} {presets[0]:8s} {gt.vertices.shape[1]:6d} vertices, "
            f"{int((depth > 0).sum()):6d} valid px, 12 frames in {seconds:.2f} s"
        )
    Image.fromarray(np.concatenate(tiles, axis=1)).resize((len(tiles) * 320, 288)).save(
        DOCS / "depth_families.png"
    )


if __name__ == "__main__":
    main()
