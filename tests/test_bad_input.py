"""The bad-input catalogue of issue 14: one line on stderr, exit 2, no traceback, no output file.

Every case is seeded and runs in-process through ``nec_casadi.cli.main.main(argv)``; a
few subprocess cases check the traceback / exit-code path and Ctrl-C (exit 130, no
partial file).  Set-up as in the issue: ``nec simulate --motions XX-YY --points 20
--noise-px 1 --seed 0``, then the JSON edited.
"""

from __future__ import annotations

import copy
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from nec_casadi.cli.main import main
from nec_casadi.data.datasets import data_dir
from nec_casadi.data.scenes import SceneSpec, simulate

BASE = simulate(SceneSpec(motions="XX-YY", points=20, noise_px=1.0, seed=0)).to_json()


def edited(fn) -> dict:
    obj = copy.deepcopy(BASE)
    fn(obj)
    return obj


def write(path: Path, obj) -> Path:
    path.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return path


def run_bad(argv, capsys, out: Path | None = None):
    """main(argv) must return 2 with one line on stderr and leave no output (nor temporary) file."""
    folder = out.parent if out is not None else None
    before = set(os.listdir(folder)) if folder is not None and folder.is_dir() else None
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err
    assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in err, err
    if out is not None:
        assert not out.exists()
        if before is not None:
            assert set(os.listdir(folder)) == before  # no .tmp left behind
    return lines[0]


def _identical(o):
    o["tracks"] = [copy.deepcopy(o["tracks"][0]) for _ in range(20)]


def _set(path, value):
    def fn(o):
        node = o
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
    return fn


def _scale_coordinates(factor):
    def fn(o):
        o["tracks"] = [[[factor * c for c in p] for p in tr] for tr in o["tracks"]]
    return fn


def _K(fn_K):
    def fn(o):
        o["K"] = [fn_K(copy.deepcopy(o["K"][0])) for _ in o["K"]]
    return fn


TRACKS_CASES = {
    "K with focal lengths 1e300 (was a hang)": _K(lambda K: [[1e300, 0, 250], [0, 1e300, 250], [0, 0, 1]]),
    "20 copies of one track": _identical,
    "one coordinate 1e308": _set(["tracks", 3, 1, 0], 1e308),
    "coordinates x 1e12": _scale_coordinates(1e12),
    "number as a string": _set(["tracks", 2, 0, 0], "206.1"),
    "boolean coordinate": _set(["tracks", 2, 0, 1], True),
    "negative focal length": _K(lambda K: [[-250, 0, 250], [0, 250, 250], [0, 0, 1]]),
    "K last row not [0, 0, 1]": _K(lambda K: [[250, 0, 250], [0, 250, 250], [0, 0, 2]]),
    "K not upper triangular": _K(lambda K: [[250, 0, 250], [3, 250, 250], [0, 0, 1]]),
    "K singular": _K(lambda K: [[250, 0, 250], [0, 0, 250], [0, 0, 1]]),
    "K with a string": _K(lambda K: [[250, 0, "250"], [0, 250, 250], [0, 0, 1]]),
    "K of wrong shape": _set(["K"], [[250, 0], [0, 250]]),
    "K per view, one missing": lambda o: o.__setitem__("K", o["K"][:2]),
    "truth rotation not a rotation": _set(["truth", "rotations", 0], [[2, 0, 0], [0, 1, 0], [0, 0, 1]]),
    "truth rotation a reflection": _set(["truth", "rotations", 0], [[-1, 0, 0], [0, 1, 0], [0, 0, 1]]),
    "truth translation a string": _set(["truth", "translations", 0, 1], "x"),
    "truth with one motion too few": lambda o: o["truth"].update(
        rotations=o["truth"]["rotations"][:1], translations=o["truth"]["translations"][:1]),
    "truth without translations": lambda o: o["truth"].pop("translations"),
    "half-null point": _set(["tracks", 4, 1], [1.0, None]),
    "point with three coordinates": _set(["tracks", 4, 1], [1.0, 2.0, 3.0]),
    "point as a number": _set(["tracks", 4, 1], 7),
    "tracks of unequal length": lambda o: o["tracks"][5].pop(),
    "one view": lambda o: o.__setitem__("tracks", [[tr[0]] for tr in o["tracks"]]),
    "empty tracks": _set(["tracks"], []),
    "tracks not a list": _set(["tracks"], {"a": 1}),
    "only 5 tracks": lambda o: o.__setitem__("tracks", o["tracks"][:5]),
    "huge integer": _set(["tracks", 0, 0, 0], 10**400),
    "no track in every view": lambda o: [tr.__setitem__(k % 3, None) for k, tr in enumerate(o["tracks"])],
}


