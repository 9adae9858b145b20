"""C code generation and the C backend (issue 5) on complete tracks (visible = None).

Compiles with gcc; compares the compiled kernels, the C cost and the C Newton
solver with the CasADi Functions and the Python backend; bad input, valgrind,
byte-for-byte regeneration of codegen/gen/m{2,3,4}, the header's status codes
against nec_casadi.status, M = 10 end to end.  Missing observations:
test_codegen_visibility.py; the nec_solve reader under sanitizers: test_reader.py.
"""

from __future__ import annotations

import ctypes
import filecmp
import functools
import re
import shutil
import subprocess
import sys
from unittest import mock

import numpy as np
import pytest
from nec_casadi.codegen.generate import (
    LIBRARY_SOURCES,
    TEMPLATE_FILES,
    TEMPLATES,
    generate,
    read_sample_input,
)
from nec_casadi.codegen.kernels import all_kernels, jets_in_delta

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost, motion_arrays
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.diagnostics import observability
from nec_casadi.objective import constraints
from nec_casadi.objective.constraints import constraint_pairs, select_constraints
from nec_casadi.objective.functions import curvature_5_15, motion_jets_5_10
from nec_casadi.solvers import estimate as estimate_module
from nec_casadi.solvers.estimate import essentials_of, estimate_motion
from nec_casadi.solvers.initialization import linear_initialization
from nec_casadi.solvers.manifold import MotionManifold
from nec_casadi.solvers.newton import riemannian_newton
from tests.conftest import REPO, scene

pytestmark = [pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc"),
              pytest.mark.usefixtures("private_cache")]
needs_make = pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
GEN = REPO / "codegen" / "gen"


def assert_costs_agree(py, cc, pt):
    """The C cost equals the CasADi one at pt: value, gradient, Hessian, terms (1e-10 relative)."""
    a, b = py.evaluate(pt), cc.evaluate(pt)
    assert abs(a.value - b.value) <= 1e-10 * abs(a.value)
    assert rel(a.gradient, b.gradient) < 1e-10
    assert rel(a.hessian, b.hessian) < 1e-10
    assert rel(a.terms, b.terms) < 1e-10
    assert np.array_equal(b.hessian, b.hessian.T)
    assert cc.value(pt) == pytest.approx(b.value, rel=1e-14)


def rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(a)), 1e-300))


def random_problem(m, n, rng, drop=0.15):
    x = np.concatenate([rng.normal(scale=0.5, size=(n, m, 2)), np.ones((n, m, 1))], axis=2)
    K = np.array([[[300.0 + 10 * j, 2.0, 250], [0, 280, 240], [0, 0, 1]] for j in range(m)])
    mask = (rng.random((n, 2 * m - 3)) > drop).astype(float)
    return x, noise_metric(K, m, "pixel"), mask


def motion_diff(a: Motion, b: Motion) -> float:
    return max(np.abs(a.rotations - b.rotations).max(), np.abs(a.translations - b.translations).max())


# ---------------------------------------------------------------- kernels


@pytest.mark.parametrize("m", [2, 3, 4, 5])
def test_local_kernels_compose_to_motion_jets_and_curvature(m):
    rng = np.random.default_rng(100 + m)
    R, P, V = motion_arrays(MotionManifold(m).random_point(rng))
    s = rng.normal(size=9 * (2 * m - 3))
    e, Je, H = jets_in_delta(m, R, P, V, s)
    e0, Je0 = (np.array(a) for a in motion_jets_5_10(m)(R, P, V))
    assert rel(e0.ravel(), e) < 1e-13
    assert rel(Je0, Je) < 1e-12
    assert rel(np.array(curvature_5_15(m)(R, P, V, s)), H) < 1e-12


def _call_kernel(lib, f, args):
    name = f.name()
    fn = getattr(lib, name)
    arrs = [np.asfortranarray(a, dtype=float).ravel(order="F") for a in args]
    outs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
    arg = (ctypes.POINTER(ctypes.c_double) * max(f.sz_arg(), 1))(*[a.ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for a in arrs])
    res = (ctypes.POINTER(ctypes.c_double) * max(f.sz_res(), 1))(*[o.ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for o in outs])
    iw = (ctypes.c_int * (f.sz_iw() + 1))()
    w = (ctypes.c_double * (f.sz_w() + 1))()
    assert fn(arg, res, iw, w, 0) == 0
    return outs


