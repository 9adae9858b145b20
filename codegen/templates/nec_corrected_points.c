/*
 * nec_corrected_points.c: the corrected points of the corrected estimator, per point, at a
 * fixed motion: the exact constrained optimum x~ of (4.3)-(4.4) (one point, complete track).
 *
 * As nec_casadi.solvers.corrected_cost (ConstrainedReducedCost.start_points, project_points):
 *   1. start: the projections of the optimally triangulated point (nec_casadi.comparisons.bundle
 *      .triangulate: DLT, then up to 30 Levenberg-Marquardt steps on the reprojection error in
 *      the units of the metric D, |C_j (pi(R_j X + p_j) - x_j)|^2 with C_j^T C_j = D_j2^-1);
 *   2. the correction (4.16) re-linearized at xbar, iterated from the start:
 *        A = E.Xbar (masked, 4.10), z = 2x - xbar, bt = A^T z, G = A^T D A + diag(1 - w),
 *        alpha = G^-1 bt, x~ = x - D A alpha / 2, t = bt^T alpha,
 *      until no coordinate moves by more than NEC_CORRECTED_RTOL (1e-10): then t is the term at
 *      that xbar and xbar the point's constrained optimum (its fixed point; derived in
 *      derivations/corrected.py).  A point not settled after NEC_CORRECTED_ITERATIONS (12)
 *      passes, or whose G is not positive definite, keeps the start and the term at the start
 *      (the first pass), exactly as project_points: "stuck" (a nearly singular Grammian).
 * Per-point LM stops on its own step, at NEC_TRIANGULATION_RTOL = 1e-12 (1 + |X|) where Python
 * stops at 1e-14 for every point at once: from there Python's further steps are rejected round-off
 * (measured: after 4 of its 9-17 steps X is within 1e-12), so the starts agree to about 1e-12,
 * far below the tolerance 1e-10 of the corrected points, and the LM costs half.  A step below
 * NEC_TRIANGULATION_SMALL = 1e-9 (1 + |X|) is accepted even if the cost rises by rounding (without
 * it a fifth of the points spent 5-8 more evaluations shrinking such a step by the damping), and a
 * step below the stop is taken without evaluating.  The normal equations are formed per view
 * (views innermost), solved by the adjugate (one division); the DLT's 4x4 by LDL^T (positive definite).
 *
 * References: paper eq. 4.3-4.4, 4.10-4.16; Section 4 (optimal triangulation).
 */
#include "nec_internal.h"
#include "nec_dense.h"

#include <math.h>
#include <string.h>

#define NEC_TRIANGULATION_RTOL 1e-12
#define NEC_TRIANGULATION_SMALL 1e-9

/* ------------------------------------------------------------------ small dense algebra */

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

/* ------------------------------------------------------------------ the start: triangulation */

/* Poses of every view relative to view 0 (Motion.camera_poses) and, per view, the metric factor
 * C_j (upper 2x2: np.linalg.cholesky(inv(D_j2)).T), Kmeas_j R_j and Kmeas_j p_j (Kmeas_j = diag(C_j, 1);
 * stored by entry, then view: KR[(3 a + b) M + j], Kp[a M + j], so that the views are the inner loop). */
void nec_i_camera_frames(const double *R, const double *P, const double *D, nec_frames *fr)
{
    double *Rs = fr->Rs, *ps = fr->ps;
    int j, a, b;
    memset(Rs, 0, 9 * sizeof(double));
    Rs[0] = Rs[4] = Rs[8] = 1.0;
    ps[0] = ps[1] = ps[2] = 0.0;
    for (j = 1; j < M; ++j) {
        const double *Ri = R + 9 * (j - 1), *pi = P + 3 * (j - 1);
        nec_i_mat3_mul(Ri, Rs + 9 * (j - 1), Rs + 9 * j);
        for (a = 0; a < 3; ++a)
            ps[3 * j + a] = Ri[3 * a] * ps[3 * j - 3] + Ri[3 * a + 1] * ps[3 * j - 2] + Ri[3 * a + 2] * ps[3 * j - 1]
                            + pi[a];
    }
    for (j = 0; j < M; ++j) {
        const double *Dj = D + 9 * j, *Rj = Rs + 9 * j, *pj = ps + 3 * j;
        double det = Dj[0] * Dj[4] - Dj[1] * Dj[3];
        double a00 = Dj[4] / det, a10 = -Dj[3] / det, a11 = Dj[0] / det;
        double l00 = sqrt(a00), l10 = a10 / l00, l11 = sqrt(a11 - l10 * l10), *C = fr->C2 + 4 * j, *KR = fr->KR;
        C[0] = l00; C[1] = l10; C[2] = 0.0; C[3] = l11;
        for (b = 0; b < 3; ++b) {
            KR[b * M + j] = C[0] * Rj[b] + C[1] * Rj[3 + b];
            KR[(3 + b) * M + j] = C[3] * Rj[3 + b];
            KR[(6 + b) * M + j] = Rj[6 + b];
        }
        for (b = 0; b < 9; ++b) fr->RsT[b * M + j] = Rj[b];
        for (b = 0; b < 3; ++b) fr->psT[b * M + j] = pj[b];
        fr->Kp[j] = C[0] * pj[0] + C[1] * pj[1];
        fr->Kp[M + j] = C[3] * pj[1];
        fr->Kp[2 * M + j] = pj[2];
    }
}

