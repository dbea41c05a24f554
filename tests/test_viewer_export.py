"""Viewer data export, page writing, the local server and ``t4d view`` (no browser here; see
test_viewer_browser.py). ``write_fixture_run`` builds a small complete run folder that both files use."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from transfer4d.artefacts import record_capture_path, save_npz, write_json
from transfer4d.camera import backproject_pixels
from transfer4d.errors import InputError
from transfer4d.io.capture import write_capture_folder
from transfer4d.io.gltf import GLTF_FROM_CAMERA
from transfer4d.kinematics import forward_kinematics
from transfer4d.records import Capture, MotionSkeleton, Track
from transfer4d.skeleton.skeleton import motion_skeleton_arrays
from transfer4d.track.track import save_track
from transfer4d.viewer.export import (
    data_script,
    decimate_grid_mesh,
    dequantize,
    export_viewer_data,
    growth_order,
    parse_data_script,
    per_frame_series,
    quantize,
    sample_point_clouds,
    scalar_metrics,
)

# ------------------------------------------------------------------------------------------ fixture run
SPHERE_R = 0.25
SPHERE_Z = 1.5
FLOOR_Y = 0.3  # camera frame: y down, so the floor is below the sphere


def _sphere_centre(t: int, frames: int) -> np.ndarray:
    return np.array([0.18 * math.sin(2 * math.pi * t / max(frames, 1)), 0.0, SPHERE_Z])


def _depth_frames(frames: int, H: int, W: int, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A sphere moving sideways above a floor plane: depth (T, H, W) metres and sphere masks (T, H, W)."""
    rows, cols = np.mgrid[0:H, 0:W].astype(np.float64)
    d = np.stack([(cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones_like(rows)], -1)  # z = 1 rays
    with np.errstate(divide="ignore"):
        floor = np.where(d[..., 1] > 1e-6, FLOOR_Y / d[..., 1], 0.0)
    floor[floor > 4.0] = 0.0
    depth = np.zeros((frames, H, W))
    masks = np.zeros((frames, H, W), dtype=bool)
    for t in range(frames):
        c = _sphere_centre(t, frames)
        a = (d**2).sum(-1)
        b = -2 * (d @ c)
        disc = b**2 - 4 * a * ((c**2).sum() - SPHERE_R**2)
        hit = disc > 0
        z = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)
        on_sphere = hit & ((floor == 0) | (z < floor))
        depth[t] = np.where(on_sphere, z, floor)
        masks[t] = on_sphere
    return depth, masks


def _grid_faces(pixel_index: np.ndarray) -> np.ndarray:
    """Two triangles per 2×2 block of valid pixels. pixel_index: (H, W) vertex index or −1."""
    a, b, c, d = pixel_index[:-1, :-1], pixel_index[:-1, 1:], pixel_index[1:, :-1], pixel_index[1:, 1:]
    ok = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    a, b, c, d = a[ok], b[ok], c[ok], d[ok]
    return np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])


