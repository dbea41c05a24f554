import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from conftest import MOOSE, requires_moose, write_depth_folder
from transfer4d import __version__
from transfer4d.cli import COMMANDS, main


def test_version(capsys):
    assert main(["--version"]) == 0
    assert __version__ in capsys.readouterr().out


def test_every_command_has_help(capsys):
    assert main(["--help"]) == 0
    for name in COMMANDS:
        assert main([name, "--help"]) == 0, name
    out = capsys.readouterr().out
    assert "Usage" in out


@requires_moose
def test_info_on_moose(capsys):
    assert main(["info", str(MOOSE)]) == 0
    out = capsys.readouterr().out
    assert "frames      2" in out and "512 × 500 px" in out and "fx=443.68" in out
    assert "masks       none" in out


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    write_depth_folder(tmp_path, np.zeros((1, 4, 4), dtype=np.uint16))
    Image.fromarray(np.zeros((4, 4), dtype=np.uint8)).save(tmp_path / "depth" / "frame_5.png")
    assert main(["info", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("t4d: error:") and "frame_5.png" in err[0]


def test_console_script_no_traceback(tmp_path):
    (tmp_path / "depth").mkdir()
    result = subprocess.run(
        [sys.executable, "-m", "transfer4d.cli", "info", str(tmp_path)], capture_output=True, text=True
    )
    assert result.returncode == 2
    assert "Traceback" not in result.stderr and "no depth frames" in result.stderr


@pytest.mark.parametrize(
    "argv, message",
    [
        (["track", "--sigma", "abc", "somewhere"], "Invalid value for '--sigma': 'abc' is not a number"),
        (["nosuch"], "No such command 'nosuch'"),
        (["track"], "Missing argument 'CAPTURE'"),
        (["synth", "-o", "x", "--noise", "foo"], "Invalid value for '--noise'"),
        (["track", "--no-such-flag", "x"], "No such option '--no-such-flag'"),
    ],
)
def test_click_usage_errors_are_one_line(argv, message, capsys):
    """click's own three-line Usage/Try/Error block becomes the promised one-line error, exit status 2."""
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("t4d: error: ") and message in err, err
    assert "Usage:" not in err and "--help" in err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["track", "x", "--sigma", "inf"], "'--sigma': 'inf' is not a finite number"),
        (["track", "x", "--sigma", "0"], "'--sigma': 0 must be > 0"),
        (["track", "x", "--near", "nan"], "'--near': 'nan' is not a finite number"),
        (["track", "x", "--iterations", "0"], "'--iterations': 0 is not in the range x>=1"),
        (["synth", "-o", "x", "--vertices", "0"], "'--vertices': 0 is not in the range x>=1"),
        (["synth", "-o", "x", "--yaw", "nan"], "'--yaw': 'nan' is not a finite number"),
        (["synth", "-o", "x", "--scale", "-1"], "'--scale': -1 must be > 0"),
        (["skeleton", "x", "--fps", "0"], "'--fps': 0 must be > 0"),
        (["run", "x", "--target", "gt", "-o", "o", "--depth-scale", "inf"], "'--depth-scale': 'inf' is not a finite"),
    ],
)
def test_numbers_out_of_range_are_refused_before_any_work(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("t4d: error: ") and message in err, err
    assert list(tmp_path.iterdir()) == []  # nothing written
