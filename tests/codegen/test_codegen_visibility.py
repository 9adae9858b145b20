"""The generated C solver with missing observations: the visible != NULL branch of the one API
(nec_visibility.c; nec_casadi.backends.generated_c with ``visible``).

Compares the C F_n with gaps (value, gradient, exact Hessian), the jets of composed
essential matrices of any span, the C selection and the C Newton with the Python
side (nec_casadi.objective.visibility, nec_casadi.solvers.estimate); nec_solve with '-' tokens, its bad
input and valgrind; complete tracks given an all-True visibility.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest
from nec_casadi.codegen.generate import read_sample_input
from nec_casadi.codegen.kernels import essential_curvature, essential_jets, local_pose

from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.objective.visibility import visible_pairs
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.manifold import MotionManifold
from nec_casadi.solvers.newton import riemannian_newton
from tests.codegen.reference import initial_with_gaps, python_cost, python_select
from tests.codegen.test_codegen import (
    assert_costs_agree,
    build,
    motion_diff,
    parse_output,
    rel,
    run_solver,
    to_input,
)
from tests.conftest import REPO, scene

pytestmark = [pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc"),
              pytest.mark.usefixtures("private_cache")]
GEN = REPO / "codegen" / "gen"


def hide(pts: np.ndarray, frac: float, seed: int, long_gaps: bool = True) -> np.ndarray:
    """Remove about ``frac`` of the observations; with ``long_gaps`` some points skip m-2 >= 2 views."""
    rng = np.random.default_rng(seed)
    pts = pts.copy()
    n, m = pts.shape[:2]
    pts[rng.random((n, m)) < frac] = np.nan
    if long_gaps and m >= 4:
        for i in range(0, n, 7):  # seen in the first and last view only, or around a gap of 3
            pts[i, 1:m - 1] = np.nan
            if i + 1 < n:
                pts[i + 1, 1:4] = np.nan
    return pts


def random_partial(m, n, rng, frac=0.3):
    x = np.concatenate([rng.normal(scale=0.5, size=(n, m, 2)), np.ones((n, m, 1))], axis=2)
    x[~np.all(np.isfinite(hide(x[:, :, :2], frac, int(rng.integers(1 << 30)))), axis=2)] = np.nan
    K = np.array([[[300.0 + 10 * j, 2.0, 250], [0, 280, 240], [0, 0, 1]] for j in range(m)])
    vis = np.all(np.isfinite(x), axis=2)
    return x, noise_metric(K, m, "pixel"), vis


def partial_tracks(motions, n, seed, frac=0.3):
    tr = scene(motions, points=n, seed=seed)
    return Tracks(hide(tr.points, frac, seed), tr.K, tr.truth)


# ---------------------------------------------------------------- jets of composed E_jk


def _composed_reference(span: int):
    """CasADi AD of vec(E_jk(z)) for a span: e, J and the Hessian of s^T e at z = 0."""
    args, zs, R, p = [], [], None, None
    for i in range(span):
        Ri, pi, zi, Riz, piz = local_pose(str(i))
        args += [Ri, pi]
        zs.append(zi)
        R, p = (Riz, piz) if R is None else (Riz @ R, Riz @ p + piz)
    z = ca.vertcat(*zs)
    e = ca.vec(R.T @ ca.skew(p))
    s = ca.SX.sym("s", 9)
    zero = ca.DM.zeros(z.shape[0])
    outs = [ca.substitute(e, z, zero), ca.substitute(ca.jacobian(e, z), z, zero),
            ca.substitute(ca.hessian(ca.dot(s, e), z)[0], z, zero)]
    return ca.Function(f"composed_span{span}", args + [s], outs)


def test_composed_jets_match_casadi_for_every_span():
    from nec_casadi.backends.generated_c import essential_jets_c

    m = 6
    rng = np.random.default_rng(4)
    mot = MotionManifold(m).random_point(rng)
    for j, k in [(0, 1), (2, 4), (1, 4), (0, 4), (1, 5), (0, 5)]:
        s = rng.normal(size=9)
        e, J, H = essential_jets_c(m, j, k, mot, s)
        args = sum([[mot.rotations[i], mot.translations[i]] for i in range(j, k)], [])
        e0, J0, H0 = (np.array(v) for v in _composed_reference(k - j)(*args, s))
        assert rel(e0.ravel(), e) < 1e-13 and rel(J0, J) < 1e-13 and rel(H0, H) < 1e-12, (j, k)
        if k - j <= 2:  # equal to the CasADi kernels of the generated code
            skip = k - j == 2
            kargs = args[:2] + (args[2:4] if skip else [])
            e1, J1 = (np.array(v) for v in essential_jets(skip)(*kargs))
            H1 = np.array(essential_curvature(skip)(*kargs, s))
            assert rel(e1.ravel(), e) < 1e-13 and rel(J1, J) < 1e-13 and rel(H1, H) < 1e-12


# ---------------------------------------------------------------- F_n


@pytest.mark.parametrize("m", [3, 4, 6])
@pytest.mark.parametrize("loss", ["trivial", "huber", "cauchy"])
def test_c_cost_with_gaps_matches_python(m, loss):
    from nec_casadi.backends.generated_c import CNormalizedEpipolarCost

    rng = np.random.default_rng(30 * m + len(loss))
    x, D, vis = random_partial(m, 30, rng)
    r = vis.sum(axis=1)
    mask = (rng.random((30, 2 * m - 3)) > 0.15).astype(float)  # some constraints off, as a selection leaves
    mask[np.arange(2 * m - 3)[None, :] >= (2 * r - 3)[:, None]] = 0.0  # the contract: 0 beyond 2r-3
    py = python_cost(x, D, mask, vis, loss, 0.3)
    cc = CNormalizedEpipolarCost(x, D, mask, vis, loss=loss, loss_scale=0.3)
    rows = {tuple(np.nonzero(v)[0]) for v in vis if v.sum() >= 2}
    assert cc.pairs == tuple(sorted({p for v in rows for p in visible_pairs(v)}))
    if m >= 4:  # composed E_jk of span 3 and more, and points seen fewer than twice
        assert max(k - j for j, k in cc.pairs) == m - 1 and np.any(r < 2)
    for _ in range(2):
        pt = py.manifold.random_point(rng)
        assert_costs_agree(py, cc, pt)


def test_complete_tracks_through_the_gap_path_equal_the_complete_path():
    """The run-time pair list (a point seen everywhere, beside one point with a gap) equals the
    compile-time complete-track path on the complete points."""
    from nec_casadi.backends.generated_c import CNormalizedEpipolarCost, solve_c

    tr = scene("XY-YZ-ZX", points=25, seed=3)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    mask = np.ones((tr.n, 2 * tr.m - 3))
    gap = np.ones((tr.n + 1, tr.m), bool)
    gap[-1, 1] = False  # one extra point with a gap: every other point goes through the gap path
    xg = np.concatenate([x, x[:1]])
    mg = np.concatenate([mask, [[1.0, 1.0, 1.0, 0.0, 0.0]]])
    pt = MotionManifold(4).random_point(np.random.default_rng(2))
    a = CNormalizedEpipolarCost(x, D, mask, loss="cauchy", loss_scale=5.0)
    b = CNormalizedEpipolarCost(xg, D, mg, gap, loss="cauchy", loss_scale=5.0)
    assert a.visible is None and b.visible is not None
    ea, eb = a.evaluate(pt), b.evaluate(pt)
    t_last = eb.terms[-1]
    assert 0.0 < t_last and rel(ea.terms, eb.terms[:-1]) < 1e-13
    lone = CNormalizedEpipolarCost(xg[-1:], D, mg[-1:], gap[-1:], loss="cauchy", loss_scale=5.0).evaluate(pt)
    assert eb.value == pytest.approx(ea.value + lone.value, rel=1e-13)
    assert rel(ea.gradient + lone.gradient, eb.gradient) < 1e-12
    assert rel(ea.hessian + lone.hessian, eb.hessian) < 1e-12
    init = initial_with_gaps(x, tr.visible)
    r1, r2 = solve_c(x, D, mask, init), solve_c(x, D, mask, init, visible=np.ones((tr.n, tr.m), bool))
    assert r1.status == r2.status and r1.iterations == r2.iterations
    assert motion_diff(r1.motion, r2.motion) == 0.0


# ---------------------------------------------------------------- selection and Newton


@pytest.mark.parametrize("motions,noise,seed", [("XY-YZ-ZX", 1.0, 5), ("XX-XX-XX", 0.0, 6)])
def test_c_selection_with_gaps_matches_python(motions, noise, seed):
    from nec_casadi.backends.generated_c import select_c

    tr = scene(motions, points=30, noise=noise, seed=seed)
    tr = Tracks(hide(tr.points, 0.25, seed, long_gaps=False), tr.K, tr.truth)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    mot = tr.truth.normalized()
    mask, unobs, reduced, unseen, degenerate = python_select(x, D, mot, tr.visible)
    sel = select_c(x, D, mot, visible=tr.visible)
    np.testing.assert_array_equal(sel.mask, mask)
    assert sel.reduced == reduced and sel.unobservable == unobs and sel.unseen == unseen
    assert sel.degenerate_configuration == degenerate
    assert noise > 0 or len(reduced) > 0


@pytest.mark.parametrize("motions,n,seed", [("XY-YZ", 30, 1), ("XY-YZ-ZX", 40, 2), ("XY-YZ-ZX-XZ-YX", 60, 3)])
def test_c_newton_with_gaps_matches_python_newton(motions, n, seed):
    from nec_casadi.backends.generated_c import solve_c

    tr = partial_tracks(motions, n, seed)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    init = initial_with_gaps(x, tr.visible)
    mask = python_select(x, D, init, tr.visible)[0]
    py = riemannian_newton(python_cost(x, D, mask, tr.visible), init)
    cc = solve_c(x, D, mask, init, visible=tr.visible)
    assert py.converged and cc.status == py.status and cc.iterations == py.iterations
    assert motion_diff(py.motion, cc.motion) < 1e-9
    assert cc.value == pytest.approx(py.value, rel=1e-9)
    assert len(cc.history) == len(py.history)


@pytest.mark.parametrize("loss", ["trivial", "huber"])
def test_estimate_motion_backend_c_with_nulls_equals_python(loss):
    tr = partial_tracks("XY-YZ-ZX-XZ-YX", 60, 8)
    assert not np.all(tr.visible)
    a = estimate_motion(tr, backend="python", loss=loss, estimator="fn")
    b = estimate_motion(tr, backend="c", loss=loss, estimator="fn")
    assert a.status == b.status and a.iterations == b.iterations
    assert motion_diff(a.motion, b.motion) < 1e-9
    assert b.objective == pytest.approx(a.objective, rel=1e-9)
    assert a.notes == b.notes


def test_nec_solve_cli_backend_c_on_tracks_with_nulls(tmp_path):
    tr = partial_tracks("XY-YZ-ZX", 40, 9)
    path = tmp_path / "tracks.json"
    path.write_text(json.dumps(tr.to_json()))
    out = {}
    for backend in ("python", "c"):
        proc = subprocess.run([sys.executable, "-m", "nec_casadi", "solve", str(path), "--json", "--backend", backend],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        out[backend] = json.loads(proc.stdout)
    a, b = out["python"], out["c"]
    assert a["status"] == b["status"] and a["iterations"] == b["iterations"]
    assert np.max(np.abs(np.array(a["rotations"]) - np.array(b["rotations"]))) < 1e-9
    assert np.max(np.abs(np.array(a["translations"]) - np.array(b["translations"]))) < 1e-9


# ---------------------------------------------------------------- nec_solve with '-'


@pytest.fixture(scope="module")
def built5(tmp_path_factory):
    """The generated code for M = 5 (spans up to 4 occur), built with its Makefile."""
    from nec_casadi.codegen.generate import generate

    d = tmp_path_factory.mktemp("m5")
    generate(5, d)
    proc = build(d)
    assert proc.returncode == 0, proc.stderr
    return d


def partial_input(K, init, pts) -> str:
    """The nec_solve text format with '- -' for a view that does not see the point."""
    text = to_input(K, init, np.nan_to_num(pts, nan=0.0)).splitlines()
    m, n = pts.shape[1], pts.shape[0]
    head = len(text) - n
    for i in range(n):
        text[head + i] = " ".join("- -" if not np.all(np.isfinite(pts[i, j])) else
                                  f"{float(pts[i, j, 0])!r} {float(pts[i, j, 1])!r}" for j in range(m))
    return "\n".join(text) + "\n"


def _points_with_lonely(tr: Tracks) -> np.ndarray:
    pts = tr.points.copy()
    pts[0, 1:] = np.nan  # seen in one view only: left out, not an error
    return pts


def test_nec_solve_with_missing_observations_matches_nec_solve_python(built5, tmp_path):
    tr = partial_tracks("XY-YZ-ZX-XZ", 60, 11)
    pts = _points_with_lonely(tr)
    x = Tracks(pts, tr.K).calibrated()
    init = initial_with_gaps(x, np.all(np.isfinite(pts), axis=2))
    proc = run_solver(built5 / "nec_solve", partial_input(tr.K, init, pts))
    assert proc.returncode == 0, proc.stderr
    status, it, F, mot = parse_output(proc.stdout, 5)
    counts = proc.stdout.strip().splitlines()[-1].split()
    assert counts[:3] == ["#", "points", "used"]
    path, ipath = tmp_path / "t.json", tmp_path / "init.json"
    path.write_text(json.dumps(Tracks(pts, tr.K).to_json()))
    ipath.write_text(json.dumps(init.to_json()))
    cli = subprocess.run([sys.executable, "-m", "nec_casadi", "solve", str(path), "--json", "--backend", "python", "--estimator", "fn",
                          "--init", str(ipath)], capture_output=True, text=True, timeout=120)
    assert cli.returncode == 0, cli.stderr
    ref = json.loads(cli.stdout)
    # the CLI's first solve stops near its minimum for the re-selection and a second one ends it
    # (solvers/reselection.py); the standalone nec_solve has one solve: the counts may differ by 1
    assert status == ref["status"].replace("converged_degenerate", status) and abs(it - ref["iterations"]) <= 1
    assert F == pytest.approx(ref["objective"], rel=1e-9)
    seen_once = int(np.sum(np.sum(np.all(np.isfinite(pts), axis=2), axis=1) < 2))
    assert seen_once >= 1 and int(counts[6].rstrip(",")) == seen_once + len(ref["unobservable_points"])
    assert np.max(np.abs(mot.rotations - np.array(ref["rotations"]))) < 1e-9
    assert np.max(np.abs(mot.translations - np.array(ref["translations"]))) < 1e-9


def bad_partial_inputs(good: str):
    lines = good.splitlines()
    body = [ln for ln in lines if not ln.startswith("#")]
    m = int(body[0].split()[0])
    head, pts = body[: 2 * m], body[2 * m:]
    tok = pts[0].split()
    yield "'-' for u only", "\n".join(head + [" ".join(["-"] + tok[1:])] + pts[1:])
    yield "'-' for v only", "\n".join(head + [" ".join(tok[:1] + ["-"] + tok[2:])] + pts[1:])
    yield "one '-' too many", "\n".join(head + [" ".join(["-", "-"] + tok)] + pts[1:])
    yield "one '-' too few", "\n".join(head + [" ".join(["-"] + tok[2:])] + pts[1:])
    yield "NaN beside '-'", "\n".join(head + [" ".join(["-", "-", "nan"] + tok[3:])] + pts[1:])
    yield "'--' is not a token", "\n".join(head + [" ".join(["--", "--"] + tok[2:])] + pts[1:])
    lonely = ["- -"] * (m - 1) + [" ".join(tok[-2:])]
    yield "no point seen twice", "\n".join([f"{m} 2"] + head[1:] + [" ".join(lonely)] * 2)


def _good_partial(built_dir) -> str:
    K, init, pts = read_sample_input((built_dir / "sample_input.txt").read_text())
    pts = pts.copy()
    pts[::3, 1:3] = np.nan
    return partial_input(K, init, pts)


def test_nec_solve_bad_partial_input_fails_cleanly(built5):
    good = _good_partial(built5)
    assert run_solver(built5 / "nec_solve", good).returncode == 0
    for what, text in bad_partial_inputs(good):
        proc = run_solver(built5 / "nec_solve", text)
        assert proc.returncode == 2, (what, proc.returncode, proc.stderr)
        err = proc.stderr.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("nec_solve: error:"), (what, proc.stderr)
        assert proc.stdout == "", what


def test_nec_solve_partial_memory_clean(built5, tmp_path):
    """valgrind when installed, else -fsanitize=address,undefined, on a good and a bad partial input."""
    good = _good_partial(built5)
    bad = [text for _, text in bad_partial_inputs(good)][::3]
    if shutil.which("valgrind"):
        runs = [(run_solver(built5 / "nec_solve", t, valgrind=True), t is good) for t in [good] + bad]
        for proc, ok in runs:
            assert proc.returncode == (0 if ok else 2), proc.stderr
            assert "==" not in proc.stderr, proc.stderr
        return
    for f in built5.iterdir():
        if f.suffix in (".c", ".h") or f.name == "Makefile":
            shutil.copy(f, tmp_path / f.name)
    proc = build(tmp_path, "-O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer")
    if proc.returncode != 0 and "asan" in proc.stderr.lower():
        pytest.skip("neither valgrind nor AddressSanitizer here")
    assert proc.returncode == 0, proc.stderr
    for text in [good] + bad:
        run = run_solver(tmp_path / "nec_solve", text)
        assert run.returncode == (0 if text is good else 2) and "Sanitizer" not in run.stderr
