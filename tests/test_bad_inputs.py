"""Bad inputs a user can hand the readers: each gets one `t4d: error:` line naming the file (exit 2), never a
traceback, never exit 0 with a wrong result; and random bytes in every reader's format (hypothesis) end in a
record or an InputError, nothing else."""

from __future__ import annotations

import json
import os
import struct
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from conftest import K_SMALL, write_depth_folder
from transfer4d.cli import main
from transfer4d.errors import InputError
from transfer4d.io.capture import read_capture
from transfer4d.io.intrinsics import read_intrinsics


def _png_header_only(width: int, height: int) -> bytes:
    """A 16-bit greyscale PNG whose header claims width × height but holds almost no data."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 16, 0, 0, 0, 0)
    body = chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 10)) + chunk(b"IEND", b"")
    return b"\x89PNG\r\n\x1a\n" + body


def _folder(tmp_path, intrinsics: str | None = None, name="intrinsics.json"):
    folder = write_depth_folder(tmp_path / "cap", np.full((2, 24, 32), 1500, dtype=np.uint16), K=None)
    if intrinsics is not None:
        (folder / name).write_bytes(intrinsics.encode("utf-8") if isinstance(intrinsics, str) else intrinsics)
    return folder


def _case_garbage_npz(tmp_path):
    (tmp_path / "g.npz").write_bytes(b"PK\x03\x04garbage" * 10)
    return tmp_path / "g.npz"


def _case_empty_npy(tmp_path):
    (tmp_path / "e.npy").write_bytes(b"")
    return tmp_path / "e.npy"


def _case_zero_size_stack(tmp_path):
    np.savez(tmp_path / "z.npz", depth=np.zeros((2, 0, 32), np.uint16), K=K_SMALL)
    return tmp_path / "z.npz"


def _case_nan_k(tmp_path):
    K = K_SMALL.copy()
    K[0, 0] = np.nan
    np.savez(tmp_path / "k.npz", depth=np.full((2, 24, 32), 1500, np.uint16), K=K)
    return tmp_path / "k.npz"


def _case_bomb(tmp_path):
    folder = _folder(tmp_path)
    np.savetxt(folder / "intrinsics.txt", K_SMALL)
    (folder / "depth" / "frame_0.png").write_bytes(_png_header_only(20000, 10000))
    return folder


def _case_not_utf8(tmp_path):
    return _folder(tmp_path, b'\xff\xfe{"fx": 1}')


def _case_huge_height(tmp_path):
    return _folder(tmp_path, '{"fx": 60, "fy": 60, "cx": 16, "cy": 12, "width": 32, "height": 1e400}')


def _case_bool_fx(tmp_path):
    return _folder(tmp_path, '{"fx": true, "fy": 60, "cx": 16, "cy": 12}')


def _case_dangling_link(tmp_path):
    folder = _folder(tmp_path)
    np.savetxt(folder / "intrinsics.txt", K_SMALL)
    os.symlink(tmp_path / "nowhere.png", folder / "depth" / "frame_7.png")
    return folder


CASES = [
    (_case_garbage_npz, "unreadable depth stack"),
    (_case_empty_npy, "unreadable depth stack"),
    (_case_zero_size_stack, "depth stack must be (T, H, W)"),
    (_case_nan_k, "K contains non-finite numbers"),
    (_case_bomb, "implausibly large image"),
    (_case_not_utf8, "not a UTF-8 text file"),
    (_case_huge_height, "height must be a finite number"),
    (_case_bool_fx, "fx must be a finite number, got True"),
    (_case_dangling_link, "broken link"),
]


@pytest.mark.parametrize("build, message", CASES, ids=[c[0].__name__[6:] for c in CASES])
def test_bad_capture_is_one_error_line_naming_the_file(build, message, tmp_path, capsys):
    path = build(tmp_path)
    assert main(["info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("t4d: error: ") and err.count("\n") == 1, err
    assert message in err and "Traceback" not in err, err


def test_output_folder_that_cannot_be_created_fails_before_the_work(tmp_path, capsys):
    capture = _folder(tmp_path)
    np.savetxt(capture / "intrinsics.txt", K_SMALL)
    (tmp_path / "file").write_text("a file where a folder should go")
    assert main(["track", str(capture), "-o", str(tmp_path / "file" / "out")]) == 2
    err = capsys.readouterr().err
    assert "cannot" in err and "output folder" in err and err.count("\n") == 1, err


_FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@_FUZZ
@given(data=st.binary(max_size=300), suffix=st.sampled_from([".npz", ".npy"]))
def test_random_bytes_as_a_depth_stack(tmp_path, data, suffix):
    path = tmp_path / f"stack{suffix}"
    path.write_bytes(data)
    try:
        read_capture(path)
    except InputError:
        pass


@_FUZZ
@given(data=st.binary(max_size=300))
def test_random_bytes_as_a_depth_png(tmp_path, data):
    folder = tmp_path / "cap"
    (folder / "depth").mkdir(parents=True, exist_ok=True)
    np.savetxt(folder / "intrinsics.txt", K_SMALL)
    (folder / "depth" / "frame_0.png").write_bytes(b"\x89PNG\r\n\x1a\n" + data)
    try:
        read_capture(folder)
    except InputError:
        pass


_JSON_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True), st.text(max_size=5),
    st.lists(st.integers(), max_size=3),
)  # fmt: skip


@_FUZZ
@given(
    fields=st.dictionaries(st.sampled_from(["fx", "fy", "cx", "cy", "width", "height", "x"]), _JSON_VALUES),
    raw=st.binary(max_size=80),
    as_json=st.booleans(),
)
def test_random_intrinsics(tmp_path, fields, raw, as_json):
    path = tmp_path / ("intrinsics.json" if as_json else "intrinsics.txt")
    path.write_bytes(json.dumps(fields).encode() if as_json else raw)
    try:
        info = read_intrinsics(path)
    except InputError:
        return
    assert np.isfinite(info.K).all() and info.K[0, 0] > 0 and info.K[1, 1] > 0


def test_a_valid_capture_still_reads(tmp_path):
    """The checks above refuse only what is wrong."""
    folder = _folder(tmp_path)
    np.savetxt(folder / "intrinsics.txt", K_SMALL)
    Image.fromarray(np.full((24, 32), 1400, np.uint16)).save(folder / "depth" / "frame_9.png")
    capture = read_capture(folder)
    assert capture.num_frames == 3 and capture.image_size == (24, 32)


def _small_track():
    from transfer4d.records import Track

    V, T, N = 4, 3, 2
    vertices = np.array([[0, 0, 1], [0.1, 0, 1], [0, 0.1, 1], [0.1, 0.1, 1.0]])
    return Track(
        vertices=vertices, faces=np.array([[0, 1, 2], [1, 3, 2]]), normals=np.tile([0, 0, -1.0], (V, 1)),
        source_frame=0, vertex_pixel=np.zeros((V, 2), np.int64), trajectory=np.stack([vertices] * T),
        node_positions=vertices[:N], node_edges=np.array([[0, 1]]), node_rotations=np.tile(np.eye(3), (T, N, 1, 1)),
        node_translations=np.zeros((T, N, 3)),
    )  # fmt: skip


@pytest.mark.parametrize(
    "change, message",
    [
        ({"faces": np.array([[0, 1, 10_000_000]])}, "faces index vertices outside 0..3"),
        ({"trajectory": np.full((3, 4, 3), np.nan)}, "trajectory contains NaN"),
        ({"node_edges": np.array([[0, 5]])}, "node_edges index nodes outside"),
        ({"source_frame": np.array(7)}, "source_frame 7 outside 0..2"),
    ],
)
def test_a_damaged_track_is_refused_on_load(tmp_path, capsys, change, message):
    from transfer4d.track.track import save_track, track_arrays

    out = tmp_path / "run"
    out.mkdir()
    save_track(out / "track.npz", _small_track())
    arrays = {**track_arrays(_small_track()), **change}
    np.savez(out / "track.npz", **arrays)
    assert main(["skeleton", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "track.npz" in err and message in err, err


def test_a_garbage_track_archive_is_one_error(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "track.npz").write_bytes(b"PK\x03\x04" + b"\x00" * 50)
    assert main(["skeleton", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a readable .npz archive" in err, err


def test_a_track_too_small_for_a_skeleton_and_a_bad_capture_json(tmp_path, capsys):
    from transfer4d.track.track import save_track

    out = tmp_path / "run"
    out.mkdir()
    save_track(out / "track.npz", _small_track())
    assert main(["skeleton", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no curve skeleton found for the tracked mesh (4 vertices" in err, err
    (out / "capture.json").write_text("[1, 2]")
    from transfer4d.artefacts import recorded_capture_path

    with pytest.raises(InputError, match='expected a JSON object with "capture"'):
        recorded_capture_path(out)


@_FUZZ
@given(
    header=st.tuples(st.integers(-3, 4), st.integers(-3, 6), st.integers(-3, 4)),
    body=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), max_size=60),
    tail=st.binary(max_size=8),
)
def test_random_anime_files(tmp_path, header, body, tail):
    """An .anime file with any header and any numbers (NaN included): one InputError, or finite vertices and
    faces inside the vertex range."""
    from transfer4d.synth.anime import read_anime

    path = tmp_path / "x.anime"
    path.write_bytes(np.array(header, "<i4").tobytes() + np.array(body, "<f4").tobytes() + tail)
    try:
        vertices, faces = read_anime(path)
    except InputError:
        return
    assert np.isfinite(vertices).all() and faces.min() >= 0 and faces.max() < vertices.shape[1]


_OBJ_LINES = st.lists(
    st.one_of(
        st.builds(lambda a, b, c: f"v {a} {b} {c}", *[st.floats(allow_nan=True, allow_infinity=True)] * 3),
        st.builds(lambda a, b, c: f"f {a} {b} {c}", *[st.integers(-3, 8)] * 3),
        st.text(max_size=12),
    ),
    max_size=12,
)


@_FUZZ
@given(lines=_OBJ_LINES, raw=st.binary(max_size=200), suffix=st.sampled_from([".obj", ".ply", ".off", ".stl", ".glb"]))
def test_random_mesh_files(tmp_path, lines, raw, suffix):
    """A target mesh of random OBJ lines (NaN, bad indices) or random bytes in any format: one InputError, or a
    finite mesh whose faces index its vertices."""
    from transfer4d.io.mesh_io import read_mesh

    path = tmp_path / f"target{suffix}"
    path.write_bytes("\n".join(lines).encode() if suffix == ".obj" else raw)
    try:
        vertices, faces = read_mesh(path)
    except InputError:
        return
    assert np.isfinite(vertices).all() and faces.min() >= 0 and faces.max() < len(vertices)


_TOML_VALUES = st.one_of(
    st.booleans(), st.integers(-10**9, 10**9), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6), st.lists(st.integers(-5, 5), max_size=3),
)  # fmt: skip


@_FUZZ
@given(
    stage=st.sampled_from(["track", "skeleton", "transfer"]),
    values=st.dictionaries(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=12), _TOML_VALUES,
                           max_size=3),
    known=st.data(),
)  # fmt: skip
def test_random_run_settings(stage, values, known):
    """Any value for any key (known ones included) of a stage's config section: one InputError, or settings
    that the stage's own options accept."""
    from transfer4d.pipeline import STAGES, resolve_settings, settings_to_args, stage_options

    spec = STAGES[stage]
    keys = sorted(stage_options(spec))
    values = dict(values)
    values[known.draw(st.sampled_from(keys))] = known.draw(_TOML_VALUES)
    try:
        resolved = resolve_settings(spec, values)
    except InputError:
        return
    args = settings_to_args(spec, resolved)  # what the pipeline hands the stage: every value spelled out
    assert all(isinstance(a, str) for a in args)
    for key, value in resolved.items():  # and each resolved value is one its option takes again
        option = stage_options(spec)[key]
        if value is not None and not option.is_flag:
            option.type.convert(",".join(map(str, value)) if isinstance(value, tuple) else value, option, None)


