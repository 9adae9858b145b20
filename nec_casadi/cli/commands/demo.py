"""``nec demo``: a simulated Table 6.1 scene end to end, 8-point vs normalized epipolar constraint vs the corrected estimator."""

from __future__ import annotations

import argparse
import time

import numpy as np

from nec_casadi.cli.commands.simulate import add_scene_arguments, spec_from_args
from nec_casadi.data.scenes import simulate
from nec_casadi.geometry import motion_errors
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.initialization import eight_point_motion


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p, scales="1,2")


def run(args: argparse.Namespace) -> int:
    spec = spec_from_args(args)
    tracks = simulate(spec)
    print(f"scene: {spec.motions}, {tracks.n} points, {tracks.m} views, {spec.noise_px} px noise, "
          f"T/R {spec.tr_ratio}, scales {spec.scales}, seed {spec.seed} (Table 6.1)")
    x = tracks.calibrated()
    lin = eight_point_motion(x)
    runs = {}
    for name in ("fn", "corrected"):
        t0 = time.perf_counter()
        runs[name] = (estimate_motion(tracks, estimator=name), time.perf_counter() - t0)
    e8 = motion_errors(lin.rotations, lin.translations, tracks.truth.rotations, tracks.truth.translations)
    for name, label in (("fn", "normalized epipolar constraint F_n (4.18)"),
                        ("corrected", "corrected estimator (4.3)-(4.4), the default")):
        est, dt = runs[name]
        print(f"{label}: {est.status} in {est.iterations} Newton iterations, {dt * 1000:.0f} ms, "
              f"objective {est.objective:.4g} px^2")
    en, ec = runs["fn"][0].errors, runs["corrected"][0].errors
    print("\n                     8-point (linear)   normalized (4.18)   corrected")
    for i in range(tracks.m - 1):
        print(f"rotation {i + 1}-{i + 2} (deg)   {e8['rotation_deg'][i]:12.4f}   {en['rotation_deg'][i]:14.4f}"
              f"   {ec['rotation_deg'][i]:12.4f}")
        print(f"translation {i + 1}-{i + 2} (deg){e8['translation_deg'][i]:12.4f}   "
              f"{en['translation_deg'][i]:14.4f}   {ec['translation_deg'][i]:12.4f}")
    for i in range(tracks.m - 2):
        print(f"scale {i + 1} error (%)     {100 * e8['scale_error'][i]:12.2f}   {100 * en['scale_error'][i]:14.2f}"
              f"   {100 * ec['scale_error'][i]:12.2f}")
    print(f"\nmean rotation error: 8-point {np.mean(e8['rotation_deg']):.4f} deg, normalized "
          f"{np.mean(en['rotation_deg']):.4f} deg, corrected {np.mean(ec['rotation_deg']):.4f} deg")
    return 0