/* The reprojection in metric units (bundle._residual_jacobian) at X: h = Kmeas_j (R_j X + p_j),
 * r = h_2 / h_z - y, J = dr/dX; returns sum r^2 and the normal equations g = J^T r (3) and
 * JtJ = J^T J (upper: 00 01 02 11 12 22), the views innermost (vectorized). */
static double reprojection_normal(const nec_frames *fr, const double *y0, const double *y1, const double *X,
                                  double *g, double *JtJ)
{
    const double *KR = fr->KR, *Kp = fr->Kp;
    double r0[M], r1[M], J0[3][M], J1[3][M], cost = 0.0;
    int j, b, c, e;
    for (j = 0; j < M; ++j) {
        double h0 = KR[j] * X[0] + KR[M + j] * X[1] + KR[2 * M + j] * X[2] + Kp[j];
        double h1 = KR[3 * M + j] * X[0] + KR[4 * M + j] * X[1] + KR[5 * M + j] * X[2] + Kp[M + j];
        double h2 = KR[6 * M + j] * X[0] + KR[7 * M + j] * X[1] + KR[8 * M + j] * X[2] + Kp[2 * M + j];
        double z = fabs(h2) > 1e-300 ? h2 : 1e-300, iz = 1.0 / z, p = h0 * iz, q = h1 * iz;
        r0[j] = p - y0[j];
        r1[j] = q - y1[j];
        for (b = 0; b < 3; ++b) {
            J0[b][j] = (KR[b * M + j] - p * KR[(6 + b) * M + j]) * iz;
            J1[b][j] = (KR[(3 + b) * M + j] - q * KR[(6 + b) * M + j]) * iz;
        }
    }
    for (j = 0; j < M; ++j) cost += r0[j] * r0[j] + r1[j] * r1[j];
    for (b = 0; b < 3; ++b) {
        double s = 0.0;
        for (j = 0; j < M; ++j) s += J0[b][j] * r0[j] + J1[b][j] * r1[j];
        g[b] = s;
    }
    for (b = 0, e = 0; b < 3; ++b)
        for (c = b; c < 3; ++c, ++e) {
            double s = 0.0;
            for (j = 0; j < M; ++j) s += J0[b][j] * J0[c][j] + J1[b][j] * J1[c][j];
            JtJ[e] = s;
        }
    return cost;
}

/* x <- A^-1 b for the symmetric positive definite 3x3 A (upper: 00 01 02 11 12 22) by its adjugate and one
 * division (the damped normal equations of the LM: the floor keeps them definite; a step's rounding error,
 * relative cond(A) eps, only slows the LM's contraction, whose fixed point g = 0 does not depend on it). */
static void solve3_spd(const double *A, const double *b, double *x)
{
    double c00 = A[3] * A[5] - A[4] * A[4], c01 = A[2] * A[4] - A[1] * A[5], c02 = A[1] * A[4] - A[2] * A[3];
    double c11 = A[0] * A[5] - A[2] * A[2], c12 = A[1] * A[2] - A[0] * A[4], c22 = A[0] * A[3] - A[1] * A[1];
    double id = 1.0 / (A[0] * c00 + A[1] * c01 + A[2] * c02);
    x[0] = (c00 * b[0] + c01 * b[1] + c02 * b[2]) * id;
    x[1] = (c01 * b[0] + c11 * b[1] + c12 * b[2]) * id;
    x[2] = (c02 * b[0] + c12 * b[1] + c22 * b[2]) * id;
}

/* The DLT point: the eigenvector v (4) of the smallest eigenvalue of A^T A (4x4 upper: 00 01 02 03 11 12 13
 * 22 23 33; positive semi-definite; the smallest right singular vector of the DLT matrix, as
 * geometry.triangulate_homogeneous) by three steps of inverse iteration with a shift of 1e-13 trace (the
 * eigenvalue ratio is the squared relative noise, so the error after three steps is far below the accuracy
 * LM needs from its start; the start only seeds the LM, whose converged optimum is what is used).  The
 * shifted matrix is positive definite: LDL^T without pivoting; (0, 0, 0, 1) if a pivot fails. */