def test_an_anime_file_with_nan_is_refused_naming_it(tmp_path, capsys):
    """NaN in an .anime file used to surface as "--distance nan m is outside 0.3–20 m" (no --distance given)."""
    from transfer4d.cli import main
    from transfer4d.synth.anime import write_anime

    vertices = np.zeros((3, 4, 3))
    vertices[:, :, 0] = np.arange(4)
    vertices[:, 1:, 1] = 1.0
    vertices[2, 1, 2] = np.nan
    path = tmp_path / "nan.anime"
    write_anime(path, vertices, np.array([[0, 1, 2], [0, 2, 3]]))
    assert main(["synth", "--from-anime", str(path), "-o", str(tmp_path / "cap")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("t4d: error:") and "nan.anime" in err and "frame 2" in err and "\n" not in err
    assert not (tmp_path / "cap").exists()


def _small_skeleton_arrays() -> dict:
    """A two-joint skeleton over 3 frames, as skeleton.npz holds it."""
    T = 3
    return {
        "joint_names": np.array(["root", "tip"]),
        "joint_parents": np.array([-1, 0]),
        "rest_joint_positions": np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]]),
        "local_rotations": np.tile(np.eye(3), (T, 2, 1, 1)),
        "root_translations": np.tile([0.0, 0.0, 1.0], (T, 1)),
        "joint_positions": np.tile([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]], (T, 1, 1)),
    }


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"joint_positions": np.full((3, 2, 3), np.nan)}, "joint_positions holds non-finite"),
        ({"local_rotations": np.tile(2 * np.eye(3), (3, 2, 1, 1))}, "not all rotations"),
        ({"joint_parents": np.array([-1, 5])}, "inconsistent skeleton arrays"),
        ({"rest_joint_positions": np.array([["a", "b", "c"], ["d", "e", "f"]])}, "non-numeric"),
    ],
)
def test_a_damaged_skeleton_is_refused_on_load(tmp_path, change, message):
    """skeleton.npz is checked on load (finite numbers, rotations, parent order), naming the file."""
    from transfer4d.errors import ArtefactError
    from transfer4d.skeleton.skeleton import load_motion_skeleton

    path = tmp_path / "skeleton.npz"
    np.savez(path, **{**_small_skeleton_arrays(), **change})
    with pytest.raises(ArtefactError, match=message) as info:
        load_motion_skeleton(path)
    assert "skeleton.npz" in str(info.value)
    np.savez(path, **_small_skeleton_arrays())
    assert load_motion_skeleton(path).joint_names == ("root", "tip")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"vertices": np.full((2, 4, 3), np.nan)}, "vertices holds non-finite"),
        ({"faces": np.array([[0, 1, 9]])}, "faces are not whole numbers indexing"),
        ({"faces": np.array([[0.0, 1.0, 2.0]])}, "faces are not whole numbers"),
        ({"rest_vertices": np.zeros((5, 3))}, "inconsistent ground-truth arrays"),
    ],
)
def test_a_damaged_ground_truth_is_refused_on_load(tmp_path, change, message):
    """gt.npz is checked on load (finite numbers, faces indexing the mesh, shapes that fit), naming the file."""
    from transfer4d.errors import ArtefactError
    from transfer4d.io.ground_truth import load_ground_truth

    good = {"faces": np.array([[0, 1, 2], [0, 2, 3]]), "vertices": np.zeros((2, 4, 3))}
    good["rest_vertices"] = np.zeros((4, 3))
    path = tmp_path / "gt.npz"
    np.savez(path, **{**good, **change})
    with pytest.raises(ArtefactError, match=message) as info:
        load_ground_truth(path)
    assert "gt.npz" in str(info.value)
    np.savez(path, **good)
    assert load_ground_truth(path).num_frames == 2
