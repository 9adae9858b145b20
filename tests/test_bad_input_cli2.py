"""Bad input of the command line, second catalogue (an audit after issue 14's).

Each case: exit status 2, exactly one line on stderr (``nec <command>: error: ...``), no
traceback and no output file or folder left behind.  Argparse errors (a value checked
at parse time) exit through SystemExit(2); the others return 2 from ``main``.
All cases are seeded and fast (no tracking, no solve, except where named).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from nec_casadi.cli.main import build_parser, main
from nec_casadi.data.datasets import data_dir
from nec_casadi.data.scenes import SceneSpec, simulate

BASE = simulate(SceneSpec(motions="XX-YY", points=20, noise_px=1.0, seed=0)).to_json()
K = "250,250,250,250"


def code_of(argv) -> int:
    try:
        return main([str(a) for a in argv])
    except SystemExit as exc:  # argparse: a value refused at parse time
        return exc.code


def run_bad(argv, capsys, *outputs: Path) -> str:
    """Exit status 2, one line ``nec ...: error: ...`` on stderr, none of ``outputs`` left."""
    code = code_of(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err
    assert len(lines) == 1 and re.match(r"nec( [a-z-]+)?: error: ", lines[0]) and "Traceback" not in err, err
    for out in outputs:
        assert not out.exists(), out
    return lines[0]


@pytest.fixture
def good(tmp_path) -> Path:
    f = tmp_path / "s.json"
    f.write_text(json.dumps(BASE))
    return f


def temple():
    folder = data_dir() / "middlebury_templeRing"
    if not (folder / "templeR_par.txt").is_file():
        pytest.skip(f"shared data not found at {folder} (set NEC_DATA_DIR)")
    return folder


# --- item 1: every --seed is a non-negative integer, checked at parse time ---------------------

@pytest.mark.parametrize("command", [
    ["simulate", "--out", "OUT"],
    ["reproduce", "fig6.2", "--trials", "1", "--no-progress", "--out", "OUT"],
    ["track", "a.png", "b.png", "--K", K, "--out", "OUT"],
    ["run", "a.png", "b.png", "--K", K, "--no-figures", "--out", "OUT"],
    ["demo"],
])
@pytest.mark.parametrize("seed", ["-1", "1.5"])
def test_bad_seed(command, seed, tmp_path, capsys):
    out = tmp_path / "out"
    argv = [out if a == "OUT" else a for a in command]
    line = run_bad([*argv, "--seed", seed], capsys, out)
    assert "--seed" in line
    assert os.listdir(tmp_path) == []  # no empty reproduce folder either


# --- item 2: nec derive checks its output folder before the work -------------------------------

@pytest.mark.parametrize("target", ["/proc/nec-derive", "file/sub", "file"])
def test_derive_out_checked_first(target, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    out = Path(target) if target.startswith("/") else tmp_path / target
    line = run_bad(["derive", "--out", out], capsys)
    assert "--out" in line
    assert sorted(os.listdir(tmp_path)) == ["file"]


def test_derive_write_failure_is_one_error(tmp_path):
    from nec_casadi.derivations.generate import write

    from nec_casadi.errors import InputError

    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="--out"):
        write({"a.md": "x"}, tmp_path / "file" / "sub")


# --- item 3: --colmap is checked with the other outputs, before any work -----------------------

def test_solve_colmap_checked_first(good, tmp_path, capsys):
    out = tmp_path / "ok.json"
    line = run_bad(["solve", good, "--out", out, "--colmap", "/proc/nec/cm"], capsys, out)
    assert "--colmap" in line


def test_run_colmap_checked_first(tmp_path, capsys):
    out = tmp_path / "runok"
    line = run_bad(["run", "a.png", "b.png", "--K", K, "--no-figures", "--out", out,
                    "--colmap", "/proc/nec/cm"], capsys, out)
    assert "--colmap" in line


# --- item 4: an unusable NEC_CACHE_DIR is one error naming it ----------------------------------

def test_cache_dir_a_file_api(tmp_path, monkeypatch):
    from nec_casadi.backends import c_build
    from nec_casadi.errors import SolverError

    (tmp_path / "file").write_text("x")
    for bad in (tmp_path / "file", tmp_path / "file" / "sub"):
        monkeypatch.setenv("NEC_CACHE_DIR", str(bad))
        with pytest.raises(SolverError, match="NEC_CACHE_DIR"):
            c_build.build_library(3)
    assert os.listdir(tmp_path) == ["file"]


def test_cache_dir_a_file_cli(good, tmp_path):
    (tmp_path / "file").write_text("x")
    env = {**os.environ, "NEC_CACHE_DIR": str(tmp_path / "file")}
    r = subprocess.run([sys.executable, "-m", "nec_casadi", "solve", str(good), "--backend", "c"],
                       capture_output=True, text=True, timeout=300, env=env)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(lines) == 1, r.stderr
    assert lines[0].startswith("nec solve: error: ") and "NEC_CACHE_DIR" in lines[0]


# --- item 5: a usage error is one line, --help unchanged ---------------------------------------

@pytest.mark.parametrize("argv", [
    ["solve", "GOOD", "--max-iterations", "1.5"],
    ["reproduce", "fig6.2", "--noise", "-1", "--out", "OUT"],
    ["solve", "GOOD", "--estimator", "nope"],
    ["simulate", "--out", "OUT", "--bogus"],
    ["compare"],
    ["bogus-command"],
])
def test_usage_error_one_line(argv, good, tmp_path, capsys):
    out = tmp_path / "x"
    argv = [good if a == "GOOD" else out if a == "OUT" else a for a in argv]
    line = run_bad(argv, capsys, out)
    command = argv[0] if argv[0] != "bogus-command" else None
    assert line.startswith(f"nec {command}: error: " if command else "nec: error: "), line
    assert "usage" not in line


def test_help_is_unchanged(capsys):
    assert code_of(["solve", "--help"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("usage: nec solve [-h]") and "--max-iterations" in text


# --- item 6: counts have an upper bound, checked at parse time ---------------------------------

@pytest.mark.parametrize("argv", [
    ["reproduce", "fig6.2", "--trials", "100000000", "--no-progress", "--out", "OUT"],
    ["simulate", "--points", "100000000", "--out", "OUT"],
    ["bench", "--quick", "--trials", "1000000000", "--out", "OUT"],
    ["bench", "--quick", "--repeats", "1000000000", "--out", "OUT"],
    ["codegen", "--views", "3", "--sample-points", "1000000000", "--out", "OUT"],
])
def test_count_upper_bound(argv, tmp_path, capsys):
    out = tmp_path / "out"
    line = run_bad([out if a == "OUT" else a for a in argv], capsys, out)
    assert "must be an integer in [1, " in line


def test_count_bound_in_help():
    parser = build_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))  # noqa: SLF001
    assert "100000" in subs.choices["reproduce"].format_help()


# --- item 7: the "images" field of a tracks file ------------------------------------------------

IMAGES_CASES = {
    "too short": ["a.png"],
    "numbers": [1, 2, 3],
    "duplicates": ["a", "a", "a"],
    "an empty name": ["a", "", "c"],
    "not a list": "a,b,c",
}


@pytest.mark.parametrize("name", list(IMAGES_CASES))
def test_bad_images_field(name, tmp_path, capsys):
    f = tmp_path / "b.json"
    f.write_text(json.dumps({**BASE, "images": IMAGES_CASES[name]}))
    out, cm = tmp_path / "r.json", tmp_path / "cm"
    line = run_bad(["solve", f, "--out", out, "--colmap", cm], capsys, out, cm)
    assert "'images'" in line


def test_images_field_api():
    from nec_casadi.data.tracks import tracks_from_json
    from nec_casadi.errors import InputError

    with pytest.raises(InputError, match="'images'"):
        tracks_from_json({**BASE, "images": ["a", "a", "a"]})
    assert tracks_from_json({**BASE, "images": ["a", "b", "c"]}).m == 3


# --- item 8: nec track: images, --keep and --threshold --------------------------------------------

@pytest.mark.parametrize("threshold", ["2", "0", "-0.5", "nan"])
def test_track_threshold_range(threshold, tmp_path, capsys):
    out = tmp_path / "t.json"
    line = run_bad(["track", "a.png", "b.png", "--K", K, "--threshold", threshold, "--out", out], capsys, out)
    assert "--threshold" in line


def test_track_one_image_and_keep(tmp_path, capsys):
    d = temple()
    out = tmp_path / "t.json"
    truth = d / "templeR_par.txt"
    line = run_bad(["track", d / "templeR0001.png", "--truth", truth, "--out", out], capsys, out)
    assert "at least 2 images" in line
    two = [d / "templeR0001.png", d / "templeR0002.png"]
    for keep in ("0,5", "1,0", "0", "0,0"):
        line = run_bad(["track", *two, "--truth", truth, "--keep", keep, "--out", out], capsys, out)
        assert "--keep" in line


# --- item 9: each option states its default once -------------------------------------------------

def _helps():
    parser = build_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))  # noqa: SLF001
    for name, sub in subs.choices.items():
        for action in sub._actions:  # noqa: SLF001
            fmt = sub.formatter_class(prog=sub.prog)
            fmt.add_argument(action)
            yield name, action, " ".join(fmt.format_help().split())


def test_each_default_stated_once():
    seen = {}
    for name, action, text in _helps():
        assert len(re.findall(r"\bdefault\b", text)) <= 1, f"nec {name}: {text}"
        seen[(name, action.dest)] = text
    assert "(default: all 1)" in seen[("simulate", "scales")]
    assert "(default: 1,2)" in seen[("demo", "scales")]
    assert "default: trivial" in seen[("run", "loss")]
    assert "(default: corrected)" in seen[("run", "estimator")]


# --- item 10: nec solve labels the objective by the estimator ----------------------------------

def test_solve_objective_label(good, capsys):
    assert main(["solve", str(good)]) == 0
    text = capsys.readouterr().out
    assert "objective   (corrected, 4 x (4.3)) = " in text and "F_n =" not in text
    assert main(["solve", str(good), "--estimator", "fn"]) == 0
    assert "objective   F_n (4.18) = " in capsys.readouterr().out