def test_compiled_kernels_match_casadi_functions():
    from nec_casadi.backends.c_build import load_library

    lib = load_library(3)
    rng = np.random.default_rng(7)
    for f in all_kernels():
        args = [rng.normal(size=f.size_in(i)) for i in range(f.n_in())]
        got = _call_kernel(lib, f, args)
        want = [np.array(v).ravel(order="F") for v in f(*args)] if f.n_out() > 1 else [np.array(f(*args)).ravel(order="F")]
        for g, w_ in zip(got, want):
            assert rel(w_, g) < 1e-13, f.name()


@pytest.mark.parametrize("m", [2, 3, 4])
@pytest.mark.parametrize("loss", ["trivial", "huber", "cauchy"])
def test_c_cost_matches_casadi_cost(m, loss):
    from nec_casadi.backends.generated_c import CNormalizedEpipolarCost

    rng = np.random.default_rng(10 * m + len(loss))
    x, D, mask = random_problem(m, 25, rng)
    py = NormalizedEpipolarCost(x, D, mask, loss=loss, loss_scale=0.3)
    cc = CNormalizedEpipolarCost(x, D, mask, loss=loss, loss_scale=0.3)
    allseen = CNormalizedEpipolarCost(x, D, mask, np.ones((25, m), bool), loss=loss, loss_scale=0.3)
    assert allseen.visible is None  # every view sees every point: the complete-track path
    for _ in range(3):
        pt = py.manifold.random_point(rng)
        assert_costs_agree(py, cc, pt)


def test_jacobi_eigh_matches_numpy():
    from nec_casadi.backends.c_build import load_library

    lib = load_library(4)
    rng = np.random.default_rng(3)
    d = 17
    for scale in (1.0, 1e6):
        B = rng.normal(size=(d, d))
        A = np.ascontiguousarray((B + B.T) * scale)
        A[:, 0] = A[0, :] = 0.0  # a zero eigenvalue and an indefinite matrix
        lam, Q = np.zeros(d), np.zeros((d, d))
        lib.nec_eigh(d, A.ctypes.data, lam.ctypes.data, Q.ctypes.data)
        ref = np.linalg.eigvalsh(A)
        assert np.max(np.abs(lam - ref)) < 1e-13 * np.max(np.abs(ref))
        assert np.max(np.abs(Q @ np.diag(lam) @ Q.T - A)) < 1e-12 * np.max(np.abs(A))
        assert np.max(np.abs(Q.T @ Q - np.eye(d))) < 1e-13


# ---------------------------------------------------------------- solvers


def _prepared(tr):
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    init = linear_initialization(x).normalized()
    sel = select_constraints(x, essentials_of(init), D, constraint_pairs(tr.m))
    return x, D, sel.mask, init


@pytest.mark.parametrize("motions,n,seed", [("XY", 40, 1), ("XX-YY", 20, 2), ("XY-YZ-ZX", 30, 3)])
def test_c_newton_matches_python_newton(motions, n, seed):
    from nec_casadi.backends.generated_c import CNormalizedEpipolarCost, solve_c

    x, D, mask, init = _prepared(scene(motions, points=n, seed=seed))
    py = riemannian_newton(NormalizedEpipolarCost(x, D, mask), init)
    cc = solve_c(x, D, mask, init)
    mixed = riemannian_newton(CNormalizedEpipolarCost(x, D, mask), init)
    assert py.converged and cc.status == py.status and cc.iterations == py.iterations
    assert motion_diff(py.motion, cc.motion) < 1e-9
    assert motion_diff(py.motion, mixed.motion) < 1e-9
    assert cc.value == pytest.approx(py.value, rel=1e-9)
    assert len(cc.history) == len(py.history)


def test_estimate_motion_backend_c_equals_python():
    tr = scene("XY-YY", points=25, seed=5)
    a = estimate_motion(tr, backend="python")
    b = estimate_motion(tr, backend="c")
    assert a.status == b.status and a.iterations == b.iterations
    assert motion_diff(a.motion, b.motion) < 1e-9


@pytest.mark.parametrize("motions,noise,seed", [("ZY", 1.0, 20), ("XY-YZ", 1.0, 21), ("XX-XX", 0.0, 22),
                                                 ("XX-XX-XX", 1.0, 23)])
