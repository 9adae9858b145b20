/*
 * nec_pair_scores.c: the two-view pieces of the pair-consistency test in C99, the mirror of
 * nec_casadi.diagnostics.two_view (pair_scores, refine_pairs; used by
 * nec_casadi.diagnostics.consistency.pair_consistency with backend "c").
 *
 * A consecutive pair (a, b) of n points with metric blocks Da, Db and motion (R, p), |p| = 1:
 *   - the whitened residuals z_i = 2 c_i / sqrt(G_i), c_i = a_i^T E b_i, E = R^T hat(p) (4.2),
 *     G_i = (E b_i)^T Da (E b_i) + (E^T a_i)^T Db (E^T a_i); sum z_i^2 is the two-view F_n (4.17);
 *   - the forward-difference Jacobian of z on the pair manifold SO(3) x S^2 (step FD_STEP): three
 *     rotation probes exp(h e_k) R and two translation probes (p + h t_j) / |p + h t_j| with (t_0, t_1)
 *     = (u, p x u), u = p x e / |p x e|, e the axis of the smallest |p_i| (two_view._tangent);
 *   - the Gauss-Newton step d = -J^+ z (minimum norm, singular values below eps max(N, 5) s_max
 *     dropped as np.linalg.lstsq does; N the largest point count of the call, the padded size of
 *     the Python stack): Householder QR of J (N x 5), then a one-sided Jacobi SVD of its R factor;
 *   - the predicted decrease |J d|^2 and the retraction (exp(d_rot) R, (p + T d_tr) / |.|).
 * Every formula in the order of the numpy code (no FMA contraction under -std=c99), so the values
 * agree with it to rounding.  The refinement (nec_pair_refine) is two_view.refine_pairs: Gauss-Newton
 * with step halving (accept the first decrease, 10 halvings at most), STEPS steps at most, each run
 * with its own stop rule (predicted decrease below stop_below).
 *
 * References: paper eq. 4.2, 4.17 (two views); 5.8 (Rodrigues).
 */
#include "nec_solver.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define PAIR_DOF 5     /* two_view.PAIR_DOF */
#define PAIR_STEPS 12  /* two_view.STEPS */
#define FD_STEP 1e-7   /* two_view.FD_STEP */
#define PROBES 6       /* the motion and its 5 forward-difference probes */

/* With AVX the loop over the points runs 4 points at a time by intrinsics (the compiler does not
 * vectorize sqrt under errno rules): the same IEEE operations lane by lane, no fused multiply-add,
 * so the same bits as the scalar loop. */
#if defined(__AVX__)
#include <immintrin.h>
#define NEC_PAIR_AVX 1
#endif

/* ------------------------------------------------------------------ small geometry */

/* so3_exp_stack of one w (geometry.so3_exp_stack: th < 1e-8 takes a = 1, b = 0.5): E row-major. */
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

/* C = A B, 3x3 row-major. */
static void pair_mul3(const double *A, const double *B, double *C)
{
    int r, c;
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c)
            C[3 * r + c] = A[3 * r] * B[c] + A[3 * r + 1] * B[3 + c] + A[3 * r + 2] * B[6 + c];
}

