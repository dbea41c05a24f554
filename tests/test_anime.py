import numpy as np
import pytest
import trimesh

from transfer4d.camera import backproject_image
from transfer4d.errors import InputError
from transfer4d.synth.anime import creature_from_file_axes, read_anime, render_anime_capture, write_anime


def _sphere_sequence(T=3):
    m = trimesh.creation.icosphere(3, radius=0.4)
    verts = np.stack([m.vertices * [1.0, 1.0 + 0.1 * t, 1.0] + [0.05 * t, 0, 0] for t in range(T)])
    return verts, m.faces


def test_round_trip(tmp_path):
    verts, faces = _sphere_sequence()
    write_anime(tmp_path / "a.anime", verts, faces)
    v2, f2 = read_anime(tmp_path / "a.anime")
    assert np.array_equal(f2, faces)
    assert np.allclose(v2, verts, atol=1e-6)


def test_header_layout_matches_spec(tmp_path):
    verts, faces = _sphere_sequence(T=2)
    write_anime(tmp_path / "a.anime", verts, faces)
    raw = (tmp_path / "a.anime").read_bytes()
    nf, nv, nt = np.frombuffer(raw, "<i4", count=3)
    assert (nf, nv, nt) == (2, len(verts[0]), len(faces))
    assert len(raw) == 12 + 4 * (3 * nv + 3 * nt + 3 * nv * (nf - 1))


def test_malformed_files(tmp_path):
    p = tmp_path / "bad.anime"
    p.write_bytes(b"abc")
    with pytest.raises(InputError, match="too short"):
        read_anime(p)
    p.write_bytes(np.array([2, 3, 1], dtype="<i4").tobytes() + b"\0" * 8)
    with pytest.raises(InputError, match="expected"):
        read_anime(p)


def test_up_axis_rotation_is_proper():
    for up in ("x", "y", "z", "-y"):
        R = creature_from_file_axes(up)
        assert np.isclose(np.linalg.det(R), 1.0) and np.allclose(R @ R.T, np.eye(3))
    assert np.allclose(creature_from_file_axes("z") @ [0, 0, 1], [0, 1, 0])
    with pytest.raises(InputError):
        creature_from_file_axes("w")


def test_render_has_pixel_truth(tmp_path):
    verts, faces = _sphere_sequence()
    write_anime(tmp_path / "a.anime", verts, faces)
    cap, gt = render_anime_capture(tmp_path / "a.anime", image_size=(96, 120), distance_m=2.0)
    assert not gt.has_skeleton and gt.vertices.shape == (3, len(verts[0]), 3)
    for t in range(3):
        mask = gt.pixel_face[t] >= 0
        assert mask.sum() > 500
        points = backproject_image(cap.depth_m[t], cap.K)[mask]
        tri = gt.vertices[t][gt.faces[gt.pixel_face[t][mask]]]
        truth = (tri * gt.pixel_bary[t][mask][..., None]).sum(axis=1)
        assert np.abs(points - truth).max() < 1e-4
    # the object is auto-framed around the requested distance
    assert 1.5 < np.median(cap.depth_m[cap.depth_m > 0]) < 2.0


def test_frame_step_keeps_every_nth_frame(tmp_path):
    verts, faces = _sphere_sequence(T=5)
    write_anime(tmp_path / "a.anime", verts, faces)
    kw = dict(image_size=(48, 64), distance_m=2.0)
    cap, gt = render_anime_capture(tmp_path / "a.anime", frame_step=2, **kw)
    assert cap.num_frames == 3 and gt.metadata["frame_step"] == 2

    def motion(v):  # per-vertex displacement from the first frame: the camera placement does not change it
        return np.linalg.norm(v[1:] - v[:1], axis=-1)

    np.testing.assert_allclose(motion(gt.vertices), motion(verts[[0, 2, 4]]), atol=1e-5)
    _, two = render_anime_capture(tmp_path / "a.anime", frame_step=2, max_frames=2, **kw)
    np.testing.assert_allclose(motion(two.vertices), motion(verts[[0, 2]]), atol=1e-5)
    with pytest.raises(InputError, match="--step"):
        render_anime_capture(tmp_path / "a.anime", frame_step=0, **kw)


def test_cli_step_needs_an_anime_file(tmp_path, capsys):
    from transfer4d.cli import main

    assert main(["synth", "-o", str(tmp_path / "c"), "--step", "2", "--frames", "2"]) == 2
    assert "--step only applies to --from-anime" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()
