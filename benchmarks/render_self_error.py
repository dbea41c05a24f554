"""Render a self-transfer against its truth: docs/real_gallop_self_error.png.

Run: ``.venv/bin/python benchmarks/render_self_error.py OUT OUT.png [--frames 1 12 30] [--turn 0]``

OUT is a run folder of a ``t4d synth`` capture (``skeleton.npz``, ``track.npz`` and ``capture.json``). The
skeleton is transferred onto the capture's own complete ground-truth mesh (the same call as ``t4d transfer OUT
--target gt``). Per frame, the top tile is the true mesh and the bottom tile the animated one, rigidly aligned
onto it as ``lpe_rel`` aligns it, both coloured by each vertex's distance to its truth (grey at 0, red at
``--red`` × the diagonal or more), seen from the capture's camera turned ``--turn`` degrees about the vertical.
The animated skeleton is drawn on both.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

sys.path.insert(0, str(Path(__file__).parent))
from render_transfer import _camera_for, _turn_about_vertical  # noqa: E402

from transfer4d.artefacts import recorded_capture_path  # noqa: E402
from transfer4d.io.ground_truth import find_ground_truth  # noqa: E402
from transfer4d.kinematics import bbox_diagonal, kabsch  # noqa: E402
from transfer4d.render.rasterize import face_normals_at_pixels, rasterize  # noqa: E402
from transfer4d.transfer.rest_frame import load_skeleton_at_rest_frame  # noqa: E402
from transfer4d.transfer.transfer import TransferSettings, transfer  # noqa: E402

H, W = 300, 360


def _tile(V: np.ndarray, F: np.ndarray, error: np.ndarray, K: np.ndarray, red: float) -> np.ndarray:
    ras = rasterize(V, F, K, H, W)
    normals = face_normals_at_pixels(V, F, ras, toward_camera=True)
    light = np.array([-0.3, -0.5, -1.0]) / np.linalg.norm([-0.3, -0.5, -1.0])
    shade = np.clip(0.3 + 0.7 * np.clip(normals @ light, 0, 1), 0, 1)
    mask = ras.face_id >= 0
    value = np.zeros((H, W))
    value[mask] = error[F].mean(1)[ras.face_id[mask]]
    t = np.clip(value / red, 0, 1)[..., None]
    colour = np.array([0.7, 0.7, 0.72]) * (1 - t) + np.array([0.85, 0.1, 0.1]) * t
    image = np.ones((H, W, 3))
    image[mask] = shade[mask, None] * colour[mask]
    return (255 * image).astype(np.uint8)


def render(out: Path, png: Path, frames: list[int], turn: float, red: float) -> dict:
    skeleton, rest_frame = load_skeleton_at_rest_frame(out, "auto")
    gt = find_ground_truth(recorded_capture_path(out), pixel_frames=[])
    result = transfer(skeleton, gt.vertices[rest_frame], gt.faces, settings=TransferSettings(in_place=True))
    pred, kept = result.vertices_in_file_order()
    truth = gt.vertices[:, kept]
    # the prepared mesh's faces, re-indexed to ``pred``'s vertices (the file's kept ones); faces on a vertex that
    # has no file vertex (a filled hole's) are left out
    row_of_prepared = np.full(result.vertices.shape[1], -1)
    row_of_prepared[result.prepared.prepared_of_original[kept]] = np.arange(kept.size)
    faces_kept = row_of_prepared[result.faces]
    faces_kept = faces_kept[(faces_kept >= 0).all(axis=1)]
    diagonal = bbox_diagonal(truth[0])
    centre = truth[rest_frame].mean(0)
    K = _camera_for(np.vstack([_turn_about_vertical(truth[t], centre, turn) for t in frames]), H, W)
    tiles, errors = [], []
    for t in frames:
        R, shift = kabsch(pred[t], truth[t])
        aligned = pred[t] @ R.T + shift
        error = np.linalg.norm(aligned - truth[t], axis=1) / diagonal
        top = _tile(_turn_about_vertical(truth[t], centre, turn), faces_kept, error, K, red)
        bottom = _tile(_turn_about_vertical(aligned, centre, turn), faces_kept, error, K, red)
        joints = _turn_about_vertical(result.motion.joint_positions[t] @ R.T + shift, centre, turn)
        tiles.append((np.vstack([top, bottom]), joints))
        errors.append(float(np.sqrt((error**2).mean())))
    canvas = Image.fromarray(np.hstack([tile for tile, _ in tiles]))
    draw = ImageDraw.Draw(canvas)
    parents = result.motion.joint_parents
    for k, ((_, joints), t, e) in enumerate(zip(tiles, frames, errors, strict=True)):
        for row in (0, H):
            uv = (joints @ K.T)[:, :2] / joints[:, 2:3] + np.array([k * W, row])
            for j, p in enumerate(parents):
                if p >= 0:
                    draw.line([tuple(uv[p]), tuple(uv[j])], fill=(0, 60, 200), width=1)
        draw.text((k * W + 5, 5), f"frame {t}: truth, lpe {e:.3f}", fill=(0, 0, 0))
        draw.text((k * W + 5, H + 5), f"frame {t}: self-transfer, aligned", fill=(0, 0, 0))
    draw.text((5, 2 * H - 14), f"{out}: red = {red} x diagonal; rest frame {rest_frame}; turned {turn:.0f} deg",
              fill=(0, 0, 0))  # fmt: skip
    png.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(png)
    return {"png": str(png), "frames": frames, "lpe_per_frame": errors, "rest_frame": rest_frame}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="run folder (skeleton.npz, track.npz, capture.json)")
    parser.add_argument("png", type=Path)
    parser.add_argument("--frames", type=int, nargs="+", default=[1, 12, 30])
    parser.add_argument("--turn", type=float, default=0.0, help="degrees about the vertical")
    parser.add_argument("--red", type=float, default=0.1, help="error (× diagonal) drawn full red")
    args = parser.parse_args()
    print(render(args.out, args.png, args.frames, args.turn, args.red))


if __name__ == "__main__":
    main()
