"""Render a tracked model before and after growth (``t4d track --fusion``): docs/fusion_turn.png.

Run: ``.venv/bin/python benchmarks/render_fusion.py [--out docs/fusion_turn.png] [--frames 20]``

A synthetic bear turns 75° (``t4d synth --motion turn``, 288 × 320 px, masks) and is tracked twice, without and
with fusion. Each row shows three frames (first, middle, last) of the tracked model rendered from the capture's
camera, shaded by its face normals: grey = the source mesh, orange = surface added by growth; beside it, in the
right-most column, the depth frame it was fitted to. Prints the track metrics of both runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image

from transfer4d.render import rasterize
from transfer4d.synth.capture import make_synthetic_capture
from transfer4d.track.track import TrackSettings, run_track

SOURCE_RGB = np.array([170.0, 170.0, 170.0])
ADDED_RGB = np.array([255.0, 140.0, 40.0])


def shaded(vertices, faces, added_face, K, size) -> np.ndarray:
    """(H, W, 3) uint8: faces lit head-on from the camera, source grey, added orange, background black."""
    H, W = size
    face_id = rasterize(vertices, faces, K, H, W).face_id
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    view = tri.mean(axis=1)
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    light = 0.25 + 0.75 * np.abs(np.einsum("ij,ij->i", n, view))
    rgb = np.where(added_face[:, None], ADDED_RGB, SOURCE_RGB) * light[:, None]
    out = np.zeros((H, W, 3))
    on = face_id >= 0
    out[on] = rgb[face_id[on]]
    return np.clip(out, 0, 255).astype(np.uint8)


def depth_image(depth: np.ndarray) -> np.ndarray:
    on = depth > 0
    grey = np.zeros(depth.shape)
    if on.any():
        d = depth[on]
        grey[on] = 255 - 200 * (d - d.min()) / max(np.ptp(d), 1e-9)
    return np.repeat(grey[..., None], 3, axis=2).astype(np.uint8)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/fusion_turn.png"))
    parser.add_argument("--frames", type=int, default=20)
    args = parser.parse_args()
    size = (288, 320)
    capture, gt = make_synthetic_capture(motion="turn", frames=args.frames, vertices=4000, image_size=size, masks=True)
    shown = [0, args.frames // 2, args.frames - 1]
    rows = []
    for fusion in (False, True):
        out = run_track(capture, settings=TrackSettings(fusion=fusion), gt=gt)
        m, tr = out.metrics, out.track
        print(
            f"fusion {fusion}: {m['vertices']} vertices, IoU {m['iou_mean']:.3f} (min {m['iou_min']:.3f}, source-mesh "
            f"ceiling {m['iou_oracle_mean']:.3f}), track_err_rel {m['track_err_rel']:.4f}, coverage at the end "
            f"{m['coverage_final']:.3f} (source vertices {m['coverage_final_source']:.3f}), "
            f"{m['seconds_per_frame']:.2f} s/frame"
        )
        added_face = tr.added[tr.faces].any(axis=1)
        tiles = []
        for t in shown:
            visible = (tr.first_seen <= t)[tr.faces].all(axis=1)  # the model as it stood at frame t
            tiles.append(shaded(tr.trajectory[t], tr.faces[visible], added_face[visible], capture.K, size))
        tiles.append(depth_image(capture.depth_m[shown[-1]]))
        rows.append(np.concatenate(tiles, axis=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.concatenate(rows, axis=0)).save(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
