"""Clutter for synthetic captures (``t4d synth --room --bystander``): a room and a person beside the animal, rendered as
depth but not object, so that segmentation without masks is tested against the true object mask.

Placed in the creature frame (+x forward, +y up, +z towards the camera's side) around the sequence's bounding box
``lo``/``hi`` (metres), never between the camera and the creature:

- **room**: the floor (the lowest point of the sequence), a back wall ``BACK_GAP_M`` behind the creature's far side,
  a side wall beyond the end of the walk (on the side away from the camera, up to ``SIDE_STOP_M`` short of it), and a
  box on the floor between the creature and the back wall;
- **bystander**: a standing person of capsules (1.75 m), ``BYSTANDER_GAP_M`` behind the creature's far side at its
  forward end, who shifts weight from leg to leg (the hips sway ``SWAY_M`` at ``SWAY_HZ``) and swings the arms
  a little: it moves, but less than the animal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from transfer4d.kinematics import axis_angle_to_matrix

BACK_GAP_M = 1.2
BYSTANDER_GAP_M = 0.55
SIDE_GAP_M = 0.8
SIDE_STOP_M = 0.6
WALL_HEIGHT_M = 3.0
BOX_SIZE_M = 0.45
SWAY_M = 0.05
SWAY_HZ = 0.4


@dataclass(frozen=True)
class Scenery:
    """Background geometry of a rendered sequence (creature frame): ``vertices`` (T, n, 3) metres, ``faces`` (F, 3)."""

    vertices: np.ndarray
    faces: np.ndarray

    def __add__(self, other: Scenery) -> Scenery:
        return Scenery(
            np.concatenate([self.vertices, other.vertices], axis=1),
            np.concatenate([self.faces, other.faces + self.vertices.shape[1]]),
        )


def _grid(origin: np.ndarray, u: np.ndarray, v: np.ndarray, cells: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A planar grid mesh: origin + a·u + b·v for a, b ∈ [0, 1] (vertices (n, 3), faces (F, 3))."""
    a = np.linspace(0.0, 1.0, cells[0] + 1)
    b = np.linspace(0.0, 1.0, cells[1] + 1)
    ga, gb = np.meshgrid(a, b, indexing="ij")
    vertices = origin + ga.reshape(-1, 1) * u + gb.reshape(-1, 1) * v
    idx = np.arange(ga.size).reshape(ga.shape)
    p, q, r, s = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return vertices, np.concatenate([np.stack([p, q, r], 1), np.stack([p, r, s], 1)])


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    vertices, faces, offset = [], [], 0
    for v, f in parts:
        vertices.append(v)
        faces.append(f + offset)
        offset += v.shape[0]
    return np.concatenate(vertices), np.concatenate(faces)


