"""Synthetic captures: ground-truth correspondence, writer/reader round trip, target-of, CLI."""

import numpy as np
import pytest

from transfer4d.camera import backproject_image
from transfer4d.cli import main
from transfer4d.errors import InputError
from transfer4d.io.capture import read_capture
from transfer4d.io.ground_truth import load_ground_truth, motion_skeleton_from_gt
from transfer4d.kinematics import forward_kinematics, linear_blend_skinning, skinning_matrices
from transfer4d.synth.capture import make_synthetic_capture

SMALL = dict(frames=4, vertices=5000, image_size=(144, 160), noise="none")


@pytest.fixture(scope="module")
def quadruped():
    return make_synthetic_capture(family="quadruped", preset="bear", motion="walk", **SMALL)


def _truth_at_pixels(gt, s, t, mask):
    tri = gt.vertices[t][gt.faces[gt.pixel_face[s][mask]]]
    return (tri * gt.pixel_bary[s][mask][..., None]).sum(axis=1)


def test_backprojected_pixels_lie_on_gt_mesh(quadruped):
    capture, gt = quadruped
    for t in range(capture.num_frames):
        mask = gt.pixel_face[t] >= 0
        assert mask.sum() > 1000
        points = backproject_image(capture.depth_m[t], capture.K)[mask]
        assert np.abs(points - _truth_at_pixels(gt, t, t, mask)).max() < 1e-3


def test_gt_skeleton_consistent_with_mesh(quadruped):
    _, gt = quadruped
    world = forward_kinematics(
        gt.joint_parents, gt.rest_joint_positions, gt.local_rotations, gt.root_translations
    )
    assert np.allclose(world, gt.joint_transforms, atol=1e-9)
    verts = linear_blend_skinning(
        gt.rest_vertices, gt.skin_weights, skinning_matrices(world, gt.rest_joint_positions)
    )
    assert np.allclose(verts, gt.vertices, atol=1e-9)


def test_object_in_front_of_camera_and_framed(quadruped):
    capture, gt = quadruped
    assert 1.5 <= gt.metadata["distance_m"] <= 4.0
    mask = gt.pixel_face[0] >= 0
    rows, cols = np.nonzero(mask)
    assert (
        rows.min() > 0 and cols.min() > 0 and rows.max() < 143 and cols.max() < 159
    )  # not cut by the border
    # the creature stands upright: its feet (max camera y) are below its back
    up_axis = np.asarray(gt.metadata["camera_from_creature"])[:3, 1]
    assert up_axis[1] < -0.9


def test_motion_skeleton_from_gt_rest_is_frame(quadruped):
    _, gt = quadruped
    ms = motion_skeleton_from_gt(gt, rest_frame=2)
    assert np.allclose(ms.rest_joint_positions, gt.joint_positions[2])
    assert np.allclose(ms.local_rotations[2], np.eye(3), atol=1e-9)
    world = forward_kinematics(
        ms.joint_parents, ms.rest_joint_positions, ms.local_rotations, ms.root_translations
    )
    assert np.allclose(world[..., :3, 3], gt.joint_positions, atol=1e-9)


def test_noise_changes_depth_but_not_truth_geometry():
    capture, gt = make_synthetic_capture(family="quadruped", preset="bear", **{**SMALL, "noise": "kinect"})
    mask = gt.pixel_face[1] >= 0
    points = backproject_image(capture.depth_m[1], capture.K)[mask]
    err = np.linalg.norm(points - _truth_at_pixels(gt, 1, 1, mask), axis=1)
    assert 0.0005 < np.median(err) < 0.01  # a few millimetres of sensor noise
    assert np.allclose(capture.depth_m[1] * 1000, np.rint(capture.depth_m[1] * 1000), atol=1e-3)  # 1 mm steps


def test_floor_is_background_geometry():
    capture, gt = make_synthetic_capture(family="quadruped", preset="bear", floor=True, **SMALL)
    floor_px = (capture.depth_m[0] > 0) & (gt.pixel_face[0] < 0)
    assert floor_px.sum() > 1000
    # the camera looks down at the creature: the floor fills the bottom rows, nearer than the creature
    creature_depth = np.median(capture.depth_m[0][gt.pixel_face[0] >= 0])
    assert floor_px[-10:].mean() > 0.9 and np.median(capture.depth_m[0][-10:]) < creature_depth


