/*
 * nec_pair_residuals.h: the two-view residuals of the pair-consistency test (nec_pair_scores.c) and the
 * small geometry around them, in the operation order of nec_casadi.diagnostics.two_view: the rotation
 * exponential, the tangent basis of S^2 and the retraction of the pair manifold SO(3) x S^2, E = R^T hat(p)
 * (4.2), the whitened residuals z_i = 2 c_i / sqrt(G_i) (4.17) (4 points at a time with AVX, the same
 * bits), their sum of squares and the two-view F_n.  Static, included by nec_pair_scores.c (whose
 * forward-difference probes run these loops) through nec_pair_lstsq.h (the least squares of a step).
 *
 * References: paper eq. 4.2, 4.17 (two views); 5.8 (Rodrigues).
 */
#ifndef NEC_PAIR_RESIDUALS_H
#define NEC_PAIR_RESIDUALS_H

#include "nec_internal.h"

#include <math.h>
#include <stddef.h>


#define PAIR_DOF 5     /* two_view.PAIR_DOF */
#define FD_STEP 1e-7   /* two_view.FD_STEP */
#define PROBES 6       /* the motion and its 5 forward-difference probes */

/* With AVX the loop over the points runs 4 points at a time by intrinsics (the compiler does not
 * vectorize sqrt under errno rules): the same IEEE operations lane by lane, no fused multiply-add,
 * so the same bits as the scalar loop.  (8 at a time with AVX-512 measured no faster.) */
#if defined(__AVX__)
#include <immintrin.h>
#define NEC_PAIR_AVX 1
#endif

/* ------------------------------------------------------------------ small geometry */

/* so3_exp_stack of one w (geometry.so3_exp_stack: th < 1e-8 takes a = 1, b = 0.5): E row-major.  Not
 * nec_i_so3_exp: the products in numpy's order ((b W) W), for bit-equal forward differences. */
static void pair_exp(const double *w, double *E)
{
    double th = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]), a, b;
    double W[9] = {0.0, -w[2], w[1], w[2], 0.0, -w[0], -w[1], w[0], 0.0};
    int r, c;
    if (th < 1e-8) {
        a = 1.0;
        b = 0.5;
    } else {
        a = sin(th) / th;
        b = (1.0 - cos(th)) / (th * th);
    }
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) {
            double bw = (b * W[3 * r]) * W[c] + (b * W[3 * r + 1]) * W[3 + c] + (b * W[3 * r + 2]) * W[6 + c];
            E[3 * r + c] = ((r == c ? 1.0 : 0.0) + a * W[3 * r + c]) + bw;
        }
}

static double pair_norm(const double *v)
{
    return sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
}

/* two_view._tangent: the basis T (3 x 2, row-major: T[2 r + j]) of the plane normal to the unit p. */
static void pair_tangent(const double *p, double *T)
{
    double e[3] = {0.0, 0.0, 0.0}, u[3], w[3], nu;
    int k = 0, i;
    for (i = 1; i < 3; ++i) if (fabs(p[i]) < fabs(p[k])) k = i;  /* np.argmin: the first smallest */
    e[k] = 1.0;
    nec_i_cross3(p, e, u);
    nu = pair_norm(u);
    for (i = 0; i < 3; ++i) u[i] /= nu;
    nec_i_cross3(p, u, w);
    for (i = 0; i < 3; ++i) {
        T[2 * i] = u[i];
        T[2 * i + 1] = w[i];
    }
}

/* two_view._retract: (R, p) moved by the tangent step d (5). */
static void pair_retract(const double *R, const double *p, const double *d, double *Rn, double *pn)
{
    double T[6], q[3], E[9], nq;
    int i;
    pair_tangent(p, T);
    for (i = 0; i < 3; ++i) q[i] = p[i] + (T[2 * i] * d[3] + T[2 * i + 1] * d[4]);
    nq = pair_norm(q);
    for (i = 0; i < 3; ++i) pn[i] = q[i] / nq;
    pair_exp(d, E);
    nec_i_mat3_mul(E, R, Rn);
}

/* ------------------------------------------------------------------ residuals */

