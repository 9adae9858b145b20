"""One seeded trial of a simulation of Section 6: a scene, and every method run on it.

A trial is fully described by a :class:`TrialSpec`; its scene seed is derived
from (base seed, figure, setting index, trial index) by ``numpy.random.SeedSequence``,
so a trial's result does not depend on which process or machine runs it.

Methods (all compared with the scene's truth by the Section 6.1 error measures):

``eight_point``  the linear 8-point algorithm on each consecutive pair, scales by
                 triangulation (:func:`nec_casadi.solvers.initialization.eight_point_motion`);
``two_view``     the normalized epipolar constraint on each consecutive pair alone
                 (an m = 2 sub-problem initialized by that pair's 8-point estimate);
``multi_view``   the multi-view normalized epipolar constraint (4.18) on all m views;
``constrained``  the constrained optimum (4.3)-(4.4) by Ipopt, when
                 ``nec_casadi.comparisons.constrained`` provides it (see :func:`constrained_available`).

References: paper Section 6.1 (setup, error measures), Table 6.1, eq. 4.17, 4.18, 4.3-4.4.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.data.scenes import SceneSpec, scene_motion, simulate
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.geometry import motion_errors, relative_scales
from nec_casadi.objective.constraints import constraint_pairs, select_constraints
from nec_casadi.solvers.estimate import essentials_of, estimate_motion
from nec_casadi.solvers.initialization import eight_point_motion, linear_initialization

FIGURE_CODES = {"6.2": 62, "6.3": 63, "6.4": 64}
METHODS = ("eight_point", "two_view", "multi_view", "constrained")


@dataclass(frozen=True)
class TrialSpec:
    """Which scene to simulate and which methods to run on it."""

    figure: str  # "6.2", "6.3" or "6.4"
    setting: str  # human label of the setting, e.g. "1.0 px" or "XX-XX"
    setting_index: int
    trial: int
    seed: int  # the run's base seed
    scene: SceneSpec  # its own seed is ignored: see scene_seed()
    methods: tuple[str, ...] = ("multi_view",)


@dataclass(frozen=True)
class MethodResult:
    """Errors of one method on one trial (NaN where the method failed or has no such value)."""

    method: str
    status: str
    rotation_deg: tuple[float, ...]
    translation_deg: tuple[float, ...]
    scale: float  # estimated |p_2| / |p_1| (NaN when the method has no relative scale)
    scale_error: float  # |scale - true| / true
    iterations: int
    seconds: float  # wall time of the method on this trial
    cpu_seconds: float = 0.0  # CPU time of this process (not inflated by other load)

    @property
    def rotation_mean(self) -> float:
        return float(np.mean(self.rotation_deg)) if self.rotation_deg else float("nan")

    @property
    def translation_mean(self) -> float:
        return float(np.mean(self.translation_deg)) if self.translation_deg else float("nan")


@dataclass(frozen=True)
class TrialResult:
    """All methods' results on one trial; ``status`` is "ok" unless the scene itself failed."""

    spec: TrialSpec
    scene_seed: int
    true_scale: float
    methods: tuple[MethodResult, ...]
    status: str = "ok"

    def method(self, name: str) -> MethodResult | None:
        return next((r for r in self.methods if r.method == name), None)


def scene_seed(seed: int, figure: str, setting_index: int, trial: int) -> int:
    """The scene's RNG seed, from SeedSequence([seed, figure code, setting, trial])."""
    ss = np.random.SeedSequence([int(seed), FIGURE_CODES[figure], int(setting_index), int(trial)])
    return int(ss.generate_state(1, dtype=np.uint64)[0])


def constrained_solver() -> Callable | None:
    """``nec_casadi.comparisons.constrained.solve_constrained`` when that module exists, else None."""
    try:
        from nec_casadi.comparisons import constrained
    except ImportError:
        return None
    return getattr(constrained, "solve_constrained", None)


def constrained_available() -> bool:
    """Whether the constrained (Ipopt) curve can be computed in this installation."""
    return constrained_solver() is not None


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _result(method: str, status: str, motion: Motion | None, truth: Motion, iterations: int,
            t0: tuple[float, float]) -> MethodResult:
    if motion is None:
        nan = float("nan")
        k = truth.views - 1
        return MethodResult(method, status, (nan,) * k, (nan,) * k, nan, nan, iterations,
                            time.perf_counter() - t0[0], time.process_time() - t0[1])
    err = motion_errors(motion.rotations, motion.translations, truth.rotations, truth.translations)
    s = relative_scales(motion.translations)
    scale = float(s[0]) if s.size else float("nan")
    serr = float(err["scale_error"][0]) if err["scale_error"] else float("nan")
    return MethodResult(method, status, tuple(err["rotation_deg"]), tuple(err["translation_deg"]),
                        scale, serr, iterations, time.perf_counter() - t0[0],
                        time.process_time() - t0[1])


