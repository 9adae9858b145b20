"""The corrected estimator in C (nec_corrected.c) against F_n in C and pycolmap BA, CPU time.

    python benchmarks/bench_corrected_c.py [--json out.json] [--repeats 5]

Per (m, n) in (3, 100), (6, 100), (10, 1000), on the bench trial of ``simulated_case(m, n, 1.0)``
(seed 0, its shared start, the inputs of ``nec_c_solver``): one evaluation with gradient and
Hessian (``CCorrectedCost.evaluate`` vs ``CNormalizedEpipolarCost.evaluate``; per point), the
value alone (projection only), and the whole C solves ``solve_c_corrected`` / ``solve_c`` with
their iterations, and pycolmap's bundle adjustment from the same start when pycolmap is
installed.  Calls interleaved (bench_codegen.interleaved), best CPU time of the repeats, so the
ratios hold on a shared machine.  References: paper eq. 4.3-4.4; Section 5.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_codegen import interleaved  # noqa: E402

from nec_casadi.backends.generated_c import CNormalizedEpipolarCost, solve_c  # noqa: E402
from nec_casadi.backends.generated_corrected import CCorrectedCost, solve_c_corrected  # noqa: E402
from nec_casadi.studies.bench import ours, peers  # noqa: E402
from nec_casadi.studies.bench.cases import case_trials, simulated_case  # noqa: E402

CASES = ((3, 100), (6, 100), (10, 1000))


def one_case(m: int, n: int, repeats: int) -> dict:
    trial = case_trials(simulated_case(m, n, 1.0, 1))[0]
    x, D, mask, start = prep = ours.nec_c_solver_prepare(trial)
    cc, cf = CCorrectedCost(x, D, mask), CNormalizedEpipolarCost(x, D, mask)
    fns = {
        "corrected_evaluate": lambda: cc.evaluate(start),
        "corrected_value": lambda: cc.value(start),
        "fn_evaluate": lambda: cf.evaluate(start),
        "corrected_solve": lambda: solve_c_corrected(*prep),
        "fn_solve": lambda: solve_c(*prep),
    }
    if peers.pycolmap_available() is None:
        fns["pycolmap_ba"] = lambda: peers.pycolmap_bundle(trial)
    best = interleaved(fns, repeats)
    row = {"m": m, "n": n, **{f"{k}_cpu_s": v[0] for k, v in best.items()}}
    row["corrected_iterations"] = best["corrected_solve"][2].iterations
    row["fn_iterations"] = best["fn_solve"][2].iterations
    row["corrected_us_per_point"] = 1e6 * row["corrected_evaluate_cpu_s"] / n
    row["fn_us_per_point"] = 1e6 * row["fn_evaluate_cpu_s"] / n
    if "pycolmap_ba_cpu_s" in row:
        row["corrected_solve_over_pycolmap"] = row["corrected_solve_cpu_s"] / row["pycolmap_ba_cpu_s"]
    row["corrected_solve_over_fn_solve"] = row["corrected_solve_cpu_s"] / row["fn_solve_cpu_s"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    rows = [one_case(m, n, args.repeats) for m, n in CASES]
    for r in rows:
        print(json.dumps({k: (round(v, 6) if isinstance(v, float) else v) for k, v in r.items()}))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
