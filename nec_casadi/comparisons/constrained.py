"""The original constrained problem (4.3)-(4.4) solved by Ipopt (CasADi nlpsol, exact Hessian).

Variables: the corrected image points x~ (two per observed image point, in the
units of the noise metric: pixels when K is given, calibrated coordinates
otherwise), the m-1 rotations as unit quaternions (constraint |q_i| = 1) and the
stacked translation P (constraint |P| = 1, the sphere of Section 5).  Objective:
the squared reprojection error sum |x~ - x|^2 (4.3) in that metric; constraints:
the epipolar constraints of (4.4) x~_j^T E_jk x~_k = 0 for the pairs (j, j+1),
(j, j+2), with E_jk built by (4.2) and (5.14).  The third constraint of (4.4)
(x~^T e3 = 1) is built in: x~_j = K_j^-1 [u~; 1].

The problem is not convex in x~; it is started from the projections of the
points triangulated at the initial motion (:func:`nec_casadi.comparisons.bundle.triangulate`),
which satisfy (4.4) at that motion.

This module also holds the small pieces the three Ipopt formulations share:
measurement set-up, quaternions, solver options and the status-returning call.

References: paper eq. 4.2-4.4, 5.14; Proposition 3.2 (sufficiency of (4.4)).
"""

from __future__ import annotations

import io
import math
import numbers
import time
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass

import casadi as ca
import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.errors import InputError
from nec_casadi.objective.constraints import constraint_pairs
from nec_casadi.objective.functions import essential_4_2, essential_5_14

SUCCESS = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
# Ipopt's "the search direction is becoming too small; the problem may be solved to the
# best possible precision": typical on zero-residual (noise-free) data.  Counted as
# converged only when the constraints hold to FEASIBILITY_TOL.
STALLED = "Search_Direction_Becomes_Too_Small"
FEASIBILITY_TOL = 1e-8
MAX_ITER = 1_000_000  # as NewtonOptions.max_iterations; Ipopt takes a C int (a larger value wrapped around)
# the settings of Ipopt's linear_solver option (those the bundled Ipopt lists; ma*, pardiso: HSL or a user library)
LINEAR_SOLVERS = ("mumps", "spral", "ma27", "ma57", "ma77", "ma86", "ma97", "pardiso", "custom")
NON_FINITE_START = "non_finite_start"  # the status of a problem whose f, g or first derivatives are not finite at x0


