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
 *     the Python stack): Householder QR of J (N x 5), then back substitution when R is surely of
 *     full rank, else a one-sided Jacobi SVD of R;
 *   - the predicted decrease |J d|^2 and the retraction (exp(d_rot) R, (p + T d_tr) / |.|).
 * The forward differences amplify any rounding change by 1 / FD_STEP, so every product and sum of
 * the residuals, probes and retraction is done in the order of the numpy code (two_view's mat3,
 * unit, exp_rotations), with no FMA contraction (ISO C mode, -std=c99, as the library is built; a
 * GNU-mode build for an FMA target may differ from numpy in the Jacobian's last bits): the same bits.  The refinement (nec_pair_refine) is two_view.refine_pairs: Gauss-Newton with step halving
 * (accept the first decrease, 10 halvings at most), PAIR_STEPS steps at most, each run with its own
 * stop rule (predicted decrease below stop_below); its least squares use sequential sums, operation
 * by operation as nec_casadi.diagnostics.householder, so both take the same steps.
 *
 * References: paper eq. 4.2, 4.17 (two views); 5.8 (Rodrigues).
 */
#include "nec_internal.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define PAIR_DOF 5     /* two_view.PAIR_DOF */
#define PAIR_STEPS 12  /* two_view.STEPS */
#define FD_STEP 1e-7   /* two_view.FD_STEP */
#define PROBES 6       /* the motion and its 5 forward-difference probes */
#define M_PI_VALUE 3.14159265358979323846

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

/* ------------------------------------------------------------------ least squares */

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

/* ------------------------------------------------------------------ one Gauss-Newton pass */

/* two_view._gauss_newton_step of one pair at (R, p), |p| = 1: F (value), the step d and its predicted
 * decrease.  sequential: the refinement's least squares (per_pair, sequential sums: the arithmetic
 * numpy mirrors), else the scores' (four-chain sums; numpy's batched SVD agrees to rounding).
 * work: 12 n doubles. */
static void pair_step(const double *R, const double *p, int n, int nmax, int sequential, const double *rows,
                      const double *Da, const double *Db, double *work, double *value, double *d, double *predicted)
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
        nec_i_mat3_mul(Pk, R, Rk);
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
    pair_lstsq(J, r, n, nmax, sequential, d);
    {
        const double *J0 = z + n, *J1 = J0 + n, *J2 = J1 + n, *J3 = J2 + n, *J4 = J3 + n;
        for (i = 0; i < n; ++i) r[i] = (((J0[i] * d[0] + J1[i] * d[1]) + J2[i] * d[2]) + J3[i] * d[3]) + J4[i] * d[4];
    }
    *value = F;
    *predicted = pair_dot(r, r, n);  /* |J d|^2 */
}

/* two_view.refine_pairs of one run from (R, p) (|p| = 1), in place: Gauss-Newton with step halving. */
static void pair_refine_one(double *R, double *p, int n, const double *rows, const double *Da, const double *Db,
                            double *ws, double stop_below, double *start, double *best, int *converged)
{
    double bst = NAN, F_end;
    int c, it;
    *start = NAN;
    *converged = 0;
    for (it = 0; it < PAIR_STEPS; ++it) {
        double value, pred, d[PAIR_DOF], t = 1.0;
        int found = 0;
        pair_step(R, p, n, n, 1, rows, Da, Db, ws, &value, d, &pred);  /* per_pair: its own size in the cutoff */
        if (it == 0) *start = value;
        bst = value;
        if (pred < stop_below) {
            *converged = 1;
            break;
        }
        while (t > 1e-3) {  /* step halving: accept the first decrease */
            double dt[PAIR_DOF], Rt[9], pt[3];
            for (c = 0; c < PAIR_DOF; ++c) dt[c] = t * d[c];
            pair_retract(R, p, dt, Rt, pt);
            if (pair_value(Rt, pt, n, rows, Da, Db, ws) < bst) {
                memcpy(R, Rt, sizeof(Rt));
                memcpy(p, pt, sizeof(pt));
                found = 1;
                break;
            }
            t *= 0.5;
        }
        if (!found) break;  /* no step decreased F */
    }
    F_end = pair_value(R, p, n, rows, Da, Db, ws);
    *best = (isnan(bst) || isnan(F_end)) ? NAN : (F_end < bst ? F_end : bst);  /* np.minimum */
}

