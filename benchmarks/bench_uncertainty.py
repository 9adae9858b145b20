"""MotionEstimate.uncertainty against a seeded Monte Carlo on fixed scenes (the larger check).

Run: python benchmarks/bench_uncertainty.py [--trials 500] [--scenes XX-YY,XY-YZ-ZX,XX-YY-ZX-YZ]
     [--points 20] [--noise-px 1] [--json FILE]
Per scene: one noise-free Table 6.1 scene (seed 7), then ``--trials`` fresh noise draws;
each trial's estimate carries its own predicted per-pair standard deviations (sigma
estimated from its F_n).  Compared: the mean of the predicted squared angles with the
mean of the observed squared errors against the truth, per rotation and translation
direction, and the mean estimated sigma^2 with the true noise variance.  The pass rule
is the Monte Carlo's own spread: |ratio - 1| within three standard errors of the
observed mean square plus 10% (the first-order approximation).  Exit status 1 if not.
The fast version (200 trials, one m = 3 scene) is tests/diagnostics/test_uncertainty.py;
both use nec_casadi.studies.uncertainty_trials.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from nec_casadi.studies.uncertainty_trials import monte_carlo, spread_ratios


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--scenes", default="XX-YY,XY-YZ-ZX,XX-YY-ZX-YZ")
    ap.add_argument("--points", type=int, default=20)
    ap.add_argument("--noise-px", type=float, default=1.0)
    ap.add_argument("--json")
    args = ap.parse_args()
    report, passed = [], True
    for motions in args.scenes.split(","):
        mc = monte_carlo(motions, args.points, args.noise_px, args.trials)
        obs, sig, m = mc.observed, mc.sigma, mc.m
        ms_p, ms_o = np.mean(mc.predicted**2, axis=0), np.mean(obs**2, axis=0)
        ratio, tol = spread_ratios(mc)
        ok = np.abs(ratio - 1) <= tol
        passed &= bool(np.all(ok))
        labels = [f"rotation {i + 1}" for i in range(m - 1)] + [f"translation {i + 1}" for i in range(m - 1)]
        print(f"{motions} (m = {m}), {len(obs)} of {args.trials} trials meaningful, {args.noise_px} px: "
              f"mean estimated sigma^2 {np.mean(sig**2):.4f} px^2 (true {args.noise_px**2:.4f})")
        print(f"  {'quantity':14} {'pred RMS':>9} {'obs RMS':>9} {'MS ratio':>9} {'tol':>6}")
        for lab, a, b, r, s, k in zip(labels, np.sqrt(ms_p), np.sqrt(ms_o), ratio, tol, ok):
            print(f"  {lab:14} {a:9.4f} {b:9.4f} {r:9.3f} {s:6.3f}{'' if k else '  FAIL'}")
        report.append({"motions": motions, "m": m, "trials": len(obs), "labels": labels,
                       "predicted_rms_deg": np.sqrt(ms_p).tolist(), "observed_rms_deg": np.sqrt(ms_o).tolist(),
                       "ms_ratio": ratio.tolist(), "tolerance": tol.tolist(),
                       "mean_sigma2": float(np.mean(sig**2))})
    print("all within tolerance:", "yes" if passed else "NO")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"scenes": report, "passed": passed}, f, indent=1)
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
