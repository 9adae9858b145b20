"""Run the benchmark: every method on every trial of every case, timed and scored.

Timing: each method is called once untimed on the first trial of a case
(compilation, caches; not the Ipopt methods, which build a new NLP per call),
then ``repeats`` times per trial (fewer once a trial's repeats took over 0.5 s);
a method stops receiving further trials of a case once it has used 40 s there
(the number of trials it ran is in ``trials``).  The time of a trial is
the median of its repeats and the case's ``time_s_median`` the median over
trials.  Accuracy: per-pair Section 6.1 errors pooled over trials (median and
mean), reprojection RMS of the optimally re-triangulated structure (median over
trials), and the largest rotation difference to ``nec_python`` on the same data.

References: paper Section 6.1 (error measures); issue 8 (output format).
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

from nec_casadi.backends.c_build import cflags, vector_extension
from nec_casadi.errors import NecError
from nec_casadi.studies.bench import ours, peers
from nec_casadi.studies.bench.cases import BenchCase, Trial, case_trials
from nec_casadi.studies.bench.metrics import accuracy, reprojection_rms_px, rotation_difference_deg


@dataclass(frozen=True)
class Method:
    """A named estimator: ``unavailable()`` gives a reason or None; ``solve(trial)``."""

    name: str
    unavailable: Callable[[], str | None]
    solve: Callable[[Trial], tuple]
    description: str
    warmup: bool = True  # False when every call rebuilds its solver (nothing to warm up)
    # optional untimed steps around the timed ``solve``: prepare(trial) -> solve's argument,
    # finish(trial, solve's result) -> (motion, status)
    prepare: Callable[[Trial], object] | None = None
    finish: Callable[[Trial, object], tuple] | None = None

    def call(self, trial: Trial, timer: list | None = None) -> tuple:
        """(motion, status) of one call; the time of ``solve`` alone is appended to ``timer``."""
        arg = self.prepare(trial) if self.prepare else trial
        t0 = time.perf_counter()
        result = self.solve(arg)
        if timer is not None:
            timer.append(time.perf_counter() - t0)
        return self.finish(trial, result) if self.finish else result


METHODS = (
    Method("nec_c", ours.nec_c_available, partial(ours.nec_solve, backend="c"),
           "F_n (4.18), Riemannian Newton, generated C backend"),
    Method("nec_c_default_start", ours.nec_c_available, ours.nec_solve_default_start,
           "estimate_motion(tracks, backend='c'): the whole call as a user makes it (default estimator "
           "'corrected'), with its own initialization (timed)"),
    Method("nec_c_fn_default_start", ours.nec_c_available, partial(ours.nec_solve_default_start, estimator="fn"),
           "estimate_motion(tracks, backend='c', estimator='fn'): the whole F_n call with its own "
           "initialization (timed)"),
    Method("nec_c_solver", ours.nec_c_available, ours.nec_c_solver_solve,
           "c_backend.solve_c alone: the C Newton iteration, inputs prepared untimed as in "
           "estimate_motion (calibrated points, noise metric, constraint mask at the start)",
           prepare=ours.nec_c_solver_prepare, finish=ours.nec_c_solver_finish),
    Method("nec_c_corrected", ours.nec_c_available, partial(ours.nec_solve, backend="c", estimator="corrected"),
           "corrected estimator (constrained optimum (4.3)-(4.4)), the whole call, generated C backend"),
    Method("nec_c_corrected_solver", ours.nec_c_available, ours.nec_c_corrected_solver_solve,
           "generated_corrected.solve_c_corrected alone: the C Newton on the corrected objective, inputs "
           "prepared untimed as for nec_c_solver with the estimator's masks",
           prepare=ours.nec_c_corrected_solver_prepare, finish=ours.nec_c_solver_finish),
    Method("nec_python", lambda: None, partial(ours.nec_solve, backend="python"),
           "F_n (4.18), Riemannian Newton, CasADi virtual machine"),
    Method("nec_python_corrected", lambda: None, partial(ours.nec_solve, backend="python", estimator="corrected"),
           "corrected estimator: from the F_n minimum to the constrained optimum (4.3)-(4.4), CasADi VM"),
    Method("ipopt_constrained", partial(ours.ipopt_available, "constrained"),
           partial(ours.ipopt_solve, kind="constrained"), "constrained problem (4.3)-(4.4), Ipopt",
           warmup=False),
    Method("ipopt_bundle", partial(ours.ipopt_available, "bundle"),
           partial(ours.ipopt_solve, kind="bundle"), "bundle adjustment, Ipopt", warmup=False),
    Method("opencv_5pt_ransac", peers.opencv_available, partial(peers.opencv_5pt, method="ransac"),
           "cv2.findEssentialMat RANSAC 1 px + recoverPose per pair"),
    Method("opencv_5pt_lmeds", peers.opencv_available, partial(peers.opencv_5pt, method="lmeds"),
           "cv2.findEssentialMat LMedS + recoverPose per pair"),
    Method("poselib_trivial", peers.poselib_available, peers.poselib_refine_prepared,
           "poselib.refine_relative_pose alone, TRIVIAL loss, per pair from the shared start (its inputs "
           "built untimed, as nec_c_solver's)", prepare=peers.poselib_prepare, finish=peers.poselib_finish),
    Method("poselib_trivial_whole", peers.poselib_available, peers.poselib_trivial_whole,
           "poselib_trivial as a user calls it from the tracks: its inputs (pixel points, start poses, "
           "camera) built in the timed call", finish=peers.poselib_finish),
    Method("poselib_default", peers.poselib_available, peers.poselib_estimate,
           "poselib.estimate_relative_pose, defaults (LO-RANSAC 1 px, Cauchy refinement)"),
    Method("pycolmap_two_view", peers.pycolmap_available, peers.pycolmap_two_view,
           "pycolmap.estimate_calibrated_two_view_geometry per pair"),
    Method("pycolmap_ba", peers.pycolmap_available, peers.pycolmap_ba_solve,
           "pycolmap.bundle_adjustment alone over all views from the shared start (the reconstruction "
           "with linearly triangulated points built untimed, as nec_c_solver's inputs)",
           prepare=peers.pycolmap_ba_prepare, finish=peers.pycolmap_ba_finish),
    Method("pycolmap_ba_whole", peers.pycolmap_available, peers.pycolmap_ba_whole,
           "pycolmap_ba as a user calls it from the tracks: triangulation and the reconstruction built in "
           "the timed call", finish=peers.pycolmap_ba_finish),
)
METHOD_NAMES = tuple(m.name for m in METHODS)
SLOW_S = 0.5  # stop repeating a trial once its repeats took this long
BUDGET_S = 40.0  # stop giving a method further trials of a case once it used this long


@dataclass(frozen=True)
class TrialOutcome:
    """One method on one trial."""

    time_s: float
    errors: dict
    reprojection_rms_px: float
    rotation_diff_to_reference_deg: float
    status: str


def run_trial(method: Method, trial: Trial, repeats: int, reference) -> TrialOutcome:
    times, result = [], None
    for _ in range(max(1, repeats)):
        result = method.call(trial, times)
        if sum(times) > SLOW_S:  # slow solvers: fewer repeats, the noise is relatively small
            break
    motion, status = result
    tr = trial.tracks
    rms = reprojection_rms_px(tr.points, tr.K, trial.x, motion) if tr.K is not None else float("nan")
    diff = rotation_difference_deg(motion, reference) if reference is not None else float("nan")
    return TrialOutcome(float(np.median(times)), accuracy(motion, tr.truth), rms, diff, str(status))


def _stat(values, fn) -> float | None:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    return float(fn(v)) if v.size else None


def summarize(case: BenchCase, method: Method, outcomes: list[TrialOutcome], failures: list[str]) -> dict:
    """One result row of the issue's JSON format."""
    rot = [e for o in outcomes for e in o.errors["rotation_deg"]]
    tra = [e for o in outcomes for e in o.errors["translation_deg"]]
    sca = [e for o in outcomes for e in o.errors["scale_error"]]
    statuses: dict[str, int] = {}
    for o in outcomes:
        statuses[o.status] = statuses.get(o.status, 0) + 1
    for f in failures:
        statuses[f] = statuses.get(f, 0) + 1
    return {
        "case": case.name, "method": method.name, "status": "ok" if outcomes else "failed",
        "trials": len(outcomes),
        "time_s_median": _stat([o.time_s for o in outcomes], np.median),
        "time_s_mean": _stat([o.time_s for o in outcomes], np.mean),
        "rotation_deg_median": _stat(rot, np.median), "rotation_deg_mean": _stat(rot, np.mean),
        "translation_deg_median": _stat(tra, np.median), "translation_deg_mean": _stat(tra, np.mean),
        "scale_error_median": _stat(sca, np.median), "scale_error_mean": _stat(sca, np.mean),
        "reprojection_rms_px": _stat([o.reprojection_rms_px for o in outcomes], np.median),
        "reprojection_rms_px_mean": _stat([o.reprojection_rms_px for o in outcomes], np.mean),
        "rotation_diff_to_nec_python_deg_max": _stat(
            [o.rotation_diff_to_reference_deg for o in outcomes], np.max),
        "solver_status": statuses,
        "time_ratio_to_nec_c": None,
        "time_ratio_to_nec_python": None,
    }