/* consistency.shift_degs of one pair: the rotation angle of R2 R1^T and the angle between the lines
 * of p1 and p2, degrees. */
static void pair_shift(const double *R1, const double *p1, const double *R2, const double *p2, double *shift)
{
    double tr = 0.0, c, q;
    int i;
    for (i = 0; i < 9; ++i) tr += R2[i] * R1[i];
    c = (tr - 1.0) / 2.0;
    c = c < -1.0 ? -1.0 : (c > 1.0 ? 1.0 : c);
    q = fabs(p1[0] * p2[0] + p1[1] * p2[1] + p1[2] * p2[2]) / (pair_norm(p1) * pair_norm(p2));
    shift[0] = acos(c) * (180.0 / M_PI_VALUE);
    shift[1] = acos(q < 1.0 ? q : 1.0) * (180.0 / M_PI_VALUE);
}

/* Where pair i's points are: rows of a and b (x == NULL), or x[idx[o_i + t], views[i]] and
 * x[idx[o_i + t], views[i] + 1] of x (n x m x 3) with o_i the offset of pair i in idx. */
typedef struct {
    const double *a, *b;            /* the pairs' points one after another (x == NULL) */
    const double *x;                /* or the points of every view */
    const int *views, *idx;
    int n, m;
} pair_source;

static void pair_gather(const pair_source *src, int i, size_t offset, int count, double *rows)
{
    int t, c;
    if (!src->x) {
        pair_rows(count, src->a + 3 * offset, src->b + 3 * offset, rows);
        return;
    }
    for (t = 0; t < count; ++t) {
        const double *xa = src->x + 3 * ((size_t)src->idx[offset + t] * src->m + src->views[i]);
        for (c = 0; c < 3; ++c) {
            rows[(size_t)c * count + t] = xa[c];
            rows[(size_t)(3 + c) * count + t] = xa[3 + c];
        }
    }
}

/* Offsets of each pair's points, the largest count; NEC_ERR_INPUT on a count < 1 or, with x, a view
 * or point index out of range. */
static int pair_offsets(const pair_source *src, int k, const int *counts, size_t *offset, int *nmax)
{
    int i, t;
    size_t at = 0;
    *nmax = 0;
    for (i = 0; i < k; ++i) {
        if (counts[i] < 1) return NEC_ERR_INPUT;
        if (src->x && (src->views[i] < 0 || src->views[i] > src->m - 2)) return NEC_ERR_INPUT;
        offset[i] = at;
        if (src->x)
            for (t = 0; t < counts[i]; ++t)
                if (src->idx[at + t] < 0 || src->idx[at + t] >= src->n) return NEC_ERR_INPUT;
        at += (size_t)counts[i];
        if (counts[i] > *nmax) *nmax = counts[i];
    }
    return 0;
}

/* The scores (refine == 0) or refinements of k pairs; the metric blocks of pair i at Da + 9 da[i],
 * Db + 9 db[i] (da, db NULL: i).  shift (2k) may be NULL. */
