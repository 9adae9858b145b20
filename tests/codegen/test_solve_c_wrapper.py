"""The Python wrapper of the C Newton (backends.generated_c.solve_c): the same NewtonResult, bit for bit,
as the plain wrapper it replaced (fresh arrays per call, the struct's fields read one by one), on seeded
cases at m = 2, 3, 6 with and without visibility gaps and with robust losses; cached options and
workspaces are never stale (options changed between calls, other shapes in between, threads); every bad
input is a one-line InputError.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import shutil
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from nec_casadi.backends.c_abi import CorrectedInfo
from nec_casadi.backends.c_build import cflags, load_library
from nec_casadi.backends.generated_c import (
    c_options,
    result_type,
    select_c,
    solve_c,
    visibility_array,
)
from nec_casadi.backends.generated_corrected import (
    GAPS,
    newton_path_code,
    solve_c_corrected,
    solve_c_corrected_projected,
)
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.errors import InputError
from nec_casadi.objective.constraints import constraint_pairs, select_constraints
from nec_casadi.solvers.corrected_kkt import Projection
from nec_casadi.solvers.estimate import essentials_of
from nec_casadi.solvers.initialization import linear_initialization
from nec_casadi.solvers.newton import NewtonOptions, NewtonResult
from nec_casadi.status import from_code
from tests.codegen.reference import initial_with_gaps
from tests.codegen.test_codegen_visibility import hide
from tests.conftest import scene

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
MOTIONS = {2: "XY", 3: "XY-YZ", 6: "XY-YZ-ZX-XZ-YX"}


def reference_solve_c(x, D, mask, initial: Motion, options=None, loss="trivial", loss_scale=1.0,
                      visible=None) -> NewtonResult:
    """The wrapper as it was (commit 8d85bb1), written plainly: fresh contiguous copies of the inputs,
    one result struct, its fields read through ctypes and copied, the motion checked by Motion()."""
    x = np.asarray(x, float)
    n, m = x.shape[0], x.shape[1]
    d = 6 * m - 7
    lib, opt, res = load_library(m, cflags()), c_options(options, loss, float(loss_scale)), result_type(m)()
    X = np.array(x.reshape(n, 3 * m), dtype=float, order="C")
    vis = visibility_array(visible, n, m)
    if vis is not None:
        X[~np.isfinite(X)] = 0.0
    Dc = np.array(np.asarray(D, float).reshape(-1), order="C")
    W = np.array(np.asarray(mask, float).reshape(-1), order="C")
    R0 = np.array(initial.rotations.reshape(-1), order="C")
    p0 = np.array(initial.translations.reshape(-1), order="C")
    hist = np.empty(3 * max(opt.max_iterations, 1))
    args = (n, X.ctypes.data, Dc.ctypes.data, None if vis is None else vis.ctypes.data, W.ctypes.data,
            R0.ctypes.data, p0.ctypes.data, ctypes.byref(opt), ctypes.byref(res), hist.ctypes.data)
    rc = lib.nec_newton(*args)
    if rc >= 0 and not math.isfinite(res.value) and not np.isfinite(X).all():
        X[~np.isfinite(X)] = 0.0
        rc = lib.nec_newton(*args)
    if rc < 0:
        raise InputError(res.message.decode())
    eigen = None
    if res.eigen_valid:
        eigen = (np.array(res.eigenvalues[:]), np.array(res.eigenvectors[:]).reshape(d, d))
    h = hist[: 3 * res.history_length].reshape(-1, 3).tolist()
    motion = Motion(np.array(res.R[:]).reshape(m - 1, 3, 3), np.array(res.p[:]).reshape(m - 1, 3))
    return NewtonResult(motion, float(res.value), np.array(res.gradient[:]), np.array(res.hessian[:]).reshape(d, d),
                        int(res.iterations), from_code(res.status), tuple(map(tuple, h)), eigen)


def _same_array(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def assert_identical(a: NewtonResult, b: NewtonResult) -> None:
    """Every field of the two results equal bit for bit (arrays: dtype, shape and bytes)."""
    assert type(a) is type(b) and type(a.motion) is type(b.motion)
    assert list(vars(a)) == list(vars(b)) and list(vars(a.motion)) == list(vars(b.motion))  # the same fields
    for f in dataclasses.fields(NewtonResult):
        u, v = getattr(a, f.name), getattr(b, f.name)
        if f.name == "motion":
            assert _same_array(u.rotations, v.rotations) and _same_array(u.translations, v.translations)
        elif f.name == "eigen":
            assert (u is None) == (v is None)
            if u is not None:
                assert _same_array(u[0], v[0]) and _same_array(u[1], v[1])
        elif isinstance(u, np.ndarray):
            assert _same_array(u, v), f.name
        else:
            assert type(u) is type(v) and u == v, f.name


def complete_problem(m: int, n: int, seed: int):
    tr = scene(MOTIONS[m], points=n, seed=seed)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    init = linear_initialization(x).normalized()
    mask = select_constraints(x, essentials_of(init), D, constraint_pairs(m)).mask
    return x, D, mask, init, None


def gap_problem(m: int, n: int, seed: int):
    tr = scene(MOTIONS[m], points=n, seed=seed)
    tr = Tracks(hide(tr.points, 0.25, seed), tr.K, tr.truth)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    init = initial_with_gaps(x, tr.visible)
    return x, D, select_c(x, D, init, visible=tr.visible).mask, init, tr.visible


@pytest.mark.parametrize("m,n,seed", [(2, 40, 1), (3, 30, 2), (6, 40, 3)])
@pytest.mark.parametrize("loss,scale", [("trivial", 1.0), ("huber", 2.0), ("cauchy", 0.5)])
@pytest.mark.parametrize("gaps", [False, True])
def test_solve_c_equals_the_plain_wrapper(m, n, seed, loss, scale, gaps):
    x, D, mask, init, vis = (gap_problem if gaps else complete_problem)(m, n, seed)
    assert (vis is not None and not vis.all()) == gaps
    ref = reference_solve_c(x, D, mask, init, None, loss, scale, vis)
    got = solve_c(x, D, mask, init, None, loss, scale, visible=vis)
    assert_identical(got, ref)
    assert got.iterations > 0 and len(got.history) == got.iterations + 1 and (got.eigen is not None or gaps)
    assert repr(got) == repr(ref) and dataclasses.replace(got, value=1.0).value == 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.value = 0.0
    again = solve_c(x, D, mask, init, None, loss, scale, visible=vis)  # the reused workspace
    assert_identical(again, ref)
    assert_identical(got, ref)  # the first result untouched by the second call


def test_cached_options_follow_every_change():
    x, D, mask, init, _ = complete_problem(3, 30, 4)
    base = NewtonOptions()
    changed = [base, dataclasses.replace(base, max_iterations=2), base,
               dataclasses.replace(base, initial_radius=1e-3), dataclasses.replace(base, max_iterations=1),
               dataclasses.replace(base, initial_radius=1e-3, max_iterations=3), None]
    results = []
    for opt in changed:
        got = solve_c(x, D, mask, init, opt)
        assert_identical(got, reference_solve_c(x, D, mask, init, opt))
        results.append(got)
    assert results[1].iterations == 2 and results[4].iterations == 1 and results[5].iterations == 3
    assert results[0].iterations > 3 and results[2].iterations == results[0].iterations
    assert results[3].history[0][2] <= 1e-3 < results[0].history[0][2]  # the radius used


def test_workspaces_are_per_shape_and_per_thread():
    problems = [complete_problem(2, 30, 5), gap_problem(3, 30, 6), complete_problem(2, 45, 7),
                complete_problem(3, 30, 8), gap_problem(6, 20, 9)]
    refs = [reference_solve_c(x, D, w, i, visible=v) for x, D, w, i, v in problems]
    for _ in range(2):  # other shapes and data between the calls of each shape
        for (x, D, w, i, v), ref in zip(problems, refs):
            assert_identical(solve_c(x, D, w, i, visible=v), ref)
    with ThreadPoolExecutor(2) as pool:  # ctypes releases the GIL: two threads in the C at once
        got = list(pool.map(lambda k: solve_c(*problems[k % 5][:4], visible=problems[k % 5][4]), range(20)))
    for k, r in enumerate(got):
        assert_identical(r, refs[k % 5])


def test_large_workspaces_are_made_per_call(monkeypatch):
    from nec_casadi.backends import c_marshal

    x, D, mask, init, _ = complete_problem(2, 37, 13)  # a shape no other test uses: no cached session
    ref = reference_solve_c(x, D, mask, init)
    assert c_marshal.workspace(37, 2, 300) is c_marshal.workspace(37, 2, 300)
    monkeypatch.setattr(c_marshal, "KEPT_WORKSPACE_DOUBLES", 100)
    assert c_marshal.workspace(37, 2, 300) is not c_marshal.workspace(37, 2, 300)
    for _ in range(2):
        assert_identical(solve_c(x[:, ::-1].copy(), D, mask, init, dataclasses.replace(NewtonOptions(), eta=2e-4)),
                         reference_solve_c(x[:, ::-1].copy(), D, mask, init,
                                           dataclasses.replace(NewtonOptions(), eta=2e-4)))
        assert_identical(solve_c(x, D, mask, init), ref)


def test_inputs_of_other_layouts_and_dtypes_give_the_same_result():
    x, D, mask, init, _ = complete_problem(3, 20, 10)
    ref = solve_c(x, D, mask, init)
    assert_identical(solve_c(np.asfortranarray(x), D.reshape(3, 9), mask.ravel().tolist(), init), ref)
    assert_identical(solve_c(x.tolist(), D.tolist(), mask.astype(np.float32), init), ref)
    frozen = x.copy()
    frozen.flags.writeable = False  # not read in place (no writable buffer): copied
    assert_identical(solve_c(frozen, D, mask, init), ref)
    assert_identical(solve_c(x[:, ::-1][:, ::-1], D, mask, init), ref)  # a strided view: copied


def test_non_finite_point_is_zeroed_as_unseen():
    x, D, mask, init, _ = complete_problem(2, 30, 11)
    x = x.copy()
    x[3, 1] = np.nan
    ref = reference_solve_c(x, D, mask, init)
    got = solve_c(x, D, mask, init)
    assert math.isfinite(got.value)
    assert_identical(got, ref)
    assert np.isnan(x[3, 1]).all()  # the caller's array is not modified


def _one_line_input_error(call, match: str) -> None:
    with pytest.raises(InputError, match=match) as err:
        call()
    assert "\n" not in str(err.value)


def test_bad_input_is_a_one_line_input_error():
    x, D, mask, init, _ = complete_problem(3, 20, 12)
    other = complete_problem(2, 20, 12)[3]
    _one_line_input_error(lambda: solve_c(x[:, :, :2], D, mask, init), r"x must be \(n, m, 3\)")
    _one_line_input_error(lambda: solve_c(x[:, :1], D[:1], mask, init), "m >= 2")
    _one_line_input_error(lambda: solve_c(x, D[:2], mask, init), r"D must be \(3, 3, 3\)")
    _one_line_input_error(lambda: solve_c(x, D, mask[:, :2], init), r"mask \(20, 3\)")
    _one_line_input_error(lambda: solve_c(x, D, mask[:3], init), r"mask \(20, 3\)")
    _one_line_input_error(lambda: solve_c(x, D, mask, other), "initial motion has 1 motions")
    _one_line_input_error(lambda: solve_c(x, D, mask, init, loss="l1"), "unknown loss")
    for scale in (-1.0, float("nan"), 0.0, "2", [1.0]):
        _one_line_input_error(lambda s=scale: solve_c(x, D, mask, init, loss="huber", loss_scale=s), "scale")
    _one_line_input_error(lambda: solve_c(x, D, mask, init, visible=np.ones((20, 2), bool)), "visible must be")
    flat = Motion.trusted(init.rotations, np.zeros_like(init.translations))
    _one_line_input_error(lambda: solve_c(x, D, mask, flat), "zero translation")
    _one_line_input_error(lambda: solve_c(x, D, mask, init, estimator="best"), "unknown estimator")


def reference_solve_c_corrected(x, D, mask, initial: Motion, options=None, path="chart", start=None,
                                projected=False):
    """The corrected wrapper written plainly (as reference_solve_c): fresh contiguous copies of the inputs,
    one result struct read field by field through ctypes, the projection's arrays fresh."""
    x = np.asarray(x, float)
    n, m = x.shape[0], x.shape[1]
    d = 6 * m - 7
    lib, opt, res = load_library(m, cflags()), c_options(options, "trivial", 1.0), result_type(m)()
    code = newton_path_code(path, m, start)  # with NEC_START_FN at m = 2 (the F_n stage)
    X = np.array(x.reshape(n, 3 * m), order="C")
    Dc = np.array(np.asarray(D, float).reshape(-1), order="C")
    W = np.array(np.asarray(mask, float).reshape(-1), order="C")
    R0 = np.array(initial.rotations.reshape(-1), order="C")
    p0 = np.array(initial.translations.reshape(-1), order="C")
    hist = np.empty(6 * max(opt.max_iterations, 1))  # both stages' rows
    args = (n, X.ctypes.data, Dc.ctypes.data, None, W.ctypes.data, R0.ctypes.data, p0.ctypes.data,
            ctypes.byref(opt), code, ctypes.byref(res), hist.ctypes.data)
    if projected:
        t, pts, info = np.empty(n), np.empty((n, 3 * m)), CorrectedInfo()
        rc = lib.nec_corrected_newton_terms(*args, t.ctypes.data, pts.ctypes.data, ctypes.byref(info))
    else:
        rc = lib.nec_corrected_newton_path(*args)
    assert rc >= 0
    eigen = None
    if res.eigen_valid:
        eigen = (np.array(res.eigenvalues[:]), np.array(res.eigenvectors[:]).reshape(d, d))
    h = hist[: 3 * res.history_length].reshape(-1, 3).tolist()
    motion = Motion(np.array(res.R[:]).reshape(m - 1, 3, 3), np.array(res.p[:]).reshape(m - 1, 3))
    result = NewtonResult(motion, float(res.value), np.array(res.gradient[:]),
                          np.array(res.hessian[:]).reshape(d, d), int(res.iterations), from_code(res.status),
                          tuple(map(tuple, h)), eigen)
    if not projected:
        return result
    return result, Projection(pts.T.copy(), t, int(info.iterations), info.stuck == 0, int(info.stuck))