def run_eight_point(tracks: Tracks) -> MethodResult:
    """8-point per consecutive pair (scales by triangulation).  References: Section 6.1."""
    t0 = _clock()
    motion = eight_point_motion(tracks.calibrated())
    return _result("eight_point", "linear", motion, tracks.truth, 0, t0)


def pair_tracks(tracks: Tracks, j: int) -> Tracks:
    """The m = 2 sub-problem of views j, j+1 (0-based) with that pair's truth."""
    truth = None
    if tracks.truth is not None:
        truth = Motion(tracks.truth.rotations[j:j + 1], tracks.truth.translations[j:j + 1])
    K = None if tracks.K is None else tracks.K[j:j + 2]
    return Tracks(tracks.points[:, j:j + 2], K, truth)


def run_two_view(tracks: Tracks) -> MethodResult:
    """The normalized epipolar constraint on each consecutive pair alone.  References: eq. 4.17."""
    t0 = _clock()
    Rs, ps, statuses, its = [], [], [], 0
    for j in range(tracks.m - 1):
        est = estimate_motion(pair_tracks(tracks, j), estimator="fn")
        Rs.append(est.motion.rotations[0])
        ps.append(est.motion.translations[0])
        statuses.append(est.status)
        its += est.iterations
    status = statuses[0] if len(set(statuses)) == 1 else "|".join(statuses)
    res = _result("two_view", status, Motion(np.array(Rs), np.array(ps)), tracks.truth, its, t0)
    # each pair has its own unit translation: no relative scale is estimated
    return replace(res, scale=float("nan"), scale_error=float("nan"))


def run_multi_view(tracks: Tracks) -> MethodResult:
    """The multi-view normalized epipolar constraint on all views.  References: eq. 4.18."""
    t0 = _clock()
    est = estimate_motion(tracks, estimator="fn")  # the paper's F_n
    return _result("multi_view", est.status, est.motion, tracks.truth, est.iterations, t0)


def run_constrained(tracks: Tracks) -> MethodResult:
    """The constrained optimum (4.3)-(4.4) by Ipopt, from the same 8-point initialization.

    Set-up as in ``nec_casadi.comparisons.constrained``: corrected points started at the
    projections of the points triangulated at the initial motion
    (``nec_casadi.comparisons.bundle.triangulate``), constraints selected as for F_n.
    """
    t0 = _clock()
    solve = constrained_solver()
    if solve is None:
        return _result("constrained", "unavailable", None, tracks.truth, 0, t0)
    from nec_casadi.comparisons.bundle import triangulate
    from nec_casadi.comparisons.constrained import measurements

    meas = measurements(tracks)
    initial = linear_initialization(tracks.complete().calibrated())
    D = noise_metric(tracks.K, tracks.m, "auto")
    sel = select_constraints(tracks.calibrated(), essentials_of(initial), D,
                             constraint_pairs(tracks.m), 1e-9, tracks.visible)
    start = triangulate(meas, initial).projections
    out = solve(meas, initial, start, sel.mask)
    return _result("constrained", str(out.status), out.motion, tracks.truth, int(out.iterations), t0)


RUNNERS: dict[str, Callable[[Tracks], MethodResult]] = {
    "eight_point": run_eight_point,
    "two_view": run_two_view,
    "multi_view": run_multi_view,
    "constrained": run_constrained,
}


def run_method(name: str, tracks: Tracks) -> MethodResult:
    """Run one method; any failure becomes a status ``error: <Type>: <message>`` with NaN errors.

    A long run must not die on one bad trial; failures are counted in the summaries.
    """
    t0 = _clock()
    try:
        return RUNNERS[name](tracks)
    except Exception as exc:  # noqa: BLE001 - recorded, counted and reported per trial
        msg = str(exc).splitlines()[0][:120] if str(exc) else ""
        return _result(name, f"error: {type(exc).__name__}: {msg}", None, tracks.truth, 0, t0)


def run_trial(spec: TrialSpec) -> TrialResult:
    """Simulate the trial's scene and run its methods.  Deterministic in ``spec``."""
    seed = scene_seed(spec.seed, spec.figure, spec.setting_index, spec.trial)
    scene = replace(spec.scene, seed=seed)
    ratios = relative_scales(scene_motion(scene).translations)
    true_scale = float(ratios[0]) if ratios.size else float("nan")
    try:
        tracks = simulate(scene)
    except Exception as exc:  # noqa: BLE001 - a scene that cannot be drawn is a failed trial
        return TrialResult(spec, seed, true_scale, (), f"error: {type(exc).__name__}: {exc}")
    return TrialResult(spec, seed, true_scale, tuple(run_method(m, tracks) for m in spec.methods))


def run_trials_serial(specs: list[TrialSpec]) -> list[TrialResult]:
    """Run a chunk of trials in this process (the unit of work the executors ship)."""
    return [run_trial(s) for s in specs]