def test_camera_looks_down_from_above_the_feet():
    """camera_from_creature puts the camera above the creature when it looks down (elevation > 0), so higher
    points of the creature are nearer (before 0.3.0 the tilt had the other sign and the camera looked up)."""
    _, gt = make_synthetic_capture(family="quadruped", preset="bear", **SMALL)
    M = np.array(gt.metadata["camera_from_creature"])
    camera_in_creature = -M[:3, :3].T @ M[:3, 3]
    assert camera_in_creature[1] > 0.9  # above the bear's back (≈ 1.1 m)
    up_in_camera = M[:3, :3] @ [0.0, 1.0, 0.0]
    assert up_in_camera[1] < 0 and up_in_camera[2] < 0  # up is image-up and towards the camera


def test_room_and_bystander_are_background_and_leave_the_creature_as_it_was():
    plain, plain_gt = make_synthetic_capture(family="biped", **SMALL)
    room, room_gt = make_synthetic_capture(family="biped", room=True, bystander=True, **SMALL)
    truth, plain_truth = room_gt.pixel_face >= 0, plain_gt.pixel_face >= 0
    assert (truth != plain_truth).mean() < 1e-3  # the same camera; clutter only behind the creature
    clutter = (room.depth_m > 0) & ~truth
    assert clutter.mean() > 0.5 and (plain.depth_m[~plain_truth] == 0).all()
    assert room_gt.metadata["room"] and room_gt.metadata["bystander"]
    # the room is still and the bystander shifts weight: background pixels change depth between frames
    background = ~truth[0] & ~truth[-1] & (room.depth_m[0] > 0) & (room.depth_m[-1] > 0)
    assert (np.abs(room.depth_m[0] - room.depth_m[-1])[background] > 0.01).sum() > 5


def test_cli_synth_writes_readable_capture(tmp_path, capsys):
    out = tmp_path / "cap"
    args = [
        "synth",
        "-o",
        str(out),
        "--frames",
        "3",
        "--vertices",
        "5000",
        "--width",
        "160",
        "--height",
        "144",
        "--masks",
        "--noise",
        "none",
    ]
    assert main(args) == 0
    capture = read_capture(out)
    gt = load_ground_truth(out / "gt.npz")
    assert capture.num_frames == 3 and capture.masks is not None
    assert np.array_equal(capture.masks, gt.pixel_face >= 0)
    assert gt.vertices.dtype == np.float64 and gt.faces.shape[1] == 3
    with np.load(out / "gt.npz") as raw:
        for key in (
            "faces",
            "vertices",
            "joint_names",
            "joint_parents",
            "joint_positions",
            "joint_transforms",
            "skin_weights",
            "pixel_face",
            "pixel_bary",
        ):
            assert key in raw.files, key
        assert raw["faces"].dtype == np.int32 and raw["vertices"].dtype == np.float32
        assert raw["joint_parents"].dtype == np.int32 and raw["joint_parents"][0] == -1
    # refuses to overwrite without --overwrite, and leaves the old capture intact
    assert main(args) == 2
    assert "not empty" in capsys.readouterr().err
    assert read_capture(out).num_frames == 3
    # info sees the truth
    assert main(["info", str(out)]) == 0
    assert "gt.npz: quadruped/bear walk" in capsys.readouterr().out
    # a target of the same family, under the same motion
    target = tmp_path / "cow"
    assert (
        main(["synth", "--target-of", str(out), "--preset", "cow", "--vertices", "5000", "-o", str(target)])
        == 0
    )
    tgt = load_ground_truth(target / "gt.npz")
    assert tgt.num_frames == 3 and tgt.joint_names == gt.joint_names
    assert np.allclose(tgt.local_rotations, gt.local_rotations, atol=1e-6)
    import trimesh

    mesh = trimesh.load(target / "mesh.obj", process=False)
    assert len(mesh.vertices) == tgt.vertices.shape[1]


def test_unknown_names_are_input_errors():
    with pytest.raises(InputError):
        make_synthetic_capture(family="dragon", **SMALL)
    with pytest.raises(InputError):
        make_synthetic_capture(motion="moonwalk", **SMALL)