def write_fixture_run(
    out: Path,
    *,
    frames: int = 8,
    size: tuple[int, int] = (60, 80),
    capture: bool = True,
    track: bool = True,
    skeleton: bool = True,
    glb: bool = True,
    metrics: bool = True,
) -> Path:
    """A small run folder: capture (+ capture.json), track.npz, skeleton.npz, result.glb, track_metrics.json.

    The capture is a sphere (radius 0.25 m, 1.5 m away) swinging sideways above a floor; the track follows it
    exactly (with a vertical squash), the skeleton has a root, a head above it and two arms (one swinging).
    """
    H, W = size
    out.mkdir(parents=True, exist_ok=True)
    K = np.array([[0.9 * W, 0.0, W / 2 - 0.5], [0.0, 0.9 * W, H / 2 - 0.5], [0.0, 0.0, 1.0]])
    depth, masks = _depth_frames(frames, H, W, K)
    if capture:
        cap = Capture(depth_m=depth.astype(np.float32), K=K, frame_names=tuple(f"frame_{t:03d}" for t in range(frames)))
        folder = write_capture_folder(out.parent / f"{out.name}_capture", cap)
        record_capture_path(out, folder)
    rows, cols = np.nonzero(masks[0])
    vertices = backproject_pixels(rows, cols, depth[0, rows, cols], K)
    index = np.full((H, W), -1, dtype=np.int64)
    index[rows, cols] = np.arange(len(rows))
    faces = _grid_faces(index)
    c0 = _sphere_centre(0, frames)
    traj = np.empty((frames, len(vertices), 3))
    for t in range(frames):
        squash = 1.0 + 0.15 * math.sin(2 * math.pi * t / frames)
        rel = vertices - c0
        traj[t] = _sphere_centre(t, frames) + rel * np.array([1.0, squash, 1.0])
    if track:
        save_track(out / "track.npz", Track(
            vertices=vertices, faces=faces, normals=np.tile([0.0, 0.0, -1.0], (len(vertices), 1)), source_frame=0,
            vertex_pixel=np.stack([rows, cols], 1), trajectory=traj, node_positions=np.zeros((0, 3)),
            node_edges=np.zeros((0, 2), np.int64), node_rotations=np.zeros((frames, 0, 3, 3)),
            node_translations=np.zeros((frames, 0, 3)),
        ))  # fmt: skip
    if skeleton:
        # root, head above it, two arms; the root turns about the camera axis (everything swings with it)
        rest = np.array([[0, 0, 0], [0, -0.2, 0], [0.2, 0.0, 0], [-0.2, 0.0, 0]]) + c0
        parents = np.array([-1, 0, 0, 0])
        local = np.tile(np.eye(3), (frames, 4, 1, 1))
        swing = 0.8 * np.sin(2 * np.pi * np.arange(frames) / frames)
        local[:, 0] = Rotation.from_rotvec(swing[:, None] * [0.0, 0.0, 1.0]).as_matrix()
        root = np.stack([rest[0] - c0 + _sphere_centre(t, frames) for t in range(frames)])
        joints = forward_kinematics(parents, rest, local, root)[..., :3, 3]
        motion = MotionSkeleton(("root", "head", "arm_r", "arm_l"), parents, rest, local, root, joints)
        save_npz(out / "skeleton.npz", motion_skeleton_arrays(motion))
    if glb:
        write_fixture_glb(out / "result.glb", frames=frames)
    if metrics:
        iou = [0.95 - 0.02 * math.sin(t) for t in range(frames)]
        err = [0.002 + 0.001 * t for t in range(frames)]
        write_json(
            out / "track_metrics.json",
            {
                "iou_mean": float(np.mean(iou)),
                "frames": frames,
                "solver": "gn",
                "per_frame": {"iou": iou, "track_err_m": err},
                "poor_frames": [],
            },
        )
    return out


def write_fixture_glb(path: Path, *, frames: int) -> Path:
    """A skinned, animated two-bone bar (a box 0.1 × 0.6 × 0.1 m, camera frame) bending over ``frames``."""
    import trimesh

    from transfer4d.io.gltf import Skin, write_glb

    bar = trimesh.creation.box(extents=(0.1, 0.6, 0.1))
    bar = bar.subdivide().subdivide().subdivide()
    centre = np.array([0.0, 0.0, SPHERE_Z])
    v = np.asarray(bar.vertices) + centre
    rest = np.array([[0.0, 0.3, 0.0], [0.0, 0.0, 0.0]]) + centre  # root at the bottom (y down), joint at the middle
    upper = np.clip((centre[1] - v[:, 1]) / 0.1 + 0.5, 0.0, 1.0)  # 1 above the middle (smaller y)
    sj = np.tile(np.array([0, 1, 0, 0]), (len(v), 1))
    sw = np.stack([1 - upper, upper, np.zeros(len(v)), np.zeros(len(v))], 1)
    L = np.tile(np.eye(3), (frames, 2, 1, 1))
    for t in range(frames):
        a = math.radians(80) * t / max(frames - 1, 1)
        L[t, 1] = [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
    root = np.tile(rest[0], (frames, 1))
    parents = np.array([-1, 0])
    skeleton = MotionSkeleton(
        ("root", "mid"), parents, rest, L, root, forward_kinematics(parents, rest, L, root)[..., :3, 3]
    )
    return write_glb(path, v, np.asarray(bar.faces), skeleton, Skin(sj, sw), fps=30.0)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory) -> Path:
    return write_fixture_run(tmp_path_factory.mktemp("viewer") / "run")


