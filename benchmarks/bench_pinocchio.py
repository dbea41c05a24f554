"""Our embedding + skin weights against the Pinocchio peer (Baran & Popović 2007) on the same target meshes.

    .venv/bin/python benchmarks/bench_pinocchio.py RUN_DIR [--targets A.obj B.obj …] [--json OUT.json]

RUN_DIR holds a ``skeleton.npz`` (e.g. a ``t4d run`` of a real gallop); its motion skeleton is embedded and
weighted into every target as ``t4d transfer`` does (up +y; ``transfer``'s prepare + embed + weights steps; its
retargeting and export are not timed). The peer is built from ``../shared/peers/pinocchio`` (``build.sh``, once,
into ``$TMPDIR``) and runs ``AttachWeights MESH -skel quad -fit`` — its built-in 18-joint quadruped template,
every joint placed by construction — on the same file; its wall time covers loading, embedding and bone-heat
weights. Default targets: every ``../shared/data/real_motion/targets/*.obj``. Without the peer (or g++) it says
so and exits 0. This is a benchmark peer, never a dependency: nothing of it goes into the product.

The same motion on both rigs (``peer_stretch``): the peer's joints follow our animated target (each moved by our
rig's transform of the bone of ours nearest to it), its bones turn onto the lines between them and skin the file's
mesh with its own weights. Columns: worst-frame stretch p99 of each, and how much each moves the body's shape
(``_pose_change``: mean RMS vertex distance from the rest mesh after the best rigid motion, ÷ the diagonal), so
that a rig which moves less is not taken for one that stretches less.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from transfer4d.bench.suites import shared_data_dir

PEER_TIMEOUT_S = 600  # building it
PEER_RUN_TIMEOUT_S = 120  # one mesh: ≤ 13 s on the real targets


def build_peer() -> Path | None:
    """Path of the built ``AttachWeights``, or None (with a message) when the peer cannot be built here."""
    data = shared_data_dir()  # the peers sit beside the shared data: ../shared/{data,peers}
    script = data.parent / "peers" / "pinocchio" / "build.sh" if data else None
    if script is None or not script.is_file() or shutil.which("g++") is None or shutil.which("make") is None:
        print(f"skipped: the Pinocchio peer needs {script or '../shared/peers/pinocchio'} and g++/make",
              file=sys.stderr)  # fmt: skip
        return None
    out = Path(tempfile.gettempdir()) / "pinocchio-peer"
    binary = out / "AttachWeights"
    if not binary.is_file():
        built = subprocess.run(["bash", str(script), str(out)], capture_output=True, text=True, timeout=PEER_TIMEOUT_S)
        if built.returncode != 0 or not binary.is_file():
            print(f"skipped: building the Pinocchio peer failed: {built.stderr.strip()[-500:]}", file=sys.stderr)
            return None
    return binary


def _read_peer(work: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The peer's ``skeleton.out`` (joints (n, 3) in the file's coordinates, parents (n,)) and ``attachment.out``
    (weights (V, n − 1): bone i is joint i + 1's, from its parent; rows renormalised, the file rounds to 1e-4)."""
    rows = np.array([line.split() for line in (work / "skeleton.out").read_text().split("\n") if line.strip()], float)
    weights = np.loadtxt(work / "attachment.out", ndmin=2)
    weights /= np.maximum(weights.sum(1, keepdims=True), 1e-12)
    return rows[:, 1:4], rows[:, 4].astype(np.int64), weights


def run_peer(binary: Path, mesh: Path) -> dict:
    """Wall time, joints and the rig (``peer_rig``: joints, parents, weights; None when it failed) of
    ``AttachWeights MESH -skel quad -fit`` (in a scratch folder)."""
    with tempfile.TemporaryDirectory() as work:
        t = time.perf_counter()
        try:
            proc = subprocess.run(
                [str(binary), str(mesh.resolve()), "-skel", "quad", "-fit"], cwd=work, capture_output=True,
                text=True, timeout=PEER_RUN_TIMEOUT_S,
            )  # fmt: skip
        except subprocess.TimeoutExpired:  # it hangs now and then on the wolf, which it cannot read
            return {"peer_s": time.perf_counter() - t, "peer_ok": False, "peer_joints": 0, "peer_rig": None}
        seconds = time.perf_counter() - t
        ok = proc.returncode == 0 and all((Path(work) / f).is_file() for f in ("skeleton.out", "attachment.out"))
        rig = _read_peer(Path(work)) if ok else None
    return {"peer_s": seconds, "peer_ok": ok, "peer_joints": 0 if rig is None else len(rig[1]), "peer_rig": rig}