static int pair_run(const pair_source *src, int k, const int *counts, const double *Da, const double *Db,
                    const int *da, const int *db, const double *R, const double *p, int refine,
                    const double *stop_below, double *start, double *best, double *Rn, double *pn, int *converged,
                    double *shift)
{
    size_t *offset;
    double *work;
    int i, nmax, rc;
    if (k < 0 || (k > 0 && !counts)) return NEC_ERR_INPUT;
    if (k == 0) return 0;
    offset = malloc(sizeof(size_t) * (size_t)k);
    if (!offset) return NEC_ERR_MEMORY;
    rc = pair_offsets(src, k, counts, offset, &nmax);
    work = rc ? NULL : malloc(sizeof(double) * 18 * (size_t)nmax);  /* rows (6 n), then pair_step's 12 n */
    if (!rc && !work) rc = NEC_ERR_MEMORY;
    for (i = 0; i < k && !rc; ++i) {
        const double *Dai = Da + 9 * (da ? da[i] : i), *Dbi = Db + 9 * (db ? db[i] : i);
        double *Ri = Rn + 9 * i, *pi = pn + 3 * i, *rows = work, *ws = work + 6 * (size_t)counts[i];
        double q[3], d[PAIR_DOF], np_ = pair_norm(p + 3 * i);
        int c, n = counts[i];
        pair_gather(src, i, offset[i], n, rows);
        for (c = 0; c < 3; ++c) q[c] = p[3 * i + c] / np_;
        if (!refine) {
            pair_step(R + 9 * i, q, n, nmax, 0, rows, Dai, Dbi, ws, start + i, d, best + i);
            pair_retract(R + 9 * i, q, d, Ri, pi);
        } else {
            memcpy(Ri, R + 9 * i, sizeof(double) * 9);
            memcpy(pi, q, sizeof(q));
            pair_refine_one(Ri, pi, n, rows, Dai, Dbi, ws, stop_below[i], start + i, best + i, converged + i);
        }
        if (shift) pair_shift(R + 9 * i, p + 3 * i, Ri, pi, shift + 2 * i);
    }
    free(work);
    free(offset);
    return rc;
}

/* ------------------------------------------------------------------ API */

int nec_pair_scores(int k, const int *counts, const double *a, const double *b, const double *Da,
                    const double *Db, const double *R, const double *p, double *value, double *predicted,
                    double *Rn, double *pn)
{
    pair_source src = {a, b, NULL, NULL, NULL, 0, 0};
    return pair_run(&src, k, counts, Da, Db, NULL, NULL, R, p, 0, NULL, value, predicted, Rn, pn, NULL, NULL);
}

int nec_pair_refine(int k, const int *counts, const double *a, const double *b, const double *Da,
                    const double *Db, const double *R, const double *p, const double *stop_below, double *start,
                    double *best, double *Rn, double *pn, int *converged)
{
    pair_source src = {a, b, NULL, NULL, NULL, 0, 0};
    if (k > 0 && !stop_below) return NEC_ERR_INPUT;
    return pair_run(&src, k, counts, Da, Db, NULL, NULL, R, p, 1, stop_below, start, best, Rn, pn, converged, NULL);
}

int nec_pair_scores_views(int n, int m, const double *x, const double *D, int k, const int *views,
                          const int *counts, const int *idx, const double *R, const double *p, double *out)
{
    pair_source src = {NULL, NULL, x, views, idx, n, m};
    int *nxt, i, rc;
    if (n < 1 || m < 2 || k < 0 || !x || !D || (k > 0 && (!views || !idx))) return NEC_ERR_INPUT;
    if (k == 0) return 0;
    nxt = malloc(sizeof(int) * (size_t)k);
    if (!nxt) return NEC_ERR_MEMORY;
    for (i = 0; i < k; ++i) nxt[i] = views[i] + 1;
    rc = pair_run(&src, k, counts, D, D, views, nxt, R, p, 0, NULL, out, out + k, out + 2 * (size_t)k,
                  out + 11 * (size_t)k, NULL, out + 14 * (size_t)k);
    free(nxt);
    return rc;
}

int nec_pair_refine_views(int n, int m, const double *x, const double *D, int k, const int *views,
                          const int *counts, const int *idx, const double *R, const double *p,
                          const double *stop_below, double *out)
{
    pair_source src = {NULL, NULL, x, views, idx, n, m};
    int *nxt, i, rc;
    if (n < 1 || m < 2 || k < 0 || !x || !D || (k > 0 && (!views || !idx || !stop_below))) return NEC_ERR_INPUT;
    if (k == 0) return 0;
    nxt = malloc(sizeof(int) * (size_t)k * 2);
    if (!nxt) return NEC_ERR_MEMORY;
    for (i = 0; i < k; ++i) nxt[i] = views[i] + 1;
    rc = pair_run(&src, k, counts, D, D, views, nxt, R, p, 1, stop_below, out, out + k, out + 2 * (size_t)k,
                  out + 11 * (size_t)k, nxt + k, out + 14 * (size_t)k);
    for (i = 0; i < k && !rc; ++i) out[16 * (size_t)k + i] = nxt[k + i];
    free(nxt);
    return rc;
}
