"""The two-view solver built for other vector extensions gives the native build's motions.

The m = 2 library has code paths by target: 8-point F_n blocks with AVX-512 or AVX2 (two registers per
quantity), 4-point blocks otherwise; the lane loops vectorized by NEC_LANE_MATH_BEGIN without AVX-512
(docs/benchmarks.md, "The lane loops without AVX-512").  A test run exercises only its machine's, so this one
builds the library for AVX2 (when the CPU has it) and for the portable -O3 (SSE2 on x86-64) and solves seeded
scenes with each: the same status and iterations, the motion within 1e-9 of the native build's (the sums'
rounding differs between targets), both estimators.  The builds are cached in NEC_CACHE_DIR (about 10 s each
the first time).  References: paper eq. 4.3-4.4, 4.18.
"""

from __future__ import annotations

import ctypes
import platform
import shutil
from pathlib import Path

import numpy as np
import pytest

from nec_casadi.backends import generated_corrected as gcor
from nec_casadi.backends.c_abi import declare
from nec_casadi.backends.c_build import build_library, cflags
from nec_casadi.studies.bench import ours
from nec_casadi.studies.bench.cases import case_trials, simulated_case


def cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    return {f for line in text.splitlines() if line.startswith("flags") for f in line.split(":", 1)[1].split()}


X86 = platform.machine() in ("x86_64", "AMD64")
BUILDS = {"portable": ("-O3",), "avx2": ("-O3", "-march=native", "-mno-avx512f")}
pytestmark = [pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="needs a C compiler"),
              pytest.mark.skipif(not X86, reason="x86-64 targets")]


@pytest.fixture(scope="module")
def trials():
    return case_trials(simulated_case(2, 100, 1.0, 4))


def solve_on(lib, prepared, newton_start: str | None):
    """solve_c_corrected with the library look-up replaced (its plans are kept per look-up function)."""
    orig = gcor.corrected_library
    gcor.corrected_library = lambda m, lib=lib: lib
    try:
        return gcor.solve_c_corrected(*prepared, newton_start=newton_start)
    finally:
        gcor.corrected_library = orig


@pytest.mark.parametrize("build", sorted(BUILDS))
@pytest.mark.parametrize("newton_start", ["fn", "given"])
def test_a_build_for_another_target_gives_the_native_motions(build, newton_start, trials):
    if build == "avx2" and "avx2" not in cpu_flags():
        pytest.skip("the CPU has no AVX2")
    native = declare(ctypes.CDLL(str(build_library(2, cflags()))), 2)
    other = declare(ctypes.CDLL(str(build_library(2, BUILDS[build]))), 2)
    for t in trials:
        p = ours.nec_c_corrected_solver_prepare(t)
        a, b = solve_on(native, p, newton_start), solve_on(other, p, newton_start)
        assert a.status == b.status and a.iterations == b.iterations
        assert np.abs(a.motion.rotations - b.motion.rotations).max() < 1e-9
        assert np.abs(a.motion.translations - b.motion.translations).max() < 1e-9
        assert abs(a.value - b.value) <= 1e-9 * abs(a.value)
