/*
 * nec_corrected_points.c: the corrected points of the corrected estimator, per point, at a
 * fixed motion: the exact constrained optimum x~ of (4.3)-(4.4) (one point, complete track).
 *
 * As nec_casadi.solvers.corrected_cost (ConstrainedReducedCost.start_points, project_points):
 *   1. start: the projections of the optimally triangulated point (nec_triangulation.c), or for
 *      the measured start (NEC_START_MEASURED) the measured point itself;
 *   2. the correction (4.16) re-linearized at xbar, iterated from the start:
 *        A = E.Xbar (masked, 4.10), z = 2x - xbar, bt = A^T z, G = A^T D A + diag(1 - w),
 *        alpha = G^-1 bt, x~ = x - D A alpha / 2, t = bt^T alpha,
 *      until no coordinate moves by more than NEC_CORRECTED_RTOL (1e-10): then t is the term at
 *      that xbar and xbar the point's constrained optimum (its fixed point; derived in
 *      derivations/corrected.py).  A point not settled after NEC_CORRECTED_ITERATIONS (12)
 *      passes, or whose G is not positive definite, keeps the start and the term at the start
 *      (the first pass), exactly as project_points: "stuck" (a nearly singular Grammian).
 *   3. the measured start's point is kept when it settles at a strict local minimum (the
 *      second-order test of corrected_kkt.second_order_ok); at two views NEC_MEASURED_LANES points
 *      at a time in nec_measured_lanes2.c.
 *
 * References: paper eq. 4.3-4.4, 4.10-4.16.
 */
#include "nec_internal.h"
#include "nec_dense.h"

#include <math.h>
#include <string.h>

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
 * nec_corrected_kkt.h); 1 when its Cholesky succeeds (then K has one negative eigenvalue per kept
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