/* E = R^T hat(p) (row-major), as np.swapaxes(R) @ hat_stack(p). */
static void pair_essential(const double *R, const double *p, double *E)
{
    double H[9] = {0.0, -p[2], p[1], p[2], 0.0, -p[0], -p[1], p[0], 0.0};
    int r, c;
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) E[3 * r + c] = R[r] * H[c] + R[3 + r] * H[3 + c] + R[6 + r] * H[6 + c];
}

/* One pair's points as coordinate rows (a_0 | a_1 | a_2 | b_0 | b_1 | b_2, n each): the loops over
 * the points run on contiguous rows (vectorized; the same operations lane by lane). */
static void pair_rows(int n, const double *a, const double *b, double *rows)
{
    int i, c;
    for (c = 0; c < 3; ++c)
        for (i = 0; i < n; ++i) {
            rows[(size_t)c * n + i] = a[3 * i + c];
            rows[(size_t)(3 + c) * n + i] = b[3 * i + c];
        }
}

/* z_i (n) of the motion with essential E: two_view.pair_residuals_batch, in its order. */
static void pair_z(const double *E, int n, const double *restrict rows, const double *Da, const double *Db,
                          double *restrict z)
{
    const double *a0 = rows, *a1 = rows + n, *a2 = rows + 2 * (size_t)n;
    const double *b0 = rows + 3 * (size_t)n, *b1 = rows + 4 * (size_t)n, *b2 = rows + 5 * (size_t)n;
    const double e00 = E[0], e01 = E[1], e02 = E[2], e10 = E[3], e11 = E[4], e12 = E[5], e20 = E[6], e21 = E[7],
                 e22 = E[8];
    const double da00 = Da[0], da01 = Da[1], da02 = Da[2], da10 = Da[3], da11 = Da[4], da12 = Da[5], da20 = Da[6],
                 da21 = Da[7], da22 = Da[8];
    const double db00 = Db[0], db01 = Db[1], db02 = Db[2], db10 = Db[3], db11 = Db[4], db12 = Db[5], db20 = Db[6],
                 db21 = Db[7], db22 = Db[8];
    int i = 0;
#ifdef NEC_PAIR_AVX
    /* the scalar loop below on W points at a time: T the vector type, P the intrinsics' prefix */
#define PAIR_Z_LOOP(T, P, W)                                                                                   \
    {                                                                                                          \
        const T E00 = P##_set1_pd(e00), E01 = P##_set1_pd(e01), E02 = P##_set1_pd(e02);                        \
        const T E10 = P##_set1_pd(e10), E11 = P##_set1_pd(e11), E12 = P##_set1_pd(e12);                       \
        const T E20 = P##_set1_pd(e20), E21 = P##_set1_pd(e21), E22 = P##_set1_pd(e22);                       \
        const T A00 = P##_set1_pd(da00), A01 = P##_set1_pd(da01), A02 = P##_set1_pd(da02);                     \
        const T A10 = P##_set1_pd(da10), A11 = P##_set1_pd(da11), A12 = P##_set1_pd(da12);                     \
        const T A20 = P##_set1_pd(da20), A21 = P##_set1_pd(da21), A22 = P##_set1_pd(da22);                     \
        const T B00 = P##_set1_pd(db00), B01 = P##_set1_pd(db01), B02 = P##_set1_pd(db02);                     \
        const T B10 = P##_set1_pd(db10), B11 = P##_set1_pd(db11), B12 = P##_set1_pd(db12);                     \
        const T B20 = P##_set1_pd(db20), B21 = P##_set1_pd(db21), B22 = P##_set1_pd(db22);                     \
        const T two = P##_set1_pd(2.0), tiny = P##_set1_pd(1e-300);                                            \
        for (; i + W <= n; i += W) {                                                                           \
            T x0 = P##_loadu_pd(a0 + i), x1 = P##_loadu_pd(a1 + i), x2 = P##_loadu_pd(a2 + i);                 \
            T y0 = P##_loadu_pd(b0 + i), y1 = P##_loadu_pd(b1 + i), y2 = P##_loadu_pd(b2 + i);                 \
            T Eb0 = DOT3(P, E00, y0, E01, y1, E02, y2), Eb1 = DOT3(P, E10, y0, E11, y1, E12, y2);              \
            T Eb2 = DOT3(P, E20, y0, E21, y1, E22, y2);                                                        \
            T Ea0 = DOT3(P, x0, E00, x1, E10, x2, E20), Ea1 = DOT3(P, x0, E01, x1, E11, x2, E21);              \
            T Ea2 = DOT3(P, x0, E02, x1, E12, x2, E22);                                                        \
            T c = DOT3(P, x0, Eb0, x1, Eb1, x2, Eb2);                                                          \
            T ga = DOT3(P, DOT3(P, Eb0, A00, Eb1, A10, Eb2, A20), Eb0, DOT3(P, Eb0, A01, Eb1, A11, Eb2, A21),  \
                        Eb1, DOT3(P, Eb0, A02, Eb1, A12, Eb2, A22), Eb2);                                      \
            T gb = DOT3(P, DOT3(P, Ea0, B00, Ea1, B10, Ea2, B20), Ea0, DOT3(P, Ea0, B01, Ea1, B11, Ea2, B21),  \
                        Ea1, DOT3(P, Ea0, B02, Ea1, B12, Ea2, B22), Ea2);                                      \
            T G = P##_max_pd(tiny, P##_add_pd(ga, gb)); /* np.maximum(G, 1e-300): a NaN (2nd operand) kept */ \
            P##_storeu_pd(z + i, P##_div_pd(P##_mul_pd(two, c), P##_sqrt_pd(G)));                              \
        }                                                                                                      \
    }
#define DOT3(P, x0, y0, x1, y1, x2, y2) \
    P##_add_pd(P##_add_pd(P##_mul_pd(x0, y0), P##_mul_pd(x1, y1)), P##_mul_pd(x2, y2))
    PAIR_Z_LOOP(__m256d, _mm256, 4)
#undef DOT3
#undef PAIR_Z_LOOP
#endif
    for (; i < n; ++i) {
        double Eb0 = (e00 * b0[i] + e01 * b1[i]) + e02 * b2[i];
        double Eb1 = (e10 * b0[i] + e11 * b1[i]) + e12 * b2[i];
        double Eb2 = (e20 * b0[i] + e21 * b1[i]) + e22 * b2[i];
        double Ea0 = (a0[i] * e00 + a1[i] * e10) + a2[i] * e20;
        double Ea1 = (a0[i] * e01 + a1[i] * e11) + a2[i] * e21;
        double Ea2 = (a0[i] * e02 + a1[i] * e12) + a2[i] * e22;
        double c = (a0[i] * Eb0 + a1[i] * Eb1) + a2[i] * Eb2;
        double ga = (((Eb0 * da00 + Eb1 * da10) + Eb2 * da20) * Eb0 + ((Eb0 * da01 + Eb1 * da11) + Eb2 * da21) * Eb1)
                    + ((Eb0 * da02 + Eb1 * da12) + Eb2 * da22) * Eb2;
        double gb = (((Ea0 * db00 + Ea1 * db10) + Ea2 * db20) * Ea0 + ((Ea0 * db01 + Ea1 * db11) + Ea2 * db21) * Ea1)
                    + ((Ea0 * db02 + Ea1 * db12) + Ea2 * db22) * Ea2;
        double G = ga + gb;
        z[i] = 2.0 * c / sqrt(G < 1e-300 ? 1e-300 : G);  /* np.maximum(G, 1e-300): NaN kept */
    }
}

/* x . y over n entries with four partial sums (independent chains, vectorized): a sum of squares
 * or the least squares' products, where numpy's pairwise sums round differently anyway. */
static double pair_dot(const double *restrict x, const double *restrict y, int n)
{
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    int i = 0;
    for (; i + 4 <= n; i += 4) {
        s0 += x[i] * y[i];
        s1 += x[i + 1] * y[i + 1];
        s2 += x[i + 2] * y[i + 2];
        s3 += x[i + 3] * y[i + 3];
    }
    for (; i < n; ++i) s0 += x[i] * y[i];
    return (s0 + s1) + (s2 + s3);
}

/* The two-view F_n (4.17) at (R, p / |p|): two_view.pair_values of one pair. */
static double pair_value(const double *R, const double *p, int n, const double *rows, const double *Da,
                         const double *Db, double *z)
{
    double q[3], E[9], nq = pair_norm(p), F = 0.0;
    int i;
    for (i = 0; i < 3; ++i) q[i] = p[i] / nq;
    pair_essential(R, q, E);
    pair_z(E, n, rows, Da, Db, z);
    F = pair_dot(z, z, n);
    return F;
}

#endif