@dataclass(frozen=True)
class IpoptOptions:
    """Ipopt settings shared by the three formulations (output silenced).

    Each field is checked on construction (InputError naming it): Ipopt itself answers a value
    out of its range by printing the option's documentation and failing every solve.
    """

    max_iter: int = 200
    tol: float = 1e-10
    acceptable_tol: float = 1e-8
    linear_solver: str = "mumps"

    def __post_init__(self) -> None:
        """The ranges of the fields (InputError naming the first one out of its range)."""
        v = self.max_iter
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or not 0 <= v <= MAX_ITER:
            raise InputError(f"IpoptOptions.max_iter must be an integer in [0, {MAX_ITER}], got {v!r}")
        for name in ("tol", "acceptable_tol"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (math.isfinite(v) and v > 0):
                raise InputError(f"IpoptOptions.{name} must be a finite number > 0, got {v!r}")
        if self.linear_solver not in LINEAR_SOLVERS:
            raise InputError(f"IpoptOptions.linear_solver must be one of {', '.join(LINEAR_SOLVERS)}, "
                             f"got {self.linear_solver!r}")

    def as_dict(self) -> dict:
        """The nlpsol options: Ipopt silent (print_level 0, no banner), CasADi's timing off."""
        return {
            "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.max_iter": int(self.max_iter), "ipopt.tol": float(self.tol),
            "ipopt.acceptable_tol": float(self.acceptable_tol),
            "ipopt.linear_solver": self.linear_solver,
            "ipopt.hessian_approximation": "exact",
        }


@dataclass(frozen=True)
class Measurements:
    """The data of one problem in the units of the noise metric.

    x: (n, m, 3) calibrated homogeneous points (zeros where unseen); y: (n, m, 2)
    measured points in metric units; Kmeas: (m, 3, 3) maps calibrated to metric
    units (K for the pixel metric, I for the calibrated one); D: (m, 3, 3) the
    blocks of (4.9) in the same metric.
    """

    x: np.ndarray
    y: np.ndarray
    Kmeas: np.ndarray
    visible: np.ndarray
    D: np.ndarray
    metric: str

    @property
    def n(self) -> int:
        return self.x.shape[0]

    @property
    def m(self) -> int:
        return self.x.shape[1]

    @property
    def units(self) -> str:
        return "px" if self.metric == "pixel" else "calibrated"

    @property
    def observations(self) -> int:
        return int(self.visible.sum())


def measurements(tracks: Tracks, metric: str = "auto") -> Measurements:
    """Set up :class:`Measurements` for ``metric`` ('auto', 'pixel', 'calibrated')."""
    D = noise_metric(tracks.K, tracks.m, metric)
    used = "pixel" if metric == "pixel" or (metric == "auto" and tracks.K is not None) else "calibrated"
    vis = tracks.visible
    x = np.where(vis[:, :, None], tracks.calibrated(), 0.0)
    x[:, :, 2] = np.where(vis, 1.0, 0.0)
    Kmeas = tracks.K.copy() if used == "pixel" else np.repeat(np.eye(3)[None], tracks.m, axis=0)
    y = np.einsum("jab,ijb->ija", Kmeas, x)[:, :, :2]
    return Measurements(x, np.where(vis[:, :, None], y, np.nan), Kmeas, vis, D, used)


def quat_to_rotation(q):
    """Rotation of a unit quaternion (w, x, y, z); numpy or CasADi."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    rows = [
        [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
    ]
    if isinstance(q, np.ndarray):
        return np.array(rows, dtype=float)
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


def rotation_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    tr = np.trace(R)
    cands = [tr, R[0, 0], R[1, 1], R[2, 2]]
    k = int(np.argmax(cands))
    if k == 0:
        w = np.sqrt(1 + tr) / 2
        q = [w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)]
    else:
        i, j, l = [(0, 1, 2), (1, 2, 0), (2, 0, 1)][k - 1]
        s = np.sqrt(max(1 + R[i, i] - R[j, j] - R[l, l], 1e-300)) * 2
        v = np.zeros(3)
        v[i] = s / 4
        v[j] = (R[j, i] + R[i, j]) / s
        v[l] = (R[l, i] + R[i, l]) / s
        q = [(R[l, j] - R[j, l]) / s, *v]
    q = np.array(q)
    return q / np.linalg.norm(q)


def motion_symbols(m: int):
    """SX quaternions q (4(m-1)), stacked translation P (3(m-1)), rotations and translations."""
    q = ca.SX.sym("q", 4 * (m - 1))
    P = ca.SX.sym("P", 3 * (m - 1))
    Rs = [quat_to_rotation(q[4 * i: 4 * i + 4]) for i in range(m - 1)]
    ps = [P[3 * i: 3 * i + 3] for i in range(m - 1)]
    return q, P, Rs, ps


def motion_start(motion: Motion) -> np.ndarray:
    """Initial (q, P) vector of a motion (stacked translation normalized)."""
    mo = motion.normalized()
    return np.concatenate([rotation_to_quat(R) for R in mo.rotations] + [mo.stacked_translation])


def motion_from_vector(v: np.ndarray, m: int) -> Motion:
    """Inverse of :func:`motion_start` (quaternions and P renormalized)."""
    qs = v[: 4 * (m - 1)].reshape(m - 1, 4)
    Rs = np.array([quat_to_rotation(q / np.linalg.norm(q)) for q in qs])
    P = v[4 * (m - 1): 7 * (m - 1)]
    return Motion(Rs, P.reshape(m - 1, 3)).normalized()


def unit_norm_constraints(q, P, m: int):
    """|q_i|^2 - 1 (m-1 values) and |P|^2 - 1."""
    g = [ca.dot(q[4 * i: 4 * i + 4], q[4 * i: 4 * i + 4]) - 1 for i in range(m - 1)]
    return ca.vertcat(*g, ca.dot(P, P) - 1)


def essentials_symbolic(Rs, ps, m: int, pairs=None) -> list:
    """E_jk of the pairs of (4.4) (or of any pairs j < k), symbolic.

    Consecutive pairs by (4.2), next-but-one by (5.14), farther pairs (tracks with
    missing views) by (4.2) on the composed motion R_kj = R_{k-1}...R_j.
    """
    ess, skip = essential_4_2(), essential_5_14()
    Ec = [ess(Rs[i], ps[i]) for i in range(m - 1)]
    out = []
    for j, k in (constraint_pairs(m) if pairs is None else pairs):
        if k == j + 1:
            out.append(Ec[j])
        elif k == j + 2:
            out.append(skip(Ec[j], Rs[j], Ec[j + 1], Rs[j + 1]))
        else:
            R, p = Rs[j], ps[j]
            for i in range(j + 1, k):
                R, p = Rs[i] @ R, Rs[i] @ p + ps[i]
            out.append(ess(R, p))
    return out


def pairs_of_mask(meas: Measurements, mask: np.ndarray) -> tuple[tuple[int, int], ...]:
    """The view pairs the columns of a selection mask refer to.

    (4.4) for complete tracks; for tracks with missing views, the sorted union of
    (4.4) over each point's visible sub-sequence (as nec_casadi.objective.visibility).
    """
    if mask.shape[1] == 2 * meas.m - 3 and meas.visible.all():
        return tuple(constraint_pairs(meas.m))
    from nec_casadi.objective.visibility import group_by_visibility

    groups, _ = group_by_visibility(meas.visible)
    pairs = tuple(sorted({p for g in groups for p in g.pairs}))
    if len(pairs) != mask.shape[1]:
        raise ValueError(f"mask has {mask.shape[1]} columns, the visibility patterns use {len(pairs)} pairs")
    return pairs


@dataclass(frozen=True)
class IpoptRun:
    """Raw outcome of one Ipopt call."""

    x: np.ndarray
    objective: float
    iterations: int
    time_s: float
    status: str
    violation: float = float("nan")  # max |g| at the returned point
    message: str = ""  # the first line Ipopt or CasADi printed during the call ("" when silent)

    @property
    def converged(self) -> bool:
        ok = self.status in SUCCESS or (self.status == STALLED and self.violation <= FEASIBILITY_TOL)
        return ok and bool(np.isfinite(self.objective))


def start_defect(solver: ca.Function, x0: np.ndarray) -> str:
    """Which of x0, f, its gradient, g and its Jacobian is not finite at ``x0``, as a sentence
    ("" when all are finite).

    Evaluated by the solver's own functions, outside Ipopt (which would stop at once with
    Invalid_Number_Detected, CasADi printing a warning per evaluation).
    """
    if not np.all(np.isfinite(x0)):
        return "the start point is not finite"
    f, grad = solver.get_function("nlp_grad_f")(x0, [])
    g, jac = solver.get_function("nlp_jac_g")(x0, [])
    for what, v in (("the objective", f), ("its gradient", grad), ("the constraints", g),
                    ("their Jacobian", jac)):
        if not np.all(np.isfinite(np.array(v))):
            return f"{what} is not finite at the start"
    return ""


def _first_line(text: str) -> str:
    """The first non-blank line of ``text``, stripped of CasADi's time stamp (at most 200 characters)."""
    line = next((t.strip() for t in text.splitlines() if t.strip()), "")
    if line.startswith("CasADi - ") and "WARNING(" in line:
        line = line[line.index("WARNING("):]
    return line[:200]