static void dlt_vector(const double *A, double *v)
{
    double tr = A[0] + A[4] + A[7] + A[9], sh = 1e-13 * tr + 1e-300;
    double d0 = A[0] + sh, i0, l10, l20, l30, d1, i1, l21, l31, d2, i2, l32, d3, i3, nv;
    int it, i;
    i0 = 1.0 / d0; l10 = A[1] * i0; l20 = A[2] * i0; l30 = A[3] * i0;
    d1 = A[4] + sh - l10 * A[1]; i1 = 1.0 / d1;
    l21 = (A[5] - l20 * A[1]) * i1; l31 = (A[6] - l30 * A[1]) * i1;
    d2 = A[7] + sh - l20 * A[2] - l21 * l21 * d1; i2 = 1.0 / d2;
    l32 = (A[8] - l30 * A[2] - l31 * l21 * d1) * i2;
    d3 = A[9] + sh - l30 * A[3] - l31 * l31 * d1 - l32 * l32 * d2; i3 = 1.0 / d3;
    if (!(d0 > 0.0 && d1 > 0.0 && d2 > 0.0 && d3 > 0.0) || !isfinite(i0 + i1 + i2 + i3)) {
        v[0] = v[1] = v[2] = 0.0; v[3] = 1.0;
        return;
    }
    v[0] = v[1] = v[2] = v[3] = 0.5;
    for (it = 0; it < 3; ++it) {
        double z0 = v[0], z1 = v[1] - l10 * z0, z2 = v[2] - l20 * z0 - l21 * z1, z3 = v[3] - l30 * z0 - l31 * z1 - l32 * z2;
        v[3] = z3 * i3;
        v[2] = z2 * i2 - l32 * v[3];
        v[1] = z1 * i1 - l21 * v[2] - l31 * v[3];
        v[0] = z0 * i0 - l10 * v[1] - l20 * v[2] - l30 * v[3];
        nv = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + v[3] * v[3]);
        if (!(nv > 0.0) || !isfinite(nv)) { v[0] = v[1] = v[2] = 0.0; v[3] = 1.0; return; }
        nv = 1.0 / nv;
        for (i = 0; i < 4; ++i) v[i] *= nv;
    }
}

/* Per view j (the vector lanes) the DLT rows r_a = x_a P_2 - P_a (a = 0, 1; P = [R_j | p_j]) as their part of
 * A^T A (upper: 00 01 02 03 11 12 13 22 23 33) in Aj, and the measured point in metric units y = C_j x_j. */
static void dlt_rows(const double *restrict x, const nec_frames *restrict fr, double (*restrict Aj)[M],
                     double *restrict y0, double *restrict y1)
{
    const double *RT = fr->RsT, *pT = fr->psT, *C2 = fr->C2;
    int j;
    for (j = 0; j < M; ++j) {
        double x0 = x[3 * j], x1 = x[3 * j + 1];
        double a0 = x0 * RT[6 * M + j] - RT[j], a1 = x0 * RT[7 * M + j] - RT[M + j];
        double a2 = x0 * RT[8 * M + j] - RT[2 * M + j], a3 = x0 * pT[2 * M + j] - pT[j];
        double b0 = x1 * RT[6 * M + j] - RT[3 * M + j], b1 = x1 * RT[7 * M + j] - RT[4 * M + j];
        double b2 = x1 * RT[8 * M + j] - RT[5 * M + j], b3 = x1 * pT[2 * M + j] - pT[M + j];
        Aj[0][j] = a0 * a0 + b0 * b0; Aj[1][j] = a0 * a1 + b0 * b1; Aj[2][j] = a0 * a2 + b0 * b2;
        Aj[3][j] = a0 * a3 + b0 * b3; Aj[4][j] = a1 * a1 + b1 * b1; Aj[5][j] = a1 * a2 + b1 * b2;
        Aj[6][j] = a1 * a3 + b1 * b3; Aj[7][j] = a2 * a2 + b2 * b2; Aj[8][j] = a2 * a3 + b2 * b3;
        Aj[9][j] = a3 * a3 + b3 * b3;
        y0[j] = C2[4 * j] * x0 + C2[4 * j + 1] * x1;
        y1[j] = C2[4 * j + 3] * x1;
    }
}

/* The start of one point (3M): [pi(R_j X + p_j), 1] of its optimally triangulated point X. */
void nec_i_triangulated_start(const double *x, const nec_frames *fr, double *start)
{
    double X[3];
    nec_i_triangulated_point(x, fr, start, X);
}

/* The LM of bundle.triangulate on one point from the DLT: steps -(JtJ + lm diag JtJ + floor)^-1 g, accepted
 * when the cost does not rise or the step is below NEC_TRIANGULATION_SMALL (1 + |X|) (a Gauss-Newton step
 * that small is exact to rounding; the cost's change is below its rounding, so the test would reject it by
 * chance and the damping would shrink it over several evaluations), stopped once a step is below
 * NEC_TRIANGULATION_RTOL (1 + |X|) (taken without evaluating: the minimum to that accuracy). */