static void pair_cross(const double *a, const double *b, double *c)
{
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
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
    pair_cross(p, e, u);
    nu = pair_norm(u);
    for (i = 0; i < 3; ++i) u[i] /= nu;
    pair_cross(p, u, w);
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
    pair_mul3(E, R, Rn);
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
#define V(x) _mm256_set1_pd(x)
#define MUL _mm256_mul_pd
#define ADD _mm256_add_pd
#define DOT3(x0, y0, x1, y1, x2, y2) ADD(ADD(MUL(x0, y0), MUL(x1, y1)), MUL(x2, y2))
    {
        const __m256d E00 = V(e00), E01 = V(e01), E02 = V(e02), E10 = V(e10), E11 = V(e11), E12 = V(e12),
                      E20 = V(e20), E21 = V(e21), E22 = V(e22);
        const __m256d A00 = V(da00), A01 = V(da01), A02 = V(da02), A10 = V(da10), A11 = V(da11), A12 = V(da12),
                      A20 = V(da20), A21 = V(da21), A22 = V(da22);
        const __m256d B00 = V(db00), B01 = V(db01), B02 = V(db02), B10 = V(db10), B11 = V(db11), B12 = V(db12),
                      B20 = V(db20), B21 = V(db21), B22 = V(db22);
        const __m256d two = V(2.0), tiny = V(1e-300);
        for (; i + 4 <= n; i += 4) {
            __m256d x0 = _mm256_loadu_pd(a0 + i), x1 = _mm256_loadu_pd(a1 + i), x2 = _mm256_loadu_pd(a2 + i);
            __m256d y0 = _mm256_loadu_pd(b0 + i), y1 = _mm256_loadu_pd(b1 + i), y2 = _mm256_loadu_pd(b2 + i);
            __m256d Eb0 = DOT3(E00, y0, E01, y1, E02, y2), Eb1 = DOT3(E10, y0, E11, y1, E12, y2);
            __m256d Eb2 = DOT3(E20, y0, E21, y1, E22, y2);
            __m256d Ea0 = DOT3(x0, E00, x1, E10, x2, E20), Ea1 = DOT3(x0, E01, x1, E11, x2, E21);
            __m256d Ea2 = DOT3(x0, E02, x1, E12, x2, E22);
            __m256d c = DOT3(x0, Eb0, x1, Eb1, x2, Eb2);
            __m256d ga = DOT3(DOT3(Eb0, A00, Eb1, A10, Eb2, A20), Eb0, DOT3(Eb0, A01, Eb1, A11, Eb2, A21), Eb1,
                              DOT3(Eb0, A02, Eb1, A12, Eb2, A22), Eb2);
            __m256d gb = DOT3(DOT3(Ea0, B00, Ea1, B10, Ea2, B20), Ea0, DOT3(Ea0, B01, Ea1, B11, Ea2, B21), Ea1,
                              DOT3(Ea0, B02, Ea1, B12, Ea2, B22), Ea2);
            __m256d G = _mm256_max_pd(tiny, ADD(ga, gb));  /* np.maximum(G, 1e-300): NaN (2nd operand) kept */
            _mm256_storeu_pd(z + i, _mm256_div_pd(MUL(two, c), _mm256_sqrt_pd(G)));
        }
    }
#undef DOT3
#undef ADD
#undef MUL
#undef V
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

/* ------------------------------------------------------------------ least squares */

/* d = argmin |J d + r| of minimum norm (np.linalg.lstsq, rcond None, cutoff eps max(nmax, 5) s_max).
 * J is given by columns (5 x n, column j at J + j n) and overwritten, r (n) too. */
static void pair_lstsq(double *J, double *r, int n, int nmax, double *d)
{
    double A[PAIR_DOF * PAIR_DOF], V[PAIR_DOF * PAIR_DOF], c[PAIR_DOF], s[PAIR_DOF], smax = 0.0, cut;
    int j, i, l, sweep, rot;
    memset(A, 0, sizeof(A));
    memset(c, 0, sizeof(c));
    /* Householder QR: A (row-major 5 x 5) = R, c = (Q^T (-r))[0:5] */
    for (j = 0; j < PAIR_DOF; ++j) {
        double *x = J + (size_t)j * n, nx = 0.0, alpha, v0, vv, beta;
        if (j >= n) break;
        nx = sqrt(pair_dot(x + j, x + j, n - j));
        if (nx == 0.0) continue;  /* a zero column below the diagonal: nothing to reflect */
        alpha = x[j] > 0.0 ? -nx : nx;
        v0 = x[j] - alpha;
        vv = v0 * v0 + pair_dot(x + j + 1, x + j + 1, n - j - 1);
        x[j] = v0;
        beta = vv > 0.0 ? 2.0 / vv : 0.0;
        for (l = j + 1; l < PAIR_DOF; ++l) {  /* H y = y - beta v (v^T y) on the remaining columns */
            double *y = J + (size_t)l * n, t = beta * pair_dot(x + j, y + j, n - j);
            for (i = j; i < n; ++i) y[i] -= t * x[i];
        }
        {
            double t = beta * pair_dot(x + j, r + j, n - j);
            for (i = j; i < n; ++i) r[i] -= t * x[i];
        }
        x[j] = alpha;
    }
    for (j = 0; j < PAIR_DOF && j < n; ++j) {
        c[j] = -r[j];
        for (l = j; l < PAIR_DOF; ++l) A[j * PAIR_DOF + l] = J[(size_t)l * n + j];
    }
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

/* ------------------------------------------------------------------ one Gauss-Newton pass */

/* two_view._gauss_newton_step of one pair at (R, p), |p| = 1: F (value), the step d and its predicted
 * decrease.  work: 12 n doubles. */
static void pair_step(const double *R, const double *p, int n, int nmax, const double *rows, const double *Da,
                      const double *Db, double *work, double *value, double *d, double *predicted)
{
    static const double axes[3][3] = {{FD_STEP, 0.0, 0.0}, {0.0, FD_STEP, 0.0}, {0.0, 0.0, FD_STEP}};
    double *z = work, *J = work + PROBES * (size_t)n, *r = J + PAIR_DOF * (size_t)n;
    double T[6], E[9], Rk[9], Pk[9], q[3], F;
    int k, i, t;
    pair_tangent(p, T);
    pair_essential(R, p, E);
    pair_z(E, n, rows, Da, Db, z);
    for (k = 0; k < 3; ++k) {  /* ROTATION_PROBES[k] @ R */
        pair_exp(axes[k], Pk);
        pair_mul3(Pk, R, Rk);
        pair_essential(Rk, p, E);
        pair_z(E, n, rows, Da, Db, z + (size_t)(1 + k) * n);
    }
    for (t = 0; t < 2; ++t) {  /* (p + h t_j) / |p + h t_j| */
        double nq;
        for (i = 0; i < 3; ++i) q[i] = p[i] + FD_STEP * T[2 * i + t];
        nq = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]);
        for (i = 0; i < 3; ++i) q[i] /= nq;
        pair_essential(R, q, E);
        pair_z(E, n, rows, Da, Db, z + (size_t)(4 + t) * n);
    }
    for (k = 0; k < PAIR_DOF; ++k)
        for (i = 0; i < n; ++i) J[(size_t)k * n + i] = (z[(size_t)(k + 1) * n + i] - z[i]) / FD_STEP;
    F = pair_dot(z, z, n);
    memcpy(r, z, sizeof(double) * (size_t)n);
    memcpy(z + n, J, sizeof(double) * PAIR_DOF * (size_t)n);  /* keep J: the QR overwrites it */
    pair_lstsq(J, r, n, nmax, d);
    {
        const double *J0 = z + n, *J1 = J0 + n, *J2 = J1 + n, *J3 = J2 + n, *J4 = J3 + n;
        for (i = 0; i < n; ++i) r[i] = (((J0[i] * d[0] + J1[i] * d[1]) + J2[i] * d[2]) + J3[i] * d[3]) + J4[i] * d[4];
    }
    *value = F;
    *predicted = pair_dot(r, r, n);  /* |J d|^2 */
}

