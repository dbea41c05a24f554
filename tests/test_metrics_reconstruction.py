"""Reconstruction metrics: RE, point-to-plane, joint error, GT limbs and their coverage."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from transfer4d.errors import ShapeError
from transfer4d.metrics.reconstruction import (
    gt_limbs,
    joint_error,
    limb_coverage,
    point_to_plane_error,
    reconstruction_error,
    source_vertex_gt_joints,
)


def test_reconstruction_error_hand_case():
    A = np.zeros((2, 3, 3))
    B = A.copy()
    B[..., 0] = 0.3
    B[..., 1] = 0.4  # every point off by 0.5 m
    out = reconstruction_error(A, B, diagonal_m=2.0)
    assert np.isclose(out["re_m"], 0.5) and np.isclose(out["re_rel"], 0.25)
    with pytest.raises(ShapeError):
        reconstruction_error(A, B[:, :2], diagonal_m=1.0)


def test_point_to_plane_on_a_square():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    rng = np.random.default_rng(0)
    P = np.concatenate([rng.uniform(0.1, 0.9, size=(2, 50, 2)), np.full((2, 50, 1), 0.02)], axis=2)
    G = np.stack([V, V])
    assert np.isclose(point_to_plane_error(P, G, F), 0.02)
    P[..., 2] = 0.0
    assert point_to_plane_error(P, G, F) < 1e-12
    # Tangential offsets cost nothing in point-to-plane.
    G2 = G.copy()
    G2[..., :2] *= 2
    P[..., :2] *= 2
    assert point_to_plane_error(P, G2, F) < 1e-12


def test_joint_error_uses_visible_joints_only():
    gt = np.array([[0.0, 0, 0], [1, 0, 0], [10, 0, 0]])
    ours = np.array([[0.0, 0.1, 0], [1.0, 0.3, 0]])
    assert np.isclose(joint_error(gt, [True, True, False], ours), 0.2)
    assert np.isnan(joint_error(gt, [False, False, False], ours))


def test_gt_limbs_and_coverage():
    # pelvis(0) → spine(1) → chest(2) → {neck(3) → head(4), arm(5) → hand(6)}; pelvis → tail(7) → tail_end(8)
    names = ["pelvis", "spine", "chest", "neck", "head", "arm", "hand", "tail", "tail_end"]
    parents = np.array([-1, 0, 1, 2, 3, 2, 5, 0, 7])
    limbs = gt_limbs(names, parents)
    assert set(limbs) == {"neck", "arm", "tail"}
    assert limbs["arm"].tolist() == [5, 6]
    assert limbs["tail"].tolist() == [7, 8]
    # Source vertices: 40 on the neck, 40 on the arm, 5 on the tail (not visible), 50 on the spine.
    vg = np.repeat([3, 5, 7, 1], [40, 40, 5, 50])
    # Bones: 0 = spine + arm vertices (arm has no bone of its own), 1 = neck.
    bones = np.repeat([1, 0, 0, 0], [40, 40, 5, 50])
    cov = limb_coverage(vg, bones, limbs)
    assert cov["visible"] == ["neck", "arm"]
    assert cov["covered"] == ["neck"] and cov["missing"] == ["arm"]
    bones2 = np.repeat([1, 2, 0, 0], [40, 40, 5, 50])
    assert limb_coverage(vg, bones2, limbs)["missing"] == []


def test_source_vertex_gt_joints_unknown_for_no_face_and_no_pixel():
    """−1 for a pixel without a GT face and for a vertex pixel −1 (not from the source frame: must not wrap)."""
    faces = np.array([[0, 1, 2]])
    skin = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])  # corner 0 on joint 0, corners 1 and 2 on joint 1
    pixel_face = np.full((2, 2, 2), -1, dtype=np.int32)
    pixel_face[1, 1, :] = 0  # source frame 1: the face under the last row and column, where −1 wraps to
    pixel_face[1, :, 1] = 0
    pixel_bary = np.zeros((2, 2, 2, 3), dtype=np.float32)
    pixel_bary[1, 0, 1] = [0.8, 0.1, 0.1]  # joint 0 dominates
    pixel_bary[1, 1] = [0.1, 0.45, 0.45]  # joint 1 dominates
    gt = SimpleNamespace(faces=faces, skin_weights=skin, pixel_face=pixel_face, pixel_bary=pixel_bary)
    pix = np.array([[0, 1], [1, 0], [0, 0], [-1, -1], [-1, 1], [1, -1]], dtype=np.int64)
    vg = source_vertex_gt_joints(gt, pix, 1)
    assert vg.tolist() == [0, 1, -1, -1, -1, -1]
    assert np.bincount(vg[vg >= 0], minlength=2).tolist() == [1, 1]  # as skeleton.py counts visible joints