def unavailable_row(case: BenchCase, method: Method, reason: str) -> dict:
    return {"case": case.name, "method": method.name, "status": "unavailable", "reason": reason}


def run_case(case: BenchCase, methods, repeats: int, log=None) -> list[dict]:
    """All methods on all trials of one case; rows in the order of ``methods``.

    Trials are the outer loop and methods the inner one, so that a change of
    machine load during the run affects all methods alike; the methods' order turns by one
    per trial (trial k starts with method k mod the count), so that no method always
    follows the same one: what the method before leaves in the caches (a 2 ms bundle
    adjustment evicts them, a small refinement does not) is spread over all methods.
    """
    try:
        trials = case_trials(case)
        reference = {t.seed: ours.nec_solve(t)[0] for t in trials}
    except NecError as exc:
        return [unavailable_row(case, m, f"case data unavailable or not solvable: {exc}")
                for m in methods]
    live, rows = [], {}
    outcomes: dict[str, list] = {m.name: [] for m in methods}
    failures: dict[str, list] = {m.name: [] for m in methods}
    for method in methods:
        reason = method.unavailable()
        if reason:
            rows[method.name] = unavailable_row(case, method, reason)
            continue
        try:
            if method.warmup:
                method.call(trials[0])  # warm-up: compilation, caches
            live.append(method)
        except Exception as exc:  # noqa: BLE001 - a peer failing must not stop the run
            failures[method.name].append(_failure(exc))
    spent = {m.name: 0.0 for m in live}
    for k, t in enumerate(trials):
        turn = k % len(live) if live else 0
        for method in live[turn:] + live[:turn]:
            if spent[method.name] > BUDGET_S:
                continue
            t0 = time.perf_counter()
            try:
                outcomes[method.name].append(run_trial(method, t, repeats, reference[t.seed]))
            except Exception as exc:  # noqa: BLE001
                failures[method.name].append(_failure(exc))
            spent[method.name] += time.perf_counter() - t0
    out = []
    for method in methods:
        row = rows.get(method.name) or summarize(case, method, outcomes[method.name],
                                                 failures[method.name])
        out.append(row)
        if log and row["status"] != "unavailable":
            log(f"{case.name:>18} {method.name:<18} {_fmt(row.get('time_s_median'))} s  "
                f"rot {_fmt(row.get('rotation_deg_median'))} deg")
    _ratios(out)
    return out