def test_c_constraint_selection_matches_python(motions, noise, seed):
    """Singular points reduced (or left out when nothing can be kept), as select_constraints."""
    from nec_casadi.backends.generated_c import select_c

    tr = scene(motions, points=25, noise=noise, seed=seed)
    m = tr.m
    x, D = tr.calibrated(), noise_metric(tr.K, m, "pixel")
    mot = tr.truth.normalized()
    if m == 2:  # two points at the epipoles: a zero column of E.X, so a singular Grammian
        R, p = mot.rotations[0], mot.translations[0]
        x = x.copy()
        x[:2, 0], x[:2, 1] = R.T @ p / (R.T @ p)[2], p / p[2]
    ref = select_constraints(x, essentials_of(mot), D, constraint_pairs(m), noise_k=0.0)  # C: absolute rule
    sel = select_c(x, D, mot)
    assert sel.degenerate_configuration == ref.degenerate_configuration
    assert sel.unobservable == ref.unobservable and sel.reduced == ref.reduced and sel.unseen == ()
    assert np.array_equal(sel.mask, ref.mask)
    assert m > 2 or sel.unobservable == (0, 1)
    assert noise > 0 or len(sel.reduced) == tr.n  # noise-free rectilinear: every point reduced
    none = select_c(x, D, mot, reduce=False)
    assert none.reduced == () and none.unobservable == tuple(sorted(ref.unobservable + ref.reduced))


def test_library_is_cached(tmp_path, monkeypatch):
    from nec_casadi.backends.c_build import build_library

    monkeypatch.setenv("NEC_CACHE_DIR", str(tmp_path))
    a = build_library(2)
    stamp = a.stat().st_mtime_ns
    assert a.parent.parent == tmp_path and a.exists()
    assert build_library(2) == a and a.stat().st_mtime_ns == stamp
    assert build_library(2, ("-O1",)) != a


def test_unknown_loss_is_an_input_error():
    from nec_casadi.backends.generated_c import CNormalizedEpipolarCost
    from nec_casadi.errors import InputError

    x, D, mask = random_problem(2, 5, np.random.default_rng(0))
    with pytest.raises(InputError):
        CNormalizedEpipolarCost(x, D, mask, loss="l1")


def test_header_status_codes_are_nec_casadi_status():
    """Every `#define NEC_<NAME> <code>` status of nec_solver.h is a Status with that C code, and back."""
    import re

    from nec_casadi.status import C_CODES

    text = (TEMPLATES / "nec_solver.h").read_text()
    found = {name.lower(): int(code) for name, code in re.findall(r"^#define NEC_([A-Z_]+) (\d+)\s*$", text, re.M)
             if not name.startswith(("LOSS_", "REDUCE_", "ERR_", "CORRECTED_"))}
    assert found == {s.value: code for s, code in C_CODES.items()}
    comment = text[: text.index("#ifndef NEC_SOLVER_H")]
    for status, code in C_CODES.items():  # the header comment lists every status
        assert f"{code} {status.value}" in comment


def test_bad_reduce_rule_and_loss_scale_are_input_errors():
    from nec_casadi.backends.generated_c import CNormalizedEpipolarCost, select_c
    from nec_casadi.errors import InputError

    x, D, mask = random_problem(2, 5, np.random.default_rng(0))
    with pytest.raises(InputError, match="reduce"):
        select_c(x, D, MotionManifold(2).random_point(np.random.default_rng(1)), reduce="each")
    for scale in (-1.0, float("nan"), 0.0):
        with pytest.raises(InputError, match="scale"):
            CNormalizedEpipolarCost(x, D, mask, loss="huber", loss_scale=scale)


# ---------------------------------------------------------------- nec_solve


def build(d, cflags="-O2"):
    """Build a generated folder with its Makefile, or with the same gcc commands if make is absent."""
    if shutil.which("make"):
        cmds = [["make", "-C", str(d), f"CFLAGS={cflags}"]]
    else:
        fl = cflags.split() + ["-std=c99", "-Wall"]
        objs = [f"{d}/{src[:-2]}.o" for src in LIBRARY_SOURCES]
        cmds = [["gcc", *fl, "-c", f"{d}/{src}", "-o", obj] for src, obj in zip(LIBRARY_SOURCES, objs)]
        cmds += [["ar", "rcs", f"{d}/libnec.a", *objs],
                 ["gcc", *fl, f"{d}/nec_solve_main.c", f"{d}/libnec.a", "-lm", "-o", f"{d}/nec_solve"]]
    for cmd in cmds:
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            return proc
    return proc


