"""The chart evaluation of the corrected cost in C (nec_chart.c) against its KKT path and pycolmap BA.

    python benchmarks/bench_chart_c.py [--trials 5] [--repeats 3] [--json out.json]

One ``run_benchmark`` (the machinery of ``nec bench``) on m6_n100_1px, m10_n100_1px and
m10_n1000_1px with the methods ``nec_c_corrected_solver`` (path "chart", the default),
the same solve with ``path="kkt"`` (every point by its KKT system) and ``pycolmap_ba``;
then, per trial, the iterations and status of both C solves and, at their results, how many
points took the chart and how many KKT points were stuck.  Prints the time ratios.
References: paper eq. 4.3-4.4; Section 5.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

from nec_casadi.backends.generated_corrected import CCorrectedCost, solve_c_corrected
from nec_casadi.studies.bench import METHODS, full_cases, ours, run_benchmark
from nec_casadi.studies.bench.cases import case_trials
from nec_casadi.studies.bench.run import Method

CASES = ("m6_n100_1px", "m10_n100_1px", "m10_n1000_1px")


def kkt_solve(prepared: tuple):
    """Timed: ``solve_c_corrected(..., path="kkt")``."""
    return solve_c_corrected(*prepared, path="kkt")


KKT = Method("nec_c_corrected_solver_kkt", ours.nec_c_available, kkt_solve,
             "nec_c_corrected_solver with path='kkt' (every point by its KKT system)",
             prepare=ours.nec_c_solver_prepare, finish=ours.nec_c_solver_finish)


def path_counts(case) -> dict:
    """Iterations, statuses, chart points and stuck points of both paths over the case's trials."""
    out = {}
    for path in ("chart", "kkt"):
        its, status, charted, stuck = [], Counter(), 0, 0
        for trial in case_trials(case):
            x, D, mask, start = ours.nec_c_solver_prepare(trial)
            res = solve_c_corrected(x, D, mask, start, path=path)
            cost = CCorrectedCost(x, D, mask, path=path)
            proj = cost.project(res.motion)
            its.append(res.iterations)
            status[str(res.status)] += 1
            charted += int(cost.charted.sum())
            stuck += proj.stuck
        out[path] = {"iterations": its, "status": dict(status), "chart_points": charted, "stuck_points": stuck}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    cases = [c for c in full_cases(args.trials) if c.name in CASES]
    methods = [m for m in METHODS if m.name == "nec_c_corrected_solver"] + [KKT]
    methods += [m for m in METHODS if m.name == "pycolmap_ba"]
    doc = run_benchmark(cases, methods, repeats=args.repeats)
    doc["paths"] = {c.name: path_counts(c) for c in cases}
    times = {(r["case"], r["method"]): r["time_s_median"] for r in doc["results"]}
    for c in cases:
        chart, kkt = times[(c.name, "nec_c_corrected_solver")], times[(c.name, KKT.name)]
        ba = times.get((c.name, "pycolmap_ba"))
        line = {"case": c.name, "chart_s": chart, "kkt_s": kkt, "kkt/chart": round(kkt / chart, 2)}
        if ba:
            line |= {"pycolmap_ba_s": ba, "chart/ba": round(chart / ba, 2), "kkt/ba": round(kkt / ba, 2)}
        print(json.dumps(line), json.dumps(doc["paths"][c.name]))
    if args.json:
        args.json.write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