def run_ipopt(name: str, nlp: dict, x0: np.ndarray, ng: int, options: IpoptOptions) -> IpoptRun:
    """Solve min f s.t. g = 0 from x0; failures come back as a status string, never raise.

    A start where f, g or their first derivatives are not finite is not passed to Ipopt
    (status ``non_finite_start``, ``message`` naming the first such quantity).  Whatever Ipopt
    or CasADi print during the call (option errors, evaluation warnings) is captured, never
    written to stdout or stderr: its first line is the run's ``message``.  (The capture swaps
    sys.stdout and sys.stderr for the call: another thread's prints meanwhile are captured too.)
    """
    t0 = time.perf_counter()
    x, f, iters, viol = np.asarray(x0, float), float("nan"), 0, float("nan")
    printed = io.StringIO()
    try:
        with redirect_stdout(printed), redirect_stderr(printed):
            solver = ca.nlpsol(name, "ipopt", nlp, options.as_dict())
            defect = start_defect(solver, x)
            if defect:
                return IpoptRun(x, f, 0, time.perf_counter() - t0, NON_FINITE_START, viol, defect)
            sol = solver(x0=x0, lbg=np.zeros(ng), ubg=np.zeros(ng))
        stats = solver.stats()
        x = np.array(sol["x"]).ravel()
        f = float(sol["f"])
        viol = float(np.max(np.abs(np.array(sol["g"])))) if ng else 0.0
        status = str(stats.get("return_status", "unknown"))
        iters = int(stats.get("iter_count", -1))
    except RuntimeError as exc:
        status = "ipopt_error: " + str(exc).strip().splitlines()[-1][:160]
    if not (np.all(np.isfinite(x)) and np.isfinite(f)) and status in SUCCESS:
        status = "non_finite"
    return IpoptRun(x, f, iters, time.perf_counter() - t0, status, viol, _first_line(printed.getvalue()))