def _nearest_owner(points: np.ndarray, joints: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(n,) for each point, the joint of ours whose transform moves the bone of ours nearest to it (our bone
    parent → child moves with the parent)."""
    from transfer4d.transfer.bone_heat import point_segment_distances

    kids = np.arange(1, joints.shape[0])
    dist, _ = point_segment_distances(points, joints[parents[kids]], joints[kids])
    return parents[kids][np.argmin(dist, axis=1)]


def _pose_change(rest: np.ndarray, animated: np.ndarray) -> float:
    """Mean over frames of the RMS distance of the animated vertices from the rest mesh once the best rigid
    motion is taken out (how much the body's shape moves), per metre of the rest mesh's diagonal."""
    from transfer4d.kinematics import bbox_diagonal, kabsch

    R, t = kabsch(np.broadcast_to(rest, animated.shape), animated)
    aligned = np.einsum("tab,vb->tva", R, rest) + t[:, None]
    return float(np.sqrt(((animated - aligned) ** 2).sum(-1).mean(-1)).mean() / bbox_diagonal(rest))


def peer_animation(result, rig, mesh: Path) -> dict | None:
    """The peer's rig moved by our animation, on the file's own mesh (None when the peer's weights do not match
    the file's vertices). Every peer joint follows our animation (our skinning transform of the bone of ours
    nearest to it); each peer bone turns onto the line between its two moved joints from the rotation of that same
    bone of ours (the twist the line cannot give); linear blend skinning with the peer's weights, each bone
    pivoting at its moved parent joint.

    returns : rest (V, 3) and faces (F, 3) of the file's mesh in the source frame, peer (T, V, 3) animated by the
              peer's rig, ours (T, n, 3) our animated target at the file vertices ``kept`` (n,), faces_kept over them
    """
    from transfer4d.io.mesh_io import read_mesh
    from transfer4d.kinematics import forward_kinematics, skinning_matrices
    from transfer4d.transfer.retarget import rotation_between

    file_vertices, faces = read_mesh(mesh)
    peer_joints, peer_parents, weights = rig
    if weights.shape[0] != file_vertices.shape[0]:
        print(f"{mesh.name}: the peer wrote weights for {weights.shape[0]} vertices, the file has "
              f"{file_vertices.shape[0]}: no stretch comparison", file=sys.stderr)  # fmt: skip
        return None
    A = result.aligned.source_from_file
    rest = file_vertices @ A[:3, :3].T + A[:3, 3]  # the file's mesh where our rig put it (source frame)
    peer_joints = peer_joints @ A[:3, :3].T + A[:3, 3]
    motion = result.motion
    ours_rest, parents = motion.rest_joint_positions, np.asarray(motion.joint_parents)
    world = forward_kinematics(parents, ours_rest, motion.local_rotations, motion.root_translations)
    S = skinning_matrices(world, ours_rest)  # (T, J, 4, 4)
    owner = _nearest_owner(peer_joints, ours_rest, parents)
    moved = np.einsum("tkab,kb->tka", S[:, owner][..., :3, :3], peer_joints) + S[:, owner][..., :3, 3]  # (T, n, 3)
    T = S.shape[0]
    animated = np.zeros((T, rest.shape[0], 3))
    for i in range(1, peer_joints.shape[0]):
        a = peer_parents[i]
        middle = 0.5 * (peer_joints[a] + peer_joints[i])
        G = S[:, _nearest_owner(middle[None], ours_rest, parents)[0], :3, :3]  # (T, 3, 3)
        R = np.stack([rotation_between(g @ (peer_joints[i] - peer_joints[a]), moved[f, i] - moved[f, a]) @ g
                      for f, g in enumerate(G)])  # fmt: skip
        bone = np.einsum("tab,vb->tva", R, rest - peer_joints[a]) + moved[:, a][:, None]
        animated += weights[:, i - 1][None, :, None] * bone
    ours, kept = result.vertices_in_file_order()
    return {"rest": rest, "faces": faces, "peer": animated, "ours": ours, "kept": kept,
            "faces_kept": _reindex(faces, kept, rest.shape[0])}  # fmt: skip


def peer_stretch(result, rig, mesh: Path) -> dict:
    """The peer's rig and ours under the same motion (``peer_animation``), on the file's own mesh: worst-frame
    stretch p99 and how much each moves the body (``_pose_change``); {} when the peer's weights do not fit."""
    from transfer4d.metrics.transfer import edge_stretch

    a = peer_animation(result, rig, mesh)
    if a is None:
        return {}
    rest_kept = a["rest"][a["kept"]]
    return {
        "peer_stretch_p99": edge_stretch(a["rest"], a["faces"], a["peer"]).p99_worst,
        "ours_stretch_p99": edge_stretch(rest_kept, a["faces_kept"], a["ours"]).p99_worst,
        "peer_pose_change": _pose_change(a["rest"], a["peer"]),
        "ours_pose_change": _pose_change(rest_kept, a["ours"]),
    }


def render_side_by_side(anim: dict, png: Path, title: str) -> None:
    """Frames (first, ours' worst, the peer's worst, last) of our animated target (top row) and the peer's rig
    under the same motion (bottom row), shaded by edge stretch as ``render_transfer.py`` does."""
    from PIL import Image, ImageDraw
    from render_transfer import _camera_for, _panel

    from transfer4d.metrics.transfer import edge_stretch

    rest, faces, kept = anim["rest"], anim["faces"], anim["kept"]
    size = float(np.linalg.norm(np.ptp(rest, axis=0)))
    shift = np.array([0.0, 0.0, 3.0 * size]) - rest.mean(0)  # seen from 3 sizes away, straight ahead
    ours_full = np.repeat((rest + shift)[None], anim["ours"].shape[0], axis=0)  # vertices we dropped stay at rest
    ours_full[:, kept] = anim["ours"] + shift
    rows = {"ours": ours_full, "the peer's rig": anim["peer"] + shift}
    stretch = {k: edge_stretch(rest + shift, faces, v) for k, v in rows.items()}
    T = ours_full.shape[0]
    frames = sorted({0, stretch["ours"].worst_frame, stretch["the peer's rig"].worst_frame, T - 1})
    H, W = 260, 320
    K = _camera_for(np.vstack([v[frames].reshape(-1, 3) for v in rows.values()]), H, W)
    image = np.vstack([
        np.hstack([_panel(v[t], faces, edge_stretch(rest + shift, faces, v[t : t + 1]).vertex_stretch, K, H, W)
                   for t in frames])
        for v in rows.values()
    ])  # fmt: skip
    canvas = Image.fromarray(image)
    draw = ImageDraw.Draw(canvas)
    for r, (name, st) in enumerate(stretch.items()):
        for k, t in enumerate(frames):
            draw.text((k * W + 6, r * H + 6), f"{name}, frame {t}: stretch p99 {st.p99_per_frame[t]:.2f}x",
                      fill=(0, 0, 0))  # fmt: skip
    draw.text((6, 2 * H - 16), title, fill=(0, 0, 0))
    canvas.save(png)


def _reindex(faces: np.ndarray, kept: np.ndarray, n: int) -> np.ndarray:
    """Faces over the file vertices ``kept`` only (faces with a dropped vertex left out), renumbered."""
    index = -np.ones(n, dtype=np.int64)
    index[kept] = np.arange(kept.size)
    F = index[faces]
    return F[(F >= 0).all(axis=1)]


def run_ours(run_dir: Path, mesh: Path) -> dict:
    """Prepare + embed + weights seconds of our transfer of ``RUN_DIR/skeleton.npz`` onto ``mesh`` (and the
    result, ``ours_result``, for the stretch comparison)."""
    from transfer4d.io.mesh_io import read_mesh
    from transfer4d.transfer.prepare import parse_axis
    from transfer4d.transfer.rest_frame import load_skeleton_at_rest_frame
    from transfer4d.transfer.transfer import TransferSettings, transfer

    skeleton, _ = load_skeleton_at_rest_frame(run_dir)  # at the rest frame `t4d transfer` takes by default
    vertices, faces = read_mesh(mesh)
    t = time.perf_counter()
    result = transfer(skeleton, vertices, faces, settings=TransferSettings(up=parse_axis("+y")))  # as `t4d transfer`
    wall = time.perf_counter() - t
    s = result.seconds
    return {
        "ours_embed_weights_s": s["prepare"] + s["embed"] + s["weights"],
        "ours_total_s": wall,
        "ours_joints": len(skeleton.joint_names),
        "ours_pje": result.embedding.joints_embedded_pct,
        "ours_result": result,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--targets", nargs="*", type=Path)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--png", type=Path, help="also render both rigs under the same motion, one PNG per target "
                    "(PNG's stem + _<target>.png)")  # fmt: skip
    args = ap.parse_args()
    binary = build_peer()
    if binary is None:
        return
    targets = args.targets or sorted((shared_data_dir() / "real_motion" / "targets").glob("*.obj"))
    rows = []
    print("| target | ours: embed + weights s | PJE % (joints) | Pinocchio s | its joints | ours ÷ peer "
          "| stretch p99 (pose change), same motion: ours | Pinocchio's rig |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for mesh in targets:
        row = {"target": mesh.name, **run_ours(args.run_dir, mesh), **run_peer(binary, mesh)}
        result, rig = row.pop("ours_result"), row.pop("peer_rig")
        ratio = row["ours_embed_weights_s"] / row["peer_s"] if row["peer_ok"] else float("nan")
        row["ratio"] = ratio
        row.update(peer_stretch(result, rig, mesh) if rig else {})
        if args.png and "peer_stretch_p99" in row:
            png = args.png.with_name(f"{args.png.stem}_{mesh.stem}.png")
            render_side_by_side(peer_animation(result, rig, mesh), png,
                                f"{mesh.name} driven by {args.run_dir.name}: ours (top), the peer's rig (bottom)")
        rows.append(row)
        peer = f"{row['peer_s']:.2f}" if row["peer_ok"] else f"failed ({row['peer_s']:.1f} s)"
        stretch = "— | —"
        if "peer_stretch_p99" in row:
            stretch = (f"{row['ours_stretch_p99']:.2f}× ({row['ours_pose_change']:.4f}) | "
                       f"{row['peer_stretch_p99']:.2f}× ({row['peer_pose_change']:.4f})")  # fmt: skip
        print(f"| {mesh.name} | {row['ours_embed_weights_s']:.2f} | {row['ours_pje']:.1f} ({row['ours_joints']}) "
              f"| {peer} | {row['peer_joints']} | {ratio:.2f} | {stretch} |", flush=True)  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
