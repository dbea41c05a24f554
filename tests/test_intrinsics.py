import json

import numpy as np
import pytest

from transfer4d.errors import InputError
from transfer4d.io.intrinsics import find_intrinsics, read_intrinsics

K = np.array([[500.0, 0.0, 320.0], [0.0, 505.0, 288.0], [0.0, 0.0, 1.0]])


def test_reads_3x3_text(tmp_path):
    p = tmp_path / "intrinsics.txt"
    np.savetxt(p, K)
    assert np.allclose(read_intrinsics(p).K, K)


def test_reads_4x4_text(tmp_path):
    M = np.eye(4)
    M[:3, :3] = K
    p = tmp_path / "cam_intr.txt"
    np.savetxt(p, M)
    assert np.allclose(read_intrinsics(p).K, K)


def test_reads_json_with_size(tmp_path):
    p = tmp_path / "intrinsics.json"
    p.write_text(json.dumps({"fx": 500, "fy": 505, "cx": 320, "cy": 288, "width": 640, "height": 576}))
    info = read_intrinsics(p)
    assert np.allclose(info.K, K)
    assert info.image_size == (576, 640)


@pytest.mark.parametrize(
    "text, message",
    [
        ("1 2 3\n4 5 6\n", "found 6 numbers"),
        ("a b c", "only numbers"),
        ("500 0 320 0 505 288 0 1 1", "last row"),
        ("-500 0 320 0 505 288 0 0 1", "focal lengths must be positive"),
    ],
)
def test_malformed_text_names_file(tmp_path, text, message):
    p = tmp_path / "intrinsics.txt"
    p.write_text(text)
    with pytest.raises(InputError, match=message) as info:
        read_intrinsics(p)
    assert str(p) in str(info.value)


def test_json_errors(tmp_path):
    p = tmp_path / "intrinsics.json"
    p.write_text("{not json")
    with pytest.raises(InputError, match="invalid JSON"):
        read_intrinsics(p)
    p.write_text(json.dumps({"fx": 1, "fy": 1}))
    with pytest.raises(InputError, match="missing cx, cy"):
        read_intrinsics(p)


def test_find_missing_lists_what_was_looked_for(tmp_path):
    with pytest.raises(
        InputError, match=r"looked for intrinsics.txt, intrinsics.json, cam_intr.txt, \*intr\*.txt"
    ):
        find_intrinsics(tmp_path)


def test_find_ambiguous(tmp_path):
    np.savetxt(tmp_path / "intrinsics.txt", K)
    np.savetxt(tmp_path / "cam1intr.txt", K)
    with pytest.raises(InputError, match="ambiguous intrinsics"):
        find_intrinsics(tmp_path)


def test_find_pattern(tmp_path):
    np.savetxt(tmp_path / "cam1intr.txt", K)
    np.savetxt(tmp_path / "cam1extr.txt", np.eye(4))
    assert find_intrinsics(tmp_path).name == "cam1intr.txt"
