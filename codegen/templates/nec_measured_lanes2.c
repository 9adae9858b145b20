/*
 * nec_measured_lanes2.c: the measured start of the corrected points for two views (one constraint),
 * NEC_MEASURED_LANES points at a time: nec_i_measured_points2, the passes of (4.16) from xbar = x of
 * nec_corrected_points.c written over lanes (pass_lanes2: one branch-free body per lane, vectorized)
 * and the second-order test of the settled lanes (lanes_check; or left to lanes_hessian2 of
 * nec_corrected_lanes2.h, which makes it with its factorization).  The same numbers as
 * nec_i_measured_point point by point.  M = 2 only (at other M this unit is empty).
 *
 * References: paper eq. 4.3-4.4, 4.10-4.16.
 */
#include "nec_internal.h"

#include <math.h>

#if NEC_M == 2
#ifndef NEC_NEWTON2_SAFETY
#define NEC_NEWTON2_SAFETY 10.0
#endif
/* The third rows and columns of both D blocks are 0 (the metric of image points, 4.1). */
static int planar_metric(const double *D)
{
    return D[2] == 0.0 && D[5] == 0.0 && D[6] == 0.0 && D[7] == 0.0 && D[8] == 0.0 && D[11] == 0.0 && D[14] == 0.0
           && D[15] == 0.0 && D[16] == 0.0 && D[17] == 0.0;
}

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
        /* the pivots as lanes_hessian2 of nec_corrected_lanes2.h computes them (the same expressions: its test of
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
 * nec_i_project_point from xbar = x; then the second-order test per settled lane (lanes_check; check 0: not here, the caller's
 * lanes_hessian2 makes it with its factorization: ok is then "settled").  count <= NEC_MEASURED_LANES
 * points from x (3M each), w (one each); xbar (3M each), alpha, t, iterations, ok (one each). */
