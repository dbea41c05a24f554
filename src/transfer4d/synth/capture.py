"""Synthetic captures with ground truth: a posed, animated creature (or a ``.anime`` mesh sequence) rendered
to depth exactly as a depth camera would see it, plus the complete ground truth (``gt.npz``).

Camera: Azure Kinect NFOV-like by default (640×576, fx = fy = 504, principal point at the image centre);
a smaller ``image_size`` scales the focal length with the width so the field of view stays the same.

Placement (``camera_from_creature``): the creature frame (+x forward, +y up, +z right) is turned so the
creature walks to the camera's right with its right side towards the camera, then yawed by ``yaw_deg`` about
its up axis and tilted so the camera looks down by ``elevation_deg``; the whole sequence's bounding box is
centred on the optical axis at ``distance_m`` (auto: the distance at which the sequence's box spans the image,
then moved back until every vertex of every frame projects inside the image).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from transfer4d.errors import InputError
from transfer4d.kinematics import (
    axis_angle_to_matrix,
    forward_kinematics,
    linear_blend_skinning,
    skinning_matrices,
)
from transfer4d.records import Capture, GroundTruth
from transfer4d.synth.room import Scenery

log = logging.getLogger(__name__)

KINECT_NFOV = {"height": 576, "width": 640, "focal_px": 504.0}
DEFAULT_ELEVATION_DEG = 15.0
DEFAULT_YAW_DEG = 20.0
FILL_FRACTION = 1.0
FRAME_MARGIN_PX = 2


def camera_matrix(image_size: tuple[int, int] = (576, 640)) -> np.ndarray:
    """Kinect-NFOV-like K for an image of (height, width); focal length scales with the width."""
    height, width = image_size
    focal = KINECT_NFOV["focal_px"] * width / KINECT_NFOV["width"]
    return np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])


def camera_rotation(*, yaw_deg: float, elevation_deg: float) -> np.ndarray:
    """Rotation camera_from_creature (3, 3): side view, yawed about up, camera looking down."""
    # Creature +x (forward) → camera +x (right); +y (up) → camera −y; +z (right side) → camera −z (towards us).
    side_view = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    yaw = axis_angle_to_matrix(np.array([0.0, np.radians(yaw_deg), 0.0]))
    # Looking down by e: rotate the scene about the camera x axis so that points above come nearer (up = −y).
    # (Before 0.3.0 the sign was the other way: the camera looked *up* by e, from below the creature's feet.)
    tilt = axis_angle_to_matrix(np.array([np.radians(elevation_deg), 0.0, 0.0]))
    return tilt @ side_view @ yaw


def place_in_camera(
    vertices_creature: np.ndarray,
    K: np.ndarray,
    image_size: tuple[int, int],
    *,
    yaw_deg: float = DEFAULT_YAW_DEG,
    elevation_deg: float = DEFAULT_ELEVATION_DEG,
    distance_m: float | None = None,
) -> np.ndarray:
    """camera_from_creature (4, 4) that frames the whole sequence ``vertices_creature`` (T, V, 3)."""
    R = camera_rotation(yaw_deg=yaw_deg, elevation_deg=elevation_deg)
    pts = vertices_creature.reshape(-1, 3) @ R.T
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2.0
    if distance_m is None:
        height, width = image_size
        # Distance where the box's x / y extent spans FILL_FRACTION of the image (front face at z − depth/2).
        fit_x = (hi[0] - lo[0]) * K[0, 0] / (FILL_FRACTION * width)
        fit_y = (hi[1] - lo[1]) * K[1, 1] / (FILL_FRACTION * height)
        distance_m = max(fit_x, fit_y) + (hi[2] - lo[2]) / 2.0
        # The box test ignores perspective (near parts look bigger): back off until everything is in view.
        for _ in range(40):
            if _all_in_view(pts - centre + [0.0, 0.0, distance_m], K, image_size):
                break
            distance_m *= 1.03
    if not 0.3 <= distance_m <= 20.0:
        raise InputError(f"--distance {distance_m:g} m is outside 0.3–20 m")
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = np.array([0.0, 0.0, distance_m]) - centre
    return M


def _all_in_view(points: np.ndarray, K: np.ndarray, image_size: tuple[int, int]) -> bool:
    """True if every point (n, 3) is in front of the camera and projects FRAME_MARGIN_PX inside the image."""
    if np.any(points[:, 2] <= 0.05):
        return False
    uv = points[:, :2] / points[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    height, width = image_size
    m = FRAME_MARGIN_PX
    return bool(np.all((uv[:, 0] >= m) & (uv[:, 0] <= width - 1 - m) & (uv[:, 1] >= m) & (uv[:, 1] <= height - 1 - m)))


def to_camera_frame(camera_from_creature: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) rigid transform to points (..., 3)."""
    return points @ camera_from_creature[:3, :3].T + camera_from_creature[:3, 3]


