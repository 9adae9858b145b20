"""The pair-consistency note (diagnostics/consistency.py) on seeded scenes: wrong minima and false alarms.

    python benchmarks/bench_consistency.py [--wrong-seeds 300] [--generic-seeds 100] [--backend c]

Part 1: XX-YY-XY at 3 px, 20 points, seeds 0..N-1: every converged estimate with a
rotation error above 5 deg, its F_n against a solve started at the truth (higher: a wrong
local minimum; equal: the global minimum, the noise's error), the largest likelihood
ratio T of its pairs against the threshold, and whether the note is there.
Part 2: the generic cases of benchmarks/bench_degeneracy.py, seeds 0..M-1: converged
estimates with and without the note, split by rotation error (above 5 deg: wrong), the
largest T among the right ones, and the time of the check.
"""

from __future__ import annotations

import argparse
import collections
import time

import nec_casadi.diagnostics.degeneracy as degeneracy
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.errors import NecError
from nec_casadi.solvers.estimate import estimate_motion

GENERIC = [("XX-YY", 1, 1.0), ("XY-YY", 1, 1.0), ("XX-YY", 5, 1.0), ("ZZ-YY", 1, 1.0), ("XX-YY", 1, 0.3),
           ("XY-XY", 2, 1.0), ("XX-YY-XY", 3, 1.0)]
NOTE = "than those two views alone"


class Recorder:
    """Wraps pair_consistency: the last verdict and the time spent in it."""

    def __init__(self):
        self.inner, self.last, self.seconds = degeneracy.pair_consistency, None, 0.0

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        self.last = self.inner(*args, **kwargs)
        self.seconds += time.perf_counter() - t0
        return self.last


def max_statistic(verdict) -> float:
    return max((p.statistic for p in verdict.pairs), default=float("nan"))


def wrong_minima(seeds: int, backend: str, rec: Recorder) -> None:
    print("| seed | rotation errors (deg) | F_n | F_n from the truth | kind | max T / threshold | note |")
    print("|---|---|---|---|---|---|---|")
    for seed in range(seeds):
        tr = simulate(SceneSpec(motions="XX-YY-XY", points=20, noise_px=3.0, seed=seed))
        try:
            est = estimate_motion(tr, backend=backend)
        except NecError:
            continue
        if not est.converged or max(est.errors["rotation_deg"]) <= 5:
            continue
        verdict = rec.last
        truth = estimate_motion(tr, initial=tr.truth, backend=backend)
        kind = "local minimum" if truth.objective < 0.99 * est.objective else "global minimum"
        rot = " ".join(f"{v:.1f}" for v in est.errors["rotation_deg"])
        thr = verdict.pairs[0].threshold if verdict.pairs else float("nan")
        print(f"| {seed} | {rot} | {est.objective:.0f} | {truth.objective:.0f} | {kind} | "
              f"{max_statistic(verdict):.1f} / {thr:.1f} | {'yes' if any(NOTE in n for n in est.notes) else 'no'} |",
              flush=True)


def generic(seeds: int, backend: str, rec: Recorder) -> None:
    for motions, noise, ratio in GENERIC:
        counts: collections.Counter = collections.Counter()
        worst, calls, t0 = 0.0, 0, rec.seconds
        for seed in range(seeds):
            tr = simulate(SceneSpec(motions=motions, points=20, noise_px=noise, tr_ratio=ratio, seed=seed))
            try:
                est = estimate_motion(tr, backend=backend)
            except NecError:
                continue
            calls += 1
            if not est.converged:
                continue
            wrong = max(est.errors["rotation_deg"]) > 5
            noted = any(NOTE in n for n in est.notes)
            counts[("wrong" if wrong else "right", "noted" if noted else "no note")] += 1
            if not wrong and rec.last is not None and rec.last.pairs:
                worst = max(worst, max_statistic(rec.last))
        ms = 1e3 * (rec.seconds - t0) / max(calls, 1)
        print(f"{motions:9s} {noise:g} px T/R {ratio:g}: {dict(counts)}; max T of the right ones {worst:.1f}; "
              f"check {ms:.2f} ms per call", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--wrong-seeds", type=int, default=300)
    p.add_argument("--generic-seeds", type=int, default=100)
    p.add_argument("--backend", default="c")
    args = p.parse_args(argv)
    rec = Recorder()
    degeneracy.pair_consistency = rec
    wrong_minima(args.wrong_seeds, args.backend, rec)
    generic(args.generic_seeds, args.backend, rec)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
