"""What a timed call of ``nec bench`` touches: the cache lines of code and data it fetches, counted by callgrind.

    python benchmarks/footprint_cold.py [--case m2_n100_1px] [--methods nec_c_corrected_solver,poselib_trivial]
        [--trials 10] [--l1i 65536] [--l2 2097152] [--sweep MB | --warm] [--json out.json] [--keep DIR]

The timing of a short call on a shared machine is noisy and drifts with the machine's phases (docs/benchmarks.md,
twelfth and thirteenth sessions); the number of cache lines the call fetches is not.  Each method runs as ``nec bench``
runs it (studies/bench/run.py: per trial, its untimed prepare, the timed call, its untimed finish; twice per
trial, after three warm-up calls) in a child process under ``valgrind --tool=callgrind --cache-sim=yes`` with a
simulated L1 (``--l1i`` code, 48 KB data) and a last level of ``--l2`` bytes (this machine's L2: 2 MB); events are
collected only inside the timed call (it is made through a ctypes callback, and callgrind collects within
``_CallPythonObject``), the caches are simulated throughout, so that the untimed work between the calls evicts
what it evicts.  ``--sweep MB`` writes that much memory before each timed call as well (a colder machine: with
4 MB every line of the call is fetched from beyond the simulated L2); ``--warm`` makes the calls back to back
(every trial prepared first, no finish): what the untimed work adds is the difference.

Reported per call, for each method and each shared object (our solver library, the extension, CPython,
numpy, libc, PoseLib's module, ...): instructions, L1 code-line misses, L1 data-line misses (read, write),
last-level misses (code, data read, data write).

valgrind 3.19 does not decode AVX-512, so our solver is built here for x86-64-v3 (AVX2, FMA) in a temporary
cache folder; its code is about the size of the -march=native build's.  A run takes a few minutes (the
imports under valgrind); the methods run two at a time.

References: paper eq. 4.3-4.4, 4.18 (the solvers measured); docs/benchmarks.md (the measured figures).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

EVENTS = ("Ir", "I1mr", "D1mr", "D1mw", "ILmr", "DLmr", "DLmw")
VALGRIND_CFLAGS = "-O3 -march=x86-64-v3"  # valgrind 3.19 decodes AVX2 and FMA, not AVX-512
CALLS_PER_TRIAL = 2
WARMUP = 3


def die(message: str) -> None:
    """One line on stderr, exit status 2 (bad input or a missing tool)."""
    print(f"footprint_cold: {message}", file=sys.stderr)
    raise SystemExit(2)


def child(method_name: str, case_name: str, trials: int, sweep_mb: float, warm: bool = False) -> None:
    """Under valgrind: the method's calls as nec bench makes them, each timed call inside a ctypes callback;
    ``warm``: every trial prepared first, then the calls back to back (no untimed work between them)."""
    import numpy as np

    from nec_casadi.studies.bench.cases import case_trials, cases_by_name
    from nec_casadi.studies.bench.run import METHODS
    from nec_casadi.studies.bench.threads import limit_threads

    limit_threads(1)
    method = next(m for m in METHODS if m.name == method_name)
    known = cases_by_name(max(trials, WARMUP))
    if case_name not in known:
        die(f"unknown case {case_name} (known: {', '.join(known)})")
    cases = case_trials(known[case_name])[:trials]
    sweep = np.zeros(int(sweep_mb * 2**20) // 8)
    for t in cases[:WARMUP]:
        method.call(t)
    slot: list = [None, None]

    def timed() -> None:
        slot[1] = method.solve(slot[0])

    callback = ctypes.CFUNCTYPE(None)(timed)
    prepared = [method.prepare(t) if method.prepare else t for t in cases] if warm else None
    for i, t in enumerate(cases):
        for _ in range(CALLS_PER_TRIAL):
            slot[0] = prepared[i] if warm else method.prepare(t) if method.prepare else t
            if sweep.size:
                sweep += 1.0
            callback()
            if method.finish and not warm:
                method.finish(t, slot[1])


def per_object(annotated: str) -> dict:
    """callgrind_annotate's per-function rows summed by shared object: {object: [events in EVENTS order]}."""
    out: dict = defaultdict(lambda: [0] * len(EVENTS))
    for line in annotated.splitlines():
        if "[" not in line or not re.match(r"\s*[\d,]", line):
            continue
        numbers = re.findall(r"([\d,]+|\.)(?:\s+\([^)]*\))?\s", line.split(":", 1)[0] + " ")
        if len(numbers) < len(EVENTS):
            continue
        obj = line.rsplit("[", 1)[1].split("]")[0].rsplit("/", 1)[-1]
        for i, v in enumerate(numbers[:len(EVENTS)]):
            out[obj][i] += 0 if v == "." else int(v.replace(",", ""))
    return dict(out)


