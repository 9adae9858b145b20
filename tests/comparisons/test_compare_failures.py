"""``nec compare`` on the fuzzing pass's inputs: out-of-range Ipopt options, a degenerate start, a
failed method, and a track seen in one view (bundle.triangulate).

Scene: ``nec simulate --motions XX-YY --points 20 --noise-px 1 --seed 1`` (the fuzzing pass's
ok2.json).  References: paper eq. 4.3-4.4, 4.18, Comment 1.
"""

from __future__ import annotations

import json
import warnings

import casadi as ca
import numpy as np
import pytest

from nec_casadi.cli.main import main
from nec_casadi.comparisons.bundle import solve_bundle, triangulate
from nec_casadi.comparisons.compare import compare_methods
from nec_casadi.comparisons.constrained import MAX_ITER, IpoptOptions, measurements, run_ipopt
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks
from nec_casadi.errors import InputError
from tests.conftest import scene

# the fuzzing pass's valid but degenerate start: equal rotations and parallel translations
IDENTITY_START = {"rotations": [np.eye(3).tolist()] * 2, "translations": [[1.0, 0.0, 0.0]] * 2}


def _scene_file(tmp_path, tracks=None):
    path = tmp_path / "s.json"
    path.write_text(json.dumps((tracks or scene("XX-YY", points=20, noise=1.0, seed=1)).to_json()))
    return path


def _code(argv) -> int:
    """main's status; a value refused at parse time exits through SystemExit(2) (argparse)."""
    try:
        return main([str(a) for a in argv])
    except SystemExit as exc:
        return int(exc.code)


def _strict_json(text: str) -> dict:
    def no_constant(c):
        raise AssertionError(f"non-strict JSON constant {c}")

    return json.loads(text, parse_constant=no_constant)


@pytest.mark.parametrize("value", ["2147483648", "1000001", "-2147483649"])
def test_ipopt_max_iter_out_of_range_is_one_line_exit_2(tmp_path, capsys, value):
    code = _code(["compare", _scene_file(tmp_path), f"--ipopt-max-iter={value}", "--json"])
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert code == 2 and cap.out == ""
    assert len(lines) == 1 and "--ipopt-max-iter" in lines[0] and "Traceback" not in cap.err, cap.err
    if value != "-2147483649":  # below 1: the command's own "at least 1"
        assert f"[1, {MAX_ITER}]" in lines[0]


@pytest.mark.parametrize("kw", [{"max_iter": 2**31}, {"max_iter": -1}, {"max_iter": 1.5}, {"max_iter": True},
                                {"tol": 0.0}, {"tol": float("nan")}, {"acceptable_tol": -1.0},
                                {"linear_solver": "nope"}])
def test_ipopt_options_out_of_range_raise_input_error(kw):
    name = next(iter(kw))
    with pytest.raises(InputError, match=f"IpoptOptions.{name}"):
        IpoptOptions(**kw)


def test_nothing_ipopt_prints_reaches_stdout_or_stderr(capfd):
    """Ipopt answers an invalid option by printing its documentation, whatever print_level says;
    run_ipopt keeps it out of both streams and reports its first line."""
    x = ca.SX.sym("x")
    bad = IpoptOptions()
    object.__setattr__(bad, "max_iter", 2**31)  # past the validation: what Ipopt itself does with it
    run = run_ipopt("invalid_option", {"x": x, "f": x**2, "g": x}, np.array([1.0]), 1, bad)
    cap = capfd.readouterr()
    assert cap.out == "" and cap.err == ""
    assert not run.converged and "not a valid setting for Option: max_iter" in run.message


def test_non_finite_start_is_reported_without_calling_ipopt(capfd):
    x = ca.SX.sym("x")
    run = run_ipopt("sqrt", {"x": x, "f": ca.sqrt(x), "g": x}, np.array([-1.0]), 1, IpoptOptions())
    cap = capfd.readouterr()
    assert cap.out == "" and cap.err == ""  # no CasADi "NaN detected" warning
    assert run.status == "non_finite_start" and not run.converged and run.iterations == 0
    assert run.message == "the objective is not finite at the start"


def test_degenerate_start_normalized_ipopt_follows_the_newton_masks(tmp_path, capfd):
    """At I, I, [1,0,0], [1,0,0] every point's Grammian with the final masks is singular (F_n 0/0):
    normalized Ipopt starts on the masks selected at the start, as the Newton solve, and reaches its
    minimum; no CasADi warning, and the JSON parses."""
    init = tmp_path / "init.json"
    init.write_text(json.dumps(IDENTITY_START))
    assert main(["compare", str(_scene_file(tmp_path)), "--init", str(init), "--json"]) == 0
    cap = capfd.readouterr()
    assert cap.err == ""
    out = _strict_json(cap.out)
    ni, nw = out["methods"]["normalized_ipopt"], out["methods"]["normalized"]
    assert ni["converged"] and ni["status"] == "Solve_Succeeded" and ni["stages"] == 2
    assert ni["objective"] == pytest.approx(nw["objective"], rel=1e-8)
    assert out["status"] == "ok"
    assert not any("different minima" in n for n in out["notes"])