# ------------------------------------------------------------------------------------------ packing
def test_quantize_round_trip_within_half_a_step():
    rng = np.random.default_rng(1)
    lo, hi = np.array([-1.0, 0.5, 2.0]), np.array([1.0, 0.6, 4.0])
    p = rng.uniform(lo, hi, size=(1000, 3))
    q = quantize(p, lo, hi)
    assert q.dtype == np.int16
    step = (hi - lo) / 2 / 32767
    assert np.all(np.abs(dequantize(q, lo, hi) - p) <= step / 2 + 1e-12)
    outside = quantize(np.array([[5.0, 5.0, 5.0], [np.nan, -np.inf, 0.0]]), lo, hi)
    assert np.all(outside[0] == 32767)  # clipped to the box, not wrapped round
    assert outside[1].tolist() == [0, -32767, -32767]


def test_point_clouds_capped_stable_and_on_the_depth():
    K = np.array([[50.0, 0, 15], [0, 50.0, 10], [0, 0, 1]])
    depth = np.ones((3, 20, 30), dtype=np.float32)
    depth[2, :, :15] = 0.0  # half the last frame has no reading
    points, counts, candidates = sample_point_clouds(depth, K, max_points=100)
    assert counts.tolist() == [100, 100, 100] and candidates.tolist() == [600, 600, 300]
    assert points.shape == (300, 3) and points.dtype == np.float32
    np.testing.assert_allclose(points[:, 2], 1.0)
    np.testing.assert_array_equal(points[:100], points[100:200])  # same pixels on identical frames
    cols = points[:, 0] / points[:, 2] * K[0, 0] + K[0, 2]
    rows = points[:, 1] / points[:, 2] * K[1, 1] + K[1, 2]
    np.testing.assert_allclose(cols, np.rint(cols), atol=1e-4)  # back-projected pixel centres
    np.testing.assert_allclose(points, backproject_pixels(np.rint(rows), np.rint(cols), points[:, 2], K), atol=1e-6)
    assert np.all(cols[200:] >= 14.5)  # no point from the empty half
    crop = (np.array([-1.0, -1.0, 0.5]), np.array([0.0, 1.0, 1.5]))  # left half of the image only
    points, counts, _ = sample_point_clouds(depth, K, max_points=10_000, crop=crop)
    assert np.all(points[:, 0] <= 0.0) and counts[0] == 20 * 16 and counts[2] == 20  # the column at x = 0 stays


def _plane_grid(H: int, W: int, *, gap_col: int | None = None):
    rows, cols = np.mgrid[0:H, 0:W]
    rows, cols = rows.ravel(), cols.ravel()
    z = np.full(rows.shape, 2.0)
    if gap_col is not None:
        z[cols >= gap_col] = 3.0  # a depth jump: the source mesh is cut there
    v = np.stack([(cols - W / 2) * z / 100.0, (rows - H / 2) * z / 100.0, z], 1)
    index = np.arange(H * W).reshape(H, W)
    faces = _grid_faces(np.where((np.arange(W) == gap_col - 1)[None, :], -1, index) if gap_col else index)
    return v, faces, np.stack([rows, cols], 1)


def test_decimate_grid_mesh_keeps_the_grid_and_its_holes():
    v, f, pix = _plane_grid(100, 100)
    keep, faces = decimate_grid_mesh(v, f, pix, max_vertices=2600)
    assert len(keep) == 2500  # stride 2
    assert len(faces) == 2 * 49 * 49 and faces.max() < len(keep) and faces.min() >= 0
    np.testing.assert_array_equal(pix[keep] % 2, 0)
    same_keep, same_faces = decimate_grid_mesh(v, f, pix, max_vertices=20_000)
    assert len(same_keep) == len(v) and same_faces is not None and len(same_faces) == len(f)
    v, f, pix = _plane_grid(60, 60, gap_col=30)
    keep, faces = decimate_grid_mesh(v, f, pix, max_vertices=1000)
    z = v[keep][faces][..., 2]
    assert len(faces) > 0 and np.all(z.max(1) - z.min(1) < 0.5)  # no triangle bridges the depth jump


