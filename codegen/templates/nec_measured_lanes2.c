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
NEC_LANE_MATH_BEGIN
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
NEC_LANE_MATH_END
#endif
