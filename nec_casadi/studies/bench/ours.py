"""Our methods in the benchmark: F_n (4.18) by Riemannian Newton with the Python
(CasADi virtual machine) and the C backends, and the Ipopt formulations of the
constrained problem (4.3)-(4.4) and of bundle adjustment.

The C backend and the Ipopt modules are written by other engineers; each
method is picked up as soon as its module imports, and is reported
"unavailable" with the reason until then.

References: paper eq. 4.18 (F_n), Section 5 (Newton), eq. 4.3-4.4 (constrained problem).
"""

from __future__ import annotations

import importlib

from nec_casadi.backends.generated_c import solve_c
from nec_casadi.backends.generated_corrected import solve_c_corrected
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import noise_metric
from nec_casadi.objective.constraints import constraint_pairs, select, select_constraints
from nec_casadi.solvers.corrected import keep_noise_flagged
from nec_casadi.solvers.estimate import essentials_of, estimate_motion
from nec_casadi.solvers.estimate_result import orient_by_cheirality
from nec_casadi.studies.bench.cases import Trial


def nec_solve(trial: Trial, backend: str = "python", estimator: str = "fn") -> tuple[Motion, str]:
    """estimate_motion from the shared start (noise metric "auto": pixel, K known)."""
    est = estimate_motion(trial.tracks, initial=trial.initial, backend=backend, estimator=estimator)
    return est.motion, est.status


def nec_solve_default_start(trial: Trial, backend: str = "c", estimator: str = "corrected") -> tuple[Motion, str]:
    """The whole API call as a user makes it: ``estimate_motion(tracks, backend=...)``, its own
    8-point initialization included (the start the peers are given is computed inside, timed)."""
    est = estimate_motion(trial.tracks, backend=backend, estimator=estimator)
    return est.motion, est.status


def nec_c_solver_prepare(trial: Trial, selection: str = "c") -> tuple:
    """Untimed: the inputs of ``c_backend.solve_c`` exactly as ``estimate_motion(backend="c")`` makes them.

    ``tracks.calibrated()``, ``noise_metric(tracks.K, m)`` (metric "auto") and the
    constraint mask of the selection at the (normalized) shared start, run by the C as that call runs it
    (``select(..., backend="c")``: the masks of ``select_constraints``, tests/objective/test_constraints_fast.py).
    ``selection="python"``: by the Python ``select_constraints`` (the same masks; the earlier sessions' prepare).
    """
    x, D, sel, initial = _selected(trial, selection)
    return x, D, sel.mask, initial


def _selected(trial: Trial, selection: str = "c") -> tuple:
    """The calibrated points, the noise metric, the selection at the normalized shared start (in C, or the Python
    ``select_constraints``: the same masks), that start."""
    tr = trial.tracks
    x = tr.calibrated()
    initial = trial.initial.normalized()
    D = noise_metric(tr.K, tr.m, "auto")
    if selection == "c":
        return x, D, select(x, D, initial, 1e-9, True, backend="c"), initial
    return x, D, select_constraints(x, essentials_of(initial), D, constraint_pairs(tr.m), 1e-9, True), initial


def nec_c_corrected_solver_prepare(trial: Trial, selection: str = "c") -> tuple:
    """Untimed: :func:`nec_c_solver_prepare` with the corrected estimator's masks
    (solvers.corrected.keep_noise_flagged), as ``estimate_motion`` makes them.  ``selection="python"``: the
    selection by the Python ``select_constraints`` (the same masks; the prepare until the eleventh session,
    benchmarks/bench_cold_m2.py)."""
    x, D, sel, initial = _selected(trial, selection)
    return x, D, keep_noise_flagged(sel, None).mask, initial


def nec_c_solver_solve(prepared: tuple):
    """Timed: only the C Newton iteration ``solve_c(x, D, mask, initial)`` (imported with this module: an
    import statement here would time the import system, 0.75 us a call)."""
    return solve_c(*prepared)


def nec_c_corrected_solver_solve(prepared: tuple):
    """Timed: only the C Newton iteration of the corrected estimator ``solve_c_corrected`` (imported with
    this module, as :func:`nec_c_solver_solve`'s)."""
    return solve_c_corrected(*prepared)


def nec_c_solver_finish(trial: Trial, res) -> tuple[Motion, str]:
    """Untimed: the sign of P by cheirality (as ``estimate_motion`` does), for scoring."""
    motion, _ = orient_by_cheirality(res.motion, trial.tracks.calibrated(), trial.tracks.visible)
    return motion, res.status


def nec_c_available() -> str | None:
    try:
        importlib.import_module("nec_casadi.backends.generated_c")
    except ImportError as exc:
        return f"nec_casadi.backends.generated_c not importable ({exc})"
    return None


def ipopt_available(kind: str) -> str | None:
    module = "nec_casadi.comparisons.constrained" if kind == "constrained" else "nec_casadi.comparisons.bundle"
    name = "solve_constrained" if kind == "constrained" else "solve_bundle"
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        return f"{module} not importable ({exc})"
    if not callable(getattr(mod, name, None)):
        return f"{module} has no {name}"
    try:
        importlib.import_module("nec_casadi.comparisons.bundle").triangulate  # noqa: B018
    except (ImportError, AttributeError) as exc:
        return f"nec_casadi.comparisons.bundle.triangulate unavailable ({exc})"
    return None


def ipopt_run(trial: Trial, kind: str) -> tuple[Motion, int, str]:
    """Ipopt from the shared start (motion, iterations, status); timed whole (set-up of the NLP for these data included).

    Constrained (4.3)-(4.4): the corrected points start at the projections of the
    points optimally triangulated at the start, with the corrected estimator's constraint
    selection at the start (solvers.corrected.keep_noise_flagged).  Bundle adjustment: the
    points start at that triangulation.
    """
    from nec_casadi.comparisons.bundle import solve_bundle, triangulate
    from nec_casadi.comparisons.constrained import measurements, solve_constrained

    meas = measurements(trial.tracks)
    structure = triangulate(meas, trial.initial)
    if kind == "constrained":
        sel = keep_noise_flagged(select_constraints(trial.x, essentials_of(trial.initial), meas.D,
                                                    constraint_pairs(trial.tracks.m), 1e-9, True), None)
        out = solve_constrained(meas, trial.initial, structure.projections, sel.mask)
    else:
        out = solve_bundle(meas, trial.initial, structure.points)
    return out.motion.normalized(), out.iterations, str(out.status)


def ipopt_solve(trial: Trial, kind: str) -> tuple[Motion, str]:
    """:func:`ipopt_run` as a bench method: (motion, status)."""
    motion, _, status = ipopt_run(trial, kind)
    return motion, status
