"""What tracks with gaps cost each backend and estimator (the corrected estimator's C: the chart of the seen views).

    python benchmarks/bench_gaps_backend.py [--fraction 0.2] [--repeats 3] [--json out.json]

Table 6.1 scenes (1 px, n = 100, m = 3 and 5, seed 3); "gaps": each observation beyond the first two views
dropped with probability ``--fraction`` (seeded), so every track keeps at least two views.  Per (tracks,
estimator, backend) the best of ``--repeats`` ``estimate_motion`` calls (from the tracks, after one warm-up),
its iterations, and whether the corrected estimator ran in Python (its note).  Measured in the eighteenth
session before and after the C took gaps: docs/codegen.md, "Tracks with gaps and the C backend".

References: paper eq. 4.3-4.4, 4.18 (the two estimators); Section 7 (real tracks have gaps).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.studies.bench.threads import limit_threads

CASES = ((3, "XX-YY"), (5, "XX-YY-ZX-YZ"))


def with_gaps(tr: Tracks, fraction: float, seed: int = 0) -> Tracks:
    """``tr`` with each observation beyond the first two views dropped with probability ``fraction``."""
    pts = tr.points.copy()
    gap = np.random.default_rng(seed).random(pts.shape[:2]) < fraction
    gap[:, :2] = False
    pts[gap] = np.nan
    return Tracks(pts, tr.K, tr.truth)


def timed(tracks: Tracks, estimator: str, backend: str, repeats: int) -> dict:
    est = estimate_motion(tracks, backend=backend, estimator=estimator)  # warm-up (builds the C library)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        est = estimate_motion(tracks, backend=backend, estimator=estimator)
        best = min(best, time.perf_counter() - t0)
    return {"ms": round(1e3 * best, 2), "iterations": est.iterations, "status": est.status,
            "ran_in_python": any("ran in Python" in n for n in est.notes)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fraction", type=float, default=0.2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    limit_threads(1)
    rows = []
    print(f"{'m':>2} {'tracks':9} {'estimator':10} {'backend':8} {'ms':>8} {'it':>3}  note")
    for m, motions in CASES:
        tr = simulate(SceneSpec(motions=motions, points=100, noise_px=1.0, seed=3))
        for label, tracks in (("complete", tr), ("gaps", with_gaps(tr, args.fraction))):
            for estimator in ("corrected", "fn"):
                for backend in ("c", "python"):
                    r = {"m": m, "tracks": label, "estimator": estimator, "backend": backend,
                         **timed(tracks, estimator, backend, args.repeats)}
                    rows.append(r)
                    note = "ran in Python" if r["ran_in_python"] else ""
                    print(f"{m:>2} {label:9} {estimator:10} {backend:8} {r['ms']:>8.2f} {r['iterations']:>3}  {note}")
    if args.json:
        args.json.write_text(json.dumps({"fraction": args.fraction, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
