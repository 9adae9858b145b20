"""Compile and load the generated C library: one shared library per number of views and flags.

The library is built per number of views M (and compiler flags) with ``gcc -O3 -march=native``
into the user cache folder (``$NEC_CACHE_DIR``, else ``$XDG_CACHE_HOME/nec-casadi``, else
``~/.cache/nec-casadi``), keyed by a hash of the generator, its templates, the CasADi version and
(for -march=native) the CPU, so a change of any of them rebuilds.  The build writes to a temporary
name and renames, so concurrent first uses cannot load a half-written library.  :func:`load_library`
declares every entry point's signature (nec_casadi.backends.c_abi) once per process.

The CPython extension of the Newton calls (backends/c_extension.c, :func:`build_extension`) is built
and cached the same way, its key also holding the Python version and ABI tag and numpy's version
(nec_casadi.backends.c_extension loads it).

References: codegen/generate.py (the sources), codegen/templates/nec_solver.h (the entry points).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from functools import cache
from pathlib import Path

from nec_casadi.backends.c_abi import declare
from nec_casadi.errors import SolverError

# The cached library is built on the machine that runs it, so it targets that CPU
# (the cache key includes the CPU, see host_cpu); the generated Makefile for
# embedding stays portable (-O3).  NEC_CFLAGS overrides, e.g. NEC_CFLAGS=-O3.
DEFAULT_CFLAGS = ("-O3", "-march=native")


def cflags() -> tuple[str, ...]:
    """Compiler flags: env NEC_CFLAGS (e.g. "-O3") or DEFAULT_CFLAGS."""
    env = os.environ.get("NEC_CFLAGS")
    return tuple(env.split()) if env else DEFAULT_CFLAGS


@cache
def host_cpu() -> str:
    """The CPU model and feature flags (Linux /proc/cpuinfo), else platform's names.

    Part of the cache key of -march=native builds, so a cache folder shared by
    different machines never loads code built for another CPU.
    """
    import platform

    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        keep = [ln for ln in lines if ln.split(":")[0].strip() in ("model name", "flags", "Features", "CPU part")]
        seen = list(dict.fromkeys(keep))
        if seen:
            return "\n".join(seen)
    except OSError:
        pass
    return f"{platform.machine()} {platform.processor()}"


def cache_dir() -> Path:
    """Where compiled solvers are kept (env NEC_CACHE_DIR overrides)."""
    if os.environ.get("NEC_CACHE_DIR"):
        return Path(os.environ["NEC_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "nec-casadi"


def compiler() -> str:
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if not cc:
        raise SolverError("the C backend needs a C compiler (gcc) on PATH")
    return cc


def library_key(m: int, flags: tuple[str, ...]) -> str:
    """The cache key of the solver for ``m`` views (its folder is ``m{m}-{key}``): the number of views,
    the flags, the generator's source fingerprint, the CPU (-march=native).  Computed without building
    (``nec cache`` uses it to tell the current builds)."""
    from nec_casadi.codegen.generate import source_fingerprint

    native = "-march=native" in flags
    key = hashlib.sha256(repr((m, flags, source_fingerprint(), host_cpu() if native else "")).encode())
    return key.hexdigest()[:16]


TEMPORARY_PREFIX = "build-"  # a build's temporary folder inside its cache folder (c_cache prunes old ones)


def library_file(m: int) -> str:
    """The solver library's file name in its cache folder."""
    return f"libnec_m{m}.so"


def extension_file() -> str:
    """The CPython extension's file name in its cache folder."""
    return f"{EXTENSION_NAME}{sysconfig.get_config_var('EXT_SUFFIX') or '.so'}"