void nec_i_triangulated_point(const double *x, const nec_frames *fr, double *start, double *Xout)
{
    const double *Rs = fr->Rs, *ps = fr->ps;
    double A[10], Aj[10][M], Q[4], X[3], y0[M], y1[M], w, cost, lm = 1e-3, JtJ[6], g[3];
    int j, a, b, e, it;
    dlt_rows(x, fr, Aj, y0, y1);
    for (e = 0; e < 10; ++e) {  /* A^T A, the views in their order */
        double s = 0.0;
        for (j = 0; j < M; ++j) s += Aj[e][j];
        A[e] = s;
    }
    dlt_vector(A, Q);
    w = Q[3];
    if (fabs(w) < 1e-12) w = w < 0.0 ? -1e-12 : 1e-12;
    for (a = 0; a < 3; ++a) X[a] = Q[a] / w;
    cost = reprojection_normal(fr, y0, y1, X, g, JtJ);
    for (it = 0; it < 30; ++it) {  /* Levenberg-Marquardt (bundle.triangulate) */
        double K[6], step[3], Xn[3], gn[3], Hn[6], floor_ = 1e-12 * (JtJ[0] + JtJ[3] + JtJ[5]) + 1e-300, cn;
        int small = 1, tiny = 1;
        memcpy(K, JtJ, sizeof(K));
        K[0] += lm * K[0] + floor_; K[3] += lm * K[3] + floor_; K[5] += lm * K[5] + floor_;
        solve3_spd(K, g, step);
        for (b = 0; b < 3; ++b) {
            double s = 1.0 + fabs(X[b]);
            Xn[b] = X[b] - step[b];
            if (!(fabs(step[b]) <= NEC_TRIANGULATION_RTOL * s)) small = 0;
            if (!(fabs(step[b]) <= NEC_TRIANGULATION_SMALL * s)) tiny = 0;
        }
        if (small) { memcpy(X, Xn, sizeof(X)); break; }
        cn = reprojection_normal(fr, y0, y1, Xn, gn, Hn);
        if (isfinite(cn) && (cn <= cost || tiny)) {
            memcpy(X, Xn, sizeof(X)); memcpy(g, gn, sizeof(g)); memcpy(JtJ, Hn, sizeof(JtJ));
            cost = cn;
            lm /= 10.0;
        } else lm *= 10.0;
    }
    for (j = 0; j < M; ++j) {
        const double *Rj = Rs + 9 * j;
        double q[3];
        for (a = 0; a < 3; ++a) q[a] = Rj[3 * a] * X[0] + Rj[3 * a + 1] * X[1] + Rj[3 * a + 2] * X[2] + ps[3 * j + a];
        start[3 * j] = q[0] / q[2];
        start[3 * j + 1] = q[1] / q[2];
        start[3 * j + 2] = 1.0;
        for (a = 0; a < 3; ++a) if (!isfinite(start[3 * j + a])) start[3 * j + a] = x[3 * j + a];
    }
    memcpy(Xout, X, sizeof(X));
}

/* ------------------------------------------------------------------ the correction, iterated */

/* One pass at xbar: aj, ak (3 L: the blocks w E xbar_k, w E^T xbar_j of A), bt = A^T (2x - xbar),
 * G = A^T D A + diag(1 - w) factored in place (Cholesky), alpha, the corrected xt; returns t
 * (NaN when G is not positive definite).  References: paper eq. 4.10-4.16 (at xbar). */
#if NEC_M == 2
/* Two views, one constraint: G is the scalar a_j^T D_0 a_j + a_k^T D_1 a_k + 1 - w, alpha = bt / G (the
 * general pass below with its 1 x 1 Cholesky; the same numbers to rounding). */
static double pass_two_views(const double *e, const double *x, const double *xbar, const double *D, double w,
                             double *aj, double *ak, double *G, double *alpha, double *xt)
{
    const double *E = e, *xj = xbar, *xk = xbar + 3;
    double bl = 0.0, g = 1.0 - w, da[3], db[3], al;
    int r;
    for (r = 0; r < 3; ++r) {
        aj[r] = w * (E[r] * xk[0] + E[r + 3] * xk[1] + E[r + 6] * xk[2]);
        ak[r] = w * (E[3 * r] * xj[0] + E[3 * r + 1] * xj[1] + E[3 * r + 2] * xj[2]);
    }
    for (r = 0; r < 3; ++r) {
        bl += (2.0 * x[r] - xj[r]) * aj[r] + (2.0 * x[3 + r] - xk[r]) * ak[r];
        da[r] = D[3 * r] * aj[0] + D[3 * r + 1] * aj[1] + D[3 * r + 2] * aj[2];
        db[r] = D[9 + 3 * r] * ak[0] + D[9 + 3 * r + 1] * ak[1] + D[9 + 3 * r + 2] * ak[2];
    }
    for (r = 0; r < 3; ++r) g += aj[r] * da[r] + ak[r] * db[r];
    G[0] = g;
    if (!(g > 0.0)) return NAN;
    al = alpha[0] = bl / g;
    for (r = 0; r < 3; ++r) {
        xt[r] = x[r] - 0.5 * da[r] * al;
        xt[3 + r] = x[3 + r] - 0.5 * db[r] * al;
    }
    return bl * al;
}
#endif

