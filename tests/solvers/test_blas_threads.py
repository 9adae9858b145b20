"""estimate_motion runs with the BLAS limited to NEC_BLAS_THREADS threads (default 1), restored after."""

import subprocess
import sys

import pytest
from threadpoolctl import threadpool_info

from nec_casadi.backends import blas_threads
from nec_casadi.errors import InputError
from nec_casadi.solvers import estimate
from tests.conftest import scene


def _blas_threads() -> list[int]:
    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


def test_estimate_runs_single_threaded_and_restores(monkeypatch):
    seen = []
    original = estimate._estimate_once

    def spy(*args, **kwargs):
        seen.append(_blas_threads())
        return original(*args, **kwargs)

    monkeypatch.setattr(estimate, "_estimate_once", spy)
    before = _blas_threads()
    est = estimate.estimate_motion(scene("XX-YY", points=30, noise=1.0, seed=2))
    assert str(est.status).startswith("converged")
    assert seen and all(t == [1] * len(before) for t in seen)
    assert _blas_threads() == before


def test_zero_leaves_the_blas_alone(monkeypatch):
    monkeypatch.setenv("NEC_BLAS_THREADS", "0")
    before = _blas_threads()
    with blas_threads.limited_blas():
        assert _blas_threads() == before


@pytest.mark.parametrize("raw", ["two", "-1", "1.5"])
def test_bad_value_is_an_input_error(monkeypatch, raw):
    monkeypatch.setenv("NEC_BLAS_THREADS", raw)
    with pytest.raises(InputError, match="NEC_BLAS_THREADS"):
        blas_threads.blas_thread_limit()


def test_cli_bad_value_exits_2_with_one_line(tmp_path):
    env = {"NEC_BLAS_THREADS": "many", "PATH": "/usr/bin:/bin"}
    proc = subprocess.run([sys.executable, "-m", "nec_casadi.cli.main", "demo"], capture_output=True,
                          text=True, env=env, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "NEC_BLAS_THREADS" in lines[0], proc.stderr


def test_bad_value_is_an_input_error_on_the_two_view_c_path(monkeypatch):
    """The one-call C estimate at m = 2 uses no BLAS, yet a bad NEC_BLAS_THREADS is reported there too."""
    tracks = scene("XX", points=40, noise=1.0, seed=1)
    assert estimate.estimate_motion(tracks, backend="c").converged
    monkeypatch.setenv("NEC_BLAS_THREADS", "two")
    with pytest.raises(InputError, match="NEC_BLAS_THREADS"):
        estimate.estimate_motion(tracks, backend="c")
