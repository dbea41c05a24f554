"""Render frames of a run's animated target, shaded by edge stretch, to look at the result (not just numbers).

    .venv/bin/python benchmarks/render_transfer.py OUT --target MESH -o PNG [--frames 0,12,24] [--up +y|any] [--joints]
        [--rest-frame auto|source|N]

Re-runs the transfer of ``OUT/skeleton.npz`` onto MESH in-process (the same ``transfer`` call as ``t4d
transfer``) and draws, per chosen frame (default: first, worst-stretch, last), the animated target seen from the
capture's camera (top row) and turned 90° about the vertical (bottom row). Grey = edges within 1.25× of their
bind-pose length; yellow → red = stretched up to 3× and beyond.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def _camera_for(points: np.ndarray, H: int, W: int) -> np.ndarray:
    """Intrinsics framing the 1st–99th percentile box of ``points`` (a few flying vertices do not zoom out)."""
    lo, hi = np.percentile(points, 1, axis=0), np.percentile(points, 99, axis=0)
    centre = (lo + hi) / 2
    depth = max(float(centre[2]), 1e-3)
    span = max((hi[0] - lo[0]) / depth, (hi[1] - lo[1]) / depth * W / H, 1e-6)
    f = 0.8 * W / span
    return np.array(
        [[f, 0, W / 2 - f * centre[0] / depth], [0, f, H / 2 - f * centre[1] / depth], [0, 0, 1]]
    )


def _turn_about_vertical(V: np.ndarray, centre: np.ndarray, degrees: float) -> np.ndarray:
    from transfer4d.kinematics import axis_angle_to_matrix

    R = axis_angle_to_matrix(np.array([0.0, np.radians(degrees), 0.0]))
    return (V - centre) @ R.T + centre


def _panel(V, F, vertex_stretch, K, H, W) -> np.ndarray:
    from transfer4d.render.rasterize import face_normals_at_pixels, rasterize

    ras = rasterize(V, F, K, H, W)
    n = face_normals_at_pixels(V, F, ras, toward_camera=True)
    light = np.array([-0.3, -0.5, -1.0]) / np.linalg.norm([-0.3, -0.5, -1.0])
    shade = np.clip(0.3 + 0.7 * np.clip(n @ light, 0, 1), 0, 1)
    mask = ras.face_id >= 0
    face_stretch = vertex_stretch[F].max(1)
    s = np.zeros((H, W))
    s[mask] = face_stretch[ras.face_id[mask]]
    t = np.clip((s - 1.25) / (3.0 - 1.25), 0.0, 1.0)
    grey, yellow, red = np.array([0.7, 0.7, 0.72]), np.array([0.95, 0.8, 0.2]), np.array([0.85, 0.1, 0.1])
    colour = np.where((t < 0.5)[..., None], grey + (yellow - grey) * (2 * t)[..., None],
                      yellow + (red - yellow) * (2 * t - 1)[..., None])  # fmt: skip
    colour[(s <= 1.25)] = grey
    img = np.ones((H, W, 3))
    img[mask] = shade[mask, None] * colour[mask]
    return (255 * img).astype(np.uint8)


def _draw_joints(draw, motion, shift: np.ndarray, frames: list[int], K: np.ndarray, W: int) -> None:
    """Bones as lines and joints named (without the ``joint_`` prefix) on each top-row panel."""
    for k, t in enumerate(frames):
        P = motion.joint_positions[t] + shift
        uv = (P @ K.T)[:, :2] / P[:, 2:3] + np.array([k * W, 0.0])
        for j, p in enumerate(motion.joint_parents):
            if p >= 0:
                draw.line([tuple(uv[p]), tuple(uv[j])], fill=(0, 60, 200), width=1)
        for j, name in enumerate(motion.joint_names):
            draw.text((uv[j, 0] + 2, uv[j, 1] - 5), name.replace("joint_", ""), fill=(0, 0, 120))


def render(
    out: Path, target: Path, png: Path, *, frames=None, retarget: str = "delta", up: str | None = None,
    joints: bool = False, rest_frame: str = "auto",
) -> dict:
    from PIL import Image, ImageDraw

    from transfer4d.io.mesh_io import read_mesh
    from transfer4d.metrics.transfer import edge_stretch
    from transfer4d.transfer.prepare import parse_axis
    from transfer4d.transfer.rest_frame import load_skeleton_at_rest_frame
    from transfer4d.transfer.transfer import TransferSettings, transfer

    skeleton, rest_index = load_skeleton_at_rest_frame(out, rest_frame)
    V0, F0 = read_mesh(target)
    settings = TransferSettings(retarget=retarget, up=parse_axis(up) if up and up != "any" else None)
    r = transfer(skeleton, V0, F0, settings=settings, name=str(target))
    # seen from 3 sizes away, straight ahead (the capture's camera may be close or oblique)
    size = float(np.linalg.norm(np.ptp(r.rest_vertices, axis=0)))
    shift = np.array([0.0, 0.0, 3.0 * size]) - r.rest_vertices.mean(0)
    rest, F, animated = r.rest_vertices + shift, r.faces, r.vertices + shift
    stretch = edge_stretch(rest, F, animated)
    T = r.vertices.shape[0]
    frames = list(frames) if frames else sorted({0, stretch.worst_frame, T - 1})
    H, W = 300, 340
    centre = rest.mean(0)
    K_front = _camera_for(animated[frames].reshape(-1, 3), H, W)
    side = [_turn_about_vertical(animated[t], centre, 90.0) for t in frames]
    K_side = _camera_for(np.vstack(side), H, W)
    columns = []
    for t, Vs in zip(frames, side, strict=True):
        per_vertex = edge_stretch(rest, F, animated[t : t + 1]).vertex_stretch
        top = _panel(animated[t], F, per_vertex, K_front, H, W)
        bottom = _panel(Vs, F, per_vertex, K_side, H, W)
        columns.append(np.vstack([top, bottom]))
    canvas = Image.fromarray(np.hstack(columns))
    draw = ImageDraw.Draw(canvas)
    if joints:  # the target's own skeleton over the top row (where each source joint ended up)
        _draw_joints(draw, r.motion, shift, frames, K_front, W)
    for k, t in enumerate(frames):
        draw.text((k * W + 6, 6), f"frame {t}: stretch p99 {stretch.p99_per_frame[t]:.2f}x", fill=(0, 0, 0))
    draw.text(
        (6, 2 * H - 16),
        f"{target.name} driven by {out.name}/skeleton.npz ({len(skeleton.joint_names)} joints, "
        f"{r.embedding.joints_embedded_pct:.0f}% embedded, {retarget}, rest frame {rest_index}); "
        "bottom: turned 90 deg",
        fill=(0, 0, 0),
    )
    png.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(png)
    return {
        "frames": frames, "rest_frame": rest_index, "stretch_p99_worst": stretch.p99_worst,
        "stretch_p99_rest": round(float(stretch.p99_per_frame[rest_index]), 6), "png": str(png),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="run folder with skeleton.npz")
    parser.add_argument("--target", type=Path, required=True)
    parser.add_argument("-o", "--png", type=Path, required=True)
    parser.add_argument("--frames", default=None, help="comma-separated frame numbers")
    parser.add_argument("--joints", action="store_true", help="draw the target's skeleton on the top row")
    parser.add_argument("--retarget", choices=["delta", "absolute"], default="delta")
    # the same default as `t4d transfer --up`: a render must show what the run made (a free search can differ)
    parser.add_argument("--up", default="+y", help="the target file's up axis, as for t4d transfer --up; 'any'")
    parser.add_argument("--rest-frame", default="auto", help="as for t4d transfer --rest-frame")
    args = parser.parse_args()
    frames = [int(x) for x in args.frames.split(",")] if args.frames else None
    result = render(
        args.out, args.target, args.png, frames=frames, retarget=args.retarget, up=args.up, joints=args.joints,
        rest_frame=args.rest_frame,
    )
    print(result)


if __name__ == "__main__":
    main()