@pytest.mark.parametrize("name", list(TRACKS_CASES))
def test_bad_tracks_solve(name, tmp_path, capsys):
    f = write(tmp_path / "b.json", edited(TRACKS_CASES[name]))
    out = tmp_path / "r.json"
    run_bad(["solve", f, "--out", out], capsys, out)


@pytest.mark.parametrize("name", ["K with focal lengths 1e300 (was a hang)", "20 copies of one track",
                                  "one coordinate 1e308"])
def test_bad_tracks_c_backend(name, tmp_path, capsys):
    f = write(tmp_path / "b.json", edited(TRACKS_CASES[name]))
    run_bad(["solve", f, "--backend", "c"], capsys)


@pytest.mark.parametrize("name", ["20 copies of one track", "boolean coordinate"])
def test_bad_tracks_compare(name, tmp_path, capsys):
    f = write(tmp_path / "b.json", edited(TRACKS_CASES[name]))
    out = tmp_path / "c.json"
    run_bad(["compare", f, "--out", out], capsys, out)


TEXT_CASES = {
    "malformed JSON": '{"tracks": [',
    "NaN literal": json.dumps(BASE).replace("206.14624170214893", "NaN", 1),
    "Infinity literal": json.dumps(BASE).replace("206.14624170214893", "-Infinity", 1),
    "nested 100,000 deep": "[" * 100_000 + "]" * 100_000,
    "nested deep inside tracks": '{"tracks": ' + "[" * 50_000 + "]" * 50_000 + "}",
    "top-level list": "[1, 2]",
    "empty file": "",
}


@pytest.mark.parametrize("name", list(TEXT_CASES))
def test_bad_json_text(name, tmp_path, capsys):
    f = write(tmp_path / "b.json", TEXT_CASES[name])
    run_bad(["solve", f], capsys)


def test_not_utf8_and_folder_and_missing(tmp_path, capsys):
    f = tmp_path / "b.json"
    f.write_bytes(b"\xff\xfe\x00garbage")
    run_bad(["solve", f], capsys)
    run_bad(["solve", tmp_path], capsys)
    run_bad(["solve", tmp_path / "missing.json"], capsys)


@pytest.fixture
def good(tmp_path) -> Path:
    return write(tmp_path / "b.json", BASE)


@pytest.mark.parametrize("argv", [
    ["--loss", "huber", "--loss-scale", "-1"],
    ["--loss", "huber", "--loss-scale", "nan"],
    ["--loss", "cauchy", "--loss-scale", "inf"],
    ["--max-iterations", "0"],
    ["--grammian-threshold", "2"],
    ["--grammian-threshold", "nan"],
])
def test_bad_solve_options(argv, good, tmp_path, capsys):
    out = tmp_path / "r.json"
    run_bad(["solve", good, "--out", out, *argv], capsys, out)


def _init_file(tmp_path, R):
    obj = {"rotations": [R, np.eye(3).tolist()], "translations": [[1, 0, 0], [0, 1, 0]]}
    return write(tmp_path / "init.json", obj)


@pytest.mark.parametrize("R", [np.diag([2.0, 1, 1]).tolist(), np.diag([-1.0, 1, 1]).tolist(),
                               [[1, 0, 0], [0, 1, 0], [0, 0, "1"]]])
def test_bad_init(R, good, tmp_path, capsys):
    run_bad(["solve", good, "--init", _init_file(tmp_path, R)], capsys)


def test_c_backend_one_point_is_not_converged(tmp_path, capsys):
    o = edited(lambda o: o.__setitem__("tracks", o["tracks"][:1]))
    f = write(tmp_path / "one.json", o)
    init = write(tmp_path / "init.json", BASE["truth"])
    run_bad(["solve", f, "--backend", "c", "--init", init], capsys)