double nec_i_correction_pass(const double *e, const double *x, const double *xbar, const double *D, const double *w,
                             double *aj, double *ak, double *G, double *alpha, double *xt)
{
    double Aa[3 * M], t = 0.0;
    int l, q, r, c, v;
#if NEC_M == 2
    if (1) return pass_two_views(e, x, xbar, D, w[0], aj, ak, G, alpha, xt);
#endif
    for (l = 0; l < L; ++l) {
        const double *E = e + 9 * l, *xj = xbar + 3 * PJ(l), *xk = xbar + 3 * PK(l);
        const double *zj = x + 3 * PJ(l), *zk = x + 3 * PK(l);
        double bl = 0.0;
        for (r = 0; r < 3; ++r) {
            double s1 = 0.0, s2 = 0.0;
            for (c = 0; c < 3; ++c) { s1 += E[r + 3 * c] * xk[c]; s2 += E[c + 3 * r] * xj[c]; }
            aj[3 * l + r] = w[l] * s1;
            ak[3 * l + r] = w[l] * s2;
        }
        for (r = 0; r < 3; ++r)
            bl += (2.0 * zj[r] - xj[r]) * aj[3 * l + r] + (2.0 * zk[r] - xk[r]) * ak[3 * l + r];
        alpha[l] = bl;
    }
    memset(G, 0, sizeof(double) * L * L);
    for (l = 0; l < L; ++l)
        for (q = l; q < L && q < l + 6; ++q) {  /* constraints more than 5 apart share no view */
            int vl[2] = {PJ(l), PK(l)}, vq[2] = {PJ(q), PK(q)}, il, iq;
            const double *al[2] = {aj + 3 * l, ak + 3 * l}, *aq[2] = {aj + 3 * q, ak + 3 * q};
            double g = q == l ? 1.0 - w[l] : 0.0;
            for (il = 0; il < 2; ++il)
                for (iq = 0; iq < 2; ++iq) {
                    const double *Dv = D + 9 * vl[il];
                    if (vl[il] != vq[iq]) continue;
                    for (r = 0; r < 3; ++r)
                        for (c = 0; c < 3; ++c) g += al[il][r] * Dv[3 * r + c] * aq[iq][c];
                }
            G[l * L + q] = g;
            G[q * L + l] = g;
        }
    if (nec_d_chol(G, L) != 0) return NAN;
    {
        double bt[L];
        memcpy(bt, alpha, sizeof(bt));
        nec_d_forward(G, L, alpha, 1, 1);
        nec_d_backward(G, L, alpha);
        for (l = 0; l < L; ++l) t += bt[l] * alpha[l];
    }
    for (v = 0; v < 3 * M; ++v) Aa[v] = 0.0;
    for (l = 0; l < L; ++l)
        for (r = 0; r < 3; ++r) {
            Aa[3 * PJ(l) + r] += aj[3 * l + r] * alpha[l];
            Aa[3 * PK(l) + r] += ak[3 * l + r] * alpha[l];
        }
    for (v = 0; v < M; ++v)
        for (r = 0; r < 3; ++r) {
            double s = 0.0;
            for (c = 0; c < 3; ++c) s += D[9 * v + 3 * r + c] * Aa[3 * v + c];
            xt[3 * v + r] = x[3 * v + r] - 0.5 * s;
        }
    return t;
}

/* project_points for one point from start: xbar (3M, the corrected point or the start when
 * stuck), its multipliers alpha (L) and term; *iterations the passes made; returns 1 when settled. */
int nec_i_project_point(const double *e, const double *x, const double *D, const double *w, const double *start,
                        double *xbar, double *alpha, double *t, int *iterations)
{
    double aj[3 * L], ak[3 * L], G[L * L], xt[3 * M], first = NAN, alpha0[L];
    int it, i;
    memcpy(xbar, start, sizeof(double) * 3 * M);
    for (it = 1; it <= NEC_CORRECTED_ITERATIONS; ++it) {
        double tn = nec_i_correction_pass(e, x, xbar, D, w, aj, ak, G, alpha, xt), moved = 0.0;
        if (it == 1) {
            first = tn;
            for (i = 0; i < L; ++i) alpha0[i] = isfinite(tn) ? alpha[i] : NAN;
        }
        if (!isfinite(tn)) break;  /* NaN stays NaN in project_points: stuck */
        for (i = 0; i < 3 * M; ++i) {
            double d = fabs(xt[i] - xbar[i]);
            if (!(d <= moved)) moved = d;
        }
        if (moved <= NEC_CORRECTED_RTOL) { *t = tn; *iterations = it; return 1; }
        memcpy(xbar, xt, sizeof(xt));
    }
    memcpy(xbar, start, sizeof(double) * 3 * M);
    memcpy(alpha, alpha0, sizeof(alpha0));
    *t = first;
    *iterations = it > NEC_CORRECTED_ITERATIONS ? NEC_CORRECTED_ITERATIONS : it;
    if (isfinite(first)) return 0;
    /* G singular even at the start: the start's own constrained distance 4 |x~ - x|^2_D, no
     * derivative (project_points and ConstrainedReducedCost.evaluate in corrected_cost.py) */
    *t = 0.0;
    for (i = 0; i < M; ++i) {
        const double *Dv = D + 9 * i;
        double r0 = start[3 * i] - x[3 * i], r1 = start[3 * i + 1] - x[3 * i + 1];
        double det = Dv[0] * Dv[4] - Dv[1] * Dv[3];
        *t += 4.0 * (Dv[4] * r0 * r0 - (Dv[1] + Dv[3]) * r0 * r1 + Dv[0] * r1 * r1) / det;
    }
    for (i = 0; i < L; ++i) alpha[i] = 0.0;
    return -1;
}

/* ------------------------------------------------------------------ the measured start */

/* The second-order test at a fixed point xbar with multipliers lam (corrected_kkt.second_order_ok):
 * Kuu = blockdiag(2 D_j2^-1) + sum_l w_l lam_l (E_l2 at (u_j, u_k)), augmented by g_a c_a c_a^T for the
 * constraints with w_a = 1 (c_a the column of Kul, g_a = mean diag(Kuu) / |c_a|^2, as augment() of
 * nec_corrected.c); 1 when its Cholesky succeeds (then K has one negative eigenvalue per kept
 * constraint: a strict local minimum of (4.3)-(4.4)). */
