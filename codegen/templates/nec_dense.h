/*
 * nec_dense.h: the small dense Cholesky and triangular solves of the per-point work (the
 * Grammian G of (4.14) in nec_objective.c and nec_corrected_points.c, the KKT blocks of
 * (4.3)-(4.5) in nec_corrected_kkt.h).  static inline, so that each caller specializes them to its
 * sizes: in another translation unit nec_evaluate is about 1.5x slower at M = 2.
 * Matrices are row-major; C is the lower Cholesky factor, G = C C^T.
 */
#ifndef NEC_DENSE_H
#define NEC_DENSE_H

#include <math.h>
#include <stddef.h>

/* In-place Cholesky G = C C^T (lower, row-major); returns 0, or -1 as soon as a pivot C_jj^2 is not
 * above ``floor_`` (0: not positive definite). */
static inline int nec_d_chol_floor(double *G, int n, double floor_)
{
    int i, j, k;
    for (j = 0; j < n; ++j) {
        double d = G[j * n + j];
        for (k = 0; k < j; ++k) d -= G[j * n + k] * G[j * n + k];
        if (!(d > floor_)) return -1;
        d = sqrt(d);
        G[j * n + j] = d;
        for (i = j + 1; i < n; ++i) {
            double s = G[i * n + j];
            for (k = 0; k < j; ++k) s -= G[i * n + k] * G[j * n + k];
            G[i * n + j] = s / d;
        }
    }
    return 0;
}

/* In-place Cholesky G = C C^T (lower, row-major); returns 0, or -1 if not positive definite. */
static inline int nec_d_chol(double *G, int n)
{
    return nec_d_chol_floor(G, n, 0.0);
}

/* b <- C^-1 b in place: b has ncol columns, row-major with leading dimension ld (>= ncol). */
static inline void nec_d_forward(const double *C, int n, double *b, int ncol, int ld)
{
    int i, k, c;
    for (i = 0; i < n; ++i) {
        double *bi = b + (size_t)i * ld;
        for (k = 0; k < i; ++k) {
            double f = C[i * n + k];
            const double *bk = b + (size_t)k * ld;
            if (f != 0.0)
                for (c = 0; c < ncol; ++c) bi[c] -= f * bk[c];
        }
        if (ncol == 1) bi[0] /= C[i * n + i];
        else {  /* one division per row */
            double inv = 1.0 / C[i * n + i];
            for (c = 0; c < ncol; ++c) bi[c] *= inv;
        }
    }
}

/* b <- C^-T b in place, one column. */
static inline void nec_d_backward(const double *C, int n, double *b)
{
    int i, k;
    for (i = n - 1; i >= 0; --i) {
        double s = b[i];
        for (k = i + 1; k < n; ++k) s -= C[k * n + i] * b[k];
        b[i] = s / C[i * n + i];
    }
}

#endif