@dataclass(frozen=True)
class RenderedSequence:
    """depth_m (T, H, W) float32 (0 = no reading), pixel_face (T, H, W) int32, pixel_bary (T, H, W, 3) float32."""

    depth_m: np.ndarray
    pixel_face: np.ndarray
    pixel_bary: np.ndarray


def render_sequence(
    vertices: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    image_size: tuple[int, int],
    *,
    noise: str = "none",
    seed: int = 0,
    scenery: Scenery | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RenderedSequence:
    """Render a camera-frame mesh sequence (T, V, 3) to depth with per-pixel ground-truth correspondence.

    ``scenery``: background geometry (camera frame; a floor, a room, a bystander): it occludes and appears in
    depth but is not object (pixel_face −1 there). Pixels the noise model invalidates lose their truth too.
    """
    from transfer4d.render.rasterize import face_normals_at_pixels, rasterize
    from transfer4d.synth.sensor_noise import NOISE_MODELS, apply_sensor_noise

    if noise not in NOISE_MODELS:
        raise InputError(f"unknown --noise {noise!r}; choose one of {', '.join(NOISE_MODELS)}")
    model = NOISE_MODELS[noise]
    height, width = image_size
    T = vertices.shape[0]
    n_faces = faces.shape[0]
    if scenery is not None:
        faces = np.concatenate([faces, scenery.faces + vertices.shape[1]])
    depth = np.zeros((T, height, width), dtype=np.float32)
    pixel_face = np.full((T, height, width), -1, dtype=np.int32)
    pixel_bary = np.zeros((T, height, width, 3), dtype=np.float32)
    rng = np.random.default_rng(seed)
    for t in range(T):
        verts = vertices[t] if scenery is None else np.concatenate([vertices[t], scenery.vertices[t]])
        raster = rasterize(verts, faces, K, height, width)
        d = raster.depth_m
        if model is not None:
            normals = face_normals_at_pixels(verts, faces, raster)
            d = apply_sensor_noise(raster, normals, K, rng=rng, noise=model)
        object_px = (raster.face_id >= 0) & (raster.face_id < n_faces) & (d > 0)
        depth[t] = d
        pixel_face[t][object_px] = raster.face_id[object_px]
        pixel_bary[t][object_px] = raster.bary[object_px]
        if progress is not None:
            progress(t + 1, T)
    return RenderedSequence(depth, pixel_face, pixel_bary)


def scenery_in_camera(
    camera_from_creature: np.ndarray,
    vertices_creature: np.ndarray,
    *,
    floor: bool = False,
    room: bool = False,
    bystander: bool = False,
    fps: float = 30.0,
) -> Scenery | None:
    """The background geometry asked for, around the creature's sequence (T, V, 3) (creature frame), in the camera
    frame: a ground plane (``floor``), a room (floor, walls, a box) and a bystander (``synth.room``). Triangles
    reaching behind the camera are dropped (the rasteriser skips them; the camera cannot see them)."""
    from transfer4d.synth import room as room_mod

    T = vertices_creature.shape[0]
    lo = vertices_creature.reshape(-1, 3).min(axis=0)
    hi = vertices_creature.reshape(-1, 3).max(axis=0)
    R, t = camera_from_creature[:3, :3], camera_from_creature[:3, 3]
    camera_position = -R.T @ t
    parts = []
    if room:
        parts.append(room_mod.room(lo, hi, camera_position, T))
    elif floor:
        parts.append(room_mod.ground(lo, hi, camera_position, T))
    if bystander:
        parts.append(room_mod.bystander(lo, hi, T, fps))
    if not parts:
        return None
    scenery = parts[0]
    for part in parts[1:]:
        scenery = scenery + part
    vertices = to_camera_frame(camera_from_creature, scenery.vertices)
    in_front = (vertices[:, scenery.faces, 2] > 0.05).all(axis=(0, 2))
    return Scenery(vertices, scenery.faces[in_front])


def _posed(creature, local_rotations, root_translations):
    world = forward_kinematics(
        creature.joint_parents, creature.rest_joint_positions, local_rotations, root_translations
    )
    verts = linear_blend_skinning(
        creature.rest_vertices, creature.skin_weights, skinning_matrices(world, creature.rest_joint_positions)
    )
    return world, verts


def animated_ground_truth(
    creature,
    local_rotations: np.ndarray,
    root_translations: np.ndarray,
    camera_from_creature: np.ndarray,
    metadata: dict,
) -> GroundTruth:
    """Pose a creature with a motion (creature frame) and express everything in the camera frame."""
    world, verts = _posed(creature, local_rotations, root_translations)
    R = camera_from_creature[:3, :3]
    camera_world = np.einsum("ab,tjbc->tjac", camera_from_creature, world)
    # A joint frame rotated with the scene stays axis-aligned at rest only if rotations are conjugated by R.
    camera_world[..., :3, :3] = camera_world[..., :3, :3] @ R.T
    return GroundTruth(
        faces=creature.faces,
        vertices=to_camera_frame(camera_from_creature, verts),
        rest_vertices=to_camera_frame(camera_from_creature, creature.rest_vertices),
        joint_names=creature.joint_names,
        joint_parents=creature.joint_parents,
        rest_joint_positions=to_camera_frame(camera_from_creature, creature.rest_joint_positions),
        joint_positions=camera_world[..., :3, 3].copy(),
        joint_transforms=camera_world,
        local_rotations=R @ local_rotations @ R.T,
        root_translations=to_camera_frame(camera_from_creature, root_translations),
        skin_weights=creature.skin_weights,
        metadata={**metadata, "camera_from_creature": camera_from_creature.tolist()},
    )


def make_synthetic_capture(
    *,
    family: str = "quadruped",
    preset: str | None = None,
    motion: str = "walk",
    frames: int = 10,
    vertices: int = 5000,
    noise: str = "none",
    seed: int = 0,
    distance_m: float | None = None,
    yaw_deg: float = DEFAULT_YAW_DEG,
    elevation_deg: float = DEFAULT_ELEVATION_DEG,
    image_size: tuple[int, int] = (576, 640),
    masks: bool = False,
    floor: bool = False,
    room: bool = False,
    bystander: bool = False,
    fps: float = 30.0,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[Capture, GroundTruth]:
    """An in-memory synthetic capture of an animated creature and its complete ground truth.

    ``floor``, ``room``, ``bystander``: background geometry (``scenery_in_camera``); the camera is framed on the
    creature alone, so a capture with clutter shows the creature exactly as the same capture without it.
    """
    from transfer4d.synth.creatures import make_creature
    from transfer4d.synth.motions import make_motion

    if frames < 1:
        raise InputError(f"--frames must be at least 1, got {frames}")
    creature = make_creature(family, preset=preset, seed=seed, vertices=vertices)
    local_rotations, root_translations = make_motion(creature, motion, frames, fps=fps, seed=seed)
    _, verts_creature = _posed(creature, local_rotations, root_translations)
    K = camera_matrix(image_size)
    camera_from_creature = place_in_camera(
        verts_creature, K, image_size, yaw_deg=yaw_deg, elevation_deg=elevation_deg, distance_m=distance_m
    )
    metadata = {
        "source": "synth",
        "family": creature.family,
        "preset": creature.preset,
        "motion": motion,
        "frames": frames,
        "fps": fps,
        "seed": seed,
        "vertices_requested": vertices,
        "noise": noise,
        "yaw_deg": yaw_deg,
        "elevation_deg": elevation_deg,
        "floor": floor,
        "room": room,
        "bystander": bystander,
        "image_size": list(image_size),
        "K": K.tolist(),
    }
    gt = animated_ground_truth(creature, local_rotations, root_translations, camera_from_creature, metadata)
    z = gt.vertices[..., 2]
    gt.metadata["distance_m"] = float((z.min() + z.max()) / 2.0)
    scenery = scenery_in_camera(
        camera_from_creature, verts_creature, floor=floor, room=room, bystander=bystander, fps=fps
    )
    rendered = render_sequence(
        gt.vertices, gt.faces, K, image_size, noise=noise, seed=seed, scenery=scenery, progress=progress
    )
    gt = _with_pixels(gt, rendered)
    return _capture_from(rendered, K, masks), gt


def _with_pixels(gt: GroundTruth, rendered: RenderedSequence) -> GroundTruth:
    from dataclasses import replace

    return replace(gt, pixel_face=rendered.pixel_face, pixel_bary=rendered.pixel_bary)


def _capture_from(
    rendered: RenderedSequence, K: np.ndarray, masks: bool, source: str = "synthetic"
) -> Capture:
    T = rendered.depth_m.shape[0]
    object_masks = rendered.pixel_face >= 0 if masks else None
    return Capture(
        depth_m=rendered.depth_m,
        K=K,
        frame_names=tuple(f"frame_{t:06d}" for t in range(T)),
        masks=object_masks,
        mask_present=np.ones(T, dtype=bool) if masks else None,
        source=source,
    )
