"""Where the time of ``generated_c.solve_c`` (and ``solve_c_corrected``) goes, the CPython extension against
the ctypes path, and the PoseLib side of ``nec bench``.

    python benchmarks/bench_solve_c_wrapper.py [--repeats 20] [--views 2 --points 100] [--old PATH/TO/generated_c.py]

On the trials of a ``nec bench`` simulated case (default m2_n100_1px; inputs prepared as its ``nec_c_solver``
and ``nec_c_corrected_solver`` methods do), medians over repeats x 10 trials, in microseconds (perf_counter):
- ``solve_c`` and ``solve_c_corrected`` "cold": the call right after an untimed prepare (as the bench times
  it) and "warm" (the third call in a row on the same inputs), on each path: "extension" (the CPython
  extension, backends/c_extension) and "ctypes" (plans made with NEC_EXTENSION=0), interleaved (the machine's
  load drifts), each first in half the rounds, each with its own plans (c_marshal.swap_plans, untimed);
- the C ``nec_newton`` alone, warm (the wrapper = the difference);
- with ``--old``: the same for another version of generated_c.py (e.g. from ``git show REV:...``);
- at m = 2, ``poselib_refine`` as the bench times it (cold: first of three after our call; the median of
  three, the bench's figure) and ``poselib.refine_relative_pose`` alone on prepared arguments.

Measured (2 shared cores, load 0.6; the tenth session, ``--repeats 20``, one run): m = 2, n = 100: solve_c
cold extension 21.8 us against ctypes 42.1 (0.52x), warm 11.1 against 17.6 (0.63x), nec_newton alone 9.7
(the wrapper 1.4 us warm against 7.9); solve_c_corrected cold 34.7 against 52.7 (0.66x), warm 22.0 against
29.9 (0.73x); bench-like ratio (cold / PoseLib median of 3) 0.20 (ctypes 0.38).  m = 6, n = 100
(``--views 6 --repeats 10``): extension / ctypes 0.99 cold, 0.97 warm (solve_c, 5.7 ms), 0.94 and 1.01
(solve_c_corrected, 0.7 ms): within the noise, the C dominating (as at m = 10, n = 1000: 1.03 and 0.98).
References: paper Section 5 (the Newton), nec_casadi.studies.bench (the protocol).
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.util
import os
import sys
import time

import numpy as np

from nec_casadi.backends import c_build, c_marshal, generated_c, generated_corrected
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


def versions(trial, old: str | None) -> dict:
    """name -> (solve_c, solve_c_corrected or None, its own plans): the extension, ctypes and ``old``."""
    found = {}
    for name, env in (("extension", "1"), ("ctypes", "0")):
        os.environ["NEC_EXTENSION"] = env
        c_marshal.swap_plans({})
        found[name] = (generated_c.solve_c, generated_corrected.solve_c_corrected)
        for f in found[name]:
            f(*ours.nec_c_solver_prepare(trial))  # the plans made with this setting
        found[name] = (*found[name], c_marshal.swap_plans({}))
    os.environ.pop("NEC_EXTENSION")
    if old:
        solve = load_module(old).solve_c
        solve(*ours.nec_c_solver_prepare(trial))
        found["old"] = (solve, None, c_marshal.swap_plans({}))
    return found


def timed(times: dict, label: str, solve, prepared) -> None:
    """One cold call (right after the prepare) and the third warm one, into ``times``."""
    t0 = time.perf_counter()
    solve(*prepared)
    times.setdefault(f"{label} cold", []).append(time.perf_counter() - t0)
    for _ in range(3):
        t0 = time.perf_counter()
        solve(*prepared)
        dt = time.perf_counter() - t0
    times.setdefault(f"{label} warm", []).append(dt)


def poselib_times(times: dict, t) -> None:
    """poselib_refine as the bench times it and refine_relative_pose alone (m = 2)."""
    import poselib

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


def report(times: dict, names: list[str], m: int) -> None:
    med = {k: float(np.median(v)) * 1e6 for k, v in times.items()}
    for k, v in med.items():
        print(f"{k:>40}: {v:9.1f} us")
    for kind in ("solve_c", "solve_c_corrected"):
        for w in ("cold", "warm"):
            e, c = med.get(f"{kind} extension {w}"), med.get(f"{kind} ctypes {w}")
            if e and c:
                print(f"{kind} {w}: extension / ctypes {e / c:.3f}")
    for name in names if m == 2 else ():  # beyond two views the C's own run-to-run spread exceeds the wrapper
        pl = med["poselib_refine median of 3 (bench)"]
        print(f"{name}: wrapper warm {med[f'solve_c {name} warm'] - med['nec_newton alone warm']:.1f} us; "
              f"bench-like ratio (cold / PoseLib median of 3) {med[f'solve_c {name} cold'] / pl:.3f}; "
              f"warm / refine_relative_pose alone "
              f"{med[f'solve_c {name} warm'] / med['refine_relative_pose alone warm']:.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--points", type=int, default=100)
    ap.add_argument("--old", help="another generated_c.py to interleave with the current one")
    args = ap.parse_args()
    limit_threads(1)  # as nec bench: OpenBLAS on one thread (no worker spinning after the prepare)
    trials = case_trials(simulated_case(args.views, args.points, 1.0, 10))
    found = versions(trials[0], args.old)
    if args.views == 2:
        peers.poselib_refine(trials[0])
    times: dict[str, list] = {}
    for r in range(args.repeats):
        for i, t in enumerate(trials):
            order = list(found.items())
            if (r + i) % 2:  # alternate which version runs first (the other finds the C warm)
                order.reverse()
            for name, (solve, corrected, plans) in order:
                c_marshal.swap_plans(plans)
                timed(times, f"solve_c {name}", solve, ours.nec_c_solver_prepare(t))
                if corrected is not None:
                    timed(times, f"solve_c_corrected {name}", corrected, ours.nec_c_corrected_solver_prepare(t))
            times.setdefault("nec_newton alone warm", []).append(c_alone(ours.nec_c_solver_prepare(t)))
            if args.views == 2:
                poselib_times(times, t)
    report(times, list(found), args.views)


if __name__ == "__main__":
    main()
