"""The CPython extension of the C Newton calls (backends.c_extension) against the ctypes path it replaces:
every field of NewtonResult (and the Projection) bit for bit on seeded F_n and corrected cases at m = 2, 3, 4
with visibility gaps and robust losses, the non-finite-x re-call, inputs of other layouts (the Python
conversion path), bad input raising the same one-line InputError, C error codes, threads (each its own
workspace; the GIL released during the call), the results indistinguishable from the dataclasses' own
(==, repr, pickle, fields, replace), and the fallback to ctypes when the extension cannot be built.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import pickle
import shutil
import sys
import sysconfig
import threading
import types
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from nec_casadi.backends import c_build, c_extension, c_marshal, generated_c, generated_corrected
from nec_casadi.backends.generated_c import select_c, solve_c, visibility_array
from nec_casadi.backends.generated_corrected import solve_c_corrected, solve_c_corrected_projected
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.errors import InputError, SolverError
from nec_casadi.objective.constraints import constraint_pairs, select_constraints
from nec_casadi.solvers.estimate import essentials_of
from nec_casadi.solvers.initialization import linear_initialization
from nec_casadi.solvers.newton import NewtonOptions
from tests.codegen.reference import initial_with_gaps
from tests.codegen.test_codegen_visibility import hide
from tests.codegen.test_solve_c_wrapper import assert_identical, assert_same_projection
from tests.conftest import scene

STATUS = c_extension.extension_status() if shutil.which("gcc") else None
USED = pytest.mark.skipif(STATUS is None or not STATUS.used,
                          reason=f"the CPython extension is not used here: {STATUS and STATUS.reason}")
BUILDABLE = (shutil.which("gcc") is not None and (Path(sysconfig.get_paths()["include"]) / "Python.h").is_file()
             and os.environ.get("NEC_EXTENSION", "1").strip() != "0")


@pytest.mark.skipif(not BUILDABLE, reason="no gcc, no Python.h or NEC_EXTENSION=0: the ctypes path is expected")
def test_the_extension_is_used_where_it_can_be_built():
    """Not skipped when gcc and Python.h are there: a build error of c_extension.c fails here rather than
    skipping the comparisons below."""
    assert STATUS is not None and STATUS.used, STATUS


MOTIONS = {2: "XY", 3: "XY-YZ", 4: "XY-YZ-ZX"}


def complete_problem(m: int, n: int, seed: int):
    tr = scene(MOTIONS[m], points=n, seed=seed)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    init = linear_initialization(x).normalized()
    return x, D, select_constraints(x, essentials_of(init), D, constraint_pairs(m)).mask, init, None


def gap_problem(m: int, n: int, seed: int):
    tr = scene(MOTIONS[m], points=n, seed=seed)
    tr = Tracks(hide(tr.points, 0.25, seed), tr.K, tr.truth)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    init = initial_with_gaps(x, tr.visible)
    assert not tr.visible.all()
    return x, D, select_c(x, D, init, visible=tr.visible).mask, init, tr.visible


def on_both_paths(monkeypatch, call):
    """(ctypes result, extension result) of ``call()``, each with fresh plans of this thread; the
    extension's result checked to come from a plan with an extension Caller."""
    out = []
    for env in ("0", "1"):
        monkeypatch.setenv("NEC_EXTENSION", env)
        previous = c_marshal.swap_plans({})
        try:
            out.append(call())
            assert all((p.ext is None) == (env == "0") for p in c_marshal.plans().values())
        finally:
            c_marshal.swap_plans(previous)
    return out[0], out[1]


def raised(call) -> str:
    with pytest.raises(InputError) as err:
        call()
    assert "\n" not in str(err.value)
    return str(err.value)


@USED
@pytest.mark.parametrize("m,n,seed", [(2, 40, 31), (3, 30, 32), (4, 45, 33)])
@pytest.mark.parametrize("loss,scale", [("trivial", 1.0), ("huber", 2.0)])
@pytest.mark.parametrize("gaps", [False, True])
def test_solve_c_is_bit_for_bit_the_ctypes_path(monkeypatch, m, n, seed, loss, scale, gaps):
    x, D, mask, init, vis = (gap_problem if gaps else complete_problem)(m, n, seed)
    ref, got = on_both_paths(monkeypatch, lambda: solve_c(x, D, mask, init, None, loss, scale, visible=vis))
    assert_identical(got, ref)
    assert repr(got) == repr(ref) and pickle.dumps(got) == pickle.dumps(ref)