static int measured_check(const double *e, const double *xb, const double *D, const double *w, const double *lam)
{
    double K[4 * M * M], c[2 * M][L], sc = 0.0;
    int j, l, a, b, r;
    memset(K, 0, sizeof(K));
    for (j = 0; j < M; ++j) {
        const double *Dj = D + 9 * j;
        double det = Dj[0] * Dj[4] - Dj[1] * Dj[3];
        K[(2 * j) * 2 * M + 2 * j] = 2.0 * Dj[4] / det;
        K[(2 * j) * 2 * M + 2 * j + 1] = -2.0 * Dj[1] / det;
        K[(2 * j + 1) * 2 * M + 2 * j] = -2.0 * Dj[3] / det;
        K[(2 * j + 1) * 2 * M + 2 * j + 1] = 2.0 * Dj[0] / det;
    }
    for (l = 0; l < L; ++l) {
        const double *E = e + 9 * l, *xj = xb + 3 * PJ(l), *xk = xb + 3 * PK(l);
        double cl = w[l] * lam[l];
        int jj = PJ(l), kk = PK(l);
        for (r = 0; r < 2 * M; ++r) c[r][l] = 0.0;
        if (w[l] == 0.0) continue;
        for (a = 0; a < 2; ++a)
            for (b = 0; b < 2; ++b) {
                K[(2 * jj + a) * 2 * M + 2 * kk + b] += cl * E[a + 3 * b];
                K[(2 * kk + b) * 2 * M + 2 * jj + a] += cl * E[a + 3 * b];
            }
        for (a = 0; a < 2; ++a) {
            double s1 = 0.0, s2 = 0.0;
            for (b = 0; b < 3; ++b) { s1 += E[a + 3 * b] * xk[b]; s2 += E[b + 3 * a] * xj[b]; }
            c[2 * jj + a][l] = w[l] * s1;
            c[2 * kk + a][l] = w[l] * s2;
        }
    }
    for (r = 0; r < 2 * M; ++r) sc += K[r * 2 * M + r];
    sc /= 2 * M;
    for (l = 0; l < L; ++l) {
        double cc = 0.0, g;
        if (w[l] != 1.0) continue;
        for (r = 0; r < 2 * M; ++r) cc += c[r][l] * c[r][l];
        if (!(cc > 0.0)) continue;
        g = sc / cc;
        for (a = 0; a < 2 * M; ++a)
            for (b = 0; b < 2 * M; ++b) K[a * 2 * M + b] += g * c[a][l] * c[b][l];
    }
    return nec_d_chol(K, 2 * M) == 0;
}

int nec_i_measured_point(const double *e, const double *x, const double *D, const double *w, double *xbar,
                         double *alpha, double *t, int *iterations)
{
    if (nec_i_project_point(e, x, D, w, x, xbar, alpha, t, iterations) != 1) return 0;
    return measured_check(e, xbar, D, w, alpha);
}

#if NEC_M == 2
/* measured_check over lanes (two views, one constraint): Kuu' (4 x 4) per lane and its LDL^T pivots
 * (positive definite when all are > 0, as the Cholesky of measured_check); ok[p] &= the result. */
static void lanes_check(const double *e, double XB[6][NEC_MEASURED_LANES], const double *D,
                        const double *W, const double *AL, int *ok)
{
    enum { P = NEC_MEASURED_LANES };
    const double e0 = e[0], e1 = e[1], e2 = e[2], e3 = e[3], e4 = e[4], e5 = e[5], e6 = e[6], e7 = e[7];
    double W2[2][4], OK[P];
    int j, p;
    for (j = 0; j < 2; ++j) {
        const double *Dj = D + 9 * j;
        double det = Dj[0] * Dj[4] - Dj[1] * Dj[3];
        W2[j][0] = 2.0 * Dj[4] / det; W2[j][1] = -2.0 * Dj[1] / det;
        W2[j][2] = -2.0 * Dj[3] / det; W2[j][3] = 2.0 * Dj[0] / det;
    }
    for (p = 0; p < P; ++p) OK[p] = ok[p] ? 1.0 : 0.0;
    for (p = 0; p < P; ++p) {  /* one branch-free body per lane (the compiler vectorizes over p) */
        const double wp = W[p], cl = wp * AL[p], sc = (W2[0][0] + W2[0][3] + W2[1][0] + W2[1][3]) / 4.0;
        const double c0 = wp * (e0 * XB[3][p] + e3 * XB[4][p] + e6 * XB[5][p]);
        const double c1 = wp * (e1 * XB[3][p] + e4 * XB[4][p] + e7 * XB[5][p]);
        const double c2 = wp * (e0 * XB[0][p] + e1 * XB[1][p] + e2 * XB[2][p]);
        const double c3 = wp * (e3 * XB[0][p] + e4 * XB[1][p] + e5 * XB[2][p]);
        const double cc = c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3;
        double g = sc / (cc > 0.0 ? cc : 1.0), gc0, gc1, gc2, gc3, d0, d1, d2, d3, L10, L20, L21, L30, L31, L32;
        double id0, id1, id2;
        g = (wp == 1.0) & (cc > 0.0) ? g : 0.0;  /* the augmentation of the kept constraint */
        gc0 = g * c0; gc1 = g * c1; gc2 = g * c2; gc3 = g * c3;
        /* the pivots as lanes_hessian2 of nec_corrected.c computes them (the same expressions: its test of
         * them, when it makes this one, decides alike) */
        d0 = W2[0][0] + gc0 * c0; id0 = 1.0 / d0;
        L10 = (W2[0][2] + gc1 * c0) * id0; L20 = (cl * e0 + gc2 * c0) * id0; L30 = (cl * e3 + gc3 * c0) * id0;
        d1 = (W2[0][3] + gc1 * c1) - L10 * L10 * d0; id1 = 1.0 / d1;
        L21 = ((cl * e1 + gc2 * c1) - L20 * L10 * d0) * id1;
        L31 = ((cl * e4 + gc3 * c1) - L30 * L10 * d0) * id1;
        d2 = (W2[1][0] + gc2 * c2) - L20 * L20 * d0 - L21 * L21 * d1; id2 = 1.0 / d2;
        L32 = ((W2[1][2] + gc3 * c2) - L30 * L20 * d0 - L31 * L21 * d1) * id2;
        d3 = (W2[1][3] + gc3 * c3) - L30 * L30 * d0 - L31 * L31 * d1 - L32 * L32 * d2;
        OK[p] = (OK[p] != 0.0) & (d0 > 0.0) & (d1 > 0.0) & (d2 > 0.0) & (d3 > 0.0) ? 1.0 : 0.0;
    }
    for (p = 0; p < P; ++p) ok[p] = OK[p] != 0.0;
}

