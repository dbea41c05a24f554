"""Transfer benchmarks: self-transfer on every family × motion, cross-creature (incl. re-posed and turned
targets) and the timing case (≈21k-vertex target, 120 frames).

    .venv/bin/python benchmarks/bench_transfer.py [--quick] [--json OUT.json] [--render PNG]

Prints Markdown tables. Cases reuse the test builders (``tests/transfer_fixtures.py``,
``make_synthetic_capture``, ``target_ground_truth``). ``--render`` draws one frame of a bear→cow transfer (the
cow re-posed and turned 90° in its file) next to the source and the cow's ground truth, as shaded depth.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the tests' case builders
from transfer4d.io.ground_truth import motion_skeleton_from_gt
from transfer4d.kinematics import axis_angle_to_matrix
from transfer4d.metrics.transfer import local_pose_error, peak_rss_mb, relative_vertex_error
from transfer4d.synth.capture import make_synthetic_capture
from transfer4d.synth.target import target_ground_truth
from transfer4d.transfer.transfer import transfer
from transfer_fixtures import pose_creature, spread_legs_head_down  # noqa: E402

FAMILIES = {"quadruped": ("bear", "cow"), "biped": ("human", "stocky"), "hexapod": ("ant", "beetle")}
MOTIONS = ("walk", "nod", "jump", "turn")


def _score(result, gt_vertices):
    pred, kept = result.vertices_in_file_order()
    gt = gt_vertices[:, kept]
    return {
        "pje": result.embedding.joints_embedded_pct,
        "re_rel": float(relative_vertex_error(pred, gt).mean()),
        "lpe_rel": float(local_pose_error(pred, gt).mean()),
        "seconds": sum(result.seconds.values()),
    }


def self_transfer(frames: int, vertices: int) -> list[dict]:
    rows = []
    for family, (preset, _) in FAMILIES.items():
        for motion in MOTIONS:
            _, gt = make_synthetic_capture(
                family=family,
                preset=preset,
                motion=motion,
                frames=frames,
                vertices=vertices,
                image_size=(72, 80),
            )
            src = motion_skeleton_from_gt(gt, rest_frame=0)
            r = transfer(src, gt.vertices[0], gt.faces)
            rows.append({"family": family, "motion": motion, **_score(r, gt.vertices)})
    return rows


def cross_creature(frames: int, vertices: int, families=("quadruped", "biped", "hexapod")) -> list[dict]:
    rows = []
    Ry = axis_angle_to_matrix(np.array([0.0, np.pi / 2, 0.0]))
    for family in families:
        a, b = FAMILIES[family]
        _, gt = make_synthetic_capture(
            family=family, preset=a, motion="walk", frames=frames, vertices=vertices, image_size=(72, 80)
        )
        src = motion_skeleton_from_gt(gt, rest_frame=0)
        tgt, tgt_gt = target_ground_truth(gt, preset=b, vertices=vertices)
        posed, _ = pose_creature(tgt, spread_legs_head_down(tgt))
        variants = {
            "rest": tgt.rest_vertices,
            "rotated 90°": tgt.rest_vertices @ Ry.T,
            "legs spread, head down": posed,
            "posed + rotated 90°": posed @ Ry.T,
        }
        for name, V in variants.items():
            r = transfer(src, V, tgt.faces)
            rows.append(
                {
                    "pair": f"{family} {a}→{b}",
                    "target": name,
                    **_score(r, tgt_gt.vertices),
                    "not_embedded": r.report()["embedding"]["not_embedded_names"],
                }
            )
    return rows


def timing(frames: int, vertices: int) -> dict:
    """Biped (23 joints) human → stocky, ≈``vertices``-vertex target, ``frames`` frames; export included."""
    from transfer4d.io.bvh import write_bvh

    _, gt = make_synthetic_capture(
        family="biped", preset="human", motion="walk", frames=frames, vertices=5000, image_size=(72, 80)
    )
    src = motion_skeleton_from_gt(gt, rest_frame=0)
    tgt, tgt_gt = target_ground_truth(gt, preset="stocky", vertices=vertices)
    t0 = time.perf_counter()
    usage0 = resource.getrusage(resource.RUSAGE_SELF)
    r = transfer(src, tgt.rest_vertices, tgt.faces)
    with tempfile.TemporaryDirectory() as tmp:
        t1 = time.perf_counter()
        r.write_glb(Path(tmp) / "r.glb")
        write_bvh(Path(tmp) / "r.bvh", r.motion)
        export = time.perf_counter() - t1
    total = time.perf_counter() - t0
    usage1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu = (usage1.ru_utime - usage0.ru_utime) + (usage1.ru_stime - usage0.ru_stime)
    s = r.seconds
    return {
        "vertices": int(r.rest_vertices.shape[0]),
        "joints": len(src.joint_names),
        "frames": frames,
        "prepare_s": s["prepare"],
        "embed_s": s["embed"],
        "weights_s": s["weights"],
        "retarget_s": s["retarget"],
        "export_s": export,
        "retarget_export_s": s["retarget"] + export,
        "total_s": total,
        "cpu_s": cpu,
        "load_avg_1min": os.getloadavg()[0],
        "peak_rss_mb": peak_rss_mb(),
        **_score(r, tgt_gt.vertices),
    }


def render_frame(path: Path, *, frame: int = 12, frames: int = 24, vertices: int = 12000) -> dict:
    """PNG: source (bear, GT) | transferred cow | cow ground truth at ``frame``, normal-shaded (PIL)."""
    from PIL import Image, ImageDraw

    from transfer4d.render.rasterize import face_normals_at_pixels, rasterize

    _, gt = make_synthetic_capture(
        family="quadruped",
        preset="bear",
        motion="walk",
        frames=frames,
        vertices=vertices,
        image_size=(72, 80),
    )
    src = motion_skeleton_from_gt(gt, rest_frame=0)
    cow, cow_gt = target_ground_truth(gt, preset="cow", vertices=vertices)
    posed, _ = pose_creature(cow, spread_legs_head_down(cow))
    Ry = axis_angle_to_matrix(np.array([0.0, np.pi / 2, 0.0]))
    r = transfer(src, posed @ Ry.T, cow.faces)
    pred, kept = r.vertices_in_file_order()
    H, W = 360, 400
    meshes = [
        (gt.vertices[frame], gt.faces, (0.55, 0.45, 0.35)),
        (r.vertices[frame], r.faces, (0.35, 0.55, 0.8)),
        (cow_gt.vertices[frame], cow_gt.faces, (0.6, 0.6, 0.6)),
    ]
    allv = np.vstack([m[0] for m in meshes])
    centre = allv.mean(0)
    f = 0.8 * W / max(np.ptp(allv[:, 0]) / centre[2], np.ptp(allv[:, 1]) / centre[2] * W / H)
    K = np.array(
        [[f, 0, W / 2 - f * centre[0] / centre[2]], [0, f, H / 2 - f * centre[1] / centre[2]], [0, 0, 1]]
    )
    light = np.array([-0.3, -0.5, -1.0])
    light /= np.linalg.norm(light)
    panels = []
    for V, F, tint in meshes:
        ras = rasterize(V, F, K, H, W)
        n = face_normals_at_pixels(V, F, ras, toward_camera=True)
        shade = np.clip(0.25 + 0.75 * np.clip(n @ light, 0, 1), 0, 1)
        img = np.ones((H, W, 3))
        mask = ras.face_id >= 0
        img[mask] = shade[mask, None] * np.array(tint)
        panels.append((255 * img).astype(np.uint8))
    canvas = Image.fromarray(np.hstack(panels))
    draw = ImageDraw.Draw(canvas)
    lpe = float(local_pose_error(pred, cow_gt.vertices[:, kept])[frame])
    labels = ["source: bear (ground truth)", f"transferred: cow mesh (lpe_rel {lpe:.3f})", "cow ground truth"]
    for k, text in enumerate(labels):
        draw.text((k * W + 8, 8), text, fill=(0, 0, 0))
    draw.text(
        (8, H - 18),
        f"walk, frame {frame}; cow target given re-posed (legs spread, head down) and turned 90°",
        fill=(0, 0, 0),
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path)
    return {"frame": frame, "lpe_rel_frame": lpe, "path": str(path)}


def _table(rows: list[dict], keys: list[str]) -> str:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4f}" if abs(v) < 10 else f"{v:.1f}"
        if isinstance(v, list):
            return ", ".join(v) or "—"
        return str(v)

    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer frames and vertices")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--only", choices=["self", "cross", "timing", "render"], default=None)
    parser.add_argument("--render", type=Path, default=None, help="also write one rendered frame (PNG)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    frames, vertices = (10, 3000) if args.quick else (30, 8000)
    out: dict = {}
    if args.only == "render" and args.render is None:
        parser.error("--only render needs --render PATH")
    if args.only in (None, "self"):
        out["self"] = self_transfer(frames, vertices)
        print("## Self-transfer (GT skeleton into the capture's own GT mesh)\n")
        print(_table(out["self"], ["family", "motion", "pje", "re_rel", "lpe_rel", "seconds"]))
        print(f"\nmedian lpe_rel {np.median([r['lpe_rel'] for r in out['self']]):.4f}\n")
    if args.only in (None, "cross"):
        out["cross"] = cross_creature(frames, vertices)
        print("## Cross-creature (same motion, other family member; GT from `target_ground_truth`)\n")
        print(_table(out["cross"], ["pair", "target", "pje", "re_rel", "lpe_rel", "seconds", "not_embedded"]))
        for pair in dict.fromkeys(r["pair"] for r in out["cross"]):
            lpe = [r["lpe_rel"] for r in out["cross"] if r["pair"] == pair]
            print(f"\n{pair}: median lpe_rel {np.median(lpe):.4f}")
        print()
    if args.only in (None, "timing"):
        out["timing"] = timing(60 if args.quick else 120, 10000 if args.quick else 21000)
        print("## Timing (biped human → stocky)\n")
        t = out["timing"]
        print(
            _table(
                [t],
                [
                    "vertices",
                    "joints",
                    "frames",
                    "prepare_s",
                    "embed_s",
                    "weights_s",
                    "retarget_export_s",
                    "total_s",
                    "cpu_s",
                    "load_avg_1min",
                    "peak_rss_mb",
                    "pje",
                    "lpe_rel",
                ],
            )
        )
    if args.render is not None:
        out["render"] = render_frame(args.render)
        print(f"\nrendered {out['render']}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
