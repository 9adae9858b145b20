"""The BLAS thread count during an estimate: one thread by default.

Every dense matrix of an estimate is small (the motion's 6m-7 tangent coordinates, one
point's KKT system), and a multithreaded BLAS spends more on waking its threads than on
the arithmetic: numpy's eigh of a 53 x 53 matrix (m = 10) takes 0.30 ms with one OpenBLAS
thread and 30 ms with two on a busy 2-core machine; the whole m = 10 estimate_motion call
falls from 213 to 48 ms there (benchmarks: docs/benchmarks.md).  So the public entry
points run with the BLAS limited to ``NEC_BLAS_THREADS`` threads (default 1; 0 leaves the
BLAS as it is), restored afterwards, through threadpoolctl.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from contextlib import contextmanager
from typing import TypeVar

from nec_casadi.errors import InputError

F = TypeVar("F", bound=Callable)
_controllers: list | None = None


def blas_thread_limit() -> int:
    """The limit from ``NEC_BLAS_THREADS`` (default 1; 0: no limit)."""
    raw = os.environ.get("NEC_BLAS_THREADS", "1").strip()
    try:
        value = int(raw)
    except ValueError:
        raise InputError(f"NEC_BLAS_THREADS must be a non-negative integer, got {raw!r}") from None
    if value < 0:
        raise InputError(f"NEC_BLAS_THREADS must be a non-negative integer, got {raw!r}")
    return value


def blas_controllers() -> list:
    """threadpoolctl's controllers of the loaded BLAS libraries (found once, after numpy has loaded its BLAS)."""
    global _controllers
    if _controllers is None:
        from threadpoolctl import ThreadpoolController

        _controllers = [c for c in ThreadpoolController().lib_controllers if c.user_api == "blas"]
    return _controllers


@contextmanager
def limited_blas(threads: int | None = None):
    """Run the block with the BLAS limited to ``threads`` (default: blas_thread_limit()), restored after.

    What ``threadpoolctl.ThreadpoolController().limit(limits=threads, user_api="blas")`` does, by each
    library's get/set calls (a few us; the controller's limit() reads every library's info, ~20 us a call).
    """
    threads = blas_thread_limit() if threads is None else threads
    if threads == 0:
        yield
        return
    libs = blas_controllers()
    before = [c.get_num_threads() for c in libs]
    for c, b in zip(libs, before):
        if b != threads:
            c.set_num_threads(threads)
    try:
        yield
    finally:
        for c, b in zip(libs, before):
            if b is not None and b != threads:
                c.set_num_threads(b)


def single_threaded_blas(func: F) -> F:
    """Decorator: ``func`` runs under :func:`limited_blas`."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with limited_blas():
            return func(*args, **kwargs)

    return wrapper  # type: ignore[return-value]