@USED
@pytest.mark.parametrize("m,n,seed", [(2, 40, 34), (3, 25, 35), (4, 20, 36)])
@pytest.mark.parametrize("path,newton_start", [("chart", None), ("kkt", "given")])
def test_solve_c_corrected_is_bit_for_bit_the_ctypes_path(monkeypatch, m, n, seed, path, newton_start):
    x, D, mask, init, _ = complete_problem(m, n, seed)
    ref, got = on_both_paths(monkeypatch, lambda: solve_c_corrected(x, D, mask, init, path=path,
                                                                    newton_start=newton_start))
    assert_identical(got, ref)
    (ref_r, ref_p), (got_r, got_p) = on_both_paths(
        monkeypatch, lambda: solve_c_corrected_projected(x, D, mask, init, path=path, newton_start=newton_start))
    assert_identical(got_r, ref_r)
    assert_identical(got_r, got)
    assert_same_projection(got_p, ref_p)
    assert got_p == got_p and repr(got_p) == repr(ref_p) and pickle.dumps(got_p) == pickle.dumps(ref_p)
    assert list(vars(got_p)) == list(vars(ref_p)) and got_p.chart == ref_p.chart


@USED
def test_results_are_indistinguishable_dataclasses():
    x, D, mask, init, _ = complete_problem(2, 30, 37)
    got = solve_c(x, D, mask, init)
    assert got == got and got.motion == got.motion  # the dataclasses' __eq__ (arrays: identity first)
    assert [f.name for f in dataclasses.fields(got)] == list(vars(got))
    assert list(vars(got.motion)) == ["rotations", "translations"]
    other = dataclasses.replace(got, value=1.0)
    assert type(other) is type(got) and other.value == 1.0 and other.motion is got.motion
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.value = 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.motion.rotations = None
    back = pickle.loads(pickle.dumps(got))
    assert_identical(back, got)
    assert_identical(copy.deepcopy(got), got)
    assert got.converged and got.gradient_norm == float(np.linalg.norm(got.gradient))
    assert all(type(r) is tuple and len(r) == 3 and all(type(v) is float for v in r) for r in got.history)
    for a in (got.motion.rotations, got.motion.translations, got.gradient, got.hessian, *got.eigen):
        assert a.flags.c_contiguous and a.flags.owndata and a.flags.writeable and a.dtype == np.float64


@USED
def test_the_non_finite_x_recall_and_other_layouts(monkeypatch):
    x, D, mask, init, _ = complete_problem(3, 20, 38)
    hole = x.copy()
    hole[3, 1] = np.nan
    ref, got = on_both_paths(monkeypatch, lambda: solve_c(hole, D, mask, init))
    assert np.isfinite(got.value) and np.isnan(hole[3, 1]).all()
    assert_identical(got, ref)
    turned = Motion.trusted(np.ascontiguousarray(init.rotations.transpose(0, 2, 1)).transpose(0, 2, 1),
                            init.translations[:, ::-1][:, ::-1])  # strided views: the Python copies
    for args in ((np.asfortranarray(x), D.reshape(3, 9), mask.ravel().tolist(), init),
                 (x.tolist(), D.tolist(), mask.astype(np.float32), init), (x, D, mask, turned),
                 (x, D.astype(">f8"), mask, init)):
        ref, got = on_both_paths(monkeypatch, lambda a=args: solve_c(*a))
        assert_identical(got, ref)
        assert_identical(got, solve_c(x, D, mask, init))
    vis = np.ones((20, 3), bool)
    vis[2, 0] = False
    before = hole.copy()
    for v in (vis, vis.astype(np.int64), np.asfortranarray(visibility_array(vis, 20, 3))):
        ref, got = on_both_paths(monkeypatch, lambda v=v: solve_c(hole, D, mask, init, visible=v))
        assert_identical(got, ref)
    # the extension reads the arrays in place: the zeroing of unseen / non-finite entries is the workspace's
    assert np.array_equal(hole, before, equal_nan=True) and np.isnan(hole[3, 1]).all()


