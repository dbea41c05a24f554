"""Small synthetic cases for the transfer tests and benchmarks/bench_transfer.py (tubes with joint chains, re-posed
creatures). Test code: not part of the package."""

from __future__ import annotations

import numpy as np

from transfer4d.kinematics import (
    axis_angle_to_matrix,
    forward_kinematics,
    linear_blend_skinning,
    skinning_matrices,
)


def tube_mesh(
    *, length: float = 2.0, radius: float = 0.2, max_edge: float = 0.06
) -> tuple[np.ndarray, np.ndarray]:
    """A closed capsule along z, centred on the origin, subdivided to ``max_edge``: vertices (V, 3),
    faces (F, 3)."""
    import trimesh

    m = trimesh.creation.capsule(height=length, radius=radius, count=[24, 24])
    V, F = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, max_edge=max_edge)
    m = trimesh.Trimesh(V, F)
    m.merge_vertices()
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def chain_skeleton(length: float = 2.0, joints: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """A straight chain along z from −length/2 to +length/2: rest joints (J, 3), parents (J,)."""
    z = np.linspace(-length / 2, length / 2, joints)
    P = np.zeros((joints, 3))
    P[:, 2] = z
    return P, np.arange(-1, joints - 1, dtype=np.int64)


def bend_motion(frames: int, joints: int, *, joint: int = 1, max_angle: float = 1.0) -> np.ndarray:
    """Local rotations (T, J, 3, 3): joint ``joint`` bends about x from 0 to ``max_angle`` radians."""
    L = np.tile(np.eye(3), (frames, joints, 1, 1))
    angles = np.linspace(0.0, max_angle, frames)
    L[:, joint] = axis_angle_to_matrix(angles[:, None] * np.array([1.0, 0.0, 0.0]))
    return L


def pose_creature(creature, joint_angles: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Re-pose a creature's rest mesh (creature frame) with local axis-angle rotations per named joint.

    joint_angles : joint name → (3,) axis-angle radians
    returns      : posed vertices (V, 3), posed joints (J, 3)
    """
    J = len(creature.joint_names)
    L = np.tile(np.eye(3), (1, J, 1, 1))
    for name, aa in joint_angles.items():
        L[0, creature.joint_index(name)] = axis_angle_to_matrix(np.asarray(aa, dtype=np.float64))
    world = forward_kinematics(
        creature.joint_parents, creature.rest_joint_positions, L, creature.rest_joint_positions[:1]
    )
    S = skinning_matrices(world, creature.rest_joint_positions)
    verts = linear_blend_skinning(creature.rest_vertices, creature.skin_weights, S)[0]
    return verts, world[0, :, :3, 3]


def spread_legs_head_down(
    creature, *, spread_deg: float = 25.0, head_deg: float = 35.0
) -> dict[str, np.ndarray]:
    """Joint angles for a quadruped/biped/hexapod: legs spread sideways (about the forward axis),
    head lowered."""
    out: dict[str, np.ndarray] = {}
    s, h = np.radians(spread_deg), np.radians(head_deg)
    for j, name in enumerate(creature.joint_names):
        p = creature.joint_parents[j]
        parent = creature.joint_names[p] if p >= 0 else ""
        first_of_leg = any(k in name for k in ("hip", "shoulder")) and not any(
            k in parent for k in ("hip", "shoulder")
        )
        if first_of_leg and ("left" in name or "right" in name):
            # creature frame: +x forward, +y up, +z right; a positive rotation about +x swings −y
            # toward −z (left)
            sign = -1.0 if "right" in name else 1.0
            out[name] = np.array([sign * s, 0.0, 0.0])
        if name in ("neck1", "neck"):
            out[name] = np.array([0.0, 0.0, -h])  # about +z: lowers a forward-pointing neck
    return out


def segments_mesh(
    joints: np.ndarray, parents: np.ndarray, *, radius: float = 0.1, spacing: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Closed surface around every bone (union of capsules of ``radius``) by marching cubes.

    joints : (J, 3) metres, parents : (J,) — returns vertices (V, 3), faces (F, 3), outward-oriented
    """
    from skimage import measure

    from transfer4d.transfer.bone_heat import point_segment_distances

    P = np.asarray(joints, dtype=np.float64)
    kids = np.nonzero(np.asarray(parents) >= 0)[0]
    h = spacing or radius / 4.0
    lo, hi = P.min(0) - 2 * radius, P.max(0) + 2 * radius
    axes = [np.arange(lo[k], hi[k] + h, h) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    d, _ = point_segment_distances(grid, P[np.asarray(parents)[kids]], P[kids])
    field = (d.min(1) - radius).reshape(len(axes[0]), len(axes[1]), len(axes[2]))
    verts, faces, _, _ = measure.marching_cubes(field, 0.0, spacing=(h, h, h))
    verts = verts + lo
    faces = faces[:, ::-1]  # marching cubes on a signed distance (negative inside) winds inward
    V = np.asarray(verts, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum()
    return V, (F if vol > 0 else F[:, ::-1].copy())
