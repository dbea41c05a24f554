"""Benchmark of the procedural creatures: ``make_creature`` per family at 20k and 100k target vertices.

Run: ``.venv/bin/python benchmarks/bench_creatures.py [--vertices 20000 100000] [--repeats 3]``
(add ``--all-presets`` for every preset)

Prints one row per (family, preset, target): median wall time (and process CPU time) of ``--repeats`` calls,
vertex and face counts, the count's deviation from the target, and whether the mesh is watertight with one
component (trimesh). Also times ``make_motion`` + linear blend skinning of a 90-frame walk
at the largest target.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import trimesh

from transfer4d.kinematics import forward_kinematics, linear_blend_skinning, skinning_matrices
from transfer4d.synth.creatures import FAMILIES, make_creature
from transfer4d.synth.motions import make_motion


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vertices", type=int, nargs="+", default=[20000, 100000])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--all-presets", action="store_true", help="every preset, not only the default")
    args = parser.parse_args()

    print("| family | preset | target | time s (median) | vertices | off target | faces | closed, 1 comp |")
    print("|---|---|---|---|---|---|---|---|")
    for family, presets in FAMILIES.items():
        for preset in presets if args.all_presets else presets[:1]:
            for target in args.vertices:
                times, cpu = [], []
                for _ in range(args.repeats):
                    t0, c0 = time.perf_counter(), time.process_time()
                    c = make_creature(family, preset=preset, vertices=target)
                    times.append(time.perf_counter() - t0)
                    cpu.append(time.process_time() - c0)
                mesh = trimesh.Trimesh(c.rest_vertices, c.faces, process=False)
                ok = mesh.is_watertight and len(mesh.split(only_watertight=False)) == 1 and mesh.volume > 0
                nv = len(c.rest_vertices)
                print(
                    f"| {family} | {preset} | {target} | {np.median(times):.2f} "
                    f"({np.median(cpu):.2f} CPU) | {nv} | "
                    f"{100 * (nv / target - 1):+.1f} % | {len(c.faces)} | {ok} |"
                )
            t0 = time.perf_counter()
            R, root = make_motion(c, "walk", 90)
            t1 = time.perf_counter()
            S = skinning_matrices(
                forward_kinematics(c.joint_parents, c.rest_joint_positions, R, root), c.rest_joint_positions
            )
            linear_blend_skinning(c.rest_vertices, c.skin_weights, S)
            t2 = time.perf_counter()
            print(
                f"|   walk 90 frames | make_motion {t1 - t0:.3f} s | LBS of {len(c.rest_vertices)} vertices "
                f"{t2 - t1:.2f} s | | | | | |"
            )


if __name__ == "__main__":
    main()