@USED
def test_bad_input_raises_the_same_one_line_input_error(monkeypatch):
    x, D, mask, init, _ = complete_problem(3, 20, 39)
    two = complete_problem(2, 20, 39)[3]
    flat = Motion.trusted(init.rotations, np.zeros_like(init.translations))  # rc < 0: the C's message
    R = init.rotations.copy()
    R[0, 0, 0] = np.nan
    nan = Motion.trusted(R, init.translations)  # a NaN result: Motion() names it
    hole = x.copy()
    hole[4, 1, 0] = np.inf
    calls = [lambda: solve_c(x, D[:2], mask, init), lambda: solve_c(x, D, mask[:, :2], init),
             lambda: solve_c(x, D, mask, two), lambda: solve_c(x, D, mask, flat), lambda: solve_c(x, D, mask, nan),
             lambda: solve_c(x, D, mask, init, visible=np.ones((20, 2), bool)),
             lambda: solve_c_corrected(hole, D, mask, init), lambda: solve_c_corrected(x, D[:1], mask, init),
             lambda: solve_c_corrected_projected(hole, D, mask, init), lambda: solve_c_corrected(x, D, mask, flat),
             lambda: solve_c_corrected_projected(x, D, mask, flat), lambda: solve_c(x, D, mask, init, loss="l1"),
             lambda: solve_c_corrected(x[:0], D, mask[:0], init)]
    for call in calls:
        ref, got = on_both_paths(monkeypatch, lambda c=call: raised(c))
        assert got == ref and got
    assert "zero translation" in raised(lambda: solve_c(x, D, mask, flat))
    assert "NaN" in raised(lambda: solve_c(x, D, mask, nan))
    skew = Motion.trusted(2.0 * init.rotations, init.translations)
    odd = [lambda: solve_c(x, D, np.zeros_like(mask), init), lambda: solve_c(x, D, mask, skew),
           lambda: solve_c(x[:2], D, mask[:2], init), lambda: solve_c_corrected(x[:1], D, mask[:1], init),
           lambda: solve_c(x[:0], D, mask[:0], init),
           lambda: solve_c_corrected_projected(x, D, mask, nan)[0]]
    for call in odd:  # not errors of the C: the same results (NaN entries too: pickle holds the bits)
        ref, got = on_both_paths(monkeypatch, call)
        assert pickle.dumps(got) == pickle.dumps(ref) and repr(got) == repr(ref)


@USED
def test_threads_each_their_workspace_and_the_gil_released():
    problems = [complete_problem(2, 30, 40), gap_problem(3, 30, 41), complete_problem(4, 20, 42)]
    refs = [solve_c(*p[:4], visible=p[4]) for p in problems]
    corrected = [solve_c_corrected_projected(*p[:4]) for p in problems if p[4] is None]
    with ThreadPoolExecutor(3) as pool:
        got = list(pool.map(lambda k: solve_c(*problems[k % 3][:4], visible=problems[k % 3][4]), range(24)))
        got_c = list(pool.map(lambda k: solve_c_corrected_projected(*problems[2 * (k % 2)][:4]), range(8)))
    for k, r in enumerate(got):
        assert_identical(r, refs[k % 3])
    for k, (r, proj) in enumerate(got_c):
        assert_identical(r, corrected[k % 2][0])
        assert_same_projection(proj, corrected[k % 2][1])
    # the GIL released during the call: with a switch interval of 1000 s the waiting thread can run only
    # where the GIL is released on purpose, and it runs while this thread is in the C (before `done`); a
    # call of about 40 ms, up to 3 tries (a loaded machine may wake the thread late; with the GIL held
    # during the call every try sees done)
    x, D, mask, init, _ = complete_problem(4, 1500, 43)
    opt = NewtonOptions(max_iterations=60, decrement_rtol=0.0, decrement_atol=0.0, step_tol=0.0, stall_window=1000)
    solve_c(x, D, mask, init, opt)  # the plan made, the library loaded
    seen = []
    for _ in range(3):
        go, state = threading.Event(), {"done": False}
        waiter = threading.Thread(target=lambda g=go, s=state: (g.wait(), seen.append(s["done"])))
        waiter.start()
        interval = sys.getswitchinterval()
        sys.setswitchinterval(1000.0)
        try:
            go.set()
            solve_c(x, D, mask, init, opt)
            state["done"] = True
        finally:
            sys.setswitchinterval(interval)
        waiter.join()
        if not seen[-1]:
            break
    assert seen[-1] is False, seen


