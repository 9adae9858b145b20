"""c_build.vector_extension: the widest vector extension of a C build, which ``nec bench`` records beside its
ratios (docs/benchmarks.md, "The lane loops without AVX-512")."""

from __future__ import annotations

import platform
import shutil

import pytest

from nec_casadi.backends import c_build
from nec_casadi.studies.bench.run import machine

X86 = platform.machine() in ("x86_64", "AMD64")
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@needs_gcc
@pytest.mark.skipif(not X86, reason="x86-64 flags")
@pytest.mark.parametrize(("flags", "expected"), [
    (("-O3",), "sse2"),  # the portable build: x86-64's baseline
    (("-O3", "-mavx"), "avx"),
    (("-O3", "-mavx2", "-mfma"), "avx2"),
    (("-O3", "-mavx512f"), "avx512f"),
])
def test_vector_extension_of_flags(flags, expected):
    assert c_build.vector_extension(flags) == expected


@needs_gcc
def test_vector_extension_of_bad_flags_or_no_compiler(monkeypatch):
    assert c_build.vector_extension(("-O3", "-mno-such-flag-here")) is None
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert c_build.vector_extension(("-O3",)) is None


@needs_gcc
def test_bench_machine_records_the_build(monkeypatch):
    monkeypatch.setenv("NEC_CFLAGS", "-O3")
    info = machine()["c_build"]
    assert info["flags"] == "-O3"
    if X86:
        assert info["vector_extension"] == "sse2"
    else:
        assert info["vector_extension"] in ("neon", "none")