def test_decimate_grid_mesh_keeps_vertices_without_a_pixel():
    """Vertex pixel −1 (added by fusion, not from the source frame): kept with their faces, never gridded."""
    v, f, pix = _plane_grid(40, 40)
    n = len(v)
    pv, pf, _ = _plane_grid(5, 6)  # a small patch of added surface behind the plane
    extra_faces = pf + n
    bridge = np.array([[0, n, 1], [n, n + 1, 0]])  # to grid vertex 0 (pixel (0, 0): kept) and 1 (dropped)
    v2 = np.concatenate([v, pv + [0.0, 0.0, 0.5]])
    f2 = np.concatenate([f, extra_faces, bridge])
    pix2 = np.concatenate([pix, np.full((len(pv), 2), -1)])
    pix2[n + 3] = [-1, 7]  # one negative entry is enough
    keep, faces = decimate_grid_mesh(v2, f2, pix2, max_vertices=500)
    assert len(keep) <= 500 and np.all(np.diff(keep) > 0)
    assert faces.dtype == np.int64 and faces.min() >= 0 and faces.max() < len(keep)
    extra = np.arange(n, len(v2))
    assert np.isin(extra, keep).all()  # every added vertex is kept
    on_grid = keep[keep < n]
    np.testing.assert_array_equal(pix[on_grid] % 2, 0)  # the grid part is decimated at stride 2 as before
    grid_only, no_extra = decimate_grid_mesh(v, f, pix, max_vertices=500 - len(pv))
    np.testing.assert_array_equal(on_grid, grid_only)
    original = {tuple(t) for t in keep[faces].tolist()}
    assert {tuple(t) for t in extra_faces.tolist()} <= original  # the added surface stays whole
    assert (0, n, 1) not in original and (n, n + 1, 0) in original  # only faces to kept grid vertices survive
    assert len(faces) == len(no_extra) + len(extra_faces) + 1
    # the added vertices alone fill the budget: the mesh is returned as is
    keep, faces = decimate_grid_mesh(v2, f2, pix2, max_vertices=len(pv))
    np.testing.assert_array_equal(keep, np.arange(len(v2)))
    np.testing.assert_array_equal(faces, f2)


def test_per_frame_series_and_scalars():
    m = {
        "iou_mean": 0.9,
        "ok": True,
        "solver": "gn",
        "iou_per_frame": [0.9, float("nan"), 0.8],
        "per_frame": {"err": [1, 2, 3], "short": [1, 2]},
        "flags": [True, False, True],
        "poor": [],
    }
    s = per_frame_series(m, frames=3)
    assert s == {"iou_per_frame": [0.9, None, 0.8], "per_frame.err": [1.0, 2.0, 3.0]}
    assert "per_frame.short" in per_frame_series(m)
    sc = scalar_metrics(m)
    assert sc["iou_mean"] == 0.9 and sc["ok"] == "true" and sc["solver"] == "gn" and "poor" not in sc


# ------------------------------------------------------------------------------------------ export
def test_export_full_run(full_run):
    from transfer4d.artefacts import load_npz

    data = export_viewer_data(full_run)
    m = data.meta
    assert m["missing"] == [] and all(m["has"].values())
    assert m["frames"] == 8 and m["fps"] == 30.0
    lo, hi = np.array(m["box"]["lo"]), np.array(m["box"]["hi"])
    counts = np.frombuffer(data.blobs["point_counts"], np.uint32)
    assert len(counts) == 8 and counts.min() > 100
    assert len(data.blobs["points"]) == counts.sum() * 3 * 2
    track = load_npz(full_run / "track.npz")
    V = m["mesh"]["vertices"]
    assert V == len(track["vertices"])  # small enough: not decimated
    mesh = np.frombuffer(data.blobs["mesh_positions"], np.int16).reshape(8, V, 3)
    expected = track["trajectory"].astype(np.float64) @ GLTF_FROM_CAMERA.T  # y up, z towards the viewer
    step = (hi - lo).max() / 32767
    assert np.abs(dequantize(mesh, lo, hi) - expected).max() <= step
    assert expected[..., 2].max() < 0  # in front of the sensor = −Z
    joints = np.frombuffer(data.blobs["joint_positions"], np.float32).reshape(8, 4, 3)
    assert np.all(joints[:, 1, 1] > joints[:, 0, 1])  # the head joint is above the root: upright
    assert data.blobs["glb"][:4] == b"glTF"
    assert set(m["series"]) == {"track: per_frame.iou", "track: per_frame.track_err_m"}
    assert m["scalars"]["track"]["solver"] == "gn"
    pts = dequantize(np.frombuffer(data.blobs["points"], np.int16).reshape(-1, 3), lo, hi)
    assert np.all(pts >= lo - step) and np.all(pts <= hi + step)