@USED
def test_a_second_call_takes_the_fast_path(monkeypatch):
    """A plan made before is found by its key without the conversion path (which would raise here)."""
    x, D, mask, init, _ = complete_problem(2, 30, 45)
    first, first_c, first_p = solve_c(x, D, mask, init), solve_c_corrected(x, D, mask, init), \
        solve_c_corrected_projected(x, D, mask, init)

    def boom(*args, **kwargs):
        raise AssertionError("the conversion path was taken")

    monkeypatch.setattr(generated_c, "np", types.SimpleNamespace(ndarray=np.ndarray, asarray=boom))
    monkeypatch.setattr(generated_corrected, "_newton", boom)
    assert_identical(solve_c(x, D, mask, init), first)
    assert_identical(solve_c_corrected(x, D, mask, init), first_c)
    res, proj = solve_c_corrected_projected(x, D, mask, init)
    assert_identical(res, first_p[0])
    assert_same_projection(proj, first_p[1])
    with pytest.raises(AssertionError):  # another shape: no plan yet
        solve_c(x[:20], D, mask[:20], init)


@USED
def test_large_workspaces_are_made_per_call(monkeypatch):
    x, D, mask, init, _ = complete_problem(2, 29, 44)
    ref = solve_c(x, D, mask, init)
    monkeypatch.setattr(c_marshal, "KEPT_WORKSPACE_DOUBLES", 100)
    for _ in range(2):
        assert_identical(solve_c(x, D, mask, init), ref)
        assert_identical(solve_c_corrected(x, D, mask, init), solve_c_corrected(x, D, mask, init))


def test_ctypes_when_the_extension_cannot_be_built(monkeypatch, tmp_path):
    monkeypatch.setenv("NEC_EXTENSION", "0")
    status = c_extension.extension_status()
    assert not status.used and status.reason == "NEC_EXTENSION=0"
    monkeypatch.delenv("NEC_EXTENSION")
    monkeypatch.setenv("NEC_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(sysconfig, "get_paths", lambda: {"include": str(tmp_path)})
    with pytest.raises(SolverError, match="Python.h not found"):
        c_build.build_extension(c_build.cflags())
    monkeypatch.undo()
    monkeypatch.setenv("NEC_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CC", "false")
    with pytest.raises(SolverError, match="compiling the CPython extension failed"):
        c_build.build_extension(("-O2",))
    module, reason = c_extension.load_extension()
    assert module is None and "compiling the CPython extension failed" in reason and "ctypes" in reason


def test_the_extension_key_follows_the_source_and_its_header(tmp_path, monkeypatch):
    """A change of c_extension_results.h (included by c_extension.c) gives another cache key, so that a stale
    build is never loaded; the header is where the source includes it, beside it."""
    assert all(h.parent == c_build.EXTENSION_SOURCE.parent and h.is_file() for h in c_build.EXTENSION_HEADERS)
    text = c_build.EXTENSION_SOURCE.read_text()
    assert all(f'#include "{h.name}"' in text for h in c_build.EXTENSION_HEADERS)
    before = c_build.extension_key(("-O3",))
    copies = []
    for h in c_build.EXTENSION_HEADERS:
        copies.append(tmp_path / h.name)
        copies[-1].write_bytes(h.read_bytes() + b"\n/* changed */\n")
    monkeypatch.setattr(c_build, "EXTENSION_HEADERS", tuple(copies))
    assert c_build.extension_key(("-O3",)) != before
