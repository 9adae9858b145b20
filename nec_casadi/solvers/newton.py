"""Riemannian Newton's method for F_n on SO(3)^(m-1) x S^(3m-4), made dependable.

Section 5's steps 1-3 (gradient g and Hessian H in the orthonormal basis
(5.6)-(5.7), Newton step delta = -H^-1 g, update along the geodesic (5.8)-(5.9))
with a trust region (exact subproblem by eigendecomposition, so an indefinite or
singular Hessian is handled) and stopping rules that end in a named status.
Where the exact Hessian is not positive definite and the cost offers a positive
semi-definite model (``cost.model_hessian(point)``: the Gauss-Newton part of the
corrected cost, solvers/corrected_chart.py), the step is taken on the model: far
from the minimum the terms linear in the residuals make H indefinite and the exact
trust-region step creeps along the boundary; near it H is positive definite and the
iteration is exact Newton, with its quadratic convergence (``NewtonOptions.model``).

References: paper Section 5 (Riemannian Newton's algorithm), eq. 5.8-5.13.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.errors import InputError
from nec_casadi.status import Status

NOISE_RTOL = 1e-11  # a rejected step predicting a decrease below NOISE_RTOL |F|: converged (F's precision)
NOISE_FACTOR = 100.0  # ... or below NOISE_FACTOR x the absolute decrement tolerance (F near 0)


@dataclass(frozen=True)
class NewtonOptions:
    """Stopping rules and trust-region parameters."""

    max_iterations: int = 100
    decrement_rtol: float = 1e-13  # predicted decrease <= rtol * F
    decrement_atol: float = 1e-24  # ... or <= atol * mean Hessian eigenvalue
    step_tol: float = 1e-12  # step norm (radians / sphere arc)
    initial_radius: float = 0.3
    max_radius: float = 1.5
    eta: float = 1e-4  # accept a step when actual/predicted > eta
    degenerate_rtol: float = 1e-7  # Hessian eigenvalue below rtol * max: a flat direction
    stall_window: int = 20  # iterations over which progress is judged
    stall_rtol: float = 1e-2  # ... stalled when F fell by less than this fraction in the window
    stall_radius: float = 0.1  # ... while the trust region stayed below this radius
    model: bool = True  # step on the cost's positive semi-definite model where H is indefinite

    def __post_init__(self):
        """Each field of its type and in its range, else InputError naming it (the C backend takes
        max_iterations as a C int: a larger value wrapped around)."""
        check_options(self)


MAX_ITERATIONS = 1_000_000
_NONNEGATIVE = ("decrement_rtol", "decrement_atol", "step_tol", "stall_rtol", "stall_radius")


def check_options(o: NewtonOptions) -> None:
    """The ranges of :class:`NewtonOptions` (InputError naming the first field out of its range)."""
    def integer(name: str, lo: int, hi: int) -> None:
        v = getattr(o, name)
        if isinstance(v, bool) or not isinstance(v, numbers.Integral) or not lo <= v <= hi:
            raise InputError(f"NewtonOptions.{name} must be an integer in [{lo}, {hi}], got {v!r}")

    def real(name: str, ok, what: str) -> None:
        v = getattr(o, name)
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or not ok(v):
            raise InputError(f"NewtonOptions.{name} must be a finite number {what}, got {v!r}")

    integer("max_iterations", 0, MAX_ITERATIONS)
    integer("stall_window", 1, MAX_ITERATIONS)
    for name in _NONNEGATIVE:
        real(name, lambda v: v >= 0, ">= 0")
    real("initial_radius", lambda v: v > 0, "> 0")
    real("max_radius", lambda v: v > 0, "> 0")
    real("eta", lambda v: 0 <= v < 1, "in [0, 1)")
    real("degenerate_rtol", lambda v: 0 <= v < 1, "in [0, 1)")
    if not isinstance(o.model, (bool, np.bool_)):
        raise InputError(f"NewtonOptions.model must be True or False, got {o.model!r}")


DEFAULT_OPTIONS = NewtonOptions()  # the defaults, built (and checked) once: `options or DEFAULT_OPTIONS`


@dataclass(frozen=True)
class NewtonResult:
    """Outcome of one Riemannian Newton run."""

    motion: Motion
    value: float
    gradient: np.ndarray
    hessian: np.ndarray
    iterations: int
    status: Status  # a str enum: compares equal to its JSON string
    history: tuple = field(default_factory=tuple)  # (F, |g|, radius) per iteration
    # (eigenvalues ascending, eigenvectors as columns) of the symmetrized hessian when the solver already
    # has them (the C Newton's last decomposition), else None: solvers.reselection.hessian_eigen computes them
    eigen: tuple | None = field(default=None, compare=False, repr=False)

    @property
    def converged(self) -> bool:
        return Status(self.status).converged

    @property
    def gradient_norm(self) -> float:
        return float(np.linalg.norm(self.gradient))


def trust_region_step(g: np.ndarray, H: np.ndarray, radius: float, eigen: tuple | None = None) -> np.ndarray:
    """Exact minimizer of g^T p + p^T H p / 2 over |p| <= radius (More-Sorensen by eigh; ``eigen``:
    H's (lam, Q) when known)."""
    lam, Q = np.linalg.eigh(H) if eigen is None else eigen
    a = Q.T @ g
    lmin = lam[0]
    scale = max(abs(lam[-1]), 1e-300)
    if lmin > 1e-14 * scale:
        p = -a / lam
        if np.linalg.norm(p) <= radius:
            return Q @ p

    def norm_at(mu):
        return np.linalg.norm(a / (lam + mu))

    lo = max(0.0, -lmin) * (1.0 + 1e-12) + 1e-14 * scale
    if norm_at(lo) <= radius:
        # hard case: move to the boundary along the lowest eigenvector
        p = -a / (lam + lo)
        tau = np.sqrt(max(radius**2 - p @ p, 0.0))
        return Q @ p + tau * Q[:, 0]
    hi = lo + np.linalg.norm(g) / radius + scale
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if norm_at(mid) > radius:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * hi:
            break
    return Q @ (-a / (lam + hi))


def first_radius(newton_positive: np.ndarray, initial_radius: float) -> float:
    """The first trust-region radius: min(initial_radius, |p+|), p+ the Newton step on the positive part of H.

    Used when the Hessian at the start is positive definite (p+ is then the Newton step); with an
    indefinite one the radius stays initial_radius: clipping it to |p+| there (at m = 4 the start
    is 0.05-0.10 from the minimum, |p+| 0.04-0.12, the step at 0.3 rejected) saved an iteration
    but sent F_n on XY-XY seed 1 (20 points) to a higher minimum (164.77 against 160.08).
    Floored at initial_radius / 1000 (a start at the minimum keeps a usable radius).
    References: paper Section 5.
    """
    pplus = float(np.linalg.norm(newton_positive))
    return min(initial_radius, max(pplus, 1e-3 * initial_radius))


def _stalled(history: list, opt: NewtonOptions) -> bool:
    """No real progress over a window with a small trust region: an ill-conditioned valley.

    F_n has such valleys where a point's Grammian is nearly singular (rectilinear-like
    motion, a point near an epipole); Newton then creeps and would run into the cap.
    """
    w = opt.stall_window
    if len(history) <= w:
        return False
    F_old, F_new = history[-w - 1][0], history[-1][0]
    small = max(r for _, _, r in history[-w:]) < opt.stall_radius
    return small and (F_old - F_new) <= opt.stall_rtol * abs(F_new)


def step_hessian(cost, x: Motion, H: np.ndarray, opt: NewtonOptions):
    """(the Hessian of the step's model, its eigh): H, or the cost's model where H is not
    positive definite (module docstring).  References: paper Section 5."""
    lam, Q = np.linalg.eigh(H)
    model = getattr(cost, "model_hessian", None) if opt.model else None
    if model is None or lam[0] > opt.degenerate_rtol * max(abs(lam[-1]), 1e-300):
        return H, lam, Q
    Hm = model(x)
    if Hm is None or not np.all(np.isfinite(Hm)):
        return H, lam, Q
    return (Hm, *np.linalg.eigh(Hm))


def riemannian_newton(cost, x0: Motion, options: NewtonOptions | None = None) -> NewtonResult:
    """Minimize ``cost`` (with ``.manifold`` and ``.evaluate(point)``, optionally
    ``.model_hessian(point)``) from x0."""
    opt = options or DEFAULT_OPTIONS
    M = cost.manifold
    x = x0.normalized()
    ev = cost.evaluate(x)
    radius = opt.initial_radius
    history = []
    status = Status.MAX_ITERATIONS
    it = 0
    for it in range(1, opt.max_iterations + 1):
        g, H, F = ev.gradient, ev.hessian, ev.value
        history.append((F, float(np.linalg.norm(g)), radius))
        if not (np.isfinite(F) and np.all(np.isfinite(g)) and np.all(np.isfinite(H))):
            status = Status.NON_FINITE
            break
        H, lam, Q = step_hessian(cost, x, H, opt)
        top = max(abs(lam[-1]), 1e-300)
        good = lam > opt.degenerate_rtol * top
        a = Q.T @ g
        if it == 1 and lam[0] > opt.degenerate_rtol * top:  # Hessian positive definite: the start's own scale
            radius = first_radius(a / lam, opt.initial_radius)
            history[-1] = (F, history[-1][1], radius)
        dec = float(np.sum(a[good] ** 2 / lam[good]))
        g_flat = float(np.linalg.norm(a[~good]))
        tol = max(opt.decrement_rtol * abs(F), opt.decrement_atol * float(np.mean(np.abs(lam))))
        if np.linalg.norm(g) == 0.0 or (0.5 * dec <= tol and g_flat**2 <= tol * top):
            status = Status.CONVERGED_DECREMENT
            it -= 1
            break
        p = trust_region_step(g, H, radius, (lam, Q))
        pred = -(g @ p + 0.5 * p @ H @ p)
        x_new = M.exp(x, p)
        ev_new = cost.evaluate(x_new)
        actual = F - ev_new.value
        rho = actual / pred if pred > 0 else (1.0 if actual >= 0 else -1.0)
        pn = float(np.linalg.norm(p))
        if rho < 0.25:
            radius = 0.25 * pn
        elif rho > 0.75 and pn >= 0.99 * radius:
            radius = min(2.0 * radius, opt.max_radius)
        if rho > opt.eta and np.isfinite(ev_new.value):
            x, ev = x_new, ev_new
            if pn <= opt.step_tol:
                status = Status.CONVERGED_STEP
                break
        elif 0.0 < pred <= max(NOISE_RTOL * abs(F), NOISE_FACTOR * opt.decrement_atol * float(np.mean(np.abs(lam)))):
            # (not relative to tol: estimate_motion's first solve has a coarse decrement_rtol)
            # the model's decrease is below the precision at which F is evaluated (the corrected
            # cost's projection): no step can be verified any more, x is the minimum to that precision
            status = Status.CONVERGED_DECREMENT
            break
        if _stalled(history, opt):
            status = Status.STALLED_ILL_CONDITIONED
            break
        if radius < opt.step_tol:
            status = (Status.CONVERGED_STEP if pred <= max(tol, 1e-300) * 1e3
                      else Status.TRUST_REGION_COLLAPSED)
            break
    return NewtonResult(x, ev.value, ev.gradient, ev.hessian, it, status, tuple(history))
