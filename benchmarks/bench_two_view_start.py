"""The two-view start of the corrected points (start="measured" against "triangulated"), m = 2.

    python benchmarks/bench_two_view_start.py [--json out.json] [--trials 10] [--repeats 5]

Speed: on the bench trials of ``simulated_case(2, 100, 1.0, trials)`` (the inputs of
``nec_c_corrected_solver``), the CPU time of one C evaluation with gradient and Hessian and of the
whole C solve ``solve_c_corrected`` with each start, and PoseLib's ``refine_relative_pose``
(TRIVIAL loss, the same start: the bench's ``poselib_trivial``), interleaved
(bench_codegen.interleaved), best of the repeats, the median over the trials of the ratios.
Minima: per scene family (1 px and 3 px, forward motion with the epipole in the image, a small
baseline; 10 seeds, 100 points), the terms of every point with both starts (KKT path, C) at the
true motion and at motions 0.01-0.3 rad away along seeded random directions: how many points the
measured start leaves to the chart (the fallback, chart path), and how many end at a lower / higher term than the
triangulated start (a different stationary point of the point's (4.3)-(4.4)); and the solves from
the 8-point start: the largest motion difference and the iterations.
References: paper eq. 4.3-4.4, 4.16; docs/optimality.md "The two-view start".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_codegen import interleaved  # noqa: E402

from nec_casadi.backends.generated_corrected import CCorrectedCost, solve_c_corrected  # noqa: E402
from nec_casadi.data.scenes import SceneSpec, simulate  # noqa: E402
from nec_casadi.data.tracks import noise_metric  # noqa: E402
from nec_casadi.solvers.estimate import initial_motion  # noqa: E402
from nec_casadi.solvers.manifold import MotionManifold  # noqa: E402
from nec_casadi.studies.bench import ours, peers  # noqa: E402
from nec_casadi.studies.bench.cases import case_trials, simulated_case  # noqa: E402

FAMILIES = {
    "generic_1px": dict(motions="XY", noise_px=1.0),
    "generic_3px": dict(motions="XY", noise_px=3.0),
    "forward_3px": dict(motions="ZX", noise_px=3.0),
    "small_baseline_3px": dict(motions="ZY", noise_px=3.0, tr_ratio=0.02),
}
STEPS = (0.0, 0.01, 0.03, 0.1, 0.3)
STARTS = ("triangulated", "measured")


def trial_calls(trial) -> dict:
    """The timed calls of one trial: PoseLib, and per start one C evaluation and one C solve."""
    x, D, mask, start = ours.nec_c_corrected_solver_prepare(trial)
    fns = {"poselib_trivial": lambda: peers.poselib_refine(trial, start)}
    for s in STARTS:
        cost = CCorrectedCost(x, D, mask, start=s)
        fns[f"evaluate_{s}"] = lambda c=cost: c.evaluate(start)
        fns[f"solve_{s}"] = lambda s=s: solve_c_corrected(x, D, mask, start, start=s)
    return fns


def speed(trials: int, repeats: int) -> dict:
    rows = []
    for trial in case_trials(simulated_case(2, 100, 1.0, trials)):
        best = interleaved(trial_calls(trial), repeats)
        row = {k: v[0] for k, v in best.items()}
        row["iterations"] = {s: best[f"solve_{s}"][2].iterations for s in STARTS}
        rows.append(row)
    med = {k: float(np.median([r[k] for r in rows])) for k in rows[0] if k != "iterations"}
    ratio = {f"solve_{s}_over_poselib": float(np.median([r[f"solve_{s}"] / r["poselib_trivial"] for r in rows]))
             for s in STARTS}
    return {"median_cpu_s": med, **ratio, "iterations": [r["iterations"] for r in rows]}


def minima(seeds: int = 10, directions: int = 4) -> dict:
    manifold = MotionManifold(2)
    out = {}
    for name, kw in FAMILIES.items():
        counts = {step: {"points": 0, "fallback_to_chart": 0, "lower": 0, "higher": 0} for step in STEPS}
        dmot, dit = 0.0, []
        for seed in range(seeds):
            tr = simulate(SceneSpec(points=100, seed=seed, **kw))
            x, D, mask = tr.calibrated(), noise_metric(tr.K, tr.m), np.ones((100, 1))
            costs = {s: CCorrectedCost(x, D, mask, path="kkt", start=s) for s in STARTS}
            chart = CCorrectedCost(x, D, mask, start="measured")  # a point the measured start leaves: charted
            init = initial_motion(x, tr.visible).normalized()
            res = {s: solve_c_corrected(x, D, mask, init, start=s) for s in STARTS}
            dmot = max(dmot, float(np.abs(res["measured"].motion.rotations - res["triangulated"].motion.rotations).max()))
            dit.append(res["measured"].iterations - res["triangulated"].iterations)
            rng = np.random.default_rng(seed)
            for step in STEPS:
                for _ in range(directions if step else 1):
                    mot = tr.truth.normalized()
                    if step:
                        mot = manifold.exp(mot, manifold.random_tangent_vector(mot, rng), step)
                    ta, tb = (costs[s].terms(mot) for s in STARTS)
                    d = (tb - ta) / np.maximum(ta, np.median(ta))
                    c = counts[step]
                    c["points"] += ta.size
                    c["lower"] += int((d < -1e-9).sum())
                    c["higher"] += int((d > 1e-9).sum())
                    chart.evaluate(mot)
                    c["fallback_to_chart"] += int(chart.charted.sum())
        out[name] = {"steps_rad": {str(k): v for k, v in counts.items()}, "solve_rotation_diff_max": dmot,
                     "iterations_measured_minus_triangulated": [min(dit), max(dit)]}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    report = {"speed_m2_n100_1px": speed(args.trials, args.repeats), "minima": minima()}
    print(json.dumps(report, indent=1))
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