def measure(method: str, args, env: dict, work: Path) -> dict:
    """One method under callgrind: per call, the events in total and by shared object."""
    out = work / f"{method}.callgrind"
    cmd = ["valgrind", "--tool=callgrind", "--cache-sim=yes", f"--I1={args.l1i},8,64", "--D1=49152,12,64",
           f"--LL={args.l2},16,64", "--toggle-collect=_CallPythonObject", f"--callgrind-out-file={out}",
           sys.executable, __file__, "--child", method, "--case", args.case, "--trials", str(args.trials),
           "--sweep", str(args.sweep), *(["--warm"] if args.warm else [])]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0 or not out.exists():
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        die(f"{method} failed under valgrind (exit {proc.returncode}): {last[-300:]}")
    ann = subprocess.run(["callgrind_annotate", f"--show={','.join(EVENTS)}", "--threshold=100", str(out)],
                         capture_output=True, text=True, check=True).stdout
    calls = args.trials * CALLS_PER_TRIAL
    objects = {k: {e: round(v[i] / calls, 1) for i, e in enumerate(EVENTS)} for k, v in per_object(ann).items()}
    total = {e: round(sum(o[e] for o in objects.values()), 1) for e in EVENTS}
    return {"per_call": total, "objects": dict(sorted(objects.items(), key=lambda kv: -kv[1]["I1mr"]))}


def table(results: dict) -> str:
    rows = ["| method | object | instructions | L1 code lines | L1 data lines (read, write) | L2 lines (code, read, write) |",
            "|---|---|---|---|---|---|"]
    for method, r in results.items():
        for obj, v in [("all", r["per_call"])] + [(k, o) for k, o in r["objects"].items() if o["I1mr"] >= 5]:
            rows.append(f"| {method} | {obj[:40]} | {v['Ir']:.0f} | {v['I1mr']:.0f} | {v['D1mr']:.0f}, {v['D1mw']:.0f} "
                        f"| {v['ILmr']:.0f}, {v['DLmr']:.0f}, {v['DLmw']:.0f} |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", default="m2_n100_1px")
    ap.add_argument("--methods", default="nec_c_solver,nec_c_corrected_solver,poselib_trivial")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--l1i", type=int, default=65536, help="simulated L1 code cache, bytes")
    ap.add_argument("--l2", type=int, default=2097152, help="simulated last level (this machine's L2), bytes")
    ap.add_argument("--sweep", type=float, default=0.0, metavar="MB", help="memory written before each timed call")
    ap.add_argument("--warm", action="store_true", help="every trial prepared first, then the calls back to back")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--keep", type=Path, help="copy the callgrind files here (callgrind_annotate reads them)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child, args.case, args.trials, args.sweep, args.warm)
        return
    from nec_casadi.studies.bench.run import METHOD_NAMES

    names = [n.strip() for n in args.methods.split(",") if n.strip()]
    unknown = [n for n in names if n not in METHOD_NAMES]
    if unknown or not names:
        die(f"unknown method {', '.join(unknown) or '(none given)'} "
                         f"(known: {', '.join(METHOD_NAMES)})")
    for tool in ("valgrind", "callgrind_annotate"):
        if shutil.which(tool) is None:
            die(f"needs {tool} (not found on PATH)")
    with tempfile.TemporaryDirectory(prefix="nec-footprint-") as tmp:
        env = dict(os.environ, NEC_CACHE_DIR=str(Path(tmp) / "cache"), NEC_CFLAGS=VALGRIND_CFLAGS)
        subprocess.run([sys.executable, __file__, "--child", names[0], "--case", args.case,
                        "--trials", "1"], env=env, check=True)  # builds the libraries outside valgrind
        with ThreadPoolExecutor(2) as pool:
            found = dict(zip(names, pool.map(lambda m: measure(m, args, env, Path(tmp)), names)))
        if args.keep:
            args.keep.mkdir(parents=True, exist_ok=True)
            for m in names:
                shutil.copy(Path(tmp) / f"{m}.callgrind", args.keep / f"{m}.callgrind")
    doc = {"case": args.case, "trials": args.trials, "calls_per_trial": CALLS_PER_TRIAL, "l1i": args.l1i,
           "l2": args.l2, "sweep_mb": args.sweep, "warm": args.warm, "cflags": VALGRIND_CFLAGS, "methods": found}
    print(table(found))
    if args.json:
        args.json.write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
