"""Human-readable reports of a motion estimate (the JSON form is ``MotionEstimate.to_json``).

References: paper Section 6.1 (error measures), Tables 7.1-7.4.
"""

from __future__ import annotations

import numpy as np

from nec_casadi.geometry import so3_log
from nec_casadi.solvers.estimate_result import MotionEstimate


def _fmt_vec(v) -> str:
    return "[" + ", ".join(f"{x:+.6f}" for x in v) + "]"


def _num(v, spec: str) -> str:
    """A number, or "n/a" (e.g. a translation error when the true translation is zero)."""
    width = int(spec.split(".")[0] or 0)
    return format(v, spec) if v is not None and np.isfinite(v) else "n/a".rjust(width)


def objective_label(estimator: str) -> str:
    """How the ``objective`` of an estimate is named: F_n (4.18), or 4 x the constrained objective."""
    return "objective (corrected, 4 x (4.3))" if estimator == "corrected" else "objective F_n (4.18)"


def format_estimate(est: MotionEstimate) -> str:
    """A readable summary: motion per pair, objective, status, diagnostics, errors.

    The objective is labelled by the estimator that ran: F_n (4.18), or, for the corrected
    estimator, 4 x the constrained objective (4.3) (README: JSON formats, ``objective``).
    """
    name = objective_label(est.estimator)
    symbol = "objective" if est.estimator == "corrected" else "F_n"
    lines = [
        f"status      {est.status} after {est.iterations} iterations (converged: {est.converged})",
        f"objective   {name.removeprefix('objective ')} = {est.objective:.6g} ({est.metric} metric, {est.loss} loss)",
        f"gradient    |grad {symbol}| = {est.gradient_norm:.3g}",
        f"Hessian     eigenvalues {est.hessian_eigenvalues.min():.3g} .. {est.hessian_eigenvalues.max():.3g}",
        f"points      {int(np.sum(est.selection.mask.sum(axis=1) > 0))} used, "
        f"{len(est.selection.unobservable)} unobservable, {len(est.selection.reduced)} with reduced constraints",
    ]
    for d in est.degenerate_directions:
        lines.append(f"degenerate  {d}" if "(" in d else f"degenerate  flat direction: {d}")
    for note in est.notes:
        lines.append(f"note        {note}")
    lines.append("")
    lines.append("pair   rotation angle (deg)  axis                           translation (unit stack)")
    for i, (R, p) in enumerate(zip(est.motion.rotations, est.motion.translations)):
        w = so3_log(R)
        ang = np.degrees(np.linalg.norm(w))
        axis = w / np.linalg.norm(w) if np.linalg.norm(w) > 0 else w
        lines.append(f"{i + 1}-{i + 2}    {ang:10.4f}            {_fmt_vec(axis)}  {_fmt_vec(p)}")
    if est.errors is not None:
        lines.append("")
        lines.append("errors against the truth (Section 6.1)")
        lines.append("pair   rotation (deg)   translation (deg)")
        for i, (r, t) in enumerate(zip(est.errors["rotation_deg"], est.errors["translation_deg"])):
            lines.append(f"{i + 1}-{i + 2}    {_num(r, '12.4f')}   {_num(t, '15.4f')}")
        for i, s in enumerate(est.errors["scale_error"]):
            pct = None if s is None else 100 * s
            lines.append(f"scale |p{i + 2}|/|p{i + 1}| error " + (f"{pct:.2f}%" if pct is not None and np.isfinite(pct) else "n/a"))
    return "\n".join(lines)
