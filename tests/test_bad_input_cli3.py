"""Bad input, third catalogue: the findings of the seventeenth session's fuzzing pass.

Each command-line case: exit status 2, exactly one line ``nec <command>: error: ...`` on stderr, no
traceback and no output left (``test_bad_input_cli2.run_bad``).  The API cases raise an InputError
naming the argument.  All seeded and fast (no tracking, no solve).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from nec_casadi.data.datasets import data_dir
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import load_tracks, read_text_file
from nec_casadi.errors import InputError
from nec_casadi.images.calibration import load_calibration
from nec_casadi.solvers.estimate import estimate_motion
from tests.test_bad_input_cli2 import code_of, run_bad

BASE = simulate(SceneSpec(motions="XX-YY", points=20, noise_px=1.0, seed=0)).to_json()


@pytest.fixture
def good(tmp_path) -> Path:
    f = tmp_path / "s.json"
    f.write_text(json.dumps(BASE))
    return f


def test_out_ending_in_a_slash_is_refused(good, tmp_path, capsys):
    """Path("new/") drops the slash: the result was written as the file "new"."""
    line = run_bad(["solve", good, "--out", f"{tmp_path / 'new'}/"], capsys, tmp_path / "new")
    assert "ends in a slash" in line
    line = run_bad(["simulate", "--out", f"{tmp_path / 'sim'}/"], capsys, tmp_path / "sim")
    assert "names a folder" in line


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero on this system")
def test_a_device_as_input_is_refused_not_read_forever(capsys):
    line = run_bad(["solve", "/dev/zero"], capsys)
    assert "/dev/zero: a device, not a file" in line
    with pytest.raises(InputError, match="a device"):
        load_calibration("/dev/zero")


def test_a_pipe_is_still_read(tmp_path):
    """Only devices are refused: a FIFO (the shell's <(...)) ends, and is read."""
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this system")
    fifo = tmp_path / "p"
    os.mkfifo(fifo)
    writer = subprocess.Popen([sys.executable, "-c", f"open({str(fifo)!r}, 'w').write('{{\"a\": 1}}')"])
    try:
        assert read_text_file(fifo) == '{"a": 1}'
    finally:
        writer.wait(timeout=30)


def test_text_files_keep_universal_newlines(tmp_path):
    f = tmp_path / "t.json"
    f.write_bytes(b'{"a":\r\n 1}\r')
    assert read_text_file(f) == '{"a":\n 1}\n'


@pytest.mark.parametrize("arg", [5, None, b"tracks.json", 1.5])
def test_load_tracks_of_a_non_path(arg):
    with pytest.raises(InputError, match="the tracks file must be a str or a path"):
        load_tracks(arg)


def test_simulate_negative_zero_noise(tmp_path, capsys):
    """numpy refuses the scale -0.0 (a ValueError traceback); -0 is 0."""
    out = tmp_path / "z.json"
    assert code_of(["simulate", "--noise-px=-0", "--out", out]) == 0
    assert "0.0 px" in capsys.readouterr().out
    zero = simulate(SceneSpec(noise_px=-0.0))
    assert zero.points.tolist() == simulate(SceneSpec(noise_px=0.0)).points.tolist()


def test_simulate_api_needs_a_scene_spec():
    with pytest.raises(InputError, match="SceneSpec"):
        simulate("XX-YY")


@pytest.mark.parametrize("argv, words", [
    (["--board", "2x2"], "at least 3x3"),  # OpenCV: "should have bigger than 2" (a cv2.error traceback)
    (["--square", "1e-300"], "--square must be a size in"),  # float32 zeros: an OpenCV assertion
    (["--square", "nan"], "--square must be a size in"),
])
def test_calibrate_board_and_square(argv, words, tmp_path, capsys):
    board = data_dir() / "opencv_chessboard_9x6"
    images = sorted(board.glob("left0*.jpg"))[:3] if board.is_dir() else []
    if len(images) < 3:  # the checks come before any image is read: other files do as well
        images = [tmp_path / f"i{k}.jpg" for k in range(3)]
        for f in images:
            f.write_bytes(b"not an image")
    out = tmp_path / "c.json"
    assert words in run_bad(["calibrate", *images, *argv, "--out", out], capsys, out)


def test_a_truncated_image_gives_one_line(tmp_path, capsys):
    """OpenCV's imread printed its own "[ERROR:0@...] global loadsave.cpp" lines beside ours."""
    house = data_dir() / "vgg_model_house"
    frames = sorted(house.rglob("*.pgm"))[:2] if house.is_dir() else []
    if len(frames) < 2:
        pytest.skip(f"the VGG house frames are not in {house}")
    a = tmp_path / "a.pgm"
    shutil.copy(frames[0], a)
    cut = tmp_path / "cut.pgm"
    cut.write_bytes(frames[1].read_bytes()[:2000])
    out = tmp_path / "t.json"
    line = run_bad(["track", a, cut, "--K", "670,670,384,288", "--out", out], capsys, out)
    assert "cannot read image" in line


@pytest.mark.parametrize("k", ["nan", "-1", "0", "0.3"])
def test_harris_k_range(k, tmp_path, capsys):
    out = tmp_path / "t.json"
    line = run_bad(["track", "a.pgm", "b.pgm", "--harris-k", k, "--K", "1,1,0,0", "--out", out], capsys, out)
    assert "--harris-k" in line and "(0, 0.25]" in line


@pytest.mark.parametrize("n", ["0", "1000001", "2147483648"])
def test_solve_max_iterations_range(n, good, tmp_path, capsys):
    """Checked at parse time, before the tracks are read (the C backend takes a C int)."""
    out = tmp_path / "e.json"
    line = run_bad(["solve", good, "--max-iterations", n, "--out", out], capsys, out)
    assert "--max-iterations" in line


def test_reproduce_noise_list_with_an_empty_item(capsys):
    assert "bad noise list" in run_bad(["reproduce", "fig6.2", "--noise", "1,,2"], capsys)


def test_no_command_prints_usage_on_stderr(capsys):
    assert code_of([]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "usage: nec" in captured.err


@pytest.mark.parametrize("name", ["reduce", "robust"])
def test_estimate_flags_are_booleans(name):
    tracks = simulate(SceneSpec(points=20, seed=1))
    with pytest.raises(InputError, match=f"{name} must be True or False"):
        estimate_motion(tracks, **{name: "no"})


def test_two_copies_of_one_image_show_no_translation(tmp_path, capsys):
    """The LMedS stage's 8-point refused them as "rank below 8"; a rotation explains them exactly."""
    house = data_dir() / "vgg_model_house"
    frames = sorted(house.rglob("*.pgm"))[:1] if house.is_dir() else []
    if not frames:
        pytest.skip(f"the VGG house frames are not in {house}")
    a, b = tmp_path / "a.pgm", tmp_path / "b.pgm"
    shutil.copy(frames[0], a)
    shutil.copy(frames[0], b)
    out = tmp_path / "t.json"
    line = run_bad(["track", a, b, "--K", "670,670,384,288", "--out", out], capsys, out)
    assert "no translation between a.pgm and b.pgm" in line and "the same image twice" in line