/* nec_i_measured_point for NEC_MEASURED_LANES points at once (two views): the same passes lane by lane
 * (pass_two_views written over lanes, so that the compiler keeps the independent points in one vector
 * register and the passes' latency is paid once per group), a lane frozen once it settled, exactly as
 * nec_i_project_point from xbar = x; then measured_check per settled lane (check 0: not here, the caller's
 * lanes_hessian2 makes it with its factorization: ok is then "settled").  count <= NEC_MEASURED_LANES
 * points from x (3M each), w (one each); xbar (3M each), alpha, t, iterations, ok (one each). */
/* The state of the lanes of nec_i_measured_points2 (lanes innermost). */
typedef struct {
    double X[6][NEC_MEASURED_LANES], XB[6][NEC_MEASURED_LANES], W[NEC_MEASURED_LANES], AL[NEC_MEASURED_LANES];
    double T[NEC_MEASURED_LANES], LV[NEC_MEASURED_LANES], DN[NEC_MEASURED_LANES], ITS[NEC_MEASURED_LANES];
} lanes2;

/* One pass of every live lane (pass_two_views per lane, a lane frozen once settled); 1 while a lane is live.
 * One branch-free body per lane, which the compiler vectorizes over the lanes.  planar (a constant where
 * inlined): the third rows and columns of both D blocks are 0 (the metric of image points, 4.1), so that
 * D a has no third entry and x~_j keeps its third coordinate: the terms with those zeros left out (the
 * same numbers: they add zeros). */
