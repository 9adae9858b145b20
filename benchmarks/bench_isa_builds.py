"""The two-view corrected C solve built for other instruction sets, against PoseLib alone.

    python benchmarks/bench_isa_builds.py [--rounds 7] [--flags "-O3 -march=native" --flags "-O3" ...]
                                          [--old-dir DIR] [--json out.json]

The issue 13 targets are measured on the machine at hand, which has AVX-512; a user's machine may have AVX2
only (most laptops and desktops, AMD before Zen 4) or be served the portable build (``-O3``, SSE2: the generated
``codegen/gen`` Makefile's default, and what ``c_build`` falls back to when ``-march=native`` fails).  This
script builds the m = 2 library with each flag set (``c_build.build_library``, cached) and times the C Newton of
the corrected estimator alone (``nec_corrected_newton_path`` through ctypes on a loaded workspace:
``bench_corrected_m2.raw_call``) on the 20 trials of ``simulated_case(2, 100, 1.0, 20)`` (the bench's
m2_n100_1px, its shared start, the inputs of ``ours.nec_c_corrected_solver_prepare``), interleaved with PoseLib's
``refine_relative_pose`` (TRIVIAL loss, the same start; PoseLib's wheel is one build for every machine).

Warm: ``bench_corrected_m2.best_times`` (per round and trial, 20 calls in a row; the best round per trial, the
mean over the trials), the methods interleaved trial by trial.
Cold: every call right after a 500 us pure-Python spin (the state between the calls of ``nec bench``), the
median.  ``--old-dir DIR``: also time ``DIR/<name>.so`` for every flag set, with ``<name>`` the flag set's
label (native, avx2, sse2 or its flags joined by "_"), e.g. libraries built from another revision's worktree
(that the two give the same bits is benchmarks/compare_c_bits.py's check, not this script's).  Measured: docs/benchmarks.md, "The lane loops without AVX-512 (sixteenth session)".
References: paper eq. 4.3-4.4, 4.16 (the passes), 5.10-5.15.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import time
from pathlib import Path

import numpy as np
from bench_corrected_m2 import (  # this folder (the script's own, first on sys.path)
    best_times,
    raw_call,
)

from nec_casadi.backends.c_abi import declare
from nec_casadi.backends.c_build import build_library
from nec_casadi.studies.bench import ours, peers
from nec_casadi.studies.bench.cases import case_trials, simulated_case
from nec_casadi.studies.bench.threads import limit_threads, restore_threads

DEFAULT_FLAGS = ("-O3 -march=native", "-O3 -march=native -mno-avx512f", "-O3")
LABELS = {"-O3 -march=native": "native", "-O3 -march=native -mno-avx512f": "avx2", "-O3": "sse2"}
SPIN_US = 500.0  # the pure-Python pause before a cold call


def label(flags: str) -> str:
    return LABELS.get(flags, "_".join(f.lstrip("-") for f in flags.split()))


def spin(us: float) -> None:
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < us * 1e-6:
        pass


def cold_time(calls: list, rounds: int) -> float:
    times = []
    for _ in range(rounds):
        for c in calls:
            spin(SPIN_US)
            t0 = time.perf_counter()
            c()
            times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--flags", action="append", default=[], help="a compiler flag set (repeatable)")
    ap.add_argument("--old-dir", type=Path, help="also time DIR/<label>.so for every flag set")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    flag_sets = args.flags or list(DEFAULT_FLAGS)
    threads = limit_threads(1)
    trials = case_trials(simulated_case(2, 100, 1.0, 20))
    prepared = [ours.nec_c_corrected_solver_prepare(t) for t in trials]
    libs = {}
    for flags in flag_sets:
        libs[label(flags)] = declare(ctypes.CDLL(str(build_library(2, tuple(flags.split())))), 2)
        if args.old_dir:
            libs[f"old_{label(flags)}"] = declare(ctypes.CDLL(str(args.old_dir / f"{label(flags)}.so")), 2)
    calls = {name: [raw_call(lib, p) for p in prepared] for name, lib in libs.items()}
    pq = [peers.poselib_prepare(t) for t in trials]
    calls["poselib"] = [lambda q=q: peers.poselib_refine_prepared(q) for q in pq]
    warm = best_times(calls, args.rounds)
    cold = {k: cold_time(v, args.rounds) for k, v in calls.items()}
    restore_threads(threads)
    row = {"flags": {label(f): f for f in flag_sets}}
    row.update({f"warm_{k}_us": round(v * 1e6, 2) for k, v in warm.items()})
    row.update({f"cold_{k}_us": round(v * 1e6, 2) for k, v in cold.items()})
    row.update({f"warm_{k}_over_poselib": round(v / warm["poselib"], 3) for k, v in warm.items() if k != "poselib"})
    row.update({f"cold_{k}_over_poselib": round(v / cold["poselib"], 3) for k, v in cold.items() if k != "poselib"})
    print(json.dumps(row))
    if args.json:
        args.json.write_text(json.dumps(row, indent=1) + "\n")


if __name__ == "__main__":
    main()
