"""The linear initialization: Python (``linear_initialization``) against the generated C (``initialize_c``).

    python benchmarks/bench_c_initialization.py [--trials 10] [--repeats 30] [--clock cpu] [--out docs/bench_c_initialization.json]

On the ``nec bench`` scenes (``studies.bench.cases.simulated_case(m, n, 1.0, trials)``, the
calibrated complete tracks of each seeded trial) at (m, n) = (2, 100), (6, 100), (10, 100),
(10, 1000) (``--cases 6x100,10x1000`` for others), one BLAS thread: per trial, after a warm-up
call of each, ``--repeats`` calls of the two interleaved (so a change of the machine's load hits
both); reported per case the median over trials of the per-trial median (us) of each, the median
of the per-trial ratios Python / C, the minima over all calls (the least disturbed by other
processes) and their ratio, and the largest difference of their motions (rotations and
translations; tests/codegen/test_initialize_c.py holds it below 1e-9).  Timings are noisy on a
shared machine: compare the ratios of one run.

References: paper Section 6.1 (the 8-point initialization, scales by triangulation).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from nec_casadi.backends.generated_initialization import initialize_c
from nec_casadi.solvers.initialization import linear_initialization
from nec_casadi.studies.bench.cases import case_trials, simulated_case
from nec_casadi.studies.bench.threads import limit_threads

DEFAULT_CASES = "2x100,6x100,10x100,10x1000"


def time_pair(x: np.ndarray, repeats: int, now=time.perf_counter) -> tuple[float, float, float, float, float]:
    """(Python us, C us, largest motion difference, Python minimum us, C minimum us) of one trial: medians
    and minima over ``repeats`` interleaved calls timed by ``now``."""
    py, c = linear_initialization(x), initialize_c(x)
    if c is None:
        raise SystemExit("the C initialization deferred to the Python on a bench scene")
    diff = max(float(np.abs(py.rotations - c.rotations).max()), float(np.abs(py.translations - c.translations).max()))
    tp, tc = [], []
    for _ in range(repeats):
        t0 = now()
        linear_initialization(x)
        t1 = now()
        initialize_c(x)
        t2 = now()
        tp.append(t1 - t0)
        tc.append(t2 - t1)
    return 1e6 * float(np.median(tp)), 1e6 * float(np.median(tc)), diff, 1e6 * min(tp), 1e6 * min(tc)


def run(cases: list[tuple[int, int]], trials: int, repeats: int, clock: str = "wall") -> dict:
    """The JSON of the benchmark (machine, protocol, one entry per case); ``clock`` "wall"
    (perf_counter) or "cpu" (process_time: the process's own CPU time, steadier on a loaded machine)."""
    now = time.perf_counter if clock == "wall" else time.process_time
    limit_threads(1)
    load0, t0 = os.getloadavg()[0], time.time()
    out: dict = {"cases": {}}
    for m, n in cases:
        rows = [time_pair(t.x, repeats, now) for t in case_trials(simulated_case(m, n, 1.0, trials))]
        py, c, diff, py_min, c_min = (np.array(v) for v in zip(*rows))
        out["cases"][f"m{m}_n{n}"] = {
            "python_us": round(float(np.median(py)), 1), "c_us": round(float(np.median(c)), 1),
            "ratio_python_over_c": round(float(np.median(py / c)), 2),
            "python_us_minimum": round(float(py_min.min()), 1), "c_us_minimum": round(float(c_min.min()), 1),
            "ratio_of_minima": round(float(py_min.min() / c_min.min()), 2),
            "max_motion_difference": float(diff.max()),
        }
    out["machine"] = {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                      "python": platform.python_version(), "numpy": np.__version__,
                      "load_average_1min_at_start": load0, "load_average_1min_at_end": os.getloadavg()[0],
                      "wall_time_s": round(time.time() - t0, 1)}
    out["protocol"] = {"trials": trials, "repeats": repeats, "threads": 1, "clock": clock,
                       "calls": "linear_initialization(x) and initialize_c(x), interleaved",
                       "statistic": "median over trials of the per-trial median over repeats (us); ratio: median "
                                    "over trials of the per-trial ratio; minimum: over every call of the case"}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", default=DEFAULT_CASES, help=f"m x n list (default {DEFAULT_CASES})")
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--out", type=Path, help="write the JSON here")
    p.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                   help="wall time, or the process's CPU time (steadier on a loaded machine)")
    args = p.parse_args(argv)
    cases = [tuple(int(v) for v in c.split("x")) for c in args.cases.split(",")]
    text = json.dumps(run(cases, args.trials, args.repeats, args.clock), indent=1)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