@pytest.mark.parametrize("target", ["nodir/r.json", "file/r.json", "/proc/x.json", "folder"])
def test_solve_out_checked_before_the_work(target, good, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    (tmp_path / "folder").mkdir()
    out = Path(target) if target.startswith("/") else tmp_path / target
    run_bad(["solve", good, "--out", out], capsys)
    assert not out.is_file()


@pytest.mark.parametrize("argv", [
    ["simulate", "--noise-px", "nan"],
    ["simulate", "--noise-px", "-1"],
    ["simulate", "--tr-ratio", "inf"],
    ["simulate", "--points", "0"],
    ["simulate", "--scales", "1,-2"],
    ["simulate", "--motions", "QQ-YY"],
    ["simulate", "--rotation-deg", "nan"],
])
def test_bad_simulate(argv, tmp_path, capsys):
    out = tmp_path / "s.json"
    run_bad([*argv, "--out", out], capsys, out)


@pytest.mark.parametrize("command", [
    ["simulate"], ["track", "a.png", "b.png", "--K", "250,250,250,250"], ["calibrate", "a.png"],
    ["compare", "GOOD"], ["solve", "GOOD"]])
@pytest.mark.parametrize("target", ["file/x.json", "nodir/x.json", "/proc/x"])
def test_output_file_blocked(command, target, good, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    out = Path(target) if target.startswith("/") else tmp_path / target
    argv = [good if a == "GOOD" else a for a in command]
    run_bad([*argv, "--out", out], capsys)


@pytest.mark.parametrize("target", ["file/sub", "/proc/x", "file"])
def test_output_folder_blocked(target, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    out = Path(target) if target.startswith("/") else tmp_path / target
    run_bad(["run", "a.png", "b.png", "--K", "250,250,250,250", "--out", out, "--no-figures"], capsys)
    run_bad(["codegen", "--views", "3", "--out", out], capsys)
    run_bad(["reproduce", "fig6.2", "--trials", "1", "--out", out, "--no-progress"], capsys)


def test_reproduce_png_blocked_leaves_nothing(tmp_path, capsys):
    out = tmp_path / "rep"
    (out / "fig6_2.png").mkdir(parents=True)
    run_bad(["reproduce", "fig6.2", "--trials", "1", "--noise", "1", "--out", out, "--no-progress",
             "--no-constrained"], capsys)
    assert sorted(os.listdir(out)) == ["fig6_2.png"]


def _strict(text: str):
    def no_constant(name):
        raise AssertionError(f"non-standard JSON constant {name}")
    return json.loads(text, parse_constant=no_constant)


def test_pure_rotation_is_degenerate_and_json_is_standard(tmp_path, capsys):
    """--tr-ratio 0 with 1 px noise: a note and no NaN literal; the same null in solve and compare."""
    f = tmp_path / "rot.json"
    simulate(SceneSpec(motions="XX-YY", points=20, noise_px=1.0, tr_ratio=0.0, seed=0)).save(f)
    assert main(["solve", str(f), "--json"]) == 0
    out = _strict(capsys.readouterr().out)
    assert out["status"] == "converged_degenerate" and out["degenerate"]
    assert any("not observable at this noise" in n for n in out["notes"])
    assert out["errors"]["translation_deg"] == [None, None]
    assert main(["compare", str(f), "--json", "--methods", "normalized"]) == 0
    cmp = _strict(capsys.readouterr().out)
    assert cmp["methods"]["normalized"]["errors"]["translation_deg"] == [None, None]


def test_tiny_baseline_gets_a_note(tmp_path, capsys):
    f = tmp_path / "tiny.json"
    simulate(SceneSpec(motions="XX-YY", points=20, noise_px=1.0, tr_ratio=1e-6, seed=0)).save(f)
    assert main(["solve", str(f), "--json"]) == 0
    out = _strict(capsys.readouterr().out)
    assert out["status"] == "converged_degenerate"
    assert any("not observable at this noise" in n for n in out["notes"])


def test_wrong_minimum_gets_a_note(tmp_path, capsys):
    """Issue 14's example: m = 4, 3 px, n = 20, seed 162 converges to a local minimum."""
    f = tmp_path / "w.json"
    simulate(SceneSpec(motions="XX-YY-XY", points=20, noise_px=3.0, seed=162)).save(f)
    assert main(["solve", str(f), "--json"]) == 0
    out = _strict(capsys.readouterr().out)
    assert any(n.startswith("suspect minimum") for n in out["notes"])


def test_calibrate_one_image_three_times(tmp_path, capsys):
    img = data_dir() / "opencv_chessboard_9x6" / "left01.jpg"
    if not img.is_file():
        pytest.skip(f"shared data not found at {img.parent} (set NEC_DATA_DIR)")
    out = tmp_path / "cal.json"
    line = run_bad(["calibrate", img, img, img, "--out", out], capsys, out)
    assert "distinct board view" in line


def _board(shift, square=30, cols=10, rows=7):
    img = np.full((480, 640), 255, np.uint8)
    x0, y0 = 100 + shift[0], 80 + shift[1]
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                img[y0 + r * square: y0 + (r + 1) * square, x0 + c * square: x0 + (c + 1) * square] = 0
    return img


def test_calibrate_parallel_boards(tmp_path, capsys):
    """Three fronto-parallel, shifted boards (parallel planes) do not constrain K (Zhang)."""
    cv2 = pytest.importorskip("cv2")
    paths = []
    for k, shift in enumerate([(0, 0), (7, 3), (15, 9)]):
        paths.append(tmp_path / f"b{k}.png")
        cv2.imwrite(str(paths[-1]), _board(shift))
    out = tmp_path / "cal.json"
    line = run_bad(["calibrate", *paths, "--out", out], capsys, out)
    assert "constrain" in line


# --- subprocess cases: the real exit code and stderr of the installed command ------------------

def nec(*args, **kw):
    return subprocess.run([sys.executable, "-m", "nec_casadi", *map(str, args)], capture_output=True,
                          text=True, timeout=120, **kw)


@pytest.mark.parametrize("name", ["K with focal lengths 1e300 (was a hang)", "20 copies of one track"])
def test_subprocess_one_line_exit_2(name, tmp_path):
    f = write(tmp_path / "b.json", edited(TRACKS_CASES[name]))
    r = nec("solve", f, "--out", tmp_path / "r.json")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r.json").exists()


def test_subprocess_deep_nesting(tmp_path):
    f = write(tmp_path / "deep.json", TEXT_CASES["nested 100,000 deep"])
    r = nec("solve", f)
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_ctrl_c_exits_130_without_partial_file(tmp_path):
    """SIGINT during a long command: exit 130, one line, no output and no temporary file."""
    out = tmp_path / "big.json"
    proc = subprocess.Popen([sys.executable, "-m", "nec_casadi", "simulate", "--points", "400000",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)  # past the imports, inside the simulation or the JSON writing
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    if proc.returncode == 0:
        pytest.skip("the command finished before SIGINT arrived (machine too fast)")
    assert proc.returncode == 130, err
    assert err.strip().splitlines() in (["nec simulate: interrupted"], ["nec: interrupted"]), err
    assert os.listdir(tmp_path) == []


# --- the API: the same checks raise InputError (or a subclass) ---------------------------------

def test_tracks_constructor_accepts_one_K_and_validates():
    from nec_casadi.data.tracks import Tracks
    from nec_casadi.errors import CalibrationError, InputError

    t = simulate(SceneSpec(motions="XX-YY", points=12, noise_px=1.0, seed=4))
    one = Tracks(t.points, t.K[0])
    assert one.K.shape == (3, 3, 3) and np.array_equal(one.K, t.K)
    assert np.array_equal(one.calibrated(), t.calibrated())
    bad_K = t.K[0].copy()
    bad_K[0, 0] = -bad_K[0, 0]
    with pytest.raises(CalibrationError, match="positive focal"):
        Tracks(t.points, bad_K)
    pts = t.points.copy()
    pts[0, 0, 0] = np.inf
    with pytest.raises(InputError, match="track 0 view 0"):
        Tracks(pts, t.K)
    with pytest.raises(InputError, match="shape"):
        Tracks(t.points[:, :, :1])
    with pytest.raises(InputError, match="dtype"):
        Tracks(t.points.astype(str))
    with pytest.raises(InputError, match="ragged"):
        Tracks([[[1.0], [1.0, 2.0]]])
    with pytest.raises(CalibrationError, match="last row"):
        Tracks(t.points, 2.0 * t.K[0])


def test_user_rotation_checked_in_the_api():
    from nec_casadi.data.motion import Motion
    from nec_casadi.errors import InputError

    with pytest.raises(InputError, match="not a rotation"):
        Motion.from_json({"rotations": [np.diag([2.0, 1, 1]).tolist()], "translations": [[1, 0, 0]]})
    with pytest.raises(InputError, match="determinant"):
        Motion.from_json({"rotations": [np.diag([-1.0, 1, 1]).tolist()], "translations": [[1, 0, 0]]})


def test_eight_point_refuses_identical_tracks():
    from nec_casadi.errors import DegenerateGeometryError
    from nec_casadi.solvers.initialization import linear_initialization

    t = simulate(SceneSpec(motions="XX-YY", points=12, noise_px=1.0, seed=5))
    x = t.calibrated()
    x[6:] = x[0]  # 6 distinct tracks of 12: rank below 8
    with pytest.raises(DegenerateGeometryError, match="6 distinct tracks of 12"):
        linear_initialization(x)
