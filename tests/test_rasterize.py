"""Tests of the exact z-buffer rasteriser against analytic ray intersections."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from transfer4d.camera import backproject_image
from transfer4d.errors import InputError, ShapeError
from transfer4d.render import Raster, face_normals_at_pixels, rasterize, rasterize_sequence

H, W = 72, 80


def make_K(f: float = 63.0, cx: float = 39.5, cy: float = 35.5, skew: float = 0.0) -> np.ndarray:
    return np.array([[f, skew, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def pixel_rays(K: np.ndarray, h: int = H, w: int = W) -> np.ndarray:
    """(h, w, 3) rays (x, y, 1) through the pixel centres, as camera.backproject_image defines them."""
    return backproject_image(np.ones((h, w)), K)


def quad(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(corners, dtype=np.float64), np.array([[0, 1, 2], [0, 2, 3]])


def ray_sphere_depth(rays: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """Depth (z) of the first ray–sphere hit for rays (x, y, 1); NaN where the ray misses."""
    a = np.einsum("...i,...i", rays, rays)
    b = -2.0 * rays @ centre
    c = centre @ centre - radius**2
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        return np.where(disc >= 0, (-b - np.sqrt(disc)) / (2 * a), np.nan)


# ------------------------------------------------------------------------------------------- planes


def test_fronto_parallel_square_depth_is_exact_and_coverage_is_analytic():
    K = make_K()
    half = 0.61  # not on a pixel centre: x = 0.61/2 → column 39.5 + 63*0.305 = 58.715
    V, F = quad([[-half, -half, 2.0], [half, -half, 2.0], [half, half, 2.0], [-half, half, 2.0]])
    r = rasterize(V, F, K, H, W)
    rays = pixel_rays(K)
    inside = (np.abs(rays[..., 0] * 2.0) <= half) & (np.abs(rays[..., 1] * 2.0) <= half)
    assert inside.sum() > 100 and (~inside).sum() > 100
    np.testing.assert_array_equal(r.face_id >= 0, inside)
    assert np.all(r.depth_m[inside] == 2.0)
    assert np.all(r.depth_m[~inside] == 0.0)
    assert np.all(r.bary[~inside] == 0.0)
    assert r.depth_m.dtype == np.float64 and r.face_id.dtype == np.int32 and r.bary.shape == (H, W, 3)
    assert set(np.unique(r.face_id)) == {-1, 0, 1}


@pytest.mark.parametrize("skew", [0.0, 1.5])
def test_tilted_plane_depth_equals_ray_plane_intersection(skew):
    K = make_K(skew=skew)
    a, b = 2.0, 0.8  # plane z = a + b x
    x0, x1, y0, y1 = -1.37, 1.41, -1.43, 1.39  # edges chosen to miss pixel centres
    corners = [[x, y, a + b * x] for x, y in [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]]
    V, F = quad(corners)
    r = rasterize(V, F, K, H, W)
    rays = pixel_rays(K)
    analytic = a / (1.0 - b * rays[..., 0])  # t = a + b x t  ⇒  t = a / (1 − b x)
    hit_x, hit_y = rays[..., 0] * analytic, rays[..., 1] * analytic
    covered = (hit_x >= x0) & (hit_x <= x1) & (hit_y >= y0) & (hit_y <= y1)
    np.testing.assert_array_equal(r.face_id >= 0, covered)
    np.testing.assert_allclose(r.depth_m[covered], analytic[covered], rtol=1e-9, atol=0)
    assert np.ptp(r.depth_m[covered]) > 0.5  # the plane really is tilted in view

    n = face_normals_at_pixels(V, F, r)
    expect = np.array([-b, 0.0, 1.0]) / np.hypot(b, 1.0)
    np.testing.assert_allclose(np.abs(n[covered] @ expect), 1.0, atol=1e-12)
    towards = face_normals_at_pixels(V, F, r, toward_camera=True)
    hits = backproject_image(r.depth_m, K)
    assert np.all(np.einsum("ni,ni->n", towards[covered], hits[covered]) < 0)
    assert np.all(n[~covered] == 0)


# ------------------------------------------------------------------------------------------- sphere


def test_icosphere_depth_within_faceting_bound_of_analytic_sphere():
    radius, centre = 0.5, np.array([0.1, -0.05, 2.5])
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    V = mesh.vertices + centre
    F = mesh.faces
    K = make_K(f=120.0, cx=40.0, cy=36.0)
    r = rasterize(V, F, K, H, W)
    rays = pixel_rays(K)

    # faceting: the mesh lies between the sphere and the sphere of radius min_f dist(centre, plane_f)
    tri = mesh.vertices[F]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    inner = np.abs(np.einsum("fi,fi->f", normals, tri[:, 0])).min()
    delta = radius - inner
    edge = mesh.edges_unique_length.max()
    edge_angle = 2 * np.arcsin(edge / (2 * radius))
    sagitta = radius * (1 - np.cos(edge_angle / 2))  # deviation at an edge midpoint
    assert sagitta <= delta <= 2 * sagitta  # face centres sit a bit deeper than edge midpoints
    assert delta < 1e-3

    outer_t = ray_sphere_depth(rays, centre, radius)
    inner_t = ray_sphere_depth(rays, centre, inner)
    mask = r.face_id >= 0
    # coverage: every ray through the inner sphere hits the mesh; no ray that misses the sphere does
    assert np.all(mask[~np.isnan(inner_t)])
    assert not np.any(mask[np.isnan(outer_t)])
    # depth: between the outer sphere's and the inner sphere's first hit
    d = r.depth_m
    assert np.all(d[mask] >= outer_t[mask] * (1 - 1e-12))
    both = ~np.isnan(inner_t)
    assert np.all(d[both] <= inner_t[both] * (1 + 1e-12))
    # away from the silhouette the depth error is within delta / cos(incidence) ≈ a few delta
    front = both & (inner_t - outer_t < 3 * delta)
    assert front.sum() > 0.5 * mask.sum()
    assert np.abs(d[front] - outer_t[front]).max() <= 3 * delta

    # silhouette area: the on-axis sphere image is close to a disc of radius f r / sqrt(dist² − r²)
    dist = np.linalg.norm(centre)
    disc_px = np.pi * (120.0 * radius / np.sqrt(dist**2 - radius**2)) ** 2
    assert abs(mask.sum() - disc_px) / disc_px < 0.03


def test_hit_points_are_barycentric_combinations():
    rng = np.random.default_rng(3)
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.4)
    V = mesh.vertices * (1 + 0.15 * rng.standard_normal((len(mesh.vertices), 1))) + [0.05, 0.02, 1.6]
    K = make_K(f=70.0, skew=0.7)
    r = rasterize(V, mesh.faces, K, H, W)
    mask = r.face_id >= 0
    assert mask.sum() > 1000
    hits = backproject_image(r.depth_m, K)[mask]
    combo = np.einsum("ni,nij->nj", r.bary[mask], V[mesh.faces[r.face_id[mask]]])
    np.testing.assert_allclose(hits, combo, atol=1e-9, rtol=0)
    assert r.bary[mask].min() >= 0.0
    np.testing.assert_allclose(r.bary[mask].sum(axis=1), 1.0, atol=1e-12)


# ------------------------------------------------------------------------------------------- z-buffer


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
@pytest.mark.parametrize("flip", [False, True])
def test_nearer_triangle_wins_regardless_of_order_and_winding(order, flip):
    K = make_K()
    near = [[-0.5, -0.5, 1.5], [0.6, -0.4, 1.5], [0.0, 0.6, 1.5]]
    far = [[-0.6, -0.3, 2.5], [0.7, -0.6, 2.0], [0.1, 0.8, 2.2]]
    V = np.array(near + far, dtype=np.float64)
    tris = [np.array([0, 1, 2]), np.array([3, 4, 5])]
    if flip:
        tris = [t[::-1] for t in tris]
    F = np.array([tris[i] for i in order])
    near_index = order.index(0)
    r = rasterize(V, F, K, H, W)
    near_only = rasterize(V, F[[near_index]], K, H, W)
    far_only = rasterize(V, F[[1 - near_index]], K, H, W)
    both = (near_only.face_id >= 0) & (far_only.face_id >= 0)
    assert both.sum() > 50
    assert np.all(r.face_id[both] == near_index)
    np.testing.assert_allclose(r.depth_m[both], 1.5, rtol=1e-14)
    far_seen = (far_only.face_id >= 0) & (near_only.face_id < 0)
    assert far_seen.sum() > 10 and np.all(r.face_id[far_seen] == 1 - near_index)
    np.testing.assert_array_equal(r.depth_m[far_seen], far_only.depth_m[far_seen])


def test_equal_depth_tie_goes_to_lowest_face_index():
    K = make_K()
    V, F = quad([[-0.5, -0.5, 2.0], [0.5, -0.5, 2.0], [0.5, 0.5, 2.0], [-0.5, 0.5, 2.0]])
    F = np.vstack([F[:1], F[:1][:, ::-1], F[1:]])  # face 1 duplicates face 0 (other winding)
    r = rasterize(V, F, K, H, W)
    assert np.any(r.face_id == 0) and not np.any(r.face_id == 1)


def test_triangles_behind_near_plane_are_skipped():
    K = make_K()
    V = np.array([[-0.5, -0.5, 1.0], [0.5, -0.5, 1.0], [0.0, 0.5, 0.0005], [0.0, 0.5, -1.0]])
    r = rasterize(V, np.array([[0, 1, 2], [0, 1, 3]]), K, H, W)
    assert np.all(r.face_id == -1) and np.all(r.depth_m == 0)
    r2 = rasterize(V, np.array([[0, 1, 2]]), K, H, W, z_near_m=1e-4)
    assert np.any(r2.face_id == 0)


def test_triangles_partly_outside_the_image_are_clipped_to_it():
    K = make_K()
    V, F = quad([[-5.0, -5.0, 2.0], [5.0, -5.0, 2.0], [5.0, 5.0, 2.0], [-5.0, 5.0, 2.0]])
    r = rasterize(V, F, K, H, W)
    assert np.all(r.face_id >= 0) and np.all(r.depth_m == 2.0)


def test_sequence_matches_single_frames_and_reports_progress():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    T = 7
    shifts = np.stack([np.array([0.05 * t - 0.15, 0.0, 1.5 + 0.1 * t]) for t in range(T)])
    V_T = mesh.vertices[None] + shifts[:, None]
    K = make_K()
    calls = []
    depth, fid, bary = rasterize_sequence(
        V_T, mesh.faces, K, H, W, progress=lambda done, total: calls.append((done, total))
    )
    assert depth.shape == (T, H, W) and depth.dtype == np.float32
    assert fid.dtype == np.int32 and bary.shape == (T, H, W, 3) and bary.dtype == np.float32
    assert calls and calls[-1] == (T, T)
    for t in (0, 3, T - 1):
        one = rasterize(V_T[t], mesh.faces, K, H, W)
        np.testing.assert_array_equal(fid[t], one.face_id)
        np.testing.assert_array_equal(depth[t], one.depth_m.astype(np.float32))
        np.testing.assert_array_equal(bary[t], one.bary.astype(np.float32))
    assert not np.array_equal(fid[0], fid[T - 1])


# ------------------------------------------------------------------------------------------- errors


def test_bad_inputs_raise():
    K = make_K()
    V, F = quad([[-0.5, -0.5, 2.0], [0.5, -0.5, 2.0], [0.5, 0.5, 2.0], [-0.5, 0.5, 2.0]])
    with pytest.raises(ShapeError):
        rasterize(V[:, :2], F, K, H, W)
    with pytest.raises(ShapeError):
        rasterize(V, F[:, :2], K, H, W)
    with pytest.raises(ShapeError):
        rasterize(V, F, K[:2], H, W)
    with pytest.raises(InputError):
        rasterize(V, F + 2, K, H, W)
    with pytest.raises(InputError):
        rasterize(V, F.astype(float), K, H, W)
    with pytest.raises(InputError):
        rasterize(V, F, K, 0, W)
    with pytest.raises(InputError):
        rasterize(V, F, K, H, W, z_near_m=0.0)
    with pytest.raises(ShapeError):
        rasterize_sequence(V, F, K, H, W)


def test_empty_mesh_renders_background():
    r = rasterize(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), make_K(), H, W)
    assert isinstance(r, Raster) and np.all(r.face_id == -1) and np.all(r.depth_m == 0)
