"""Predicted versus Monte Carlo spread of the F_n motion estimate (Table 6.1).

Run: python benchmarks/bench_covariance.py [--trials 200] [--motions XX-YY] [--json FILE]
Per seeded trial (20 points, 1 px, T/R 1, 20 deg): Riemannian Newton on F_n, then
the covariance 8 sigma^2 H^-1 of nec_casadi/diagnostics.py with sigma estimated
from the residual.  Compares the RMS of the predicted standard deviations with
the RMS of the actual errors against the truth, per rotation angle (deg),
translation direction (deg) and log relative scale.  The issue's criterion:
every ratio within 25% of 1.  Exit status 1 if not.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.diagnostics.observability import sensitivity_report
from nec_casadi.geometry import motion_errors, relative_scales
from nec_casadi.solvers.estimate import estimate_motion


def trial(motions: str, seed: int, noise: float):
    tr = simulate(SceneSpec(motions=motions, points=20, noise_px=noise, seed=seed))
    est = estimate_motion(tr)
    if not est.converged:
        return None
    rep = sensitivity_report(est.hessian, est.objective, int(est.selection.mask.sum()), est.motion)
    e = motion_errors(est.motion.rotations, est.motion.translations, tr.truth.rotations, tr.truth.translations)
    ds = np.log(relative_scales(est.motion.translations)) - np.log(relative_scales(tr.truth.translations))
    pred = np.concatenate([rep.rotation_deg, rep.translation_deg, rep.scale])
    obs = np.concatenate([e["rotation_deg"], e["translation_deg"], ds])
    return pred, obs, rep.sigma


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--motions", default="XX-YY")
    ap.add_argument("--noise-px", type=float, default=1.0)
    ap.add_argument("--json")
    args = ap.parse_args()
    res = [trial(args.motions, 1000 + s, args.noise_px) for s in range(args.trials)]
    ok = [r for r in res if r is not None]
    pred = np.array([r[0] for r in ok])
    obs = np.array([r[1] for r in ok])
    p = np.sqrt(np.mean(pred**2, axis=0))
    o = np.sqrt(np.mean(obs**2, axis=0))
    m = len(args.motions.split("-")) + 1
    labels = ([f"rotation {i + 1} (deg)" for i in range(m - 1)] + [f"translation {i + 1} (deg)" for i in range(m - 1)]
              + [f"log scale {i + 2}/{i + 1}" for i in range(m - 2)])
    print(f"{args.motions}, {args.trials} trials ({len(ok)} converged), {args.noise_px} px; "
          f"mean estimated sigma {np.mean([r[2] for r in ok]):.3f} px")
    print(f"{'quantity':24} {'predicted':>10} {'observed':>10} {'ratio':>7}")
    for lab, a, b in zip(labels, p, o):
        print(f"{lab:24} {a:10.4f} {b:10.4f} {a / b:7.3f}")
    ratio = p / o
    passed = bool(np.all(np.abs(ratio - 1) <= 0.25))
    print("within 25%:", "yes" if passed else "NO")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"motions": args.motions, "trials": args.trials, "converged": len(ok),
                       "labels": labels, "predicted": p.tolist(), "observed": o.tolist(),
                       "ratio": ratio.tolist(), "within_25_percent": passed}, f, indent=1)
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