@dataclass(frozen=True)
class ConstrainedResult:
    """Optimum of (4.3)-(4.4): motion, corrected points x~ (metric units), objective (units^2)."""

    motion: Motion
    corrected: np.ndarray  # (n, m, 2), NaN where unseen
    objective: float
    iterations: int
    time_s: float
    status: str
    converged: bool
    message: str = ""  # IpoptRun.message


@dataclass(frozen=True)
class _Observations:
    index: np.ndarray  # (n, m) variable slot of each observed image point, -1 if unseen


def _observation_index(visible: np.ndarray) -> _Observations:
    idx = -np.ones(visible.shape, dtype=int)
    idx[visible] = np.arange(int(visible.sum()))
    return _Observations(idx)


def solve_constrained(
    meas: Measurements, initial: Motion, start_points: np.ndarray, mask: np.ndarray,
    options: IpoptOptions | None = None,
) -> ConstrainedResult:
    """Solve (4.3)-(4.4) by Ipopt.

    start_points: (n, m, 2) initial x~ in metric units (e.g. the projections of
    points triangulated at ``initial``); mask: (n, 2m-3) constraints used per
    point (the same selection as F_n, so unobservable points are left out); its
    columns are the pairs of :func:`pairs_of_mask` (tracks with missing views: (4.4)
    over each point's visible views).
    References: paper eq. 4.3-4.4.
    """
    opt = options or IpoptOptions()
    n, m = meas.n, meas.m
    pairs = pairs_of_mask(meas, mask)
    obs = _observation_index(meas.visible)
    q, P, Rs, ps = motion_symbols(m)
    E = essentials_symbolic(Rs, ps, m, pairs)
    u = ca.SX.sym("u", 2 * meas.observations)
    Kinv = [np.linalg.inv(K) for K in meas.Kmeas]

    def xt(i, j):
        k = obs.index[i, j]
        return ca.mtimes(Kinv[j], ca.vertcat(u[2 * k], u[2 * k + 1], 1))

    cons = []
    for i in range(n):
        for l, (j, k) in enumerate(pairs):
            if mask[i, l] > 0 and meas.visible[i, j] and meas.visible[i, k]:
                cons.append(ca.dot(xt(i, j), ca.mtimes(E[l], xt(i, k))))
    y = meas.y[meas.visible].reshape(-1)
    f = ca.sumsqr(u - y)
    g = ca.vertcat(unit_norm_constraints(q, P, m), *cons)
    w = ca.vertcat(q, P, u)
    start = np.where(np.isfinite(start_points), start_points, meas.y)[meas.visible].reshape(-1)
    x0 = np.concatenate([motion_start(initial), start])
    run = run_ipopt("constrained_4_3", {"x": w, "f": f, "g": g}, x0, g.shape[0], opt)
    nm = 7 * (m - 1)
    corrected = np.full((n, m, 2), np.nan)
    corrected[meas.visible] = run.x[nm:].reshape(-1, 2)
    return ConstrainedResult(
        motion_from_vector(run.x, m), corrected, run.objective, run.iterations, run.time_s,
        run.status, run.converged, run.message,
    )