def _box(centre: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    box = trimesh.creation.box(extents=(size, size, size))
    return np.asarray(box.vertices) + centre, np.asarray(box.faces)


def _floor(lo: np.ndarray, hi: np.ndarray, camera_position: np.ndarray, back_z: float) -> tuple[np.ndarray, np.ndarray]:
    """The ground plane y = lo_y from ``back_z`` to just short of the camera, wide enough to fill the view."""
    span = 6.0 + float(np.max(hi - lo))
    near_z = float(camera_position[2]) - SIDE_STOP_M
    return _grid(
        np.array([lo[0] - span, lo[1], back_z]), np.array([2 * span, 0, 0]), np.array([0, 0, near_z - back_z]), (40, 40)
    )


def ground(lo: np.ndarray, hi: np.ndarray, camera_position: np.ndarray, frames: int) -> Scenery:
    """Only the floor under the creature, reaching 6 m behind it (``t4d synth --floor``)."""
    vertices, faces = _floor(lo, hi, camera_position, float(lo[2]) - 6.0)
    return Scenery(np.broadcast_to(vertices, (frames,) + vertices.shape).copy(), faces)


def room(lo: np.ndarray, hi: np.ndarray, camera_position: np.ndarray, frames: int) -> Scenery:
    """Floor, back wall, side wall and a box around the sequence box [lo, hi] (creature frame); ``camera_position``
    (3,) in the creature frame keeps every wall behind or beside the creature."""
    floor_y = float(lo[1])
    span = 6.0 + float(np.max(hi - lo))
    back_z = float(lo[2]) - BACK_GAP_M
    near_z = float(camera_position[2]) - SIDE_STOP_M
    floor = _floor(lo, hi, camera_position, back_z)
    up = np.array([0.0, WALL_HEIGHT_M, 0.0])
    back = _grid(np.array([lo[0] - span, floor_y, back_z]), np.array([2 * span, 0, 0]), up, (40, 6))
    parts = [floor, back]
    # the side wall beyond the end of the walk that the camera is not beyond (or none, if it is beyond both)
    for side_x in (float(hi[0]) + SIDE_GAP_M, float(lo[0]) - SIDE_GAP_M):
        if np.sign(side_x - camera_position[0]) == np.sign(side_x - 0.5 * (lo[0] + hi[0])):
            parts.append(
                _grid(np.array([side_x, floor_y, back_z]), np.array([0, 0, near_z - back_z]), up, (30, 6))
            )
            break
    box_centre = np.array([lo[0] + 0.2 * (hi[0] - lo[0]), floor_y + BOX_SIZE_M / 2, lo[2] - BACK_GAP_M / 2])
    parts.append(_box(box_centre, BOX_SIZE_M))
    vertices, faces = _merge(parts)
    return Scenery(np.broadcast_to(vertices, (frames,) + vertices.shape).copy(), faces)


def _capsule(length: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """A capsule along +y from y = 0 to y = length (vertices, faces)."""
    import trimesh

    mesh = trimesh.creation.capsule(height=max(length - 2 * radius, 1e-3), radius=radius, count=[10, 10])
    vertices = np.asarray(mesh.vertices)[:, [0, 2, 1]]  # trimesh's capsule runs along z; swapping y, z flips it
    vertices[:, 1] -= vertices[:, 1].min()
    return vertices, np.asarray(mesh.faces)[:, ::-1]  # the swap mirrored it: flip the winding back


def _rotation_onto(direction: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) that turns +y onto ``direction`` (unit or not; not −y)."""
    d = direction / np.linalg.norm(direction)
    axis = np.cross([0.0, 1.0, 0.0], d)
    sin, cos = np.linalg.norm(axis), d[1]
    if sin < 1e-12:
        return np.eye(3)
    return axis_angle_to_matrix(axis / sin * np.arctan2(sin, cos))


def bystander(lo: np.ndarray, hi: np.ndarray, frames: int, fps: float) -> Scenery:
    """A standing capsule person that shifts weight, behind the creature's far side at its forward end."""
    base = np.array([hi[0] - 0.15 * (hi[0] - lo[0]), lo[1], lo[2] - BYSTANDER_GAP_M])
    t = np.arange(frames) / float(fps)
    sway = SWAY_M * np.sin(2 * np.pi * SWAY_HZ * t)
    leg_len, hip_half = 0.85, 0.1
    parts_rest = {
        "left_leg": _capsule(leg_len, 0.07),
        "right_leg": _capsule(leg_len, 0.07),
        "torso": _capsule(0.62, 0.16),
        "head": _capsule(0.24, 0.11),
        "left_arm": _capsule(0.6, 0.05),
        "right_arm": _capsule(0.6, 0.05),
    }
    hang = axis_angle_to_matrix(np.array([np.pi, 0.0, 0.0]))  # an arm hangs down from its shoulder
    out = []
    for k in range(frames):
        hips = np.array([0.0, leg_len, sway[k]])  # the weight shifts sideways (creature z)
        pieces = []
        for side, name in ((-1.0, "left"), (1.0, "right")):
            foot = np.array([0.0, 0.0, side * hip_half])
            v, f = parts_rest[f"{name}_leg"]
            reach = hips + [0.0, 0.0, side * hip_half] - foot  # a straight leg from its foot to its hip
            length = np.linalg.norm(reach)
            pieces.append(((v * [1.0, length / leg_len, 1.0]) @ _rotation_onto(reach).T + foot, f))
            v, f = parts_rest[f"{name}_arm"]
            swing = axis_angle_to_matrix(np.array([0.0, 0.0, side * 0.15 * np.sin(2 * np.pi * SWAY_HZ * t[k])]))
            pieces.append((v @ (swing @ hang).T + hips + [0.0, 0.55, side * 0.22], f))
        v, f = parts_rest["torso"]
        pieces.append((v + hips, f))
        v, f = parts_rest["head"]
        pieces.append((v + hips + [0.0, 0.64, 0.0], f))
        vertices, faces = _merge(pieces)
        out.append(vertices + base)
    return Scenery(np.stack(out), faces)
