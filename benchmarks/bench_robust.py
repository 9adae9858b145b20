"""Plain F_n, the Cauchy loss and the robust pass on simulated tracks with wrong matches.

Run: python benchmarks/bench_robust.py [--trials 20] [--gaps 0.15] [--json FILE]
     python benchmarks/bench_robust.py --house 6 --corrupt 0.02   (shared data, NEC_DATA_DIR)
Per seeded trial: a Table 6.1 scene (XX-YY-ZX, 60 points, 1 px), 10% of the tracks
with a wrong match in view 2 (25 px off), optionally a fraction of the other
observations hidden (tracks with gaps).  Prints the median over trials of the
pair-averaged rotation error of ``estimate_motion`` with the paper's F_n, with the
Cauchy loss (scale by the one rule at the plain F_n minimum) and with
``robust=True`` (Cauchy start, chi-square rejection, final F_n on the kept tracks),
and how many wrong tracks the robust pass rejected.  ``--house M``: the VGG house
tracks of views 0..M-1 (with gaps), a fraction ``--corrupt`` of the observations
replaced by uniform random pixels (seed 1), through ``estimate_motion(robust=True)``.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks
from nec_casadi.solvers.estimate import estimate_motion


def trial(seed: int, gaps: float):
    tr = simulate(SceneSpec(motions="XX-YY-ZX", points=60, noise_px=1.0, seed=seed))
    pts = tr.points.copy()
    rng = np.random.default_rng(seed)
    bad = rng.choice(tr.n, tr.n // 10, replace=False)
    pts[bad, 1] += rng.normal(scale=25.0, size=(bad.size, 2))
    if gaps:
        hide = rng.random(pts.shape[:2]) < gaps
        hide[bad] = False
        pts[hide] = np.nan
    tr = Tracks(pts, tr.K, tr.truth)
    out = {}
    for name, kw in (("plain", {}), ("cauchy", {"loss": "cauchy"}), ("robust", {"robust": True})):
        est = estimate_motion(tr, **kw)
        out[name] = float(np.mean(est.errors["rotation_deg"]))
        if name == "robust":
            out["rejected_wrong"] = len(set(bad.tolist()) & set(est.rejected_tracks)) / bad.size
            out["rejected_right"] = len(set(est.rejected_tracks) - set(bad.tolist()))
    return out


def house(views: int, corrupt: float) -> dict:
    from nec_casadi.data.datasets import vgg_model_house

    tr = vgg_model_house(views=range(views))
    rng = np.random.default_rng(1)
    pts = tr.points.copy()
    seen = np.all(np.isfinite(pts), axis=2)
    bad = seen & (rng.random(seen.shape) < corrupt)
    lo, hi = np.nanmin(pts, axis=(0, 1)), np.nanmax(pts, axis=(0, 1))
    pts[bad] = lo + rng.random((int(bad.sum()), 2)) * (hi - lo)
    est = estimate_motion(Tracks(pts, tr.K, tr.truth), robust=True)
    return {"status": est.status, "rotation_deg": [round(v, 3) for v in est.errors["rotation_deg"]],
            "translation_deg": [round(v, 3) for v in est.errors["translation_deg"]],
            "rejected": len(est.rejected_tracks), "tracks": tr.n}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--gaps", type=float, default=0.0)
    ap.add_argument("--json")
    ap.add_argument("--house", type=int, help="VGG house views 0..M-1 instead of simulations")
    ap.add_argument("--corrupt", type=float, default=0.02)
    a = ap.parse_args()
    if a.house:
        print(json.dumps(house(a.house, a.corrupt)))
        return 0
    rows = [trial(s, a.gaps) for s in range(a.trials)]
    summary = {k: float(np.median([r[k] for r in rows])) for k in rows[0]}
    for k, v in summary.items():
        print(f"{k:15s} median {v:.3f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"trials": rows, "median": summary}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