def test_export_decimates_a_large_mesh(full_run):
    data = export_viewer_data(full_run, max_mesh_vertices=300, max_points=50)
    m = data.meta
    assert m["mesh"]["vertices"] <= 300 < m["mesh"]["source_vertices"] and m["mesh"]["faces"] > 0
    faces = np.frombuffer(data.blobs["mesh_faces"], np.uint32)
    assert faces.max() < m["mesh"]["vertices"]
    assert m["points"]["max_per_frame"] == 50


def test_export_only_track(tmp_path):
    out = write_fixture_run(tmp_path / "run", capture=False, skeleton=False, glb=False, metrics=False)
    data = export_viewer_data(out)
    m = data.meta
    assert m["has"] == {"points": False, "mesh": True, "skeleton": False, "glb": False}
    text = " ".join(m["missing"])
    for word in ("capture", "skeleton.npz", "result.glb", "track_metrics.json"):
        assert word in text
    assert m["frames"] == 8 and m["series"] == {}


def test_export_empty_and_bad_folders(tmp_path):
    (tmp_path / "empty").mkdir()
    data = export_viewer_data(tmp_path / "empty")
    assert data.blobs == {} and data.meta["frames"] == 0 and len(data.meta["missing"]) >= 4
    with pytest.raises(InputError, match="no such output folder"):
        export_viewer_data(tmp_path / "nope")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "track.npz").write_bytes(b"not an npz")
    (bad / "result.glb").write_bytes(b"nope")
    write_json(bad / "capture.json", {"capture": str(tmp_path / "gone")})
    m = export_viewer_data(bad).meta
    text = " ".join(m["missing"])
    assert "track.npz: not a readable" in text and "not a binary glTF" in text and "capture:" in text


def test_data_script_round_trip(full_run):
    data = export_viewer_data(full_run)
    text = data_script(data)
    assert text.startswith("window.T4D_DATA = {") and "NaN" not in text
    back = parse_data_script(text)
    assert back.meta == json.loads(json.dumps(data.meta)) and back.blobs == data.blobs


# ------------------------------------------------------------------------------------------ page + server
def test_write_viewer_files_and_no_remote_resources(full_run):
    from transfer4d.viewer.page import viewer_is_stale, write_viewer

    index = write_viewer(full_run)
    assert index == full_run / "index.html"
    page = index.read_text()
    for name in ("viewer/data.js", "viewer/t4d-viewer.js", "viewer/viewer.css"):
        assert (full_run / name).is_file() and name in page
    assert 'type="module"' not in page and "http://" not in page and "https://" not in page
    assert "{{TITLE}}" not in page and "run" in page
    assert not viewer_is_stale(full_run)
    later = time.time() + 5
    os.utime(full_run / "track.npz", (later, later))
    assert viewer_is_stale(full_run)


def _get(url: str, host: str | None = None) -> tuple[int, str, bytes]:
    request = urllib.request.Request(url, headers={"Host": host} if host else {})
    try:
        with urllib.request.urlopen(request, timeout=5) as r:
            return r.status, r.headers.get("Content-Type", ""), r.read()
    except urllib.error.HTTPError as exc:
        return exc.code, "", b""


