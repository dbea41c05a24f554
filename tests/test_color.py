"""Colour registered to depth: the capture folder's color/, `t4d synth --color`, and the tracker's use of it."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from PIL import Image

from conftest import write_depth_folder
from transfer4d.errors import InputError
from transfer4d.io.capture import read_capture


def _frames(T=2, H=24, W=32):
    return np.full((T, H, W), 1500, dtype=np.uint16)


def test_color_folder_is_read_matched_by_frame_number_and_checked(tmp_path, caplog):
    cap_dir = write_depth_folder(tmp_path / "c", _frames(), names=["frame_1", "frame_2"])
    (cap_dir / "color").mkdir()
    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, size=(2, 24, 32, 3), dtype=np.uint8)
    Image.fromarray(images[1]).save(cap_dir / "color" / "rgb_2.png")
    Image.fromarray(images[0]).save(cap_dir / "color" / "rgb_1.png")
    capture = read_capture(cap_dir)
    assert capture.color.shape == (2, 24, 32, 3) and capture.color.dtype == np.uint8
    np.testing.assert_array_equal(capture.color, images)
    # a frame without colour: colour is dropped with a warning naming the frame
    (cap_dir / "color" / "rgb_2.png").unlink()
    with caplog.at_level(logging.WARNING):
        assert read_capture(cap_dir).color is None
    assert "frame_2.png" in caplog.text
    # colour of another size is not registered to depth: one clear error naming the file
    Image.fromarray(images[1][:12]).save(cap_dir / "color" / "rgb_2.png")
    with pytest.raises(InputError, match=r"rgb_2.png: colour size 32×12 differs"):
        read_capture(cap_dir)


def test_synth_color_is_the_albedo_on_the_object_and_round_trips(tmp_path):
    from transfer4d.cli import main

    out = tmp_path / "cap"
    args = ["synth", "-o", str(out), "--frames", "2", "--width", "96", "--height", "80", "--vertices", "3000"]
    assert main([*args, "--color", "--noise", "none"]) == 0
    capture = read_capture(out)
    assert capture.color is not None and capture.color.shape == (2, 80, 96, 3)
    on = capture.depth_m > 0
    assert (capture.color[~on] == 0).all()  # black where no object
    assert capture.color[on].std() > 20  # a pattern, not a flat colour
    assert main([*args, "-o", str(tmp_path / "plain")]) == 0
    assert read_capture(tmp_path / "plain").color is None


def test_tracker_uses_colour_when_the_capture_has_it(tmp_path):
    from transfer4d.artefacts import read_json
    from transfer4d.cli import main

    cap = tmp_path / "cap"
    assert main(["synth", "-o", str(cap), "--frames", "3", "--width", "96", "--height", "80", "--vertices",
                 "3000", "--color"]) == 0  # fmt: skip
    assert main(["track", str(cap), "--out", str(tmp_path / "run")]) == 0
    metrics = read_json(tmp_path / "run" / "track_metrics.json")
    assert metrics["flow_image"] == "color" and min(metrics["flow_matches_per_frame"][1:]) > 0
    assert main(["track", str(cap), "--out", str(tmp_path / "off"), "--no-flow"]) == 0
    assert "flow_image" not in read_json(tmp_path / "off" / "track_metrics.json")


def test_the_flow_runs_more_descent_iterations_on_colour_than_on_depth_shading(tmp_path, monkeypatch):
    import transfer4d.track.flow as flow
    from transfer4d.cli import main

    real, used = flow.image_flow, []

    def recording(*args, **kw):
        used.append(kw.get("descent_iterations"))
        return real(*args, **kw)

    monkeypatch.setattr(flow, "image_flow", recording)
    size = ["--frames", "3", "--width", "96", "--height", "80", "--vertices", "3000"]
    for name, extra, expected in (("rgb", ["--color"], {flow.FlowSettings().color_descent_iterations}),
                                  ("depth", [], {None})):  # fmt: skip
        used.clear()
        assert main(["synth", "-o", str(tmp_path / name), *size, *extra]) == 0
        assert main(["track", str(tmp_path / name), "--out", str(tmp_path / f"run_{name}")]) == 0
        assert used and set(used) == expected, (name, used)
