"""Where the time of ``generated_c.solve_c`` goes at m = 2, n = 100, and the PoseLib side of ``nec bench``.

    python benchmarks/bench_solve_c_wrapper.py [--repeats 20] [--old PATH/TO/generated_c.py]

On the trials of ``nec bench``'s m2_n100_1px (inputs prepared as its ``nec_c_solver`` method does),
medians over repeats x 10 trials, in microseconds (wall clock, perf_counter):
- ``solve_c`` "cold": the call right after an untimed prepare (as the bench times it) and "warm" (the
  third call in a row on the same inputs); the C ``nec_newton`` alone, warm (the wrapper = the difference);
- with ``--old``: the same for another version of generated_c.py (e.g. from ``git show REV:...``), the
  calls interleaved with the current one (the machine's load drifts), each first in half the rounds;
- ``poselib_refine`` as the bench times it (cold: first of three after our call; the median of three,
  the bench's figure) and ``poselib.refine_relative_pose`` alone on prepared arguments: the difference is
  the Python glue the bench times on PoseLib's side (pixel arrays, CameraPose, chain -> Motion).

Measured (2 shared cores, loaded; ``--repeats 16 --old <generated_c.py of 8d85bb1>``, one run): solve_c cold
44.6 us (old 56.5), warm 26.3 (old 33.4), nec_newton alone 19.7: the wrapper 6.7 us warm (old 13.8);
poselib_refine cold 132, median of 3 108, refine_relative_pose alone 56 (so about 50 us of the bench's
PoseLib figure is Python glue); bench-like ratio 0.41 (old 0.52); under heavier load 0.48-0.50 (old 0.59-0.61).
References: paper Section 5 (the Newton), nec_casadi.studies.bench (the protocol).
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.util
import sys
import time

import numpy as np

from nec_casadi.backends import c_build, generated_c
from nec_casadi.studies.bench import ours, peers
from nec_casadi.studies.bench.cases import simulated_case
from nec_casadi.studies.bench.run import case_trials
from nec_casadi.studies.bench.threads import limit_threads


def load_module(path: str):
    """A generated_c.py of another version, as a module of its own."""
    spec = importlib.util.spec_from_file_location("generated_c_other", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def c_alone(prepared, repeats: int = 3) -> float:
    """nec_newton on the prepared inputs (addresses made before timing): the last of ``repeats`` calls."""
    x, D, mask, initial = prepared
    n, m = x.shape[0], x.shape[1]
    opt, res_type = generated_c.c_options(None, "trivial", 1.0), generated_c.result_type(m)
    newton = c_build.load_library(m, c_build.cflags()).nec_newton
    ws = generated_c.workspace(n, m, 3 * opt.max_iterations)
    generated_c.load_inputs(ws, x, D, mask, initial, n, m)
    res = res_type()
    a = ws.addresses
    args = (n, a[0], a[1], None, a[2], a[3], a[4], ctypes.addressof(opt), ctypes.addressof(res), a[5])
    for _ in range(repeats):
        t0 = time.perf_counter()
        newton(*args)
        dt = time.perf_counter() - t0
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--old", help="another generated_c.py to interleave with the current one")
    args = ap.parse_args()
    limit_threads(1)  # as nec bench: OpenBLAS on one thread (no worker spinning after the prepare)
    trials = case_trials(simulated_case(2, 100, 1.0, 10))
    versions = {"current": generated_c.solve_c}
    if args.old:
        versions["old"] = load_module(args.old).solve_c
    times: dict[str, list] = {}
    for t in trials[:1]:
        for f in versions.values():
            f(*ours.nec_c_solver_prepare(t))
        peers.poselib_refine(t)
    import poselib

    for r in range(args.repeats):
        for i, t in enumerate(trials):
            order = list(versions.items())
            if (r + i) % 2:  # alternate which version runs first after PoseLib (the other finds the C warm)
                order.reverse()
            for name, solve in order:
                p = ours.nec_c_solver_prepare(t)
                t0 = time.perf_counter()
                solve(*p)
                times.setdefault(f"solve_c {name} cold", []).append(time.perf_counter() - t0)
                for _ in range(3):
                    t0 = time.perf_counter()
                    solve(*p)
                    dt = time.perf_counter() - t0
                times.setdefault(f"solve_c {name} warm", []).append(dt)
            times.setdefault("nec_newton alone warm", []).append(c_alone(ours.nec_c_solver_prepare(t)))
            three = []
            for _ in range(3):
                t0 = time.perf_counter()
                peers.poselib_refine(t)
                three.append(time.perf_counter() - t0)
            times.setdefault("poselib_refine cold", []).append(three[0])
            times.setdefault("poselib_refine median of 3 (bench)", []).append(float(np.median(three)))
            cam = poselib.Camera("PINHOLE", [t.focal, t.focal, 0.0, 0.0], 0, 0)  # as peers.poselib_refine
            a, b = t.focal * t.x[:, 0, :2], t.focal * t.x[:, 1, :2]
            pose = peers.poselib_pose(t.initial.rotations[0], t.initial.translations[0])
            opts = dict(peers.TRIVIAL_OPTIONS)
            for _ in range(3):
                t0 = time.perf_counter()
                poselib.refine_relative_pose(a, b, pose, cam, cam, opts)
                dt = time.perf_counter() - t0
            times.setdefault("refine_relative_pose alone warm", []).append(dt)
    med = {k: float(np.median(v)) * 1e6 for k, v in times.items()}
    for k, v in med.items():
        print(f"{k:>38}: {v:7.1f} us")
    pl = med["poselib_refine median of 3 (bench)"]
    for name in versions:
        print(f"{name}: wrapper warm {med[f'solve_c {name} warm'] - med['nec_newton alone warm']:.1f} us; "
              f"bench-like ratio (cold / PoseLib median of 3) {med[f'solve_c {name} cold'] / pl:.3f}; "
              f"warm / refine_relative_pose alone {med[f'solve_c {name} warm'] / med['refine_relative_pose alone warm']:.3f}")


if __name__ == "__main__":
    main()
