"""Reconstruction metrics of the skeleton stage — pure functions on arrays.

- ``reconstruction_error``: RMS of ‖Traj − AM‖ over vertices and frames (``re_m``), divided by a diagonal
  (``re_rel``).
- ``point_to_plane_error``: mean |(p − c) · n| from reconstructed points p to the closest point c of the complete
  ground-truth mesh at the same frame (n: that triangle's unit normal), metres.
- ``joint_error``: mean distance from each visible ground-truth joint to the nearest extracted joint, metres.
- ``source_vertex_gt_joints`` / ``gt_limbs`` / ``limb_coverage``: which ground-truth limbs (chains ending in a
  leaf joint, below the last branching joint) are visible in the source frame and which got a bone.
"""

from __future__ import annotations

import numpy as np

from transfer4d.errors import ShapeError


def reconstruction_error(trajectory: np.ndarray, reconstructed: np.ndarray, *, diagonal_m: float) -> dict:
    """trajectory, reconstructed (T, V, 3) metres → {"re_m", "re_rel"}."""
    A = np.asarray(trajectory, dtype=np.float64)
    B = np.asarray(reconstructed, dtype=np.float64)
    if A.shape != B.shape:
        raise ShapeError(f"trajectory {A.shape} and reconstruction {B.shape} differ")
    re = float(np.sqrt(((A - B) ** 2).sum(-1).mean()))
    return {"re_m": re, "re_rel": re / diagonal_m}


def point_to_plane_error(
    points: np.ndarray,
    gt_vertices: np.ndarray,
    gt_faces: np.ndarray,
    *,
    max_points: int = 5000,
    max_frames: int = 30,
    seed: int = 0,
) -> float:
    """Mean point-to-plane distance (metres) from points (T, P, 3) to the GT mesh (T, Vg, 3) + faces (F, 3).

    Evaluated on at most ``max_points`` random points per frame and ``max_frames`` evenly spaced frames.
    """
    import igl

    P = np.asarray(points, dtype=np.float64)
    G = np.asarray(gt_vertices, dtype=np.float64)
    F = np.ascontiguousarray(gt_faces, dtype=np.int64)
    if P.ndim != 3 or G.ndim != 3 or P.shape[0] != G.shape[0]:
        raise ShapeError(f"points (T, P, 3) and gt_vertices (T, V, 3) expected, got {P.shape}, {G.shape}")
    T = P.shape[0]
    frames = np.unique(np.linspace(0, T - 1, min(T, max_frames)).round().astype(int))
    rng = np.random.default_rng(seed)
    pick = rng.choice(P.shape[1], size=min(P.shape[1], max_points), replace=False)
    dists = []
    for t in frames:
        Vt = np.ascontiguousarray(G[t])
        q = np.ascontiguousarray(P[t, pick])
        _, face, closest = igl.point_mesh_squared_distance(q, Vt, F)
        tri = Vt[F[face]]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        dists.append(np.abs(((q - closest) * n).sum(axis=1)))
    return float(np.concatenate(dists).mean())


def joint_error(gt_joints: np.ndarray, visible: np.ndarray, joints: np.ndarray) -> float:
    """Mean distance (metres) from each visible GT joint (Jg, 3) to the nearest extracted joint (J, 3)."""
    g = np.asarray(gt_joints, dtype=np.float64)[np.asarray(visible, dtype=bool)]
    if len(g) == 0:
        return float("nan")
    d = np.linalg.norm(g[:, None, :] - np.asarray(joints, dtype=np.float64)[None], axis=-1)
    return float(d.min(axis=1).mean())


def source_vertex_gt_joints(gt, vertex_pixel: np.ndarray, source_frame: int) -> np.ndarray:
    """Dominant GT joint (V,) of each source vertex: argmax of its surface point's blended GT skin weights.

    gt           : ``records.GroundTruth`` with a skeleton and pixel correspondences
    vertex_pixel : (V, 2) int64 (row, column) in the source frame; negative entries = not from the source frame
    returns      : (V,) int64 GT joint id, −1 where the pixel shows no GT face or the vertex has no pixel
    """
    px = np.asarray(vertex_pixel, dtype=np.int64)
    in_frame = (px >= 0).all(axis=1)  # −1 would wrap to the last row / column
    r, c = np.where(in_frame, px[:, 0], 0), np.where(in_frame, px[:, 1], 0)
    face = gt.pixel_face[source_frame, r, c]
    bary = gt.pixel_bary[source_frame, r, c].astype(np.float64)
    ok = in_frame & (face >= 0)
    corners = gt.faces[np.maximum(face, 0)]
    w = np.einsum("vk,vkj->vj", bary, gt.skin_weights[corners])
    out = np.argmax(w, axis=1)
    return np.where(ok, out, -1)


def gt_limbs(joint_names, joint_parents: np.ndarray) -> dict[str, np.ndarray]:
    """GT limbs: for each leaf, the chain of joints up to (not including) the nearest branching ancestor
    (``kinematics.limb_chains``).

    returns : {first joint's name: (L,) joint ids}
    """
    from transfer4d.kinematics import limb_chains

    return {str(joint_names[c[0]]): c for c in limb_chains(joint_parents)}


def limb_coverage(
    vertex_gt_joint: np.ndarray,
    bone_vertex_labels: np.ndarray,
    limbs: dict[str, np.ndarray],
    *,
    min_visible_vertices: int = 30,
    majority: float = 0.5,
) -> dict:
    """Which visible GT limbs got at least one bone.

    vertex_gt_joint    : (V,) dominant GT joint of each source vertex (−1 = unknown)
    bone_vertex_labels : (V,) extracted bone of each source vertex
    A limb is visible when ≥ ``min_visible_vertices`` source vertices are dominated by its joints; a bone belongs
    to a limb when ≥ ``majority`` of its vertices are.
    returns : {"visible": [names], "covered": [names], "missing": [names]}
    """
    vg = np.asarray(vertex_gt_joint)
    lab = np.asarray(bone_vertex_labels)
    visible, covered = [], []
    B = int(lab.max()) + 1 if len(lab) else 0
    bone_size = np.bincount(lab, minlength=B)
    for name, chain in limbs.items():
        inside = np.isin(vg, chain)
        if inside.sum() < min_visible_vertices:
            continue
        visible.append(name)
        share = np.bincount(lab[inside], minlength=B) / np.maximum(bone_size, 1)
        if np.any(share >= majority):
            covered.append(name)
    return {"visible": visible, "covered": covered, "missing": [n for n in visible if n not in covered]}
