import os
import stat

import numpy as np
import pytest

from transfer4d.artefacts import (
    load_npz,
    read_json,
    record_capture_path,
    recorded_capture_path,
    save_npz,
    write_json,
)
from transfer4d.errors import ArtefactError


def test_npz_round_trip_and_schema(tmp_path):
    arrays = {"a": np.arange(6.0).reshape(2, 3), "names": np.array(["x", "yy"])}
    path = save_npz(tmp_path / "s.npz", arrays)
    back = load_npz(path, required=("a", "names"))
    assert np.array_equal(back["a"], arrays["a"]) and back["names"].tolist() == ["x", "yy"]
    assert int(back["schema_version"]) == 1
    assert stat.S_IMODE(os.stat(path).st_mode) & 0o044  # readable by others, not mkstemp's 0600
    assert [p.name for p in tmp_path.iterdir()] == ["s.npz"]  # no temporary left behind


def test_npz_errors_name_file(tmp_path):
    with pytest.raises(ArtefactError, match="file not found"):
        load_npz(tmp_path / "none.npz")
    save_npz(tmp_path / "s.npz", {"a": np.zeros(1)})
    with pytest.raises(ArtefactError, match=r"s.npz: missing keys b"):
        load_npz(tmp_path / "s.npz", required=("a", "b"))
    (tmp_path / "bad.npz").write_bytes(b"junk")
    with pytest.raises(ArtefactError, match="not a readable"):
        load_npz(tmp_path / "bad.npz")


def test_failed_write_leaves_nothing(tmp_path):
    class Boom:
        def __array__(self, *a, **k):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        save_npz(tmp_path / "s.npz", {"a": Boom()})
    assert list(tmp_path.iterdir()) == []


def test_json_and_capture_path(tmp_path):
    write_json(tmp_path / "m.json", {"x": np.float32(1.5), "v": np.arange(3)})
    assert read_json(tmp_path / "m.json") == {"x": 1.5, "v": [0, 1, 2]}
    record_capture_path(tmp_path, tmp_path / "cap", depth_scale=0.0001)
    assert recorded_capture_path(tmp_path) == (tmp_path / "cap").resolve()
    assert read_json(tmp_path / "capture.json")["depth_scale"] == 0.0001
    with pytest.raises(ArtefactError):
        recorded_capture_path(tmp_path / "nowhere")
