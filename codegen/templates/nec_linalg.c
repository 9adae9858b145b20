/*
 * nec_linalg.c: generic numerics and the geometry of the motion manifold, in C99.
 *
 * Small 3x3 and vector helpers, and the manifold (the eigensolver nec_eigh is in nec_eigen.c)
 * SO(3)^(M-1) x S^(3M-4) of nec_casadi.solvers.manifold: the Householder basis V of the
 * sphere's tangent space (5.7), Rodrigues' formula and the geodesic (5.8)-(5.9).
 * The Cholesky factorization and triangular solves of the per-point code are in
 * nec_dense.h, where they are inlined into their callers; the pivoted LU (nec_i_lu, nec_i_lu_solve)
 * of the corrected estimator's KKT systems and the medians (nec_i_median by the k-th smallest: the selection's noise
 * levels, the estimate's outlier rule, the initialization's scales) are here.
 *
 * References: paper eq. 5.5-5.9; Section 5.
 */
#include "nec_internal.h"

#include <math.h>

/* ------------------------------------------------------------------ manifold */

/* Orthonormal V (NP x NC, row-major) with V^T P = 0 by a Householder reflection:
 * nec_casadi.solvers.manifold.sphere_basis.  References: paper eq. 5.7. */
void nec_i_sphere_basis(const double *P, double *V)
{
    double v[NP], nv = 0.0, s;
    int i, c, col, k = 0;
    for (i = 1; i < NP; ++i) if (fabs(P[i]) > fabs(P[k])) k = i;
    s = P[k] >= 0.0 ? 1.0 : -1.0;
    for (i = 0; i < NP; ++i) v[i] = P[i] - (i == k ? s : 0.0);
    for (i = 0; i < NP; ++i) nv += v[i] * v[i];
    for (i = 0; i < NP; ++i) {
        col = 0;
        for (c = 0; c < NP; ++c) {
            double h;
            if (c == k) continue;
            h = (i == c) ? 1.0 : 0.0;
            if (!(nv < 1e-30)) h -= 2.0 * v[i] * v[c] / nv;
            V[i * NC + col] = h;
            ++col;
        }
    }
}

static void hat3(const double *w, double *W)
{
    W[0] = 0.0;   W[1] = -w[2]; W[2] = w[1];
    W[3] = w[2];  W[4] = 0.0;   W[5] = -w[0];
    W[6] = -w[1]; W[7] = w[0];  W[8] = 0.0;
}

/* c = a x b (3-vectors). */
void nec_i_cross3(const double *a, const double *b, double *c)
{
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

void nec_i_mat3_mul(const double *A, const double *B, double *C)
{
    int i, j, k;
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) {
            double s = 0.0;
            for (k = 0; k < 3; ++k) s += A[3 * i + k] * B[3 * k + j];
            C[3 * i + j] = s;
        }
}

/* Rodrigues' formula: nec_casadi.geometry.so3_exp.  References: paper eq. 5.8. */
void nec_i_so3_exp(const double *w, double *E)
{
    double W[9], W2[9], th = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]), a, b;
    int i;
    hat3(w, W);
    nec_i_mat3_mul(W, W, W2);
    if (th < 1e-8) { a = 1.0; b = 0.5; }
    else { a = sin(th) / th; b = (1.0 - cos(th)) / (th * th); }
    for (i = 0; i < 9; ++i) E[i] = (i % 4 == 0 ? 1.0 : 0.0) + a * W[i] + b * W2[i];
}

double nec_i_norm(const double *v, int n)
{
    double s = 0.0;
    int i;
    for (i = 0; i < n; ++i) s += v[i] * v[i];
    return sqrt(s);
}

/* The geodesic (5.8)-(5.9) from (R, P) along delta: nec_casadi.solvers.manifold.MotionManifold.exp. */
void nec_i_manifold_exp(const double *R, const double *P, const double *delta, double *Rn, double *Pn)
{
    double V[NP * NC], X[NP], Ei[9], s, nP;
    int i, c;
    for (i = 0; i < M - 1; ++i) {
        nec_i_so3_exp(delta + 3 * i, Ei);
        nec_i_mat3_mul(R + 9 * i, Ei, Rn + 9 * i);
    }
    nec_i_sphere_basis(P, V);
    for (i = 0; i < NP; ++i) {
        X[i] = 0.0;
        for (c = 0; c < NC; ++c) X[i] += V[i * NC + c] * delta[3 * (M - 1) + c];
    }
    s = nec_i_norm(X, NP);
    if (s < 1e-15) for (i = 0; i < NP; ++i) Pn[i] = P[i];
    else for (i = 0; i < NP; ++i) Pn[i] = P[i] * cos(s) + X[i] / s * sin(s);
    nP = nec_i_norm(Pn, NP);
    for (i = 0; i < NP; ++i) Pn[i] /= nP;
}

