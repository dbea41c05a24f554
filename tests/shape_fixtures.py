"""A hand-made scene with known motion for the correspondence tests (test_flow.py, test_features.py): a bumpy
body 1.5 m from the camera and a bumpy limb (a rod 5 cm thick) 25 cm in front of it."""

from __future__ import annotations

import numpy as np
import trimesh

from transfer4d.render.rasterize import rasterize

K = np.array([[400.0, 0.0, 160.0], [0.0, 400.0, 160.0], [0.0, 0.0, 1.0]])


def bumpy(mesh: trimesh.Trimesh, rng, count: int, height: float, width: float) -> trimesh.Trimesh:
    """Push the vertices of ``mesh`` along their normals by seeded random Gaussian bumps."""
    centres = mesh.vertices[rng.choice(len(mesh.vertices), count, replace=False)]
    d2 = np.sum((mesh.vertices[:, None] - centres[None]) ** 2, axis=2)
    bump = (rng.uniform(0.5, 1.0, count) * height * np.exp(-d2 / (2 * width**2))).sum(axis=1)
    return trimesh.Trimesh(mesh.vertices + mesh.vertex_normals * bump[:, None], mesh.faces, process=False)


def body_and_limb(limb_offset: np.ndarray) -> trimesh.Trimesh:
    """A bumpy body 1.5 m away and a bumpy limb (a rod 5 cm thick) 25 cm in front of it, shifted by the offset."""
    rng = np.random.default_rng(3)
    body = trimesh.creation.box(extents=(0.7, 0.6, 0.1))
    body = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(body.vertices, body.faces, 0.01))
    body = bumpy(body, rng, 60, 0.015, 0.03)
    body.apply_translation([0.0, 0.0, 1.55])
    limb = trimesh.creation.cylinder(radius=0.025, height=0.5, sections=48)
    limb.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))  # along the image y
    limb = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(limb.vertices, limb.faces, 0.008))
    limb = bumpy(limb, rng, 40, 0.01, 0.02)
    limb.apply_translation(np.array([-0.05, 0.0, 1.25]) + limb_offset)
    return trimesh.util.concatenate([body, limb])


def render_depth(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    r = rasterize(mesh.vertices, mesh.faces, K, 320, 320)
    return r.depth_m, r.depth_m > 0