/* The state of the lanes of nec_i_measured_points2 (lanes innermost). */
typedef struct {
    double X[6][NEC_MEASURED_LANES], XB[6][NEC_MEASURED_LANES], W[NEC_MEASURED_LANES], AL[NEC_MEASURED_LANES];
    double T[NEC_MEASURED_LANES], LV[NEC_MEASURED_LANES], DN[NEC_MEASURED_LANES], ITS[NEC_MEASURED_LANES];
    double YA[2][NEC_MEASURED_LANES], YB[2][NEC_MEASURED_LANES];  /* newton_lanes2: the measured point in its frame */
    double RL[NEC_MEASURED_LANES];  /* newton_lanes2: |dlambda / lambda| of the lane's previous step */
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

/* ------------------------------------------------------------------ Newton's method on the multiplier */

/* The frame of Newton's method on a point's multiplier at one motion (derivations/corrected.py, "two-view
 * Newton"): with x~_j = (u_j, 1) the constraint is c = u_1^T E~ u_2 + f_1.u_1 + f_2.u_2 + e_33 (E~ the upper-left
 * 2 x 2 of E, f_1 its third column, f_2 its third row); D_j (the upper-left 2 x 2 of D's block j: planar,
 * symmetric, positive definite) = L_j L_j^T (Cholesky), M = L_1^T E~ L_2 = U diag(s) V^T.  In the coordinates
 * a = U^T L_1^-1 u_1, b = V^T L_2^-1 u_2 the point's problem (4.3)-(4.4) is
 *     min |a - ya|^2 + |b - yb|^2  s.t.  c = s_0 a_0 b_0 + s_1 a_1 b_1 + p.a + q.b + e_33 = 0
 * (p = U^T L_1^T f_1, q = V^T L_2^T f_2): for a fixed multiplier lambda its first-order conditions decouple
 * into two 2 x 2 systems [[2, lambda s_i], [lambda s_i, 2]] [a_i; b_i] = [2 ya_i - lambda p_i; 2 yb_i - lambda q_i].
 * B1 = L_1 U, B2 = L_2 V map a, b back; P1 = B1^-1, P2 = B2^-1 map the measured point in; bscale bounds
 * |B_j z|_inf by bscale |z|_inf.  ok 0: D not of that form (the passes then). */

/* M = U diag(s0, s1) V^T for a 2 x 2 M (row-major; U, V rotations, s1 signed). */
static void svd22(const double *Mm, double *Ur, double *s0, double *s1, double *Vr)
{
    const double se = 0.5 * (Mm[0] + Mm[3]), sf = 0.5 * (Mm[0] - Mm[3]), sg = 0.5 * (Mm[2] + Mm[1]);
    const double sh = 0.5 * (Mm[2] - Mm[1]), sq = sqrt(se * se + sh * sh), sr = sqrt(sf * sf + sg * sg);
    const double a1 = atan2(sg, sf), a2 = atan2(sh, se), th = 0.5 * (a2 - a1), ph = 0.5 * (a2 + a1);
    *s0 = sq + sr; *s1 = sq - sr;
    Ur[0] = cos(ph); Ur[1] = -sin(ph); Ur[2] = sin(ph); Ur[3] = cos(ph);
    Vr[0] = cos(th); Vr[1] = sin(th); Vr[2] = -sin(th); Vr[3] = cos(th);  /* M = R(ph) diag(s) R(th), V = R(th)^T */
}

static void mul22(const double *A, const double *B, double *C)
{
    C[0] = A[0] * B[0] + A[1] * B[2]; C[1] = A[0] * B[1] + A[1] * B[3];
    C[2] = A[2] * B[0] + A[3] * B[2]; C[3] = A[2] * B[1] + A[3] * B[3];
}

static int inv22(const double *A, double *B)
{
    const double d = A[0] * A[3] - A[1] * A[2];
    if (!(d != 0.0) || !isfinite(d)) return 0;
    B[0] = A[3] / d; B[1] = -A[1] / d; B[2] = -A[2] / d; B[3] = A[0] / d;
    return 1;
}

void nec_i_newton2_frame(const double *e, const double *D, nec_newton2 *c)
{
    const int planar = planar_metric(D);
    const double *D1 = D, *D2 = D + 9;
    const double Et[4] = {e[0], e[3], e[1], e[4]};  /* e column-major: E_rc = e[r + 3 c] */
    double L1[4], L2[4], L1T[4], T[4], Mm[4], Ur[4], Vr[4], Urt[4], Vrt[4], l, r1, r2;
    int j;
    c->ok = planar && D1[3] == D1[1] && D2[3] == D2[1] && D1[0] > 0.0 && D2[0] > 0.0;
    if (!c->ok) return;
    l = D1[4] - D1[1] * D1[1] / D1[0];
    r1 = D2[4] - D2[1] * D2[1] / D2[0];
    if (!(l > 0.0) || !(r1 > 0.0)) { c->ok = 0; return; }
    L1[0] = sqrt(D1[0]); L1[1] = 0.0; L1[2] = D1[1] / L1[0]; L1[3] = sqrt(l);
    L2[0] = sqrt(D2[0]); L2[1] = 0.0; L2[2] = D2[1] / L2[0]; L2[3] = sqrt(r1);
    L1T[0] = L1[0]; L1T[1] = L1[2]; L1T[2] = 0.0; L1T[3] = L1[3];
    mul22(L1T, Et, T);
    mul22(T, L2, Mm);
    svd22(Mm, Ur, &c->s0, &c->s1, Vr);
    Urt[0] = Ur[0]; Urt[1] = Ur[2]; Urt[2] = Ur[1]; Urt[3] = Ur[3];
    Vrt[0] = Vr[0]; Vrt[1] = Vr[2]; Vrt[2] = Vr[1]; Vrt[3] = Vr[3];
    mul22(L1, Ur, c->B1);
    mul22(L2, Vr, c->B2);
    if (!inv22(c->B1, c->P1) || !inv22(c->B2, c->P2)) { c->ok = 0; return; }
    {  /* p = U^T L1^T f1, q = V^T L2^T f2 */
        const double f1[2] = {e[6], e[7]}, f2[2] = {e[2], e[5]};
        const double g1[2] = {L1[0] * f1[0] + L1[2] * f1[1], L1[3] * f1[1]};
        const double g2[2] = {L2[0] * f2[0] + L2[2] * f2[1], L2[3] * f2[1]};
        c->p0 = Urt[0] * g1[0] + Urt[1] * g1[1]; c->p1 = Urt[2] * g1[0] + Urt[3] * g1[1];
        c->q0 = Vrt[0] * g2[0] + Vrt[1] * g2[1]; c->q1 = Vrt[2] * g2[0] + Vrt[3] * g2[1];
    }
    c->e33 = e[8];
    c->bscale = 0.0;
    for (j = 0; j < 2; ++j) {
        r1 = fabs(c->B1[2 * j]) + fabs(c->B1[2 * j + 1]);
        r2 = fabs(c->B2[2 * j]) + fabs(c->B2[2 * j + 1]);
        if (r1 > c->bscale) c->bscale = r1;
        if (r2 > c->bscale) c->bscale = r2;
    }
    c->ok = isfinite(c->s0) && isfinite(c->s1) && isfinite(c->p0) && isfinite(c->p1) && isfinite(c->q0)
            && isfinite(c->q1) && isfinite(c->bscale);
}

/* The lanes of the group take Newton's method: every lane (padding included) has w = 1 and third coordinates 1. */
static int newton_group(const lanes2 *s, const nec_newton2 *c)
{
    int p, ok = c->ok;
    for (p = 0; p < NEC_MEASURED_LANES; ++p) ok &= (s->W[p] == 1.0) & (s->X[2][p] == 1.0) & (s->X[5][p] == 1.0);
    return ok;
}

/* a, b of a lane at lambda: the decoupled first-order conditions (nec_newton2), 1 / det_i in i0, i1. */
#define NEWTON2_AB(c, lam, ya0, ya1, yb0, yb1)                                                            \
    const double ls0 = (lam) * (c)->s0, ls1 = (lam) * (c)->s1;                                           \
    const double det0 = 4.0 - ls0 * ls0, det1 = 4.0 - ls1 * ls1, id = 1.0 / (det0 * det1);               \
    const double i0 = det1 * id, i1 = det0 * id;                                                         \
    const double ra0 = 2.0 * (ya0) - (lam) * (c)->p0, ra1 = 2.0 * (ya1) - (lam) * (c)->p1;             \
    const double rb0 = 2.0 * (yb0) - (lam) * (c)->q0, rb1 = 2.0 * (yb1) - (lam) * (c)->q1;             \
    const double a0 = (2.0 * ra0 - ls0 * rb0) * i0, b0 = (2.0 * rb0 - ls0 * ra0) * i0;                   \
    const double a1 = (2.0 * ra1 - ls1 * rb1) * i1, b1 = (2.0 * rb1 - ls1 * ra1) * i1

/* One Newton step on phi(lambda) = c(a(lambda), b(lambda)) for every live lane (a lane frozen once settled); 1
 * while a lane is live.  phi' = -n^T K^-1 n, n = (g, h) = dc/d(a, b) at (a, b)(lambda), K the block-diagonal
 * KKT matrix [[2, lambda s_i], [lambda s_i, 2]], z = K^-1 n = -d(a, b)/dlambda.  A lane settles when the step
 * moves u by at most NEC_CORRECTED_RTOL (the passes' rule: |dlambda| |B z| <= tol), or, from the second step on,
 * when the move the next step would make, predicted by the quadratic convergence with the rate of the steps so
 * far (|dl_k / l_k|^2 / |dl_(k-1) / l_(k-1)|^2 times this step's move), is 100 times below it; its lambda then
 * the stepped one.  Lost (not settled) where K is not positive definite (|lambda s_i| >= 2), phi' >= 0 or not
 * finite.  One branch-free body per lane (vectorized over the lanes).  From lambda = 0 the first step is the
 * Sampson correction's multiplier (the first pass's alpha). */
static inline int newton_lanes2(lanes2 *s, const nec_newton2 *c, double itd)
{
    int p, anyl = 0;
    for (p = 0; p < NEC_MEASURED_LANES; ++p) {
        const double lam = s->AL[p];
        NEWTON2_AB(c, lam, s->YA[0][p], s->YA[1][p], s->YB[0][p], s->YB[1][p]);
        const double g0 = c->s0 * b0 + c->p0, h0 = c->s0 * a0 + c->q0, g1 = c->s1 * b1 + c->p1, h1 = c->s1 * a1 + c->q1;
        const double phi = ((c->s0 * a0 * b0 + c->s1 * a1 * b1) + (c->p0 * a0 + c->p1 * a1)) + ((c->q0 * b0 + c->q1 * b1) + c->e33);
        const double za0 = (2.0 * g0 - ls0 * h0) * i0, zb0 = (2.0 * h0 - ls0 * g0) * i0;
        const double za1 = (2.0 * g1 - ls1 * h1) * i1, zb1 = (2.0 * h1 - ls1 * g1) * i1;
        const double dphi = -((g0 * za0 + h0 * zb0) + (g1 * za1 + h1 * zb1)), dl = phi / dphi, ln = lam - dl;
        const double zm0 = fabs(za0) > fabs(za1) ? fabs(za0) : fabs(za1), zm1 = fabs(zb0) > fabs(zb1) ? fabs(zb0) : fabs(zb1);
        const double mv = fabs(dl) * c->bscale * (zm0 > zm1 ? zm0 : zm1);
        const double rl = fabs(dl) / (fabs(ln) > 1e-300 ? fabs(ln) : 1e-300), rp = s->RL[p];
        const double predicted = mv * (rl * rl) / (rp * rp > 1e-300 ? rp * rp : 1e-300);
        int good = (det0 > 0.0) & (det1 > 0.0) & (dphi < 0.0) & (ln - ln == 0.0) & (mv - mv == 0.0);
        int still = (mv <= NEC_CORRECTED_RTOL) | ((itd > 1.5) & (NEC_NEWTON2_SAFETY * predicted <= NEC_CORRECTED_RTOL));
        int live = s->LV[p] != 0.0, now = live & good & still, next = live & good & !now;
        s->DN[p] = now ? 1.0 : s->DN[p];
        s->ITS[p] = now ? itd : s->ITS[p];
        s->AL[p] = now | next ? ln : lam;
        s->RL[p] = next ? rl : rp;
        s->LV[p] = next ? 1.0 : 0.0;
        anyl |= next;
    }
    return anyl;
}

/* The lanes' corrected points u = B (a, b) at their final lambda and terms t = 4 (|a - ya|^2 + |b - yb|^2)
 * (4 |x~ - x|^2_D, the passes' t at their fixed point). */
static void newton_finish2(lanes2 *s, const nec_newton2 *c)
{
    int p;
    for (p = 0; p < NEC_MEASURED_LANES; ++p) {
        const double lam = s->AL[p], ya0 = s->YA[0][p], ya1 = s->YA[1][p], yb0 = s->YB[0][p], yb1 = s->YB[1][p];
        NEWTON2_AB(c, lam, ya0, ya1, yb0, yb1);
        const double d0 = a0 - ya0, d1 = a1 - ya1, d2 = b0 - yb0, d3 = b1 - yb1;
        const double phi = ((c->s0 * a0 * b0 + c->s1 * a1 * b1) + (c->p0 * a0 + c->p1 * a1)) + ((c->q0 * b0 + c->q1 * b1) + c->e33);
        s->T[p] = 4.0 * (((d0 * d0 + d1 * d1) + (d2 * d2 + d3 * d3)) + lam * phi);
        s->XB[0][p] = c->B1[0] * a0 + c->B1[1] * a1; s->XB[1][p] = c->B1[2] * a0 + c->B1[3] * a1;
        s->XB[2][p] = s->X[2][p];
        s->XB[3][p] = c->B2[0] * b0 + c->B2[1] * b1; s->XB[4][p] = c->B2[2] * b0 + c->B2[3] * b1;
        s->XB[5][p] = s->X[5][p];
    }
}
#undef NEWTON2_AB

/* Newton's method for the group from lambda = 0: the measured points in the frame, the steps, u and t. */
static void newton_group2(lanes2 *s, const nec_newton2 *c)
{
    int p, it;
    for (p = 0; p < NEC_MEASURED_LANES; ++p) {
        s->YA[0][p] = c->P1[0] * s->X[0][p] + c->P1[1] * s->X[1][p];
        s->YA[1][p] = c->P1[2] * s->X[0][p] + c->P1[3] * s->X[1][p];
        s->YB[0][p] = c->P2[0] * s->X[3][p] + c->P2[1] * s->X[4][p];
        s->YB[1][p] = c->P2[2] * s->X[3][p] + c->P2[3] * s->X[4][p];
        s->RL[p] = 1.0;
    }
    for (it = 1; it <= NEC_CORRECTED_ITERATIONS; ++it)
        if (!newton_lanes2(s, c, (double)it)) break;
    newton_finish2(s, c);
}

void nec_i_measured_points2(const double *e, const double *x, const double *D, const double *w, int count,
                            double *xbar, double *alpha, double *t, int *iterations, int *ok, int check,
                            const nec_newton2 *frame)
{
    enum { P = NEC_MEASURED_LANES };
    lanes2 s;
    const int planar = planar_metric(D);
    int done[P], its[P], it, p, r;
    for (p = 0; p < P; ++p) {
        int q = p < count ? p : 0;  /* padding lanes repeat point 0, their results unused */
        for (r = 0; r < 6; ++r) s.XB[r][p] = s.X[r][p] = x[6 * q + r];
        s.W[p] = w[q];
        s.LV[p] = 1.0; s.DN[p] = 0.0; s.ITS[p] = NEC_CORRECTED_ITERATIONS; s.AL[p] = s.T[p] = 0.0;
    }
    if (frame && newton_group(&s, frame))
        newton_group2(&s, frame);
    else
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
