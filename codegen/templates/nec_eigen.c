/*
 * nec_eigen.c: the symmetric eigensolver nec_eigh (trust-region step of every Newton iteration,
 * constraint selection): Householder reduction to tridiagonal form, then the implicit QL method
 * with Wilkinson-like shifts (tred2 / tql2 of EISPACK, in the arrangement of JAMA), eigenvalues
 * ascending, eigenvectors in the columns of Q.  About 4/3 n^3 + 3 n^3 flops against the many
 * sweeps of cyclic Jacobi (the previous solver): at n = 29 (m = 6) 0.26 ms -> about 0.03 ms, at
 * n = 53 (m = 10) 1.5 ms -> about 0.1 ms per call, a fixed cost of every Newton iteration.
 *
 * References: paper Section 5 (the Newton step needs the Hessian's spectrum).
 */
#include "nec_internal.h"

#include <math.h>

/* Householder tridiagonalization of V (n x n row-major, symmetric on entry): on exit V holds the
 * orthogonal transformation, d the diagonal and e the sub-diagonal (e[0] = 0). */
static void tridiagonalize(int n, double *V, double *d, double *e)
{
    int i, j, k;
    for (j = 0; j < n; ++j) d[j] = V[(n - 1) * n + j];
    for (i = n - 1; i > 0; --i) {
        double scale = 0.0, h = 0.0;
        for (k = 0; k < i; ++k) scale += fabs(d[k]);
        if (scale == 0.0) {
            e[i] = d[i - 1];
            for (j = 0; j < i; ++j) { d[j] = V[(i - 1) * n + j]; V[i * n + j] = 0.0; V[j * n + i] = 0.0; }
        } else {
            double f, g, hh;
            for (k = 0; k < i; ++k) { d[k] /= scale; h += d[k] * d[k]; }
            f = d[i - 1];
            g = sqrt(h);
            if (f > 0) g = -g;
            e[i] = scale * g;
            h -= f * g;
            d[i - 1] = f - g;
            for (j = 0; j < i; ++j) e[j] = 0.0;
            for (j = 0; j < i; ++j) {
                f = d[j];
                V[j * n + i] = f;
                g = e[j] + V[j * n + j] * f;
                for (k = j + 1; k <= i - 1; ++k) { g += V[k * n + j] * d[k]; e[k] += V[k * n + j] * f; }
                e[j] = g;
            }
            f = 0.0;
            for (j = 0; j < i; ++j) { e[j] /= h; f += e[j] * d[j]; }
            hh = f / (h + h);
            for (j = 0; j < i; ++j) e[j] -= hh * d[j];
            for (j = 0; j < i; ++j) {
                f = d[j];
                g = e[j];
                for (k = j; k <= i - 1; ++k) V[k * n + j] -= (f * e[k] + g * d[k]);
                d[j] = V[(i - 1) * n + j];
                V[i * n + j] = 0.0;
            }
        }
        d[i] = h;
    }
    for (i = 0; i < n - 1; ++i) {  /* accumulate the transformations */
        double h;
        V[(n - 1) * n + i] = V[i * n + i];
        V[i * n + i] = 1.0;
        h = d[i + 1];
        if (h != 0.0) {
            for (k = 0; k <= i; ++k) d[k] = V[k * n + i + 1] / h;
            for (j = 0; j <= i; ++j) {
                double g = 0.0;
                for (k = 0; k <= i; ++k) g += V[k * n + i + 1] * V[k * n + j];
                for (k = 0; k <= i; ++k) V[k * n + j] -= g * d[k];
            }
        }
        for (k = 0; k <= i; ++k) V[k * n + i + 1] = 0.0;
    }
    for (j = 0; j < n; ++j) { d[j] = V[(n - 1) * n + j]; V[(n - 1) * n + j] = 0.0; }
    V[(n - 1) * n + n - 1] = 1.0;
    e[0] = 0.0;
}

/* Implicit QL on the tridiagonal (d, e), rotations accumulated into V's columns. */
static void tridiagonal_ql(int n, double *V, double *d, double *e)
{
    const double eps = 2.220446049250313e-16;
    double f = 0.0, tst1 = 0.0;
    int i, k, l, m, iter;
    for (i = 1; i < n; ++i) e[i - 1] = e[i];
    e[n - 1] = 0.0;
    for (l = 0; l < n; ++l) {
        double t = fabs(d[l]) + fabs(e[l]);
        if (t > tst1) tst1 = t;
        m = l;
        while (m < n - 1 && !(fabs(e[m]) <= eps * tst1)) ++m;
        if (m > l) {
            iter = 0;
            do {
                double g = d[l], p = (d[l + 1] - g) / (2.0 * e[l]), r = hypot(p, 1.0), dl1, h, c, c2, c3, el1, s, s2;
                if (p < 0) r = -r;
                d[l] = e[l] / (p + r);
                d[l + 1] = e[l] * (p + r);
                dl1 = d[l + 1];
                h = g - d[l];
                for (i = l + 2; i < n; ++i) d[i] -= h;
                f += h;
                p = d[m];
                c = 1.0; c2 = c; c3 = c; el1 = e[l + 1]; s = 0.0; s2 = 0.0;
                for (i = m - 1; i >= l; --i) {
                    c3 = c2; c2 = c; s2 = s;
                    g = c * e[i];
                    h = c * p;
                    r = hypot(p, e[i]);
                    e[i + 1] = s * r;
                    s = e[i] / r;
                    c = p / r;
                    p = c * d[i] - s * g;
                    d[i + 1] = h + s * (c * g + s * d[i]);
                    for (k = 0; k < n; ++k) {
                        double *vk = V + k * n;
                        h = vk[i + 1];
                        vk[i + 1] = s * vk[i] + c * h;
                        vk[i] = c * vk[i] - s * h;
                    }
                }
                p = -s * s2 * c3 * el1 * e[l] / dl1;
                e[l] = s * p;
                d[l] = c * p;
            } while (fabs(e[l]) > eps * tst1 && ++iter < 100);
        }
        d[l] += f;
        e[l] = 0.0;
    }
}

/* Symmetric eigen-decomposition (API: nec_solver.h): ascending lam, Q row-major with the
 * eigenvectors as columns; A is n x n row-major, n <= NEC_D (its symmetric part is used). */
void nec_eigh(int n, const double *A, double *lam, double *Q)
{
    double e[DD];
    int i, j, r;
    for (i = 0; i < n; ++i)
        for (j = 0; j <= i; ++j) Q[i * n + j] = Q[j * n + i] = 0.5 * (A[i * n + j] + A[j * n + i]);
    tridiagonalize(n, Q, lam, e);
    tridiagonal_ql(n, Q, lam, e);
    for (i = 0; i < n - 1; ++i) {  /* selection sort, ascending */
        int k = i;
        for (j = i + 1; j < n; ++j) if (lam[j] < lam[k]) k = j;
        if (k != i) {
            double tmp = lam[i]; lam[i] = lam[k]; lam[k] = tmp;
            for (r = 0; r < n; ++r) { tmp = Q[r * n + i]; Q[r * n + i] = Q[r * n + k]; Q[r * n + k] = tmp; }
        }
    }
}
