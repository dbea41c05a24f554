"""Benchmark of the exact rasteriser: ms per 640×576 frame of a ~100k-face mesh.

Run: ``.venv/bin/python benchmarks/bench_render.py [--faces 100000] [--repeats 20] [--frames 24]``

Meshes: a marching-cubes blob (three metaballs, ~1.5 m across) and an icosphere (subdivisions 6, 81 920 faces,
radius 0.75 m), both centred 2.5 m in front of an Azure-Kinect-like NFOV camera (fx = fy = 504, cx = 320,
cy = 288). Prints the median of ``--repeats`` timed calls after one warm-up call (JIT compile / cache load).
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np
import trimesh
from skimage.measure import marching_cubes

from transfer4d.render import face_normals_at_pixels, rasterize, rasterize_sequence
from transfer4d.synth.sensor_noise import SensorNoise, apply_sensor_noise

K = np.array([[504.0, 0.0, 320.0], [0.0, 504.0, 288.0], [0.0, 0.0, 1.0]])
H, W = 576, 640


def blob_mesh(target_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Marching-cubes metaball blob ~1.5 m across, ~target_faces faces, centred at z = 2.5 m."""
    centres = np.array([[-0.35, 0.0, 0.0], [0.35, 0.1, 0.05], [0.0, -0.3, -0.1]])
    radii = np.array([0.45, 0.4, 0.35])

    def build(n: int):
        g = np.linspace(-0.9, 0.9, n)
        X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
        P = np.stack([X, Y, Z], axis=-1)
        field = sum(
            np.exp(-np.sum((P - c) ** 2, axis=-1) / r**2) for c, r in zip(centres, radii, strict=True)
        )
        verts, faces, _, _ = marching_cubes(field, level=0.5, spacing=(g[1] - g[0],) * 3)
        return verts + g[0], faces

    n = 60
    verts, faces = build(n)
    n = int(round(n * np.sqrt(target_faces / len(faces))))  # faces grow ~ n²
    verts, faces = build(n)
    return verts + [0.0, 0.0, 2.5], faces.astype(np.int64)


def time_ms(fn, repeats: int) -> float:
    fn()  # warm-up: JIT compile or cache load
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--faces", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--frames", type=int, default=24, help="frames for the rasterize_sequence timing")
    args = parser.parse_args()

    blob_V, blob_F = blob_mesh(args.faces)
    ico = trimesh.creation.icosphere(subdivisions=6, radius=0.75)
    meshes = {"blob": (blob_V, blob_F), "icosphere6": (ico.vertices + [0.0, 0.0, 2.5], ico.faces)}
    print(f"image {W}x{H}, fx=fy=504, numba threads={numba.get_num_threads()}")
    for name, (V, F) in meshes.items():
        ms = time_ms(lambda V=V, F=F: rasterize(V, F, K, H, W), args.repeats)
        r = rasterize(V, F, K, H, W)
        extent = np.ptp(V, axis=0)
        print(
            f"rasterize {name}: {len(F)} faces, extent {extent[0]:.2f}x{extent[1]:.2f} m, "
            f"{int((r.face_id >= 0).sum())} px covered: {ms:.1f} ms/frame (median of {args.repeats})"
        )

    V, F = meshes["blob"]
    r = rasterize(V, F, K, H, W)
    normals = face_normals_at_pixels(V, F, r)
    rng = np.random.default_rng(0)
    ms_n = time_ms(lambda: face_normals_at_pixels(V, F, r), args.repeats)
    ms_s = time_ms(lambda: apply_sensor_noise(r, normals, K, rng=rng, noise=SensorNoise()), args.repeats)
    print(f"face_normals_at_pixels blob: {ms_n:.1f} ms/frame; apply_sensor_noise: {ms_s:.1f} ms/frame")

    T = args.frames
    shifts = np.linspace(-0.2, 0.2, T)
    V_T = V[None] + np.stack([shifts, np.zeros(T), np.zeros(T)], axis=1)[:, None]
    rasterize_sequence(V_T[:2], F, K, H, W)  # warm-up
    t0 = time.perf_counter()
    rasterize_sequence(V_T, F, K, H, W)
    seq_ms = 1000.0 * (time.perf_counter() - t0) / T
    print(f"rasterize_sequence blob: {T} frames, {seq_ms:.1f} ms/frame (incl. float32 outputs)")


if __name__ == "__main__":
    main()