def assert_same_projection(a, b) -> None:
    assert _same_array(a.points, b.points) and _same_array(a.terms, b.terms)
    assert (a.iterations, a.converged, a.stuck) == (b.iterations, b.converged, b.stuck)


@pytest.mark.parametrize("m,n,seed", [(2, 40, 21), (3, 25, 22)])
@pytest.mark.parametrize("path", ["chart", "kkt"])
@pytest.mark.parametrize("start", [None, "triangulated"])
def test_solve_c_corrected_equals_the_plain_wrapper(m, n, seed, path, start):
    x, D, mask, init, _ = complete_problem(m, n, seed)
    ref = reference_solve_c_corrected(x, D, mask, init, None, path, start)
    got = solve_c_corrected(x, D, mask, init, path=path, start=start)
    assert_identical(got, ref)
    assert got.iterations > 0 and got.eigen is not None
    assert_identical(solve_c_corrected(x, D, mask, init, path=path, start=start), ref)  # the reused plan
    assert_identical(got, ref)  # the first result untouched by the second call
    ref_p, ref_proj = reference_solve_c_corrected(x, D, mask, init, None, path, start, projected=True)
    assert_identical(ref_p, ref)
    for _ in range(2):
        got_p, proj = solve_c_corrected_projected(x, D, mask, init, path=path, start=start)
        assert_identical(got_p, ref)
        assert_same_projection(proj, ref_proj)
    frozen = x.copy()
    frozen.flags.writeable = False
    for other in (np.asfortranarray(x), frozen, x.tolist()):  # copied into the workspace, not read in place
        assert_identical(solve_c_corrected(other, D, mask, init, path=path, start=start), ref)
    short = NewtonOptions(max_iterations=1)  # other options: another plan, the same workspace layout
    assert_identical(solve_c_corrected(x, D, mask, init, short, path=path, start=start),
                     reference_solve_c_corrected(x, D, mask, init, short, path, start))


