"""The skeleton stage on a bending-tube track, and its artefacts (skeleton.npz, track.npz)."""

from __future__ import annotations

import numpy as np
import pytest

from transfer4d.artefacts import load_npz, save_npz
from transfer4d.errors import ArtefactError, InputError
from transfer4d.records import Track
from transfer4d.skeleton.fixtures import bending_tube
from transfer4d.skeleton.skeleton import (
    SkeletonSettings,
    load_motion_skeleton,
    load_track,
    save_skeleton,
    save_track,
    skeleton_metrics,
    skeletonize,
)


def _track(half: bool) -> Track:
    V, F, N, traj, W, elbow = bending_tube(
        frames=10, half=half, rings=120, segments=24 if not half else 13, blend_m=0.15
    )
    T = traj.shape[0]
    return Track(
        vertices=V, faces=F, normals=N, source_frame=0, vertex_pixel=np.zeros((len(V), 2), dtype=np.int64),
        trajectory=traj, node_positions=np.zeros((0, 3)), node_edges=np.zeros((0, 2), dtype=np.int64),
        node_rotations=np.zeros((T, 0, 3, 3)), node_translations=np.zeros((T, 0, 3)),
    )  # fmt: skip


@pytest.fixture(scope="module")
def tube_result():
    track = _track(half=False)
    calls = []
    res = skeletonize(
        track, settings=SkeletonSettings(ssdr_iterations=5), progress=lambda d, n: calls.append((d, n))
    )
    return track, res, calls


def test_stage_finds_the_elbow_and_reconstructs(tube_result):
    track, res, calls = tube_result
    ms = res.skeleton
    assert res.tree.num_bones >= 2
    # A joint near the elbow (x = 1, on the axis).
    d = np.linalg.norm(res.tree.joint_positions - np.array([1.0, 0, 0]), axis=1)
    assert d.min() < 0.12
    # Rest pose = source frame.
    assert np.allclose(ms.local_rotations[track.source_frame], np.eye(3))
    m = skeleton_metrics(track, res)
    assert m["re_rel"] < 0.005 and m["re_rel_skeletal"] < 0.01
    assert m["bones"] == res.tree.num_bones and m["joints"] == len(ms.joint_names)
    assert "re_rel_ssdr_only" in m and m["re_rel_ssdr_only"] < 0.05
    # Progress reaches its total.
    assert calls and calls[-1][0] == calls[-1][1]


def test_whole_tree_pose_fit_in_the_stage_keeps_the_rest_pose_and_reconstructs(tube_result):
    track, plain, _calls = tube_result
    res = skeletonize(track, settings=SkeletonSettings(ssdr_iterations=5, pose_fit_rounds=2))
    ms = res.skeleton
    assert np.allclose(ms.local_rotations[track.source_frame], np.eye(3))
    assert np.abs(np.linalg.det(ms.local_rotations) - 1.0).max() < 1e-9
    assert np.allclose(res.motion.joint_skin_weights.sum(axis=1), 1.0)
    fitted, before = skeleton_metrics(track, res), skeleton_metrics(track, plain)
    assert fitted["re_rel_skeletal"] <= before["re_rel_skeletal"] * 1.01
    assert len(ms.joint_names) == len(plain.skeleton.joint_names)
    # pose_fit_max_move bounds how far a joint may leave the place the skeleton gave it (× its shortest bone)
    from transfer4d.skeleton.pose_fit import _shortest_incident_bone

    placed = plain.skeleton.rest_joint_positions
    for factor in (0.5, 0.05):
        held = skeletonize(
            track, settings=SkeletonSettings(ssdr_iterations=5, pose_fit_rounds=2, pose_fit_max_move=factor)
        )
        moved = np.linalg.norm(held.skeleton.rest_joint_positions - placed, axis=1)
        assert np.all(moved <= factor * _shortest_incident_bone(plain.skeleton) + 1e-9), (factor, moved)


def test_half_tube_scan_gets_a_skeleton_near_the_axis():
    track = _track(half=True)
    res = skeletonize(track, settings=SkeletonSettings(ssdr_iterations=3, baseline=False))
    assert res.baseline is None
    # Joints moved from the visible surface (|y,z| = 0.1) towards the axis.
    radial = np.linalg.norm(res.tree.joint_positions[:, 1:], axis=1)
    assert np.median(radial) < 0.06


def test_skeleton_npz_round_trip(tmp_path, tube_result):
    track, res, _ = tube_result
    path = save_skeleton(tmp_path / "skeleton.npz", res, settings=SkeletonSettings())
    with np.load(path, allow_pickle=False) as data:
        assert data["joint_names"].dtype.kind == "U"
        assert data["joint_parents"].dtype == np.int64
        assert data["skin_weights"].shape == (len(track.vertices), res.tree.num_bones)
        assert data["bone_transforms"].shape == (10, res.tree.num_bones, 4, 4)
        assert data["bone_vertex_labels"].shape == (len(track.vertices),)
    ms = load_motion_skeleton(path)
    assert ms.joint_names == res.skeleton.joint_names
    assert np.allclose(ms.joint_positions, res.skeleton.joint_positions)
    assert np.allclose(ms.local_rotations, res.skeleton.local_rotations)


def test_load_motion_skeleton_errors(tmp_path):
    with pytest.raises(ArtefactError):
        load_motion_skeleton(tmp_path / "missing.npz")
    save_npz(tmp_path / "partial.npz", {"joint_names": np.array(["a"])})
    with pytest.raises(ArtefactError, match="missing keys"):
        load_motion_skeleton(tmp_path / "partial.npz")


def test_track_npz_round_trip(tmp_path):
    track = _track(half=True)
    path = save_track(tmp_path / "track.npz", track)
    back = load_track(path)
    assert back.source_frame == 0
    for k in ("vertices", "faces", "normals", "node_rotations"):
        assert np.array_equal(getattr(back, k), getattr(track, k))
    # track.npz stores the trajectory as float32 (the format): equal to float32 precision
    assert np.array_equal(back.trajectory, track.trajectory.astype(np.float32))
    arrays = load_npz(path)
    arrays.pop("trajectory")
    save_npz(tmp_path / "bad.npz", arrays)
    with pytest.raises(ArtefactError, match="trajectory"):
        load_track(tmp_path / "bad.npz")


def test_bad_source_frame_is_an_input_error():
    track = _track(half=True)
    bad = Track(**{**track.__dict__, "source_frame": 99})
    with pytest.raises(InputError):
        skeletonize(bad)


def test_joints_inside_counts_the_joints_within_the_closed_mesh():
    import trimesh

    from transfer4d.skeleton.skeleton import joints_inside_pct

    box = trimesh.creation.box(extents=(2.0, 1.0, 1.0))
    joints = np.array([[0.0, 0.0, 0.0], [0.9, 0.4, 0.0], [1.2, 0.0, 0.0], [0.0, 0.0, 0.6]])
    assert joints_inside_pct(joints, box.vertices, box.faces) == 50.0
    assert joints_inside_pct(np.zeros((0, 3)), box.vertices, box.faces) == 0.0