static inline int pass_lanes2(lanes2 *s, const double *e, const double *D, double itd, int planar)
{
    const double e0 = e[0], e1 = e[1], e2 = e[2], e3 = e[3], e4 = e[4], e5 = e[5], e6 = e[6], e7 = e[7], e8 = e[8];
    const double d00 = D[0], d01 = D[1], d02 = D[2], d10 = D[3], d11 = D[4], d12 = D[5], d20 = D[6], d21 = D[7];
    const double d22 = D[8], f00 = D[9], f01 = D[10], f02 = D[11], f10 = D[12], f11 = D[13], f12 = D[14];
    const double f20 = D[15], f21 = D[16], f22 = D[17];
    int p, anyl = 0;
    for (p = 0; p < NEC_MEASURED_LANES; ++p) {
        const double xb0 = s->XB[0][p], xb1 = s->XB[1][p], xb2 = s->XB[2][p], xb3 = s->XB[3][p];
        const double xb4 = s->XB[4][p], xb5 = s->XB[5][p], wp = s->W[p];
        double aj0 = wp * (e0 * xb3 + e3 * xb4 + e6 * xb5), aj1 = wp * (e1 * xb3 + e4 * xb4 + e7 * xb5);
        double aj2 = wp * (e2 * xb3 + e5 * xb4 + e8 * xb5);
        double ak0 = wp * (e0 * xb0 + e1 * xb1 + e2 * xb2), ak1 = wp * (e3 * xb0 + e4 * xb1 + e5 * xb2);
        double ak2 = wp * (e6 * xb0 + e7 * xb1 + e8 * xb2);
        double da0 = planar ? d00 * aj0 + d01 * aj1 : d00 * aj0 + d01 * aj1 + d02 * aj2;
        double da1 = planar ? d10 * aj0 + d11 * aj1 : d10 * aj0 + d11 * aj1 + d12 * aj2;
        double da2 = planar ? 0.0 : d20 * aj0 + d21 * aj1 + d22 * aj2;
        double db0 = planar ? f00 * ak0 + f01 * ak1 : f00 * ak0 + f01 * ak1 + f02 * ak2;
        double db1 = planar ? f10 * ak0 + f11 * ak1 : f10 * ak0 + f11 * ak1 + f12 * ak2;
        double db2 = planar ? 0.0 : f20 * ak0 + f21 * ak1 + f22 * ak2;
        /* bt and G as two 3-term sums each (shorter chains) */
        double bj = (2.0 * s->X[0][p] - xb0) * aj0 + (2.0 * s->X[1][p] - xb1) * aj1 + (2.0 * s->X[2][p] - xb2) * aj2;
        double bk = (2.0 * s->X[3][p] - xb3) * ak0 + (2.0 * s->X[4][p] - xb4) * ak1 + (2.0 * s->X[5][p] - xb5) * ak2;
        double gj = planar ? aj0 * da0 + aj1 * da1 : aj0 * da0 + aj1 * da1 + aj2 * da2;
        double gk = planar ? ak0 * db0 + ak1 * db1 : ak0 * db0 + ak1 * db1 + ak2 * db2;
        double bl = bj + bk, g = (1.0 - wp) + (gj + gk), al = bl / g, tn = bl * al;
        double t0 = s->X[0][p] - 0.5 * da0 * al, t1 = s->X[1][p] - 0.5 * da1 * al;
        double t2 = planar ? s->X[2][p] : s->X[2][p] - 0.5 * da2 * al;
        double t3 = s->X[3][p] - 0.5 * db0 * al, t4 = s->X[4][p] - 0.5 * db1 * al;
        double t5 = planar ? s->X[5][p] : s->X[5][p] - 0.5 * db2 * al;
        /* settled: no coordinate moves by more than the tolerance (NaN: not settled); & not &&: no branches */
        int still = (fabs(t0 - xb0) <= NEC_CORRECTED_RTOL) & (fabs(t1 - xb1) <= NEC_CORRECTED_RTOL)
                    & (fabs(t3 - xb3) <= NEC_CORRECTED_RTOL) & (fabs(t4 - xb4) <= NEC_CORRECTED_RTOL);
        int good = (g > 0.0) & (tn - tn == 0.0), live = s->LV[p] != 0.0, now, next;
        if (!planar) still &= (fabs(t2 - xb2) <= NEC_CORRECTED_RTOL) & (fabs(t5 - xb5) <= NEC_CORRECTED_RTOL);
        now = live & good & still;
        next = live & good & !now;
        s->DN[p] = now ? 1.0 : s->DN[p];
        s->ITS[p] = now ? itd : s->ITS[p];
        s->T[p] = now ? tn : s->T[p];
        s->AL[p] = now ? al : s->AL[p];
        s->LV[p] = next ? 1.0 : 0.0;
        s->XB[0][p] = next ? t0 : xb0; s->XB[1][p] = next ? t1 : xb1; s->XB[2][p] = next ? t2 : xb2;
        s->XB[3][p] = next ? t3 : xb3; s->XB[4][p] = next ? t4 : xb4; s->XB[5][p] = next ? t5 : xb5;
        anyl |= next;
    }
    return anyl;
}

void nec_i_measured_points2(const double *e, const double *x, const double *D, const double *w, int count,
                            double *xbar, double *alpha, double *t, int *iterations, int *ok, int check)
{
    enum { P = NEC_MEASURED_LANES };
    lanes2 s;
    const int planar = D[2] == 0.0 && D[5] == 0.0 && D[6] == 0.0 && D[7] == 0.0 && D[8] == 0.0 && D[11] == 0.0
                       && D[14] == 0.0 && D[15] == 0.0 && D[16] == 0.0 && D[17] == 0.0;
    int done[P], its[P], it, p, r;
    for (p = 0; p < P; ++p) {
        int q = p < count ? p : 0;  /* padding lanes repeat point 0, their results unused */
        for (r = 0; r < 6; ++r) s.XB[r][p] = s.X[r][p] = x[6 * q + r];
        s.W[p] = w[q];
        s.LV[p] = 1.0; s.DN[p] = 0.0; s.ITS[p] = NEC_CORRECTED_ITERATIONS; s.AL[p] = s.T[p] = 0.0;
    }
    for (it = 1; it <= NEC_CORRECTED_ITERATIONS; ++it) {
        const double itd = (double)it;  /* here, not in the lanes' loop: a conversion there is not if-converted */
        if (!(planar ? pass_lanes2(&s, e, D, itd, 1) : pass_lanes2(&s, e, D, itd, 0))) break;
    }
    for (p = 0; p < P; ++p) { done[p] = s.DN[p] != 0.0; its[p] = (int)s.ITS[p]; }
    if (check) lanes_check(e, s.XB, D, s.W, s.AL, done);
    for (p = 0; p < count; ++p) {
        for (r = 0; r < 6; ++r) xbar[6 * p + r] = s.XB[r][p];
        alpha[p] = s.AL[p]; t[p] = s.T[p]; iterations[p] = its[p];
        ok[p] = done[p];
    }
}
#endif