def _failure(exc: Exception) -> str:
    return f"error: {type(exc).__name__}: {exc}"[:200]


def _fmt(v) -> str:
    return "   n/a" if v is None else f"{v:.3g}"


def _ratios(rows: list[dict]) -> None:
    base = {r["method"]: r.get("time_s_median") for r in rows if r.get("status") == "ok"}
    for r in rows:
        t = r.get("time_s_median")
        if r.get("status") != "ok" or t is None:
            continue
        for ref, key in (("nec_c", "time_ratio_to_nec_c"), ("nec_python", "time_ratio_to_nec_python")):
            if base.get(ref):
                r[key] = t / base[ref]


def machine() -> dict:
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    flags = cflags()
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(),
            "c_build": {"flags": " ".join(flags), "vector_extension": vector_extension(flags)},
            "load_average_1min_at_start": round(load[0], 2) if load else None}


def versions() -> dict:
    from importlib import metadata

    out = {}
    for dist in ("nec-casadi", "casadi", "numpy", "opencv-python-headless", "opencv-python",
                 "poselib", "pycolmap"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    try:
        import pycolmap

        out["colmap"] = str(getattr(pycolmap, "COLMAP_version", ""))
    except ImportError:
        pass
    return out


def run_benchmark(cases: list[BenchCase], methods=METHODS, repeats: int = 3, log=None) -> dict:
    """The issue's JSON document: machine, versions, results (and the issue's targets)."""
    from nec_casadi.studies.bench.targets import targets
    from nec_casadi.studies.bench.threads import limit_threads, restore_threads

    info = machine()
    threads = limit_threads(1)
    info["threads"] = {k: v for k, v in threads.items() if k != "previous"}
    start = time.time()
    results = []
    try:
        for case in cases:
            results += run_case(case, methods, repeats, log)
    finally:
        restore_threads(threads)
    if hasattr(os, "getloadavg"):
        info["load_average_1min_at_end"] = round(os.getloadavg()[0], 2)
    info["wall_time_s"] = round(time.time() - start, 1)
    return {
        "machine": info, "versions": versions(), "repeats": repeats,
        "cases": [c.describe() for c in cases],
        "methods": {m.name: m.description for m in methods},
        "results": results, "targets": targets(results),
    }
