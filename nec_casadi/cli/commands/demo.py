"""``nec demo``: a simulated Table 6.1 scene end to end, 8-point vs normalized epipolar constraint."""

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
    add_scene_arguments(p)
    p.set_defaults(scales="1,2")


def run(args: argparse.Namespace) -> int:
    spec = spec_from_args(args)
    tracks = simulate(spec)
    print(f"scene: {spec.motions}, {tracks.n} points, {tracks.m} views, {spec.noise_px} px noise, "
          f"T/R {spec.tr_ratio}, scales {spec.scales}, seed {spec.seed} (Table 6.1)")
    x = tracks.calibrated()
    lin = eight_point_motion(x)
    t0 = time.perf_counter()
    est = estimate_motion(tracks)
    dt = time.perf_counter() - t0
    e8 = motion_errors(lin.rotations, lin.translations, tracks.truth.rotations, tracks.truth.translations)
    en = est.errors
    print(f"normalized epipolar constraint: {est.status} in {est.iterations} Newton iterations, "
          f"{dt * 1000:.0f} ms, F_n = {est.objective:.4g} px^2\n")
    print("                     8-point (linear)    normalized (4.18)")
    for i in range(tracks.m - 1):
        print(f"rotation {i + 1}-{i + 2} (deg)   {e8['rotation_deg'][i]:12.4f}   {en['rotation_deg'][i]:14.4f}")
        print(f"translation {i + 1}-{i + 2} (deg){e8['translation_deg'][i]:12.4f}   {en['translation_deg'][i]:14.4f}")
    for i in range(tracks.m - 2):
        print(f"scale {i + 1} error (%)     {100 * e8['scale_error'][i]:12.2f}   {100 * en['scale_error'][i]:14.2f}")
    better = np.mean(en["rotation_deg"]) <= np.mean(e8["rotation_deg"])
    print(f"\nmean rotation error: 8-point {np.mean(e8['rotation_deg']):.4f} deg, "
          f"normalized {np.mean(en['rotation_deg']):.4f} deg ({'better' if better else 'worse'})")
    return 0