def test_server_serves_the_folder_on_localhost_only(full_run):
    from transfer4d.viewer.page import write_viewer
    from transfer4d.viewer.server import make_server, start_server

    write_viewer(full_run)
    server, url = start_server(full_run, port=0)
    try:
        assert url.startswith("http://127.0.0.1:") and server.server_address[0] == "127.0.0.1"
        status, kind, body = _get(url)
        assert status == 200 and "text/html" in kind and b"viewer/t4d-viewer.js" in body
        status, kind, body = _get(url + "viewer/data.js")
        assert status == 200 and "javascript" in kind and body.startswith(b"window.T4D_DATA")
        assert _get(url + "viewer/")[0] == 404  # no directory listings
        assert _get(url + "nothing.txt")[0] == 404
        # DNS rebinding: a page of another site that resolves its own name to 127.0.0.1 is refused
        port = server.server_address[1]
        assert _get(url, host=f"attacker.example:{port}")[0] == 403
        assert _get(url + "viewer/data.js", host="evil.test")[0] == 403
        assert _get(url, host=f"localhost:{port}")[0] == 200 and _get(url, host=f"[::1]:{port}")[0] == 200
        with pytest.raises(InputError, match="already in use"):
            make_server(full_run, port=server.server_address[1])
    finally:
        server.shutdown()
        server.server_close()


def test_cli_view_prints_url_and_serves(full_run):
    proc = subprocess.Popen(
        [sys.executable, "-m", "transfer4d.cli", "view", str(full_run), "--no-browser", "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("viewer: http://127.0.0.1:"), (line, proc.stderr.read() if proc.poll() else "")
        url = line.split()[1]
        status, _, body = _get(url)
        assert status == 200 and b"transfer4d" in body
        assert (full_run / "index.html").is_file()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_cli_view_missing_folder(tmp_path):
    from transfer4d.cli import main

    assert main(["view", str(tmp_path / "missing"), "--no-browser"]) == 2


def test_growth_order_follows_the_tracking_order():
    # 5 frames tracked from frame 2: 2, 3, 4, then 1, 0. Faces of the source, of frame 3, of frame 0, and one
    # joining all three (it exists once its last corner does)
    first_seen = np.array([2, 2, 2, 3, 3, 3, 0, 0, 0])
    faces = np.array([[6, 7, 8], [3, 4, 5], [0, 1, 2], [0, 3, 6]])
    order, counts = growth_order(faces, first_seen, 5, 2)
    assert order.tolist() == [2, 1, 0, 3]
    assert counts.tolist() == [4, 2, 1, 2, 2]  # frames 0…4


def grow_fixture_track(out: Path, frame: int) -> int:
    """Make the first third of the fixture run's track vertices enter the model at ``frame`` (as ``--fusion``
    would); returns the number of vertices."""
    from dataclasses import replace

    from transfer4d.track.track import load_track

    track = load_track(out / "track.npz")
    V = track.vertices.shape[0]
    first_seen = track.first_seen.copy()
    first_seen[: V // 3] = frame
    pixel = track.vertex_pixel.copy()
    pixel[: V // 3] = -1
    save_track(out / "track.npz", replace(track, first_seen=first_seen, vertex_pixel=pixel))
    return V


def test_export_of_a_grown_model_draws_it_as_it_grew(tmp_path):
    out = write_fixture_run(tmp_path / "run", capture=False, skeleton=False, glb=False, metrics=False)
    V = grow_fixture_track(out, 5)
    data = export_viewer_data(out, max_mesh_vertices=10 * V)
    faces = np.frombuffer(data.blobs["mesh_faces"], np.uint32).reshape(-1, 3)
    counts = np.frombuffer(data.blobs["mesh_face_counts"], np.uint32)
    added = np.frombuffer(data.blobs["mesh_added"], np.uint8).astype(bool)
    assert data.meta["mesh"]["added_vertices"] == V // 3 == added.sum() and added[: V // 3].all()
    old = int((~added[faces]).all(axis=1).sum())  # faces without an added corner
    assert counts.tolist() == [old] * 5 + [len(faces)] * 3
    assert not added[faces[:old]].any() and added[faces[old:]].any(axis=1).all()
