"""judge_degeneracy with the pure-rotation test in C (nec_rotation_only.c) against numpy, CPU time.

    python benchmarks/bench_c_rotation_only.py [--json docs/bench_c_rotation_only.json] [--repeats 30]

Per (m, n) in (2, 100), (6, 100), (10, 100), (10, 1000), on the bench trial of
``simulated_case(m, n, 1.0, 1)`` (seed 0): the inputs judge_degeneracy gets from
``estimate_motion(tracks, backend="c")``, then, interleaved (bench_codegen.interleaved, best CPU
time of the repeats, one BLAS thread as in the estimate):

- ``judge_python_us`` / ``judge_c_us``: ``judge_degeneracy(..., backend="python" / "c")``;
- ``rotation_only_python_us`` / ``rotation_only_c_us``: the pure-rotation fits alone
  (degeneracy.rotation_only_python / rotation_only_c on the same plans);
- ``estimate_before_ms`` / ``estimate_after_ms``: the whole ``estimate_motion(tracks, backend="c")``
  with judge_degeneracy forced to its numpy path (before) and as it is (after);
- ``pycolmap_ba_ms``: pycolmap's bundle adjustment from the bench's shared start, when installed.

Also checks that both judge paths give the same verdicts.  References: paper Section 6.1.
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
from nec_casadi.backends.blas_threads import limited_blas  # noqa: E402
from nec_casadi.data.tracks import noise_metric  # noqa: E402
from nec_casadi.diagnostics.observability import noise_sigma  # noqa: E402
from nec_casadi.solvers.estimate import estimate_motion  # noqa: E402
from nec_casadi.studies.bench import peers  # noqa: E402
from nec_casadi.studies.bench.cases import case_trials, simulated_case  # noqa: E402

CASES = ((2, 100), (6, 100), (10, 100), (10, 1000))
JUDGE = degeneracy.judge_degeneracy


def judge_inputs(tracks) -> tuple:
    """The arguments judge_degeneracy gets inside estimate_motion(tracks, backend="c")."""
    est = estimate_motion(tracks, backend="c")
    metric = "pixel" if tracks.K is not None else "calibrated"
    D = noise_metric(tracks.K, tracks.m, metric)
    return (tracks.calibrated(), tracks.visible, tracks.K, metric, est.objective, est.selection.mask, est.motion,
            est.hessian, est.converged, D)


def python_judge(*args, **kwargs):
    """judge_degeneracy on its numpy path whatever the backend (the "before" of the estimate)."""
    kwargs.pop("backend", None)
    return JUDGE(*args[:10], **kwargs, backend="python")


def estimate_before(tracks):
    degeneracy.judge_degeneracy = python_judge
    try:
        return estimate_motion(tracks, backend="c")
    finally:
        degeneracy.judge_degeneracy = JUDGE


def one_case(m: int, n: int, repeats: int) -> dict:
    trial = case_trials(simulated_case(m, n, 1.0, 1))[0]
    tracks = trial.tracks
    args = judge_inputs(tracks)
    x, vis, _, _, objective, mask, _, _, _, D = args
    sigma, dof = noise_sigma(objective, int(np.sum(mask)), m)
    plans = degeneracy.pair_plans(vis, mask, dof)
    stops = [thr * dof_r * sigma**2 for *_, thr, dof_r in plans]
    fns = {
        "judge_python": lambda: JUDGE(*args, backend="python"),
        "judge_c": lambda: JUDGE(*args, backend="c"),
        "rotation_only_python": lambda: degeneracy.rotation_only_python(x, plans, D, stops),
        "rotation_only_c": lambda: degeneracy.rotation_only_c(x, plans, D, stops),
    }
    whole = {"estimate_before": lambda: estimate_before(tracks),
             "estimate_after": lambda: estimate_motion(tracks, backend="c")}
    if peers.pycolmap_available() is None:
        whole["pycolmap_ba"] = lambda: peers.pycolmap_bundle(trial)
    with limited_blas(1):
        best = interleaved(fns, repeats)
        best_whole = interleaved(whole, max(3, repeats // 5))
    py, c = best["judge_python"][2], best["judge_c"][2]
    row = {"m": m, "n": n, **{f"{k}_us": 1e6 * v[0] for k, v in best.items()},
           **{f"{k}_ms": 1e3 * v[0] for k, v in best_whole.items()}}
    row["judge_python_over_c"] = row["judge_python_us"] / row["judge_c_us"]
    row["rotation_only_python_over_c"] = row["rotation_only_python_us"] / row["rotation_only_c_us"]
    row["estimate_before_over_after"] = row["estimate_before_ms"] / row["estimate_after_ms"]
    if "pycolmap_ba_ms" in row:
        row["estimate_before_over_pycolmap"] = row["estimate_before_ms"] / row["pycolmap_ba_ms"]
        row["estimate_after_over_pycolmap"] = row["estimate_after_ms"] / row["pycolmap_ba_ms"]
    row["same_verdicts"] = bool(py.status == c.status and py.notes == c.notes
                                and [t.observable for t in py.pairs] == [t.observable for t in c.pairs])
    row["max_statistic_rel_diff"] = max((abs(a.statistic / b.statistic - 1) for a, b in zip(c.pairs, py.pairs)),
                                        default=0.0)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path)
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args()
    rows = [one_case(m, n, args.repeats) for m, n in CASES]
    for r in rows:
        print(json.dumps({k: (float(f"{v:.4g}") if isinstance(v, float) else v) for k, v in r.items()}))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
