"""Same results before and after a change of the Python around the solve (issue 13, brief HD).

    git archive <commit> nec_casadi | tar -x -C /tmp/base
    python benchmarks/compare_whole_call.py --base /tmp/base [--out docs/compare_whole_call.json]

Runs the same seeded estimates (``estimate_motion``, backends "c" and "python") with this tree and
with ``--base`` (a directory holding another ``nec_casadi`` package), each in a fresh process, and
compares: the initialization, the motion, status, notes, degeneracy verdict, and the statistics of
the two diagnostics at the estimate (``judge_degeneracy``: the pure-rotation T per pair;
``pair_consistency``: F_j(est), F_j*, T_j), plus the error raised by inputs the estimate refuses.
Cases: m = 2, 3, 4, 6, 8, 10 x n = 20, 100, 1000 x 1 and 3 px (seeds 0, 1), rectilinear m = 3, 4,
pure rotation and tiny baseline (T/R 0 and 1e-6), tracks with gaps, noise-free pure rotation.
Prints the largest differences and every mismatch of a discrete result.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

RUNNER = r'''
import pickle, sys
import numpy as np
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.diagnostics.consistency import pair_consistency
from nec_casadi.diagnostics.degeneracy import judge_degeneracy
from nec_casadi.errors import NecError
from nec_casadi.solvers.estimate import estimate_motion, initial_motion
from nec_casadi.studies.bench.cases import GENERIC, RECTILINEAR

def cases():
    for m in (2, 3, 4, 6, 8, 10):
        for n in (20, 100, 1000):
            for noise in (1.0, 3.0):
                for seed in (0, 1):
                    yield f"m{m}_n{n}_{noise:g}px_s{seed}", SceneSpec(GENERIC[m], n, noise, seed=seed), None, "c"
    for m in (3, 4):
        for n in (20, 100):
            for seed in (0, 1):
                yield f"rect_m{m}_n{n}_s{seed}", SceneSpec(RECTILINEAR[m], n, 1.0, seed=seed), None, "c"
    for ratio in (0.0, 1e-6):
        for seed in range(5):
            yield f"rotation_{ratio:g}_s{seed}", SceneSpec("XX-YY", 20, 1.0, tr_ratio=ratio, seed=seed), None, "python"
    for seed in range(3):
        yield f"python_m3_n20_s{seed}", SceneSpec("XX-YY", 20, 1.0, seed=seed), None, "python"
        yield f"python_m4_n30_s{seed}", SceneSpec("XX-YY-XY", 30, 3.0, seed=seed), None, "python"
    for seed in range(3):
        yield f"gaps_m4_n40_s{seed}", SceneSpec("XX-YY-XY", 40, 1.0, seed=3 + seed), 0.3, "python"
        yield f"gaps_m6_n100_s{seed}", SceneSpec(GENERIC[6], 100, 1.0, seed=seed), 0.2, "python"
    yield "noise_free_rotation", SceneSpec("XX-YY", 20, 0.0, tr_ratio=0.0, seed=0), None, "c"

def gaps(tr, frac, seed):
    rng = np.random.default_rng(seed)
    pts = tr.points.copy()
    drop = rng.random(pts.shape[:2]) < frac
    drop[:, :2] = False
    pts[drop] = np.nan
    return Tracks(pts, tr.K, tr.truth)

out = {}
for name, spec, frac, backend in cases():
    tr = simulate(spec)
    if frac is not None:
        tr = gaps(tr, frac, spec.seed)
    rec = {}
    try:
        rec["initial"] = initial_motion(tr.calibrated(), tr.visible).stacked_translation.tolist()
        est = estimate_motion(tr, backend=backend)
    except NecError as exc:
        rec["error"] = f"{type(exc).__name__}: {exc}"
        out[name] = rec
        continue
    rec.update(rotations=est.motion.rotations, translations=est.motion.translations, status=est.status,
               notes=list(est.notes), degenerate=est.degenerate, directions=list(est.degenerate_directions),
               objective=est.objective, iterations=est.iterations, errors=est.errors, terms=est.terms)
    x, vis = tr.calibrated(), tr.visible
    verdict = judge_degeneracy(x, vis, tr.K, est.metric, est.objective, est.selection.mask, est.motion,
                               est.hessian, est.converged)
    rec["degeneracy"] = (verdict.status, [(t.pair, t.points, t.statistic, t.threshold) for t in verdict.pairs])
    pc = pair_consistency(x, vis, noise_metric(tr.K, tr.m, est.metric), est.selection.mask, est.motion,
                          est.converged)
    rec["consistency"] = (pc.status, pc.sigma2, [(f.pair, f.points, f.at_estimate, f.alone, f.statistic,
                                                 f.rotation_shift_deg) for f in pc.pairs])
    out[name] = rec
pickle.dump(out, open(sys.argv[1], "wb"))
'''


def run(tree: Path, path: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"PYTHONPATH": str(tree)}
    done = subprocess.run([sys.executable, "-c", RUNNER, str(path)], env=env, cwd="/", capture_output=True,
                          text=True)
    if done.returncode != 0:
        raise SystemExit(f"{tree} failed: {done.stderr.strip()}")
    with open(path, "rb") as fh:
        return pickle.load(fh)


def rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return float("inf")
    fin = np.isfinite(a) & np.isfinite(b)
    if np.any(np.isfinite(a) != np.isfinite(b)) or not np.array_equal(a[~fin], b[~fin], equal_nan=True):
        return float("inf")
    if not fin.any():
        return 0.0
    return float(np.max(np.abs(a[fin] - b[fin]) / np.maximum(np.abs(b[fin]), 1e-300)))


def compare(old: dict, new: dict) -> dict:
    worst: dict[str, float] = {}
    mismatches: list[str] = []

    where: dict[str, str] = {}

    def num(key: str, a, b) -> None:
        d = rel(a, b)
        if d > worst.get(key, 0.0) or key not in worst:
            worst[key], where[key] = d, name

    for name, o in old.items():
        n = new[name]
        if "error" in o or "error" in n:
            if o.get("error") != n.get("error"):
                mismatches.append(f"{name}: error {o.get('error')!r} vs {n.get('error')!r}")
            continue
        for key in ("status", "notes", "degenerate", "directions", "iterations"):
            if o[key] != n[key]:
                mismatches.append(f"{name}: {key} {o[key]!r} vs {n[key]!r}")
        worst["motion (abs)"] = max(worst.get("motion (abs)", 0.0),
                                    float(np.max(np.abs(o["rotations"] - n["rotations"]))),
                                    float(np.max(np.abs(o["translations"] - n["translations"]))))
        num("initial", o["initial"], n["initial"])
        num("objective", o["objective"], n["objective"])
        num("terms", o["terms"], n["terms"])
        if o["errors"] is not None:
            num("errors", o["errors"]["rotation_deg"] + o["errors"]["translation_deg"],
                n["errors"]["rotation_deg"] + n["errors"]["translation_deg"])
        od, nd = o["degeneracy"], n["degeneracy"]
        if od[0] != nd[0] or [t[:2] for t in od[1]] != [t[:2] for t in nd[1]]:
            mismatches.append(f"{name}: degeneracy {od} vs {nd}")
        else:
            num("degeneracy T", [t[2] for t in od[1]], [t[2] for t in nd[1]])
        oc, nc = o["consistency"], n["consistency"]
        if oc[0] != nc[0] or [f[:2] for f in oc[2]] != [f[:2] for f in nc[2]]:
            mismatches.append(f"{name}: consistency {oc} vs {nc}")
        else:
            num("consistency s2", oc[1], nc[1])
            num("consistency F_j(est)", [f[2] for f in oc[2]], [f[2] for f in nc[2]])
            num("consistency F_j*", [f[3] for f in oc[2]], [f[3] for f in nc[2]])
            num("consistency T_j", [f[4] for f in oc[2]], [f[4] for f in nc[2]])
            worst["consistency rotation shift (abs, deg)"] = max(
                worst.get("consistency rotation shift (abs, deg)", 0.0),
                max([abs(f[5] - g[5]) for f, g in zip(oc[2], nc[2])], default=0.0))
    return {"estimates": len(old), "errors_raised": sum("error" in o for o in old.values()),
            "largest_relative_difference": worst, "largest_in": where, "mismatches": mismatches}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--base", type=Path, required=True, help="a directory holding the reference nec_casadi")
    p.add_argument("--out", type=Path, help="write the comparison as JSON here")
    args = p.parse_args(argv)
    here = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        old = run(args.base, Path(tmp) / "old.pkl")
        new = run(here, Path(tmp) / "new.pkl")
    result = compare(old, new)
    text = json.dumps(result, indent=1)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")
    return 1 if result["mismatches"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
