"""Minimum-norm least squares of the pair refinement in a fixed arithmetic (that of nec_pair_scores.c).

The two-view refinement (:func:`nec_casadi.diagnostics.two_view.refine_pairs`) steps with a
forward-difference Jacobian: a rounding change of one ulp in an iterate changes the Jacobian by
about 1e-9 relative (1 / FD_STEP), and over the iterations the refined minima drift apart by up to
1e-6 relative.  np.linalg.lstsq (LAPACK) cannot be mirrored in C, so the refinement solves its
5-column least squares here, operation by operation as ``pair_lstsq(..., sequential = 1)`` in
codegen/templates/nec_pair_lstsq.h: Householder QR with sequential sums (np.add.accumulate), then
back substitution when the triangular factor is surely of full rank, else a one-sided Jacobi SVD of
it with lstsq's cutoff (eps max(N, 5) s_max) for the minimum-norm step.  The C and numpy
refinements then take the same steps, bit for bit.

References: paper eq. 4.17 (the pair manifold's Gauss-Newton).
"""

from __future__ import annotations

import math

import numpy as np

DOF = 5  # columns: the pair manifold's dimension
EPS = float(np.finfo(float).eps)


def ieee_div(a: float, b: float) -> float:
    """a / b with the IEEE result for b = 0 (inf or NaN, as the C mirror), not ZeroDivisionError."""
    if b != 0.0:
        return a / b
    return math.nan if a == 0.0 or math.isnan(a) else math.copysign(math.inf, a) * math.copysign(1.0, b)


def sequential_dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """sum_i x_i y_i over the last axis, left to right (0.0 when empty)."""
    if x.shape[-1] == 0:
        return np.zeros(x.shape[:-1])
    return np.add.accumulate(x * y, axis=-1)[..., -1]


def householder_qr(J: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R (k, 5, 5) upper triangular and c = -(Q^T r)[:5] (k, 5) of J (k, N, 5), r (k, N), a stack
    (each system on its own: the same numbers as one call per system).  The columns of J and r are
    reflected together (the sums along the last axis run left to right in each row)."""
    k, N = r.shape
    X = np.concatenate([np.swapaxes(J, 1, 2), np.asarray(r, float)[:, None]], axis=1)  # (k, 6, N)
    for j in range(min(DOF, N)):
        x = X[:, j, j:]
        nx = np.sqrt(sequential_dot(x, x))
        live = nx != 0.0  # a zero column below the diagonal: nothing to reflect
        alpha = np.where(x[:, 0] > 0.0, -nx, nx)
        v0 = x[:, 0] - alpha
        vv = v0 * v0 + sequential_dot(x[:, 1:], x[:, 1:])
        x[:, 0] = np.where(live, v0, x[:, 0])
        beta = np.where(live & (vv > 0.0), 2.0 / np.where(vv > 0.0, vv, 1.0), 0.0)
        Y = X[:, j + 1:, j:]  # the remaining columns and r
        t = beta[:, None] * sequential_dot(x[:, None], Y)
        Y -= np.where(live[:, None], t, 0.0)[:, :, None] * x[:, None]
        x[:, 0] = np.where(live, alpha, x[:, 0])
    R = np.zeros((k, DOF, DOF))
    c = np.zeros((k, DOF))
    for j in range(min(DOF, N)):
        c[:, j] = -X[:, DOF, j]
        R[:, j, j:] = X[:, j:DOF, j]
    return R, c


def full_rank_solve(A: list[float], c: list[float], nmax: int) -> list[float] | None:
    """R^-1 c by back substitution when every singular value of the triangular R (row-major list of
    25) is surely above the cutoff (s_min >= 1 / |R^-1|_F, s_max <= |R|_F, a factor 4 to spare); else None."""
    if not all(abs(A[j * DOF + j]) > 0.0 for j in range(DOF)):
        return None
    Ri = [0.0] * (DOF * DOF)
    for j in range(DOF - 1, -1, -1):
        Ri[j * DOF + j] = 1.0 / A[j * DOF + j]
        for col in range(j + 1, DOF):
            t = 0.0
            for s in range(j + 1, col + 1):
                t += A[j * DOF + s] * Ri[s * DOF + col]
            Ri[j * DOF + col] = -t / A[j * DOF + j]
    fr = fi = 0.0
    for j in range(DOF * DOF):
        fr += A[j] * A[j]
        fi += Ri[j] * Ri[j]
    if not (ieee_div(1.0, math.sqrt(fi)) > 4.0 * EPS * float(max(nmax, DOF)) * math.sqrt(fr)):
        return None
    d = [0.0] * DOF
    for j in range(DOF - 1, -1, -1):
        t = c[j]
        for col in range(j + 1, DOF):
            t -= A[j * DOF + col] * d[col]
        d[j] = t / A[j * DOF + j]
    return d


def jacobi_solve(A: list[float], c: list[float], nmax: int) -> list[float]:
    """The minimum-norm solution of R d = c by a one-sided Jacobi SVD of R (columns rotated until
    orthogonal), singular values at or below eps max(nmax, 5) s_max dropped (lstsq's cutoff)."""
    A, V = list(A), [1.0 if i % (DOF + 1) == 0 else 0.0 for i in range(DOF * DOF)]
    for _ in range(60):
        rotated = False
        for j in range(DOF - 1):
            for col in range(j + 1, DOF):
                al = be = ga = 0.0
                for i in range(DOF):
                    al += A[i * DOF + j] * A[i * DOF + j]
                    be += A[i * DOF + col] * A[i * DOF + col]
                    ga += A[i * DOF + j] * A[i * DOF + col]
                if not (abs(ga) > EPS * math.sqrt(al * be)):
                    continue
                zeta = (be - al) / (2.0 * ga)
                t = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                cs = 1.0 / math.sqrt(1.0 + t * t)
                sn = cs * t
                for M in (A, V):
                    for i in range(DOF):
                        u, w = M[i * DOF + j], M[i * DOF + col]
                        M[i * DOF + j], M[i * DOF + col] = cs * u - sn * w, sn * u + cs * w
                rotated = True
        if not rotated:
            break
    s = []
    for j in range(DOF):
        t = 0.0
        for i in range(DOF):
            t += A[i * DOF + j] * A[i * DOF + j]
        s.append(math.sqrt(t))
    smax = 0.0
    for v in s:
        smax = v if v > smax else smax
    cut = EPS * float(max(nmax, DOF)) * smax
    d = [0.0] * DOF
    for j in range(DOF):
        if not (s[j] > cut):
            continue
        t = 0.0
        for i in range(DOF):
            t += A[i * DOF + j] * c[i]
        t = ieee_div(t, s[j] * s[j])
        for i in range(DOF):
            d[i] += V[i * DOF + j] * t
    return d


def householder_steps(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The minimum-norm argmin |J_i d + r_i| of a stack, J (k, N, 5), r (k, N): (k, 5), in the
    arithmetic of nec_pair_scores.c (module doc).  References: paper eq. 4.17."""
    R, c = householder_qr(J, r)
    N = J.shape[1]
    out = np.empty((len(R), DOF))
    for i, (A, ci) in enumerate(zip(R.reshape(len(R), -1).tolist(), c.tolist())):
        d = full_rank_solve(A, ci, N)
        out[i] = jacobi_solve(A, ci, N) if d is None else d
    return out
