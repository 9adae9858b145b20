/*
 * nec_triangulation.c: the start of the corrected points (nec_corrected_points.c), per point, at a
 * fixed motion: the projections of the optimally triangulated point, as
 * nec_casadi.solvers.corrected_cost (ConstrainedReducedCost.start_points) with
 * nec_casadi.comparisons.bundle.triangulate: the cameras' frames relative to view 0 with the metric
 * factors (nec_i_camera_frames), the DLT point, then up to 30 Levenberg-Marquardt steps on the
 * reprojection error in the units of the metric D, |C_j (pi(R_j X + p_j) - x_j)|^2 with
 * C_j^T C_j = D_j2^-1 (nec_i_triangulated_point; the chart of nec_chart.c starts from its X).
 * Per-point LM stops on its own step, at NEC_TRIANGULATION_RTOL = 1e-12 (1 + |X|) where Python
 * stops at 1e-14 for every point at once: from there Python's further steps are rejected round-off
 * (measured: after 4 of its 9-17 steps X is within 1e-12), so the starts agree to about 1e-12,
 * far below the tolerance 1e-10 of the corrected points, and the LM costs half.  A step below
 * NEC_TRIANGULATION_SMALL = 1e-9 (1 + |X|) is accepted even if the cost rises by rounding (without
 * it a fifth of the points spent 5-8 more evaluations shrinking such a step by the damping), and a
 * step below the stop is taken without evaluating.  The normal equations are formed per view
 * (views innermost), solved by the adjugate (one division); the DLT's 4x4 by LDL^T (positive definite).
 *
 * References: paper Section 4 (optimal triangulation), eq. 4.1 (the metric D).
 */
#include "nec_internal.h"

#include <math.h>
#include <string.h>

#define NEC_TRIANGULATION_RTOL 1e-12
#define NEC_TRIANGULATION_SMALL 1e-9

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
static double reprojection_normal(const nec_frames *fr, const double *y0, const double *y1, const double *vis,
                                  const double *X, double *g, double *JtJ)
{
    const double *KR = fr->KR, *Kp = fr->Kp;
    double r0[M], r1[M], J0[3][M], J1[3][M], cost = 0.0;
    int j, b, c, e;
    for (j = 0; j < M; ++j) {
        double h0 = KR[j] * X[0] + KR[M + j] * X[1] + KR[2 * M + j] * X[2] + Kp[j];
        double h1 = KR[3 * M + j] * X[0] + KR[4 * M + j] * X[1] + KR[5 * M + j] * X[2] + Kp[M + j];
        double h2 = KR[6 * M + j] * X[0] + KR[7 * M + j] * X[1] + KR[8 * M + j] * X[2] + Kp[2 * M + j];
        /* an unseen view (vis 0, y 0): iz = 0, so r = 0 and J = 0 */
        double z = fabs(h2) > 1e-300 ? h2 : 1e-300, iz = vis[j] != 0.0 ? 1.0 / z : 0.0, p = h0 * iz, q = h1 * iz;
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
static void dlt_rows(const double *restrict x, const double *restrict vis, const nec_frames *restrict fr,
                     double (*restrict Aj)[M], double *restrict y0, double *restrict y1)
{
    const double *RT = fr->RsT, *pT = fr->psT, *C2 = fr->C2;
    int j;
    for (j = 0; j < M; ++j) {  /* an unseen view (vis 0, x 0): no rows */
        double x0 = x[3 * j], x1 = x[3 * j + 1], v = vis[j];
        double a0 = v * (x0 * RT[6 * M + j] - RT[j]), a1 = v * (x0 * RT[7 * M + j] - RT[M + j]);
        double a2 = v * (x0 * RT[8 * M + j] - RT[2 * M + j]), a3 = v * (x0 * pT[2 * M + j] - pT[j]);
        double b0 = v * (x1 * RT[6 * M + j] - RT[3 * M + j]), b1 = v * (x1 * RT[7 * M + j] - RT[4 * M + j]);
        double b2 = v * (x1 * RT[8 * M + j] - RT[5 * M + j]), b3 = v * (x1 * pT[2 * M + j] - pT[M + j]);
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
    nec_i_triangulated_point(x, NULL, fr, start, X);
}

/* The LM of bundle.triangulate on one point from the DLT: steps -(JtJ + lm diag JtJ + floor)^-1 g, accepted
 * when the cost does not rise or the step is below NEC_TRIANGULATION_SMALL (1 + |X|) (a Gauss-Newton step
 * that small is exact to rounding; the cost's change is below its rounding, so the test would reject it by
 * chance and the damping would shrink it over several evaluations), stopped once a step is below
 * NEC_TRIANGULATION_RTOL (1 + |X|) (taken without evaluating: the minimum to that accuracy). */
void nec_i_triangulated_point(const double *x, const double *vis, const nec_frames *fr, double *start, double *Xout)
{
    const double *Rs = fr->Rs, *ps = fr->ps;
    double A[10], Aj[10][M], Q[4], X[3], y0[M], y1[M], w, cost, lm = 1e-3, JtJ[6], g[3], seen[M];
    int j, a, b, e, it;
    if (!vis) {  /* every view seen: the factors of a complete track */
        for (j = 0; j < M; ++j) seen[j] = 1.0;
        vis = seen;
    }
    dlt_rows(x, vis, fr, Aj, y0, y1);
    for (e = 0; e < 10; ++e) {  /* A^T A, the views in their order */
        double s = 0.0;
        for (j = 0; j < M; ++j) s += Aj[e][j];
        A[e] = s;
    }
    dlt_vector(A, Q);
    w = Q[3];
    if (fabs(w) < 1e-12) w = w < 0.0 ? -1e-12 : 1e-12;
    for (a = 0; a < 3; ++a) X[a] = Q[a] / w;
    cost = reprojection_normal(fr, y0, y1, vis, X, g, JtJ);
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
        cn = reprojection_normal(fr, y0, y1, vis, Xn, gn, Hn);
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
        if (vis[j] == 0.0) start[3 * j] = start[3 * j + 1] = start[3 * j + 2] = 0.0;  /* an unseen view: as x */
    }
    memcpy(Xout, X, sizeof(X));
}
