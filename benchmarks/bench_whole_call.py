"""Where the whole ``estimate_motion(tracks, backend="c")`` call spends its time (issue 13 item 5).

    python benchmarks/bench_whole_call.py --m 6 --n 100 [--trials 10] [--repeats 2]   # profile
    python benchmarks/bench_whole_call.py [--base /tmp/base] [--out docs/bench_whole_call.json]

``--m`` without ``--base`` (or ``--profile``) profiles the call (cProfile, one BLAS thread) on the ``nec bench`` scenes
(``studies.bench.cases.simulated_case(m, n, 1.0, trials)``) and prints the share of each step.

The timing form times the call (no profiler) at (m, n) = (2, 100), (6, 100), (10, 100),
(10, 1000) (``--cases 6x100,10x1000`` or ``--m 6 --n 100`` for others), NEC_BLAS_THREADS=1 (the default), each trial
``--repeats`` times after a warm-up call, and splits it by stage with timing wrappers around
the stage functions of ``solvers.estimate``: initialization (``initial_motion``), selection
(``select`` and ``observability.reselect``), solves (``refine_corrected``, ``_solve_c``,
``riemannian_newton``), finalize (``finalize_estimate``: cheirality, notes, the degeneracy and
consistency verdicts), other (the rest: the corrected projection, notes).  Reported: the median
over trials of the per-trial median over repeats, per stage, and "non-solver" = whole - solves.
With ``--base`` (a directory holding another ``nec_casadi`` package, e.g. made by
``git archive <commit> nec_casadi | tar -x -C /tmp/base``) the same runs are made with it,
interleaved with this tree case by case in fresh processes (``--rounds`` rounds; the median and
the minimum over rounds are reported, and the median of the per-round ratios this tree / base).  Timings are noisy on a shared machine: compare
ratios of one run.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import platform
import pstats
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

PARTS = (  # (label, function name, file part or None)
    ("initialization (8-point, scales)", "initial_motion", None),
    ("selection (constraints.select)", "select", "constraints.py"),
    ("C solves (all)", "solve_c_corrected", None),
    ("", "solve_c_corrected_projected", None),
    ("", "solve_c", None),
    ("  second start (starts + solve)", "second_start_notes", None),
    ("finalize_estimate", "finalize_estimate", None),
    ("  degeneracy verdict (judge_degeneracy)", "judge_degeneracy", None),
    ("    pure-rotation Gauss-Newton", "rotation_only_residuals", None),
    ("", "rotation_only_residual", None),
    ("  pair consistency", "pair_consistency", None),
    ("uncertainty", "motion_uncertainty", None),
    ("to_json", "to_json", "estimate.py"),
)

STAGES = r'''
import json, sys, time
import numpy as np
from nec_casadi.studies.bench.cases import simulated_case, case_trials
import nec_casadi.solvers.estimate as est
import nec_casadi.diagnostics.observability as obs

clock = {}
now = time.perf_counter if sys.argv[4] == "wall" else time.process_time

def timed(stage, f):
    def wrapper(*args, **kw):
        t0 = now()
        try:
            return f(*args, **kw)
        finally:
            clock[stage] = clock.get(stage, 0.0) + now() - t0
    return wrapper

est.initial_motion = timed("initialization", est.initial_motion)
est.select = timed("selection", est.select)
obs.reselect = timed("selection", obs.reselect)
for name in ("refine_corrected", "_solve_c", "riemannian_newton"):
    setattr(est, name, timed("solves", getattr(est, name)))
est.finalize_estimate = timed("finalize", est.finalize_estimate)
cases, trials, reps = json.loads(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
out = {}
for m, n in cases:
    med = []
    for t in case_trials(simulated_case(m, n, 1.0, trials)):
        est.estimate_motion(t.tracks, backend="c")  # warm-up (compiled solver loaded)
        runs = []
        for _ in range(reps):
            clock.clear()
            t0 = now()
            est.estimate_motion(t.tracks, backend="c")
            whole = now() - t0
            run = {k: clock.get(k, 0.0) for k in ("initialization", "selection", "solves", "finalize")}
            run["other"] = whole - sum(run.values())
            run["whole"], run["non-solver"] = whole, whole - run["solves"]
            runs.append(run)
        med.append({k: float(np.median([r[k] for r in runs])) for k in runs[0]})
    out[f"m{m}_n{n}"] = {k: 1e3 * float(np.median([r[k] for r in med])) for k in med[0]}
print(json.dumps(out))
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


def stages(tree: Path, cases: list, trials: int, repeats: int, clock: str = "wall") -> dict:
    """Per-stage medians (ms) of each case, run with the nec_casadi of ``tree`` in a fresh process;
    ``clock`` "wall" (perf_counter) or "cpu" (process_time: the process's own CPU time, less
    sensitive to other processes on a loaded machine)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PYTHONPATH": str(tree),
                                                                         "NEC_BLAS_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", STAGES, json.dumps(cases), str(trials), str(repeats), clock],
                         capture_output=True, text=True, env=env, cwd="/")
    if out.returncode != 0:
        raise SystemExit(f"{tree} failed: {out.stderr.strip().splitlines()[-1]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def timing(cases: list, trials: int, repeats: int, base: Path | None, rounds: int, clock: str = "wall") -> dict:
    """Each case in its own fresh process per tree, the trees interleaved case by case in each round
    (so a change of the machine's load hits both); the per-round ratios give the ratio."""
    here = Path(__file__).resolve().parents[1]
    trees = {"this tree": here} if base is None else {"base": base, "this tree": here}
    runs: dict[str, dict[str, list[dict]]] = {name: {} for name in trees}
    load0, t0 = os.getloadavg()[0], time.time()
    for _ in range(rounds if base is not None else 1):
        for m, n in cases:
            for name, tree in trees.items():
                runs[name].setdefault(f"m{m}_n{n}", []).extend(stages(tree, [[m, n]], trials, repeats, clock).values())
    result: dict = {"machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                                "python": platform.python_version(), "numpy": np.__version__,
                                "load_average_1min_at_start": load0, "load_average_1min_at_end": os.getloadavg()[0],
                                "wall_time_s": round(time.time() - t0, 1)},
                    "protocol": {"trials": trials, "repeats": repeats, "rounds": rounds if base is not None else 1,
                                 "NEC_BLAS_THREADS": 1, "call": "estimate_motion(tracks, backend='c')",
                                 "clock": clock,
                                 "statistic": "per round: the median over trials of the median over repeats (ms); "
                                              "reported: the median and the minimum over rounds, and the median "
                                              "over rounds of the per-round ratio this tree / base"},
                    "trees": {name: str(tree) for name, tree in trees.items()}, "cases": {}}
    for m, n in cases:
        key = f"m{m}_n{n}"
        entry: dict = {}
        for name in trees:
            rs = runs[name][key]
            entry[name] = {k: round(float(np.median([r[k] for r in rs])), 3) for k in rs[0]}
            entry[f"{name} (minimum over rounds)"] = {k: round(float(np.min([r[k] for r in rs])), 3) for k in rs[0]}
        if base is not None:
            pairs = list(zip(runs["base"][key], runs["this tree"][key]))
            entry["ratio this tree / base"] = {k: round(float(np.median([t[k] / b[k] for b, t in pairs])), 3)
                                               for k in pairs[0][0] if all(b[k] > 0 for b, _ in pairs)}
        result["cases"][key] = entry
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--profile", action="store_true", help="cProfile breakdown of one case (--m, --n)")
    p.add_argument("--m", type=int, help="one case (with --n): profiled, or timed with --base")
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--cases", help="m x n list of the timing form (default 2x100,6x100,10x100,10x1000)")
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--base", type=Path, help="a directory holding another nec_casadi package (before/after)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--out", type=Path, help="write the timing JSON here")
    p.add_argument("--note", default="", help="recorded in the JSON (e.g. the commits compared)")
    p.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                   help="wall time, or the process's CPU time (steadier on a loaded machine)")
    args = p.parse_args(argv)
    if args.profile or (args.m is not None and args.base is None and args.cases is None):
        profile(6 if args.m is None else args.m, args.n, args.trials, args.repeats)
        return 0
    text = args.cases or (f"{args.m}x{args.n}" if args.m is not None else "2x100,6x100,10x100,10x1000")
    cases = [[int(v) for v in c.split("x")] for c in text.split(",")]
    result = timing(cases, args.trials, args.repeats, args.base, args.rounds, args.clock)
    result["note"] = args.note
    text = json.dumps(result, indent=1)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
