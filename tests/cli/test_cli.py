"""The CLI contract: JSON output, and bad input -> one line on stderr, exit 2, no traceback."""

import json
import subprocess
import sys

import numpy as np
import pytest

from nec_casadi.data.tracks import Tracks, tracks_from_json
from nec_casadi.errors import CalibrationError, DegenerateGeometryError, InputError
from nec_casadi.solvers.estimate import estimate_motion
from tests.conftest import scene


def nec(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "nec_casadi", *args], capture_output=True, text=True, cwd=cwd)


def test_simulate_then_solve_json(tmp_path):
    f = tmp_path / "s.json"
    r = nec("simulate", "--motions", "XX-YY", "--points", "20", "--noise-px", "1", "--tr-ratio", "1",
            "--scales", "1,2", "--seed", "0", "--out", str(f))
    assert r.returncode == 0, r.stderr
    r = nec("solve", str(f), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for key in ("rotations", "translations", "objective", "iterations", "status", "converged",
                "gradient_norm", "hessian_eigenvalues", "errors"):
        assert key in out
    assert np.isclose(np.linalg.norm(out["translations"]), 1.0)
    assert len(out["errors"]["rotation_deg"]) == 2 and len(out["errors"]["scale_error"]) == 1
    assert out["converged"] and max(out["errors"]["rotation_deg"]) < 3.0


def test_demo_runs():
    r = nec("demo")
    assert r.returncode == 0, r.stderr
    assert "8-point" in r.stdout and "normalized" in r.stdout and "corrected" in r.stdout


def _good(n=12, m=3):
    tr = scene("XX-YY" if m == 3 else "XY", points=n, noise=1.0, seed=1)
    return tr.to_json()


def _bad_cases():
    good = _good()
    cases = {"malformed JSON": "{\"tracks\": [", "not an object": "[1, 2]"}
    o = json.loads(json.dumps(good))
    o["tracks"][3][1] = [float("nan"), 2.0]
    cases["NaN coordinate"] = json.dumps(o)
    o = json.loads(json.dumps(good))
    o["tracks"] = [[p[0]] for p in o["tracks"]]
    cases["fewer than 2 views"] = json.dumps(o)
    o = json.loads(json.dumps(good))
    o["tracks"][5] = o["tracks"][5][:2]
    cases["unequal length"] = json.dumps(o)
    o = json.loads(json.dumps(good))
    o["tracks"] = o["tracks"][:5]
    cases["too few tracks"] = json.dumps(o)
    o = json.loads(json.dumps(good))
    o["K"] = [[1, 2, 3], [2, 4, 6], [0, 0, 1]]
    cases["singular K"] = json.dumps(o)
    o = json.loads(json.dumps(good))
    o["K"] = [[250, 0, 250], [0, 250, 250], [0, 0, 1]]
    o["tracks"] = [[t[0], t[0], t[0]] for t in o["tracks"]]  # zero baseline (and zero rotation)
    cases["pure rotation"] = json.dumps(o)
    return cases


@pytest.mark.parametrize("name", list(_bad_cases()))
def test_bad_input_one_line_exit_2(tmp_path, name):
    f = tmp_path / "bad.json"
    f.write_text(_bad_cases()[name])
    out = tmp_path / "out.json"
    r = nec("solve", str(f), "--json", "--out", str(out))
    assert r.returncode == 2, (name, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert r.stdout == ""
    assert not out.exists()


def test_unreadable_file_exit_2(tmp_path):
    r = nec("solve", str(tmp_path / "missing.json"))
    assert r.returncode == 2 and "cannot read" in r.stderr and "Traceback" not in r.stderr


def test_api_raises_specific_exceptions():
    good = _good()
    o = json.loads(json.dumps(good))
    o["K"] = [[1, 2, 3], [2, 4, 6], [0, 0, 1]]
    with pytest.raises(CalibrationError):
        tracks_from_json(o)
    o = json.loads(json.dumps(good))
    o["tracks"][0] = o["tracks"][0][:2]
    with pytest.raises(InputError):
        tracks_from_json(o)
    tr = scene("XY", points=12, noise=0.0, seed=2)
    # pure rotation: the second view is the first rotated, no translation
    from nec_casadi.geometry import so3_exp

    R = so3_exp(np.array([0.0, 0.3, 0.1]))
    x = tr.calibrated()[:, 0]
    y = x @ R.T
    uv2 = 250 * y[:, :2] / y[:, 2:3] + 250
    pts = np.stack([tr.points[:, 0], uv2], axis=1)
    with pytest.raises(DegenerateGeometryError):
        estimate_motion(Tracks(pts, tr.K))


def test_solve_dispatches_missing_observations(tmp_path):
    tr = scene("XX-YY-XY", points=40, noise=0.5, seed=8)
    obj = tr.to_json()
    for i in range(0, 40, 5):
        obj["tracks"][i][3] = None  # unseen in the last view
    obj["tracks"][1][0] = None
    f = tmp_path / "partial.json"
    f.write_text(json.dumps(obj))
    r = nec("solve", str(f), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["converged"] and max(out["errors"]["rotation_deg"]) < 1.0
    assert any("missing observations" in n for n in out["notes"])