/* Offsets of each pair's points, the largest count; NEC_ERR_INPUT on k < 0 or a count < 1. */
static int pair_offsets(int k, const int *counts, size_t *offset, int *nmax)
{
    int i;
    size_t at = 0;
    *nmax = 0;
    for (i = 0; i < k; ++i) {
        if (counts[i] < 1) return NEC_ERR_INPUT;
        offset[i] = at;
        at += (size_t)counts[i];
        if (counts[i] > *nmax) *nmax = counts[i];
    }
    return 0;
}

/* ------------------------------------------------------------------ API */

int nec_pair_scores(int k, const int *counts, const double *a, const double *b, const double *Da,
                    const double *Db, const double *R, const double *p, double *value, double *predicted,
                    double *Rn, double *pn)
{
    size_t *offset;
    double *work;
    int i, nmax, rc;
    if (k < 0 || (k > 0 && !counts)) return NEC_ERR_INPUT;
    if (k == 0) return 0;
    offset = malloc(sizeof(size_t) * (size_t)k);
    if (!offset) return NEC_ERR_MEMORY;
    rc = pair_offsets(k, counts, offset, &nmax);
    work = rc ? NULL : malloc(sizeof(double) * 18 * (size_t)nmax);  /* rows (6 n), then pair_step's 12 n */
    if (!rc && !work) rc = NEC_ERR_MEMORY;
    for (i = 0; i < k && !rc; ++i) {
        double q[3], d[PAIR_DOF], np_ = pair_norm(p + 3 * i);
        int c;
        for (c = 0; c < 3; ++c) q[c] = p[3 * i + c] / np_;
        pair_rows(counts[i], a + 3 * offset[i], b + 3 * offset[i], work);
        pair_step(R + 9 * i, q, counts[i], nmax, work, Da + 9 * i, Db + 9 * i, work + 6 * (size_t)counts[i],
                  value + i, d, predicted + i);
        pair_retract(R + 9 * i, q, d, Rn + 9 * i, pn + 3 * i);
    }
    free(work);
    free(offset);
    return rc;
}

