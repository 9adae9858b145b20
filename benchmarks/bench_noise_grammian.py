"""The noise-grounded Grammian rule against the absolute one (issue 13 item 2).

    NEC_DATA_DIR=/work/shared/data python benchmarks/bench_noise_grammian.py [--trials 20]

Per Section 6 scene kind (20 points, Table 6.1 motions, seeded) and per VGG Model House
view set: points reduced / left out by the selection and the mean rotation and translation
errors, with the rule of nec_casadi.objective.constraints (noise_k = 3, re-applied at the
estimate) and with the absolute rule alone (noise_k = 0, no re-selection).
"""

from __future__ import annotations

import argparse
import functools
from unittest import mock

import numpy as np

from nec_casadi.data.datasets import vgg_model_house
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.diagnostics import observability
from nec_casadi.objective import constraints
from nec_casadi.solvers import estimate

SCENES = [("XX-YY", 1.0), ("XX-YY", 3.0), ("XX-XX", 1.0), ("ZZ-ZZ", 1.0), ("XX-XX-XX", 1.0), ("ZX-YY", 1.0)]
HOUSE = [(0, 1, 2), (0, 2, 4, 6), tuple(range(10))]


def measure(tracks_list, absolute: bool, **kw) -> str:
    red = out = 0
    rot, tra = [], []
    patches = [mock.patch.object(estimate, "select", functools.partial(constraints.select, noise_k=0.0)),
               mock.patch.object(observability, "reselect", lambda *a, **k: None)] if absolute else []
    for p in patches:
        p.start()
    try:
        for tr in tracks_list:
            e = estimate.estimate_motion(tr, **kw)
            red += len(e.selection.reduced)
            out += len(e.selection.unobservable)
            rot.append(np.mean(e.errors["rotation_deg"]))
            tra.append(np.mean(e.errors["translation_deg"]))
    finally:
        for p in patches:
            p.stop()
    return f"reduced {red:4d} left out {out:3d} rotation {np.mean(rot):.4f} translation {np.mean(tra):.4f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    args = ap.parse_args()
    print("| case | absolute rule | noise rule |\n|---|---|---|")
    for motions, noise in SCENES:
        trs = [simulate(SceneSpec(motions=motions, points=20, noise_px=noise, seed=s)) for s in range(args.trials)]
        print(f"| {motions} {noise:g} px | {measure(trs, True)} | {measure(trs, False)} |")
    try:
        for views in HOUSE:
            tr = vgg_model_house(views=views)
            for th in (None, 1e-4):
                print(f"| house {views} threshold {th} | {measure([tr], True, grammian_threshold=th)} "
                      f"| {measure([tr], False, grammian_threshold=th)} |")
    except Exception as exc:  # shared data absent
        print(f"house: {exc}")


if __name__ == "__main__":
    main()
