/*
 * nec_pair_lstsq.h: the least squares of one Gauss-Newton step of the pair-consistency test
 * (nec_pair_scores.c): the minimum-norm d = -J^+ z of the forward-difference Jacobian J (N x 5) as
 * np.linalg.lstsq (singular values below eps max(N, 5) s_max dropped): Householder QR of J, then back
 * substitution when R is surely of full rank, else a one-sided Jacobi SVD of R.  The scores' sums use
 * four chains (pair_dot); the refinement's are sequential, operation by operation as
 * nec_casadi.diagnostics.householder, so both take the same steps.  Static, included by
 * nec_pair_scores.c alone: each step's O(N) Householder loops stay in its translation unit.
 *
 * References: paper eq. 4.17 (the two-view F_n it minimizes).
 */
#ifndef NEC_PAIR_LSTSQ_H
#define NEC_PAIR_LSTSQ_H

#include "nec_pair_residuals.h"

#include <float.h>
#include <math.h>
#include <string.h>

/* When the triangular R (5 x 5, row-major) has every singular value surely above lstsq's cutoff
 * eps max(nmax, 5) s_max (s_min >= 1 / |R^-1|_F, s_max <= |R|_F, with a factor 4 to spare), the
 * minimum-norm step is the unique least-squares one: d = R^-1 c by back substitution; returns 1.
 * Otherwise 0 (the SVD decides which directions to drop). */
static int pair_full_rank_solve(const double *A, const double *c, int nmax, double *d)
{
    double Ri[PAIR_DOF * PAIR_DOF], fr = 0.0, fi = 0.0;
    int j, l, t;
    for (j = 0; j < PAIR_DOF; ++j)
        if (!(fabs(A[j * PAIR_DOF + j]) > 0.0)) return 0;
    memset(Ri, 0, sizeof(Ri));
    for (j = PAIR_DOF - 1; j >= 0; --j) {  /* R^-1, upper triangular, row by row from the last */
        Ri[j * PAIR_DOF + j] = 1.0 / A[j * PAIR_DOF + j];
        for (l = j + 1; l < PAIR_DOF; ++l) {
            double t2 = 0.0;
            for (t = j + 1; t <= l; ++t) t2 += A[j * PAIR_DOF + t] * Ri[t * PAIR_DOF + l];
            Ri[j * PAIR_DOF + l] = -t2 / A[j * PAIR_DOF + j];
        }
    }
    for (j = 0; j < PAIR_DOF * PAIR_DOF; ++j) {
        fr += A[j] * A[j];
        fi += Ri[j] * Ri[j];
    }
    if (!(1.0 / sqrt(fi) > 4.0 * DBL_EPSILON * (double)(nmax > PAIR_DOF ? nmax : PAIR_DOF) * sqrt(fr))) return 0;
    for (j = PAIR_DOF - 1; j >= 0; --j) {
        double t2 = c[j];
        for (l = j + 1; l < PAIR_DOF; ++l) t2 -= A[j * PAIR_DOF + l] * d[l];
        d[j] = t2 / A[j * PAIR_DOF + j];
    }
    return 1;
}

/* x . y left to right (nec_casadi.diagnostics.householder.sequential_dot): the refinement's least
 * squares, which numpy mirrors operation by operation. */
static double pair_dot_seq(const double *x, const double *y, int n)
{
    double s = 0.0;
    int i;
    for (i = 0; i < n; ++i) s += x[i] * y[i];
    return s;
}

/* d = argmin |J d + r| of minimum norm (np.linalg.lstsq, rcond None, cutoff eps max(nmax, 5) s_max):
 * nec_casadi.diagnostics.householder.householder_steps (sequential != 0: the same operations).
 * J is given by columns (5 x n, column j at J + j n) and overwritten, r (n) too. */