def test_solve_c_corrected_threads_and_shapes():
    problems = [complete_problem(2, 30, 23), complete_problem(3, 20, 24), complete_problem(2, 41, 25)]
    refs = [reference_solve_c_corrected(*p[:4]) for p in problems]
    with ThreadPoolExecutor(2) as pool:
        got = list(pool.map(lambda k: solve_c_corrected(*problems[k % 3][:4]), range(12)))
    for k, r in enumerate(got):
        assert_identical(r, refs[k % 3])


def test_solve_c_corrected_bad_input_is_a_one_line_input_error():
    x, D, mask, init, _ = complete_problem(2, 20, 26)
    hole, huge = x.copy(), x.copy()
    hole[4, 1, 0] = np.nan
    _one_line_input_error(lambda: solve_c_corrected(hole, D, mask, init), "complete tracks")
    _one_line_input_error(lambda: solve_c_corrected(np.asfortranarray(hole), D, mask, init), "complete tracks")
    vis = np.ones((20, 2), bool)
    vis[3, 0] = False
    _one_line_input_error(lambda: solve_c_corrected(x, D, mask, init, visible=vis), "complete tracks")
    assert_identical(solve_c_corrected(x, D, mask, init, visible=np.ones((20, 2), bool)),
                     reference_solve_c_corrected(x, D, mask, init))
    _one_line_input_error(lambda: solve_c_corrected(x[:, :, :2], D, mask, init), r"x must be \(n, m, 3\)")
    _one_line_input_error(lambda: solve_c_corrected(x, D[:1], mask, init), r"D must be \(2, 3, 3\)")
    _one_line_input_error(lambda: solve_c_corrected(x, D, mask, init, path="best"), "unknown path")
    _one_line_input_error(lambda: solve_c_corrected(x, D, mask, init, start="best"), "unknown corrected-cost start")
    huge[5, 0] = [1.7e308, 1.7e308, 1.0]  # finite, their sum overflows: not a gap
    try:
        with np.errstate(over="ignore"):
            solve_c_corrected(huge, D, mask, init)
    except InputError as err:
        assert GAPS not in str(err)


def test_plans_hold_no_workspace_beyond_the_kept_ones():
    from nec_casadi.backends import c_marshal

    x, D, mask, init, _ = complete_problem(2, 40, 27)
    ref = reference_solve_c(x, D, mask, init)
    for k in range(c_marshal.WORKSPACES_PER_THREAD + 3):  # more shapes than workspaces are kept
        sub = slice(0, 20 + k)
        assert_identical(solve_c(x[sub], D, mask[sub], init), reference_solve_c(x[sub], D, mask[sub], init))
        assert_identical(solve_c_corrected(x[sub], D, mask[sub], init),
                         reference_solve_c_corrected(x[sub], D, mask[sub], init))
        held = list(c_marshal.plans().values())
        assert 0 < len(held) <= c_marshal.PLANS_PER_THREAD
        for p in held:  # each plan's workspace is the kept one of its shape
            assert c_marshal.workspace(*p.ws.x.shape[:2], p.ws.history.shape[0]) is p.ws
    assert_identical(solve_c(x, D, mask, init), ref)
