"""The pair-consistency test (diagnostics/consistency.py) in numpy and with the generated C scores.

    python benchmarks/bench_c_pair_scores.py [--json docs/bench_c_pair_scores.json] [--repeats 30]

Per (m, n) in (6, 100), (10, 100), (10, 1000), on the bench trial of ``simulated_case(m, n, 1.0, 1)``
(seed 0): the arguments ``estimate_motion(tracks, backend="c")`` passes to ``pair_consistency``
are recorded, then ``pair_consistency(..., backend="python")`` and ``backend="c"`` are timed
(microseconds, best CPU time over the repeats, calls interleaved: benchmarks/bench_codegen.interleaved)
and their verdicts compared (status, notes, largest relative difference of the statistics).  The
whole call ``estimate_motion(tracks, backend="c")`` is timed the same way with the test's backend
forced to "python" (before) and "c" (after).  One BLAS thread (NEC_BLAS_THREADS default).
References: paper eq. 4.17.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_codegen import interleaved  # noqa: E402

import nec_casadi.diagnostics.degeneracy as degeneracy  # noqa: E402
from nec_casadi.diagnostics.consistency import pair_consistency  # noqa: E402
from nec_casadi.solvers.estimate import estimate_motion  # noqa: E402
from nec_casadi.studies.bench.cases import case_trials, simulated_case  # noqa: E402

CASES = ((6, 100), (10, 100), (10, 1000))


class Forced:
    """degeneracy.pair_consistency with its backend forced (and its last arguments kept)."""

    def __init__(self, backend: str | None):
        self.backend, self.args = backend, None

    def __call__(self, *args):
        self.args = args[:-1]  # the call passes the backend last, positionally
        return pair_consistency(*self.args, self.backend or args[-1])


def whole_call(tracks, backend: str):
    """estimate_motion(tracks, backend="c") with the consistency test on ``backend``."""
    degeneracy.pair_consistency = Forced(backend)
    try:
        return estimate_motion(tracks, backend="c")
    finally:
        degeneracy.pair_consistency = pair_consistency


def one_case(m: int, n: int, repeats: int) -> dict:
    tracks = case_trials(simulated_case(m, n, 1.0, 1))[0].tracks
    rec = Forced(None)
    degeneracy.pair_consistency = rec
    try:
        estimate_motion(tracks, backend="c")
    finally:
        degeneracy.pair_consistency = pair_consistency
    args = rec.args
    best = interleaved({"python": lambda: pair_consistency(*args, "python"),
                        "c": lambda: pair_consistency(*args, "c")}, repeats)
    py, c = best["python"][2], best["c"][2]
    stat = max((abs(a.statistic - b.statistic) / max(abs(a.statistic), 1e-300) for a, b in zip(py.pairs, c.pairs)),
               default=0.0)
    whole = interleaved({"before": lambda: whole_call(tracks, "python"), "after": lambda: whole_call(tracks, "c")},
                        max(3, repeats // 3))
    same = whole["before"][2].status == whole["after"][2].status and np.allclose(
        whole["before"][2].motion.rotations, whole["after"][2].motion.rotations, atol=1e-12)
    return {
        "m": m, "n": n, "python_us": 1e6 * best["python"][0], "c_us": 1e6 * best["c"][0],
        "python_over_c": best["python"][0] / best["c"][0],
        "same_verdict": py.status == c.status and py.notes == c.notes and len(py.pairs) == len(c.pairs),
        "status": c.status, "max_statistic_rel_diff": stat,
        "whole_call_before_ms": 1e3 * whole["before"][0], "whole_call_after_ms": 1e3 * whole["after"][0],
        "whole_call_before_over_after": whole["before"][0] / whole["after"][0], "whole_call_same_estimate": bool(same),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args()
    rows = []
    print("| m | n | python (us) | C (us) | python / C | same verdict | max rel. diff T | whole call before / after (ms) |")
    print("|---|---|---|---|---|---|---|---|")
    for m, n in CASES:
        r = one_case(m, n, args.repeats)
        rows.append(r)
        print(f"| {m} | {n} | {r['python_us']:.0f} | {r['c_us']:.0f} | {r['python_over_c']:.1f} | {r['same_verdict']} | "
              f"{r['max_statistic_rel_diff']:.1e} | {r['whole_call_before_ms']:.2f} / {r['whole_call_after_ms']:.2f} |",
              flush=True)
    if args.json:
        doc = {"command": "python benchmarks/bench_c_pair_scores.py --json " + str(args.json), "repeats": args.repeats,
               "rows": rows}
        args.json.write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
