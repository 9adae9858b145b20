"""Where the whole ``estimate_motion(tracks, backend="c")`` call spends its time (issue 13 item 5).

    python benchmarks/bench_whole_call.py --m 6 --n 100 [--trials 10] [--repeats 2]
    python benchmarks/bench_whole_call.py --m 6 --n 100 --base /tmp/base   # A/B against another tree

The first form profiles the call (cProfile, one BLAS thread) on the ``nec bench`` scenes
(``studies.bench.cases.simulated_case(m, n, 1.0, trials)``) and prints the share of each
step: initialization, selection, C solves (and the second start of the degeneracy check),
the degeneracy verdict, uncertainty, notes, JSON.  The second form times the call with this
tree and with ``--base`` (a directory holding another ``nec_casadi`` package, e.g. made by
``git archive <commit> nec_casadi | tar -x -C /tmp/base``), interleaved in fresh processes,
and prints the median of per-trial medians of each and their ratio.  Timings are noisy on a
shared machine: compare ratios of one run.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import subprocess
import sys
from pathlib import Path

import numpy as np

PARTS = (  # (label, function name, file part or None)
    ("initialization (8-point, scales)", "initial_motion", None),
    ("selection (constraints.select)", "select", "constraints.py"),
    ("C solves (all)", "solve_c", None),
    ("  second start (starts + solve)", "second_start_notes", None),
    ("cheirality sign and notes", "orient_by_cheirality", None),
    ("", "cheirality_notes", None),
    ("degeneracy verdict (judge_degeneracy)", "judge_degeneracy", None),
    ("  pure-rotation Gauss-Newton", "rotation_only_residual", None),
    ("sensitivity reports (verdict + uncertainty)", "sensitivity_report", "observability"),
    ("uncertainty", "motion_uncertainty", None),
    ("to_json", "to_json", "estimate.py"),
)

TIMER = r'''
import sys, time, json
import numpy as np
from nec_casadi.studies.bench.threads import limit_threads
limit_threads(1)
from nec_casadi.studies.bench.cases import simulated_case, case_trials
from nec_casadi.solvers.estimate import estimate_motion
m, n, trials, reps = map(int, sys.argv[1:5])
tr = case_trials(simulated_case(m, n, 1.0, trials))
for t in tr: estimate_motion(t.tracks, backend="c").to_json()
med = []
for t in tr:
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter(); estimate_motion(t.tracks, backend="c").to_json(); ts.append(time.perf_counter() - t0)
    med.append(np.median(ts))
print(json.dumps(float(np.median(med))))
'''


def profile(m: int, n: int, trials: int, repeats: int) -> None:
    from nec_casadi.solvers.estimate import estimate_motion
    from nec_casadi.studies.bench.cases import case_trials, simulated_case
    from nec_casadi.studies.bench.threads import limit_threads

    limit_threads(1)
    tracks = [t.tracks for t in case_trials(simulated_case(m, n, 1.0, trials))]
    for tr in tracks:
        estimate_motion(tr, backend="c").to_json()
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(repeats):
        for tr in tracks:
            estimate_motion(tr, backend="c").to_json()
    prof.disable()
    stats = pstats.Stats(prof).stats

    def cum(name: str, file: str | None) -> float:
        return sum(v[3] for k, v in stats.items() if k[2] == name and (file is None or file in k[0]))

    calls = repeats * len(tracks)
    whole = cum("estimate_motion", "estimate.py")
    second = sum(v[1] for k, v in stats.items() if k[2] == "second_start_notes")
    print(f"(m, n) = ({m}, {n}): {calls} calls, {whole / calls * 1e3:.2f} ms per call under the profiler; "
          f"second start run in {second} of {calls}")
    label_time: dict[str, float] = {}
    last = ""
    for label, name, file in PARTS:
        last = label or last
        label_time[last] = label_time.get(last, 0.0) + cum(name, file)
    for label, t in label_time.items():
        print(f"  {label:46s} {t / calls * 1e3:8.3f} ms {100 * t / whole:5.1f} %")


def ab(m: int, n: int, trials: int, repeats: int, base: Path, rounds: int) -> None:
    here = Path(__file__).resolve().parents[1]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"OPENBLAS_NUM_THREADS": "1"}
    res: dict[str, list[float]] = {"base": [], "this tree": []}
    for _ in range(rounds):
        for name, path in (("base", base), ("this tree", here)):
            out = subprocess.run([sys.executable, "-c", TIMER, str(m), str(n), str(trials), str(repeats)],
                                 capture_output=True, text=True, env=env | {"PYTHONPATH": str(path)}, cwd="/")
            if out.returncode != 0:
                raise SystemExit(f"{name} failed: {out.stderr.strip().splitlines()[-1]}")
            res[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
    b, t = float(np.median(res["base"])), float(np.median(res["this tree"]))
    print(f"(m, n) = ({m}, {n}): base {b * 1e3:.2f} ms, this tree {t * 1e3:.2f} ms, ratio {t / b:.2f} "
          f"(rounds: base {[round(v * 1e3, 2) for v in res['base']]}, "
          f"this tree {[round(v * 1e3, 2) for v in res['this tree']]})")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--m", type=int, default=2)
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--base", type=Path, help="a directory holding another nec_casadi package (A/B timing)")
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args(argv)
    if args.base is not None:
        ab(args.m, args.n, args.trials, args.repeats, args.base, args.rounds)
    else:
        profile(args.m, args.n, args.trials, args.repeats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