def build_driver(d, flags: str, m: int = 3):
    """The committed code of ``m`` views copied into d, built into libnec.a with ``flags``, and d/driver.c
    linked against it (the C tests' drivers, under sanitizers or not): the driver's path."""
    for f in (GEN / f"m{m}").iterdir():
        shutil.copy(f, d / f.name)
    proc = build(d, flags)
    assert proc.returncode == 0, proc.stderr
    cmd = ["gcc", *flags.split(), "-std=c99", f"-I{d}", str(d / "driver.c"), str(d / "libnec.a"), "-lm",
           "-o", str(d / "driver")]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return d / "driver"


CORRECTED_DRIVER_INPUTS = r"""
#include <stdio.h>
#include <stdlib.h>
#include "nec_solver.h"
/* reads n, then x (n 3M), D (9M), mask (n L), R0, p0 as doubles (write_corrected_input) */
#define READ_CORRECTED_INPUTS                                                                                \
    FILE *f = fopen(argv[1], "rb");                                                                          \
    double nd, *x, D[9 * NEC_M], *mask, R[9 * (NEC_M - 1)], p[3 * (NEC_M - 1)], v, g[NEC_D], H[NEC_D * NEC_D]; \
    double *t, *pts, hist[300];                                                                              \
    nec_corrected_info info;                                                                                 \
    nec_result res;                                                                                          \
    int n, rc;                                                                                               \
    if (!f || fread(&nd, 8, 1, f) != 1) return 3;                                                            \
    n = (int)nd;                                                                                             \
    x = malloc(sizeof(double) * 3 * NEC_M * n); mask = malloc(sizeof(double) * NEC_L * n);                   \
    t = malloc(sizeof(double) * n); pts = malloc(sizeof(double) * 3 * NEC_M * n);                            \
    if (fread(x, 8, 3 * NEC_M * n, f) + fread(D, 8, 9 * NEC_M, f) + fread(mask, 8, NEC_L * n, f)             \
        + fread(R, 8, 9 * (NEC_M - 1), f) + fread(p, 8, 3 * (NEC_M - 1), f) == 0) return 3;                  \
    fclose(f)
#define FREE_CORRECTED_INPUTS free(x); free(mask); free(t); free(pts)
"""