int nec_pair_refine(int k, const int *counts, const double *a, const double *b, const double *Da,
                    const double *Db, const double *R, const double *p, const double *stop_below, double *start,
                    double *best, double *Rn, double *pn, int *converged)
{
    size_t *offset;
    double *work;
    int i, nmax, rc;
    if (k < 0 || (k > 0 && !counts)) return NEC_ERR_INPUT;
    if (k == 0) return 0;
    offset = malloc(sizeof(size_t) * (size_t)k);
    if (!offset) return NEC_ERR_MEMORY;
    rc = pair_offsets(k, counts, offset, &nmax);
    work = rc ? NULL : malloc(sizeof(double) * 18 * (size_t)nmax);  /* rows (6 n), then pair_step's 12 n */
    if (!rc && !work) rc = NEC_ERR_MEMORY;
    for (i = 0; i < k && !rc; ++i) {
        const double *Dai = Da + 9 * i, *Dbi = Db + 9 * i;
        double *Ri = Rn + 9 * i, *pi = pn + 3 * i, np_ = pair_norm(p + 3 * i), bst = NAN, F_end;
        int c, it, n = counts[i];
        double *rows = work, *ws = work + 6 * (size_t)n;
        pair_rows(n, a + 3 * offset[i], b + 3 * offset[i], rows);
        memcpy(Ri, R + 9 * i, sizeof(double) * 9);
        for (c = 0; c < 3; ++c) pi[c] = p[3 * i + c] / np_;
        start[i] = NAN;
        converged[i] = 0;
        for (it = 0; it < PAIR_STEPS; ++it) {
            double value, pred, d[PAIR_DOF], t = 1.0;
            int found = 0;
            /* per_pair: lstsq of this pair alone (its own size in the cutoff) */
            pair_step(Ri, pi, n, n, rows, Dai, Dbi, ws, &value, d, &pred);
            if (it == 0) start[i] = value;
            bst = value;
            if (pred < stop_below[i]) {
                converged[i] = 1;
                break;
            }
            while (t > 1e-3) {  /* step halving: accept the first decrease */
                double dt[PAIR_DOF], Rt[9], pt[3];
                for (c = 0; c < PAIR_DOF; ++c) dt[c] = t * d[c];
                pair_retract(Ri, pi, dt, Rt, pt);
                if (pair_value(Rt, pt, n, rows, Dai, Dbi, ws) < bst) {
                    memcpy(Ri, Rt, sizeof(Rt));
                    memcpy(pi, pt, sizeof(pt));
                    found = 1;
                    break;
                }
                t *= 0.5;
            }
            if (!found) break;  /* no step decreased F */
        }
        F_end = pair_value(Ri, pi, n, rows, Dai, Dbi, ws);
        best[i] = F_end < bst ? F_end : bst;  /* np.minimum; NaN propagates as there */
        if (isnan(bst) || isnan(F_end)) best[i] = NAN;
    }
    free(work);
    free(offset);
    return rc;
}
