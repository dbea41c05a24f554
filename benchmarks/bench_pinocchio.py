"""Our embedding + skin weights against the Pinocchio peer (Baran & Popović 2007) on the same target meshes.

    .venv/bin/python benchmarks/bench_pinocchio.py RUN_DIR [--targets A.obj B.obj …] [--json OUT.json]

RUN_DIR holds a ``skeleton.npz`` (e.g. a ``t4d run`` of a real gallop); its motion skeleton is embedded and
weighted into every target as ``t4d transfer`` does (up +y; ``transfer``'s prepare + embed + weights steps; its
retargeting and export are not timed). The peer is built from ``../shared/peers/pinocchio`` (``build.sh``, once,
into ``$TMPDIR``) and runs ``AttachWeights MESH -skel quad -fit`` — its built-in 18-joint quadruped template,
every joint placed by construction — on the same file; its wall time covers loading, embedding and bone-heat
weights. Default targets: every ``../shared/data/real_motion/targets/*.obj``. Without the peer (or g++) it says
so and exits 0. This is a benchmark peer, never a dependency: nothing of it goes into the product.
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


def run_peer(binary: Path, mesh: Path) -> dict:
    """Wall time and joints of ``AttachWeights MESH -skel quad -fit`` (in a scratch folder)."""
    with tempfile.TemporaryDirectory() as work:
        t = time.perf_counter()
        try:
            proc = subprocess.run(
                [str(binary), str(mesh.resolve()), "-skel", "quad", "-fit"], cwd=work, capture_output=True,
                text=True, timeout=PEER_RUN_TIMEOUT_S,
            )  # fmt: skip
        except subprocess.TimeoutExpired:  # it hangs now and then on the wolf, which it cannot read
            return {"peer_s": time.perf_counter() - t, "peer_ok": False, "peer_joints": 0}
        seconds = time.perf_counter() - t
        skeleton = Path(work) / "skeleton.out"
        ok = proc.returncode == 0 and skeleton.is_file() and (Path(work) / "attachment.out").is_file()
        joints = len(skeleton.read_text().split("\n")) - 1 if ok else 0
    return {"peer_s": seconds, "peer_ok": ok, "peer_joints": joints}


def run_ours(run_dir: Path, mesh: Path) -> dict:
    """Prepare + embed + weights seconds of our transfer of ``RUN_DIR/skeleton.npz`` onto ``mesh``."""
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
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--targets", nargs="*", type=Path)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    binary = build_peer()
    if binary is None:
        return
    targets = args.targets or sorted((shared_data_dir() / "real_motion" / "targets").glob("*.obj"))
    rows = []
    print("| target | ours: embed + weights s | PJE % (joints) | Pinocchio s | its joints | ours ÷ peer |")
    print("|---|---|---|---|---|---|")
    for mesh in targets:
        row = {"target": mesh.name, **run_ours(args.run_dir, mesh), **run_peer(binary, mesh)}
        ratio = row["ours_embed_weights_s"] / row["peer_s"] if row["peer_ok"] else float("nan")
        row["ratio"] = ratio
        rows.append(row)
        peer = f"{row['peer_s']:.2f}" if row["peer_ok"] else f"failed ({row['peer_s']:.1f} s)"
        print(f"| {mesh.name} | {row['ours_embed_weights_s']:.2f} | {row['ours_pje']:.1f} ({row['ours_joints']}) "
              f"| {peer} | {row['peer_joints']} | {ratio:.2f} |", flush=True)  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