@pytest.fixture(scope="module")
def one_iteration():
    return compare_methods(scene("XX-YY", points=20, noise=1.0, seed=1), options=IpoptOptions(max_iter=1))


def test_unconverged_methods_are_reported_not_compared(one_iteration):
    """An iteration cap: the last iterate, its objective and errors are kept (an estimate, not converged),
    but no comparison uses it."""
    c = one_iteration
    capped = ("normalized_ipopt", "constrained", "bundle")
    for name in capped:
        r = c.methods[name]
        assert not r.converged and r.status == "Maximum_Iterations_Exceeded"
        assert np.isfinite(r.objective) and np.isfinite(r.reprojection_rms_px) and r.errors is not None
        assert any(n.startswith(f"{name} did not converge (Maximum_Iterations_Exceeded)") for n in c.notes), c.notes
    for a in c.agreement:
        assert not set(a["methods"]) & set(capped), a["methods"]
    assert not any("different minima" in n or "F_n / constrained" in n or "optima disagree" in n
                   for n in c.notes), c.notes
    assert c.to_json()["status"] == "not_converged: normalized_ipopt, constrained, bundle"


def test_a_method_that_failed_outright_has_no_objective():
    """Ipopt's Invalid_Number_Detected (F_n 0/0) came back as objective 0.0, the lowest F_n."""
    from nec_casadi.comparisons.compare import _report, failed_outright, failure_notes

    tr = scene("XX-YY", points=20, noise=1.0, seed=1)
    meas = measurements(tr, "auto")
    r = _report("normalized_ipopt", tr, meas, tr.truth.normalized(), 0.0, 0, 0.1, "Invalid_Number_Detected", False,
                "NaN detected for output grad_f_x")
    assert failed_outright("Invalid_Number_Detected", 0.0) and not failed_outright("Maximum_Iterations_Exceeded", 3.0)
    assert np.isnan(r.objective) and r.errors is None and not r.converged
    assert failure_notes({"normalized_ipopt": r})[0].startswith(
        "normalized_ipopt failed (Invalid_Number_Detected: NaN detected")


def test_unconverged_methods_table(tmp_path, capsys):
    assert main(["compare", str(_scene_file(tmp_path)), "--ipopt-max-iter", "1"]) == 0
    text = capsys.readouterr().out
    assert "normalized_ipopt did not converge" in text


def test_compare_api_bad_arguments():
    tr = scene("XX-YY", points=20, noise=1.0, seed=1)
    with pytest.raises(InputError, match="options"):
        compare_methods(tr, options={"max_iter": 5})
    with pytest.raises(InputError, match="unknown method"):
        compare_methods(tr, methods=("normalized", "nope"))
    with pytest.raises(InputError, match="initial"):
        compare_methods(tr, initial="I")
    with pytest.raises(InputError, match="views"):
        compare_methods(tr, initial=Motion(np.eye(3)[None], np.array([[1.0, 0, 0]])))


def _one_view_track() -> Tracks:
    tr = scene("XX-YY", points=20, noise=1.0, seed=1)
    pts = tr.points.copy()
    pts[0, 1:] = np.nan  # track 0 seen in view 1 only (the fuzzing pass's solve_pt_one_view.json)
    return Tracks(pts, tr.K, tr.truth)


def test_triangulate_leaves_a_one_view_point_out_without_warnings():
    tr = _one_view_track()
    meas = measurements(tr)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        st = triangulate(meas, tr.truth)
    assert st.untriangulated == (0,)
    assert np.all(np.isnan(st.points[0])) and np.all(np.isfinite(st.points[1:]))
    assert np.array_equal(st.projections[0, 0], meas.y[0, 0]) and np.all(np.isnan(st.projections[0, 1:]))
    full = triangulate(measurements(Tracks(tr.points[1:], tr.K, tr.truth)), tr.truth)
    assert st.sum_squares == pytest.approx(full.sum_squares, rel=1e-10)
    assert np.allclose(st.points[1:], full.points, atol=1e-8)


def test_bundle_starts_a_one_view_point_on_its_ray():
    tr = _one_view_track()
    meas = measurements(tr)
    start = triangulate(meas, tr.truth)
    b = solve_bundle(meas, tr.truth, start.points)
    assert b.converged, (b.status, b.message)
    assert np.all(np.isfinite(b.points)) and np.all(np.isfinite(b.motion.translations))


def test_solve_with_a_one_view_track_warns_nothing(tmp_path, capfd):
    path = _scene_file(tmp_path, _one_view_track())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["solve", str(path), "--json"]) == 0
    cap = capfd.readouterr()
    assert cap.err == ""
    out = _strict_json(cap.out)
    assert out["converged"] and np.isfinite(out["objective"])