def write_corrected_input(path, x, D, mask, motion) -> None:
    """The input file of a CORRECTED_DRIVER_INPUTS driver: n, x, D, mask, R0, p0 as little-endian doubles."""
    data = np.concatenate([[float(x.shape[0])], np.ravel(x), np.ravel(D), np.ravel(mask), motion.rotations.ravel(),
                           motion.translations.ravel()])
    path.write_bytes(data.astype("<f8").tobytes())


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The committed generated code for M = 2, 3, 4, built in a temp copy."""
    out = {}
    for m in (2, 3, 4):
        d = tmp_path_factory.mktemp(f"m{m}")
        for f in (GEN / f"m{m}").iterdir():
            shutil.copy(f, d / f.name)
        proc = build(d)
        assert proc.returncode == 0, proc.stderr
        assert (d / "libnec.a").exists()
        out[m] = d
    return out


def run_solver(exe, text, valgrind=False):
    cmd = [str(exe)]
    if valgrind:
        cmd = ["valgrind", "-q", "--error-exitcode=99", "--leak-check=full",
               "--errors-for-leak-kinds=definite"] + cmd
    return subprocess.run(cmd, input=text, capture_output=True, text=True, timeout=120)


def parse_output(text, m):
    lines = text.strip().splitlines()
    status, it, F = lines[0].split()
    rows = np.array([[float(v) for v in ln.split()] for ln in lines[1:m]])
    return status, int(it), float(F), Motion(rows[:, :9].reshape(-1, 3, 3), rows[:, 9:])


def to_input(K, init: Motion, pts) -> str:
    m, n = pts.shape[1], pts.shape[0]
    out = [f"{m} {n}"] + [" ".join(repr(float(v)) for v in Kj.ravel()) for Kj in K]
    out += [" ".join(repr(float(v)) for v in np.concatenate([R.ravel(), p]))
            for R, p in zip(init.rotations, init.translations)]
    out += [" ".join(repr(float(v)) for v in row.ravel()) for row in pts]
    return "\n".join(out) + "\n"


def check_against_python(exe, K, init, pts):
    proc = run_solver(exe, to_input(K, init, pts))
    assert proc.returncode == 0, proc.stderr
    status, it, F, mot = parse_output(proc.stdout, pts.shape[1])
    # the standalone nec_solve keeps the absolute Grammian rule (docs/codegen.md): compare with it
    absolute = functools.partial(constraints.select, noise_k=0.0)
    # and one solve: no re-selection, so no first solve stopped short of it (solvers/reselection.py)
    with mock.patch.object(estimate_module, "select", absolute), \
            mock.patch.object(observability, "reselect", lambda *a, **k: None), \
            mock.patch.object(estimate_module, "coarse_rtol", lambda *a, **k: 0.0):
        ref = estimate_motion(Tracks(pts, K), initial=init, backend="python", estimator="fn")
    assert status == ref.status.replace("converged_degenerate", status)
    assert it == ref.iterations
    assert F == pytest.approx(ref.objective, rel=1e-9)
    assert motion_diff(mot, ref.motion) < 1e-9


@pytest.mark.parametrize("m", [2, 3, 4])
def test_nec_solve_sample_input_matches_python(built, m):
    K, init, pts = read_sample_input((built[m] / "sample_input.txt").read_text())
    check_against_python(built[m] / "nec_solve", K, init, pts)


@pytest.mark.parametrize("motions,seed", [("YX-XZ", 11), ("XY-YZ-ZX", 14), ("ZZ", 13)])
def test_nec_solve_simulated_scenes_match_python(built, motions, seed):
    tr = scene(motions, points=30, seed=seed)
    init = linear_initialization(tr.calibrated())
    check_against_python(built[tr.m] / "nec_solve", tr.K, init, tr.points)


def test_c_terms_accurate_for_ill_conditioned_grammian():
    """At cond(G) ~ 2e5 the C term (Cholesky) matches a 40-digit reference to 1e-12.

    (There CasADi's SX solve of the Python backend is off by ~3e-10, which is why the
    two backends' Newton runs can end apart by ~1e-8 on such scenes; docs/codegen.md.)
    """
    import mpmath

    from nec_casadi.backends.generated_c import CNormalizedEpipolarCost, solve_c
    from nec_casadi.objective.constraints import grammians

    x, D, mask, init = _prepared(scene("XY-YZ-ZX", points=30, seed=12))
    res = solve_c(x, D, mask, init)
    b, G = grammians(x, essentials_of(res.motion), D, constraint_pairs(4))
    i = int(np.argmax(np.linalg.cond(G)))
    assert np.linalg.cond(G[i]) > 1e5
    t = CNormalizedEpipolarCost(x, D, mask).terms(res.motion)[i]
    mpmath.mp.dps = 40
    ref = (mpmath.matrix(b[i].tolist()).T * mpmath.lu_solve(mpmath.matrix(G[i].tolist()),
                                                            mpmath.matrix(b[i].tolist())))[0]
    assert abs(t - float(ref)) < 1e-12 * abs(float(ref))
    assert res.converged and res.gradient_norm < 1e-4


def bad_inputs(good: str):
    lines = good.splitlines()
    body = [ln for ln in lines if not ln.startswith("#")]
    head, Ks, mot, pts = body[0], body[1:4], body[4:6], body[6:]
    yield "empty input", ""
    yield "wrong m", "4" + head[1:] + "\n" + "\n".join(body[1:])
    yield "n larger than the points", head.split()[0] + " 999\n" + "\n".join(body[1:])
    yield "extra point line", "\n".join(body + [pts[0]])
    yield "short K line", "\n".join([head, Ks[0].rsplit(" ", 1)[0]] + body[2:])
    yield "NaN coordinate", "\n".join([head] + Ks + mot + ["nan " + pts[0].split(" ", 1)[1]] + pts[1:])
    yield "inf in K", "\n".join([head, "inf" + Ks[0][3:]] + body[2:])
    yield "singular K", "\n".join([head, "250 0 250 0 0 250 0 0 1"] + body[2:])
    yield "not a number", "\n".join([head] + Ks + mot + ["abc " + pts[0].split(" ", 1)[1]] + pts[1:])
    yield "not a rotation", "\n".join([head] + Ks + ["2 0 0 0 1 0 0 0 1 1 0 0", mot[1]] + pts)
    yield "zero translation", "\n".join([head] + Ks + [" ".join(["1", "0", "0", "0", "1", "0", "0", "0", "1"] + ["0"] * 3)] * 2 + pts)
    yield "non-integer header", "3.5 30\n" + "\n".join(body[1:])
    yield "header 1e300 30 (UB before: cast to int unchecked)", "1e300 30\n" + "\n".join(body[1:])
    yield "negative n", head.split()[0] + " -5\n" + "\n".join(body[1:])
    yield "one point only", head.split()[0] + " 1\n" + "\n".join(body[1:7])


def test_nec_solve_bad_input_fails_cleanly(built):
    good = (built[3] / "sample_input.txt").read_text()
    for what, text in bad_inputs(good):
        proc = run_solver(built[3] / "nec_solve", text)
        assert proc.returncode == 2, (what, proc.returncode, proc.stderr)
        err = proc.stderr.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("nec_solve: error:"), (what, proc.stderr)
        assert proc.stdout == "", what


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_nec_solve_valgrind_clean(built):
    good = (built[3] / "sample_input.txt").read_text()
    proc = run_solver(built[3] / "nec_solve", good, valgrind=True)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    for what, text in list(bad_inputs(good))[:8:2]:
        proc = run_solver(built[3] / "nec_solve", text, valgrind=True)
        assert proc.returncode == 2, (what, proc.stderr)
        assert "==" not in proc.stderr, (what, proc.stderr)


# ---------------------------------------------------------------- generation


@pytest.mark.parametrize("m", [2, 3, 4])
def test_regeneration_reproduces_committed_files(tmp_path, m):
    res = generate(m, tmp_path, command=f"nec codegen --views {m} --out codegen/gen/m{m}")
    committed = sorted(p.name for p in (GEN / f"m{m}").iterdir())
    assert committed == sorted(res.files)
    match, mismatch, errors = filecmp.cmpfiles(GEN / f"m{m}", tmp_path, committed, shallow=False)
    assert not mismatch and not errors, mismatch


def test_makefile_builds_the_library_sources():
    """templates/Makefile's OBJ and its rules are LIBRARY_SOURCES, the list every other build uses."""
    text = (TEMPLATES / "Makefile").read_text().replace("\\\n", " ")
    obj = next(ln for ln in text.splitlines() if ln.startswith("OBJ ="))
    assert obj.split("=", 1)[1].split() == [f[:-2] + ".o" for f in LIBRARY_SOURCES]
    for f in LIBRARY_SOURCES:
        assert f"{f[:-2]}.o: {f} " in text and f"-c {f} -o $@" in text, f


def included(name: str, seen: set[str] | None = None) -> set[str]:
    """The local headers a template includes, directly or through another one."""
    seen = set() if seen is None else seen
    path = TEMPLATES / name
    text = path.read_text() if path.exists() else ""
    for h in re.findall(r'^#include "([^"]+)"', text, flags=re.M):
        if h not in seen:
            seen.add(h)
            included(h, seen)
    return seen


def test_makefile_rules_list_every_included_header():
    """Each object's rule in templates/Makefile depends on every header its source includes (the
    concept headers of static inline code among them), and every template header is shipped."""
    text = (TEMPLATES / "Makefile").read_text().replace("\\\n", " ")
    rules = {ln.split(":", 1)[0]: set(ln.split(":", 1)[1].split()) for ln in text.splitlines()
             if re.match(r"^nec_\w+\.o:", ln)}
    for f in LIBRARY_SOURCES:
        if f == "nec_kernels.c":
            continue
        missing = included(f) - rules[f[:-2] + ".o"]
        assert not missing, (f, missing)
        assert included(f) <= set(TEMPLATE_FILES) | {"nec_kernels.h", "nec_config.h"}, f


@needs_make
def test_codegen_cli_views_10_builds_and_solves(tmp_path):
    out = tmp_path / "m10"
    proc = subprocess.run([sys.executable, "-m", "nec_casadi", "codegen", "--views", "10", "--out", str(out),
                           "--make"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    banner = (out / "nec_solver.h").read_text().splitlines()[:4]
    assert "DO NOT EDIT" in banner[1] and "CasADi" in banner[2] and "--views 10" in banner[3]
    run = run_solver(out / "nec_solve", (out / "sample_input.txt").read_text())
    assert run.returncode == 0, run.stderr
    status, it, F, mot = parse_output(run.stdout, 10)
    assert status.startswith("converged") and it > 0 and np.isfinite(F)
    assert np.linalg.norm(mot.translations) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("args", [["--views", "1"], ["--views", "3", "--sample-points", "0"]])
def test_codegen_cli_bad_arguments(tmp_path, args):
    proc = subprocess.run([sys.executable, "-m", "nec_casadi", "codegen", *args, "--out", str(tmp_path / "o")],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("nec codegen: error:") and "Traceback" not in proc.stderr