static void pair_lstsq(double *J, double *r, int n, int nmax, int sequential, double *d)
{
    double (*dot)(const double *, const double *, int) = sequential ? pair_dot_seq : pair_dot;
    double A[PAIR_DOF * PAIR_DOF], V[PAIR_DOF * PAIR_DOF], c[PAIR_DOF], s[PAIR_DOF], smax = 0.0, cut;
    int j, i, l, sweep, rot;
    memset(A, 0, sizeof(A));
    memset(c, 0, sizeof(c));
    /* Householder QR: A (row-major 5 x 5) = R, c = (Q^T (-r))[0:5] */
    for (j = 0; j < PAIR_DOF; ++j) {
        double *x = J + (size_t)j * n, nx = 0.0, alpha, v0, vv, beta;
        if (j >= n) break;
        nx = sqrt(dot(x + j, x + j, n - j));
        if (nx == 0.0) continue;  /* a zero column below the diagonal: nothing to reflect */
        alpha = x[j] > 0.0 ? -nx : nx;
        v0 = x[j] - alpha;
        vv = v0 * v0 + dot(x + j + 1, x + j + 1, n - j - 1);
        x[j] = v0;
        beta = vv > 0.0 ? 2.0 / vv : 0.0;
        for (l = j + 1; l < PAIR_DOF; ++l) {  /* H y = y - beta v (v^T y) on the remaining columns */
            double *y = J + (size_t)l * n, t = beta * dot(x + j, y + j, n - j);
            for (i = j; i < n; ++i) y[i] -= t * x[i];
        }
        {
            double t = beta * dot(x + j, r + j, n - j);
            for (i = j; i < n; ++i) r[i] -= t * x[i];
        }
        x[j] = alpha;
    }
    for (j = 0; j < PAIR_DOF && j < n; ++j) {
        c[j] = -r[j];
        for (l = j; l < PAIR_DOF; ++l) A[j * PAIR_DOF + l] = J[(size_t)l * n + j];
    }
    if (pair_full_rank_solve(A, c, nmax, d)) return;
    /* one-sided Jacobi SVD of A: A V = U S (columns of A rotated until orthogonal) */
    for (i = 0; i < PAIR_DOF * PAIR_DOF; ++i) V[i] = (i % (PAIR_DOF + 1) == 0) ? 1.0 : 0.0;
    for (sweep = 0; sweep < 60; ++sweep) {
        rot = 0;
        for (j = 0; j < PAIR_DOF - 1; ++j)
            for (l = j + 1; l < PAIR_DOF; ++l) {
                double al = 0.0, be = 0.0, ga = 0.0, zeta, t, cs, sn;
                for (i = 0; i < PAIR_DOF; ++i) {
                    al += A[i * PAIR_DOF + j] * A[i * PAIR_DOF + j];
                    be += A[i * PAIR_DOF + l] * A[i * PAIR_DOF + l];
                    ga += A[i * PAIR_DOF + j] * A[i * PAIR_DOF + l];
                }
                if (!(fabs(ga) > DBL_EPSILON * sqrt(al * be))) continue;
                zeta = (be - al) / (2.0 * ga);
                t = (zeta >= 0.0 ? 1.0 : -1.0) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
                cs = 1.0 / sqrt(1.0 + t * t);
                sn = cs * t;
                for (i = 0; i < PAIR_DOF; ++i) {
                    double x = A[i * PAIR_DOF + j], y = A[i * PAIR_DOF + l];
                    A[i * PAIR_DOF + j] = cs * x - sn * y;
                    A[i * PAIR_DOF + l] = sn * x + cs * y;
                    x = V[i * PAIR_DOF + j];
                    y = V[i * PAIR_DOF + l];
                    V[i * PAIR_DOF + j] = cs * x - sn * y;
                    V[i * PAIR_DOF + l] = sn * x + cs * y;
                }
                rot = 1;
            }
        if (!rot) break;
    }
    for (j = 0; j < PAIR_DOF; ++j) {
        double t = 0.0;
        for (i = 0; i < PAIR_DOF; ++i) t += A[i * PAIR_DOF + j] * A[i * PAIR_DOF + j];
        s[j] = sqrt(t);
        if (s[j] > smax) smax = s[j];
    }
    cut = DBL_EPSILON * (double)(nmax > PAIR_DOF ? nmax : PAIR_DOF) * smax;
    for (i = 0; i < PAIR_DOF; ++i) d[i] = 0.0;
    for (j = 0; j < PAIR_DOF; ++j) {
        double t = 0.0;
        if (!(s[j] > cut)) continue;
        for (i = 0; i < PAIR_DOF; ++i) t += A[i * PAIR_DOF + j] * c[i];
        t /= s[j] * s[j];  /* (u_j . c) / s_j with u_j = A e_j / s_j */
        for (i = 0; i < PAIR_DOF; ++i) d[i] += V[i * PAIR_DOF + j] * t;
    }
}

#endif