def temporary_build_dir(out: Path) -> Path:
    """A fresh temporary folder beside ``out`` (its cache folder made first) for compile_shared."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=TEMPORARY_PREFIX, dir=out.parent))
    except OSError as exc:
        raise SolverError(f"cannot create the C build folder {out.parent}: {exc.strerror or exc} (the cache "
                          f"folder {cache_dir()} comes from NEC_CACHE_DIR, else XDG_CACHE_HOME or "
                          "~/.cache: point NEC_CACHE_DIR at a writable folder)") from None


def build_library(m: int, flags: tuple[str, ...] = DEFAULT_CFLAGS) -> Path:
    """Generate and compile the solver for ``m`` views (cached); the .so path."""
    from nec_casadi.codegen.generate import LIBRARY_SOURCES, generate

    lib = cache_dir() / f"m{m}-{library_key(m, flags)}" / library_file(m)
    if lib.exists():
        return lib
    src = temporary_build_dir(lib)
    generate(m, src, command=f"nec_casadi.backends.c_build.build_library({m}, {flags!r})")
    if not compile_shared(lib, src, flags, ["-std=c99", "-fPIC", "-shared"],
                          [str(src / f) for f in LIBRARY_SOURCES], ["-lm"], "the C solver"):
        return build_library(m, portable(flags))
    return lib


def portable(flags: tuple[str, ...]) -> tuple[str, ...]:
    """``flags`` without -march=native (for a compiler that does not know it)."""
    return tuple(f for f in flags if f != "-march=native")


# The compiler's predefined macros of the vector extensions, widest first (vector_extension).
VECTOR_MACROS = (("__AVX512F__", "avx512f"), ("__AVX2__", "avx2"), ("__AVX__", "avx"), ("__SSE2__", "sse2"),
                 ("__ARM_NEON", "neon"))


def vector_extension(flags: tuple[str, ...]) -> str | None:
    """The widest vector extension that code built with ``flags`` uses ("avx512f", "avx2", "avx", "sse2", "neon",
    "none"), from the compiler's predefined macros (``cc -dM -E``); None without a compiler.  The C build's
    speed depends on it (docs/benchmarks.md, "The lane loops without AVX-512"), so ``nec bench`` records it."""
    try:
        proc = subprocess.run([compiler(), *flags, "-dM", "-E", "-x", "c", "-"], input="", capture_output=True,
                              text=True, timeout=30)
    except (SolverError, OSError, subprocess.SubprocessError):
        return None
    if proc.returncode != 0:
        return vector_extension(portable(flags)) if "-march=native" in flags else None
    defined = {line.split()[1] for line in proc.stdout.splitlines() if line.startswith("#define ")}
    return next((name for macro, name in VECTOR_MACROS if macro in defined), "none")


def compile_shared(out: Path, build_dir: Path, flags: tuple[str, ...], options: list[str], inputs: list[str],
                   libs: list[str], what: str) -> bool:
    """Compile ``inputs`` into the shared object ``out`` inside ``build_dir`` (then renamed, so that a
    concurrent first use never loads a half-written file; build_dir removed): True; False when it failed
    with -march=native (the caller builds portable code); SolverError naming ``what`` otherwise."""
    tmp = build_dir / out.name
    cmd = [compiler(), *flags, *options, "-o", str(tmp), *inputs, *libs]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode == 0:
        tmp.replace(out)
    shutil.rmtree(build_dir, ignore_errors=True)
    if proc.returncode == 0:
        return True
    if "-march=native" in flags:
        return False
    raise SolverError(f"compiling {what} failed: {proc.stderr.strip()[:400]}")


EXTENSION_SOURCE = Path(__file__).with_name("c_extension.c")
EXTENSION_HEADERS = (Path(__file__).with_name("c_extension_results.h"),)  # included by EXTENSION_SOURCE
EXTENSION_NAME = "nec_c_extension"  # PyInit_nec_c_extension


def extension_key(flags: tuple[str, ...]) -> str:
    """The cache key of the CPython extension: its source and the headers it includes, the flags, the CPU
    (-march=native), the Python version and ABI tag, numpy's version and headers."""

    import numpy as np

    native = "-march=native" in flags
    sources = (EXTENSION_SOURCE.read_bytes(), *(h.read_bytes() for h in EXTENSION_HEADERS))
    parts = (*sources, flags, host_cpu() if native else "", sys.version,
             sysconfig.get_config_var("EXT_SUFFIX"), sysconfig.get_config_var("SOABI"), np.__version__,
             np.get_include())
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:16]


def build_extension(flags: tuple[str, ...] = DEFAULT_CFLAGS) -> Path:
    """Compile the CPython extension (backends/c_extension.c) against this Python's and numpy's headers
    (cached as the library is); its path.  SolverError naming the reason when it cannot be built (no
    Python.h, no compiler, gcc failed).  References: docs/codegen.md, "The CPython extension"."""

    import numpy as np

    include = Path(sysconfig.get_paths()["include"])
    if not (include / "Python.h").is_file():
        raise SolverError(f"Python.h not found in {include} (install the Python development headers)")
    ext = cache_dir() / f"ext-{extension_key(flags)}" / extension_file()
    if ext.exists():
        return ext
    build_dir = temporary_build_dir(ext)
    link = ["-undefined", "dynamic_lookup"] if sys.platform == "darwin" else []
    if not compile_shared(ext, build_dir, flags, ["-fPIC", "-shared", f"-I{include}", f"-I{np.get_include()}"],
                          [str(EXTENSION_SOURCE)], [*link, "-lm"], "the CPython extension"):
        return build_extension(portable(flags))
    return ext


@cache
def load_library(m: int, flags: tuple[str, ...] = DEFAULT_CFLAGS) -> ctypes.CDLL:
    """The compiled solver for ``m`` views, every entry point's signature declared (c_abi), once."""
    return declare(ctypes.CDLL(str(build_library(m, flags))), m)  # every signature: c_abi.signatures