/* ------------------------------------------------------------------ helpers */

/* R_i (row-major) as a column-major 3x3 kernel input. */
void nec_i_colmajor3(const double *R, double *Rk)
{
    int r, c;
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) Rk[r + 3 * c] = R[3 * r + c];
}

int nec_i_all_finite(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) if (!isfinite(v[i])) return 0;
    return 1;
}

/* ------------------------------------------------------------------ LU (the corrected estimator's KKT systems) */

/* In-place LU with partial pivoting of A (n x n row-major), piv (n); -1 when singular. */
int nec_i_lu(double *A, int n, int *piv)
{
    int i, j, k;
    for (k = 0; k < n; ++k) {
        int p = k;
        double big = fabs(A[k * n + k]);
        for (i = k + 1; i < n; ++i) if (fabs(A[i * n + k]) > big) { big = fabs(A[i * n + k]); p = i; }
        piv[k] = p;
        if (!(big > 0.0)) return -1;
        if (p != k)
            for (j = 0; j < n; ++j) { double t = A[k * n + j]; A[k * n + j] = A[p * n + j]; A[p * n + j] = t; }
        for (i = k + 1; i < n; ++i) {
            double f = A[i * n + k] / A[k * n + k];
            A[i * n + k] = f;
            if (f != 0.0) for (j = k + 1; j < n; ++j) A[i * n + j] -= f * A[k * n + j];
        }
    }
    return 0;
}

/* b (n x ncol row-major) <- A^-1 b from nec_i_lu. */
void nec_i_lu_solve(const double *A, int n, const int *piv, double *b, int ncol)
{
    int i, k, c;
    for (k = 0; k < n; ++k)
        if (piv[k] != k)
            for (c = 0; c < ncol; ++c) {
                double t = b[k * ncol + c]; b[k * ncol + c] = b[piv[k] * ncol + c]; b[piv[k] * ncol + c] = t;
            }
    for (i = 0; i < n; ++i)
        for (k = 0; k < i; ++k) {
            double f = A[i * n + k];
            if (f != 0.0) for (c = 0; c < ncol; ++c) b[i * ncol + c] -= f * b[k * ncol + c];
        }
    for (i = n - 1; i >= 0; --i) {
        double inv = 1.0 / A[i * n + i];
        for (k = i + 1; k < n; ++k) {
            double f = A[i * n + k];
            if (f != 0.0) for (c = 0; c < ncol; ++c) b[i * ncol + c] -= f * b[k * ncol + c];
        }
        for (c = 0; c < ncol; ++c) b[i * ncol + c] *= inv;
    }
}

/* The k-th smallest of a[0..n-1] (Wirth's selection; a is reordered, a[0..k-1] <= a[k]): nec_i_median's,
 * below. */
double nec_i_kth_smallest(double *a, int n, int k)
{
    int l = 0, h = n - 1;
    while (l < h) {
        const double piv = a[k];
        int i = l, j = h;
        do {
            while (a[i] < piv) ++i;
            while (piv < a[j]) --j;
            if (i <= j) { double t = a[i]; a[i] = a[j]; a[j] = t; ++i; --j; }
        } while (i <= j);
        if (j < k) l = i;
        if (k < i) h = j;
    }
    return a[k];
}

/* The median of the finite v[0..n) (reordered in place), as numpy.median: the mean of the two middle
 * values.  Insertion sort for a point's constraints (n <= 32), Wirth's selection over the points (the
 * same elements as a sort picks, in O(n): qsort's comparator calls were 13 us of the two-view estimate at
 * n = 100).  Shared (nec_internal.h). */
double nec_i_median(double *v, int n)
{
    double hi, lo;
    int i, j;
    if (n <= 32) {
        for (i = 1; i < n; ++i) {
            double t = v[i];
            for (j = i - 1; j >= 0 && v[j] > t; --j) v[j + 1] = v[j];
            v[j + 1] = t;
        }
        return (n % 2) ? v[n / 2] : (v[n / 2 - 1] + v[n / 2]) / 2.0;
    }
    hi = nec_i_kth_smallest(v, n, n / 2);  /* v[0..n/2) <= hi */
    if (n % 2) return hi;
    lo = v[0];
    for (i = 1; i < n / 2; ++i) if (v[i] > lo) lo = v[i];
    return (lo + hi) / 2.0;
}
