/*
 * nec_point_terms_m2.h: the per-point terms of F_n (4.18) at M = 2 (one constraint, pair (0, 1)):
 * point_terms of nec_point_terms.h written out for L = 1 (point_terms_m2), the same on a block of
 * M2_LANES consecutive points at once with every quantity a lane vector (point_terms_m2_block, the
 * path of nec_i_evaluate_complete with derivatives: every block, the last one padded with lanes of x = 0
 * and weight 0, which add zeros; point_terms_m2 for value-only evaluations), the lane sums (m2_reduce)
 * and the Hessian part summed in
 * the 9 entries of E, mapped to u once per evaluation (m2_finish).  Static, included by
 * nec_objective.c alone, after nec_point_terms.h (its loss_of, list_pairs and NEC_INLINE): the loops
 * are inlined into nec_i_evaluate_complete (NEC_EVALUATE_TUNING, defined here under AVX-512).
 * Empty for M != 2.
 *
 * References: paper eq. 4.2, 4.9-4.18, 5.10-5.15.
 */
#ifndef NEC_POINT_TERMS_M2_H
#define NEC_POINT_TERMS_M2_H

#include "nec_point_terms.h"

#if NEC_M == 2
/* point_terms for M = 2 (one constraint, pair (0, 1)): the general code at L = 1 written out (the
 * pairs of list_pairs: the two views, side 0 then 1; no loops over constraints, shared views and pair
 * lists), with G summed in independent parts, alpha = b / G by one division (the general code's
 * Cholesky solve: two), and the Hessian part 2 d1 W^T G^-1 W (+ d2 g g^T) summed over the points in
 * the 9 entries of E (S, upper triangle; W = hs^T Je, g = dE^T Je with one Je for every point), mapped
 * to u once per evaluation (m2_finish): the same quantities to rounding. */
NEC_INLINE double point_terms_m2(nec_ws *ws, const double *x, const double *D, const double *w, int loss,
                                 double scale, double *rho_out, int want_derivs, double *restrict S)
{
    const double *E = ws->e, *x0 = x, *x1 = x + 3, *D0 = D, *D1 = D + 9;
    double *restrict sv = ws->s;
    const double wl = w[0];
    double aj[3], ak[3], b = 0.0, g = 0.0, alpha, t, rho, d1, d2, r0[3], r1[3], f, dE[9], hs[9], g0[3], g1[3];
    double cq;
    int r, c, i, e, q;
    for (r = 0; r < 3; ++r) {
        double s1 = 0.0, s2 = 0.0;
        for (c = 0; c < 3; ++c) {
            s1 += E[r + 3 * c] * x1[c];
            s2 += E[c + 3 * r] * x0[c];
        }
        aj[r] = wl * s1;
        ak[r] = wl * s2;
    }
    for (r = 0; r < 3; ++r) b += x0[r] * aj[r] + x1[r] * ak[r];
    {  /* G = aj^T D0 aj + ak^T D1 ak + 1 - w: independent partial sums (short dependency chains) */
        double q0[3], q1[3];
        for (r = 0; r < 3; ++r) {
            q0[r] = aj[r] * (D0[3 * r] * aj[0] + D0[3 * r + 1] * aj[1] + D0[3 * r + 2] * aj[2]);
            q1[r] = ak[r] * (D1[3 * r] * ak[0] + D1[3 * r + 1] * ak[1] + D1[3 * r + 2] * ak[2]);
        }
        g = ((q0[0] + q0[1]) + q0[2]) + ((q1[0] + q1[1]) + q1[2]) + (1.0 - wl);
    }
    if (!(g > 0.0)) { *rho_out = NAN; return NAN; }
    alpha = b / g;  /* G^-1 b: one division (the Cholesky factor C only scales W below) */
    t = b * alpha;
    loss_of(loss, scale, t, &rho, &d1, &d2);
    *rho_out = rho;
    if (!want_derivs) return t;
    for (i = 0; i < 3; ++i) {
        double s0 = 0.0, s1 = 0.0;
        for (c = 0; c < 3; ++c) { s0 += D0[3 * i + c] * (aj[c] * alpha); s1 += D1[3 * i + c] * (ak[c] * alpha); }
        r0[i] = s0;
        r1[i] = s1;
    }
    f = 2.0 * alpha * wl;
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) {
            double qv = 2.0 * x0[r] * x1[c] - r0[r] * x1[c] - x0[r] * r1[c];
            dE[r + 3 * c] = f * qv;
            hs[r + 3 * c] = wl * qv;
        }
    for (i = 0; i < 9; ++i) sv[i] += d1 * dE[i];
    for (c = 0; c < 3; ++c) {
        double gj = 0.0, gk = 0.0;
        for (i = 0; i < 3; ++i) { gj += D0[3 * i + c] * aj[i]; gk += D1[3 * i + c] * ak[i]; }
        g0[c] = gj;
        g1[c] = gk;
    }
    cq = alpha * wl;
    for (c = 0; c < 3; ++c) {  /* side 0: hs += -cq g0 x1^T (vec_form) */
        double vc = -cq * x1[c];
        for (r = 0; r < 3; ++r) hs[r + 3 * c] += g0[r] * vc;
    }
    for (c = 0; c < 3; ++c) {  /* side 1: hs += -cq x0 g1^T */
        double vc = -cq * g1[c];
        for (r = 0; r < 3; ++r) hs[r + 3 * c] += x0[r] * vc;
    }
    f = d1 * cq * cq;
    if (f != 0.0 && !ws->oom) {  /* the moments of -2 Y^T D Y: sides 0 (x1 x1^T) and 1 (x0 x0^T) */
        double *m0 = ws->mom[ws->tri[0][4]].m, *m1 = ws->mom[ws->tri[1][4]].m;
        for (r = 0; r < 3; ++r) {
            double fr = f * x1[r];
            for (c = 0; c < 3; ++c) m0[3 * r + c] += fr * x1[c];
        }
        for (r = 0; r < 3; ++r) {
            double fr = f * x0[r];
            for (c = 0; c < 3; ++c) m1[3 * r + c] += fr * x0[c];
        }
    }
    {  /* S += 2 d1 G^-1 hs hs^T (+ d2 dE dE^T): the Hessian part 2 W^T G^-1 W (+ rho'' g g^T) in e, W = hs^T Je */
        const double z = 2.0 * d1 / g;
        for (e = 0; e < 9; ++e) {
            const double ze = z * hs[e];
            for (q = e; q < 9; ++q) S[9 * e + q] += ze * hs[q];
        }
        if (loss != NEC_LOSS_TRIVIAL && d2 != 0.0)
            for (e = 0; e < 9; ++e) {
                const double ze = d2 * dE[e];
                for (q = e; q < 9; ++q) S[9 * e + q] += ze * dE[q];
            }
    }
    return t;
}

/* points per block of point_terms_m2_block: one vector register of doubles per quantity (AVX-512: 8,
 * with nec_i_evaluate_complete compiled for 512-bit vectors and with a * b + c contracted to fused
 * multiply-adds, NEC_EVALUATE_TUNING: about 1.5x and 1.1x faster; the sums' rounding differs by a few
 * ulps, -std=c99 contracts nothing elsewhere); AVX2: 8 too, two registers per quantity (the corrected
 * two-view solve 28.2-28.9 -> 24.6-25.8 us against 4 lanes, benchmarks/bench_isa_builds.py's build; the
 * lanes' sums in another order: other rounding than 4 lanes); else 4 (SSE2: 8 no faster) */
#if defined(__AVX512F__) && defined(__GNUC__) && !defined(__clang__)
#define M2_LANES 8
#define NEC_EVALUATE_TUNING __attribute__((target("prefer-vector-width=512"), optimize("fp-contract=fast")))
#elif defined(__AVX2__)
#define M2_LANES 8
#else
#define M2_LANES 4
#endif

/* Per-lane sums of point_terms_m2_block over the blocks of an evaluation (reduced by m2_reduce). */
typedef struct {
    double S[45][M2_LANES], s[9][M2_LANES], m0[9][M2_LANES], m1[9][M2_LANES];  /* S: the upper triangle, by rows */
} m2_lanes;

/* point_terms_m2 on M2_LANES consecutive points at once (x, w: the first one's), every quantity a
 * lane vector (the loops over lanes vectorize); the sums go to per-lane accumulators.  A point whose
 * G is not positive definite has t = rho = NaN and contributes nothing else, as in point_terms_m2. */
NEC_INLINE void point_terms_m2_block(const nec_ws *ws, const double *x, const double *D, const double *w,
                                     int loss, double scale, double *t_out, double *rho_out, m2_lanes *acc)
{
    enum { K = M2_LANES };
    const double *E = ws->e, *D0 = D, *D1 = D + 9;
    double x0[3][K], x1[3][K], wl[K], aj[3][K], ak[3][K], b[K], g[K], alpha[K], d1[K], d2[K], z[K], cq[K];
    double r0[3][K], r1[3][K], g0[3][K], g1[3][K], dE[9][K], hs[9][K];
    int k, r, c, e, q, i;
    for (k = 0; k < K; ++k) {
        for (c = 0; c < 3; ++c) { x0[c][k] = x[6 * k + c]; x1[c][k] = x[6 * k + 3 + c]; }
        wl[k] = w[k];
    }
    for (r = 0; r < 3; ++r)
        for (k = 0; k < K; ++k) {
            aj[r][k] = wl[k] * (E[r] * x1[0][k] + E[r + 3] * x1[1][k] + E[r + 6] * x1[2][k]);
            ak[r][k] = wl[k] * (E[3 * r] * x0[0][k] + E[3 * r + 1] * x0[1][k] + E[3 * r + 2] * x0[2][k]);
        }
    for (k = 0; k < K; ++k) {
        double q0 = 0.0, q1 = 0.0, bk = 0.0;
        for (r = 0; r < 3; ++r) {
            bk += x0[r][k] * aj[r][k] + x1[r][k] * ak[r][k];
            q0 += aj[r][k] * (D0[3 * r] * aj[0][k] + D0[3 * r + 1] * aj[1][k] + D0[3 * r + 2] * aj[2][k]);
            q1 += ak[r][k] * (D1[3 * r] * ak[0][k] + D1[3 * r + 1] * ak[1][k] + D1[3 * r + 2] * ak[2][k]);
        }
        b[k] = bk;
        g[k] = q0 + q1 + (1.0 - wl[k]);
    }
    for (k = 0; k < K; ++k) {
        const int ok = g[k] > 0.0;
        const double t = ok ? b[k] * (b[k] / g[k]) : NAN;
        alpha[k] = ok ? b[k] / g[k] : 0.0;
        t_out[k] = t;
        if (loss == NEC_LOSS_TRIVIAL) { rho_out[k] = t; d1[k] = ok ? 1.0 : 0.0; d2[k] = 0.0; }
        else {
            loss_of(loss, scale, t, rho_out + k, d1 + k, d2 + k);
            if (!ok) d1[k] = d2[k] = 0.0;
        }
        z[k] = ok ? 2.0 * d1[k] / g[k] : 0.0;
        cq[k] = alpha[k] * wl[k];
    }
    for (r = 0; r < 3; ++r)
        for (k = 0; k < K; ++k) {
            const double a0 = aj[0][k] * alpha[k], a1 = aj[1][k] * alpha[k], a2 = aj[2][k] * alpha[k];
            const double b0 = ak[0][k] * alpha[k], b1 = ak[1][k] * alpha[k], b2 = ak[2][k] * alpha[k];
            r0[r][k] = D0[3 * r] * a0 + D0[3 * r + 1] * a1 + D0[3 * r + 2] * a2;
            r1[r][k] = D1[3 * r] * b0 + D1[3 * r + 1] * b1 + D1[3 * r + 2] * b2;
            g0[r][k] = D0[r] * aj[0][k] + D0[3 + r] * aj[1][k] + D0[6 + r] * aj[2][k];
            g1[r][k] = D1[r] * ak[0][k] + D1[3 + r] * ak[1][k] + D1[6 + r] * ak[2][k];
        }
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c)
            for (k = 0; k < K; ++k) {
                const double qv = 2.0 * x0[r][k] * x1[c][k] - r0[r][k] * x1[c][k] - x0[r][k] * r1[c][k];
                dE[r + 3 * c][k] = 2.0 * alpha[k] * wl[k] * qv;
                /* W's own term, then sides 0 (-cq g0 x1^T) and 1 (-cq x0 g1^T) of list_pairs */
                hs[r + 3 * c][k] = wl[k] * qv + g0[r][k] * (-cq[k] * x1[c][k]) + x0[r][k] * (-cq[k] * g1[c][k]);
            }
    for (e = 0; e < 9; ++e)
        for (k = 0; k < K; ++k) acc->s[e][k] += d1[k] * dE[e][k];
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c)
            for (k = 0; k < K; ++k) {
                const double fm = d1[k] * cq[k] * cq[k];
                acc->m0[3 * r + c][k] += fm * x1[r][k] * x1[c][k];
                acc->m1[3 * r + c][k] += fm * x0[r][k] * x0[c][k];
            }
    for (e = 0, i = 0; e < 9; ++e)
        for (q = e; q < 9; ++q, ++i)
            for (k = 0; k < K; ++k) acc->S[i][k] += z[k] * hs[e][k] * hs[q][k];
    if (loss != NEC_LOSS_TRIVIAL)
        for (e = 0, i = 0; e < 9; ++e)
            for (q = e; q < 9; ++q, ++i)
                for (k = 0; k < K; ++k) acc->S[i][k] += d2[k] * dE[e][k] * dE[q][k];
}

/* The lane sums into S, ws->s and the two moments of list_pairs. */
static void m2_reduce(nec_ws *ws, const m2_lanes *acc, double *S)
{
    double *m0 = ws->mom[ws->tri[0][4]].m, *m1 = ws->mom[ws->tri[1][4]].m;
    int e, q, i, k;
    for (e = 0, i = 0; e < 9; ++e)
        for (q = e; q < 9; ++q, ++i)
            for (k = 0; k < M2_LANES; ++k) S[9 * e + q] += acc->S[i][k];
    for (e = 0; e < 9; ++e)
        for (k = 0; k < M2_LANES; ++k) {
            ws->s[e] += acc->s[e][k];
            m0[e] += acc->m0[e][k];
            m1[e] += acc->m1[e][k];
        }
}

/* Hu (upper) += Je^T S Je, S the symmetric 9 x 9 sum of point_terms_m2 (upper triangle given), after
 * S -= 2 K of the two moments of -2 Y^T D Y (add_moments' K, in e: K[(d, o), (d', o')] = Dsym_v[d, d']
 * m[o, o'], (d, o) = e index d + 3 o on side 0 (view 0), o + 3 d on side 1 (view 1)); the moments are
 * then used up (nmom = 0: add_moments skips them). */
static void m2_finish(nec_ws *ws, double *S)
{
    double T[9 * U];  /* S Je */
    int e, f, uu, q, side;
    for (side = 0; side < 2 && ws->ntri == 2 && ws->D; ++side) {  /* both triangles: the lower one is
                                                                    * overwritten from the upper below */
        const double *Dv = ws->D + 9 * side, *Mo = ws->mom[ws->tri[side][4]].m;
        double Ds2[9];  /* 2 Dsym_v */
        int d, o, d2, o2;
        for (d = 0; d < 3; ++d)
            for (d2 = 0; d2 < 3; ++d2) Ds2[3 * d + d2] = 2.0 * (0.5 * (Dv[3 * d + d2] + Dv[3 * d2 + d]));
        for (d = 0; d < 3; ++d)
            for (o = 0; o < 3; ++o) {
                double *row = S + 9 * (side ? o + 3 * d : d + 3 * o);
                for (d2 = 0; d2 < 3; ++d2)
                    for (o2 = 0; o2 < 3; ++o2) row[side ? o2 + 3 * d2 : d2 + 3 * o2] -= Ds2[3 * d + d2] * Mo[3 * o + o2];
            }
    }
    if (ws->ntri == 2) ws->nmom = 0;
    for (e = 1; e < 9; ++e)  /* the lower triangle from the upper: S in full, the loops below branch-free */
        for (f = 0; f < e; ++f) S[9 * e + f] = S[9 * f + e];
    for (e = 0; e < 9; ++e)
        for (uu = 0; uu < U; ++uu) {
            double acc = 0.0;
            for (f = 0; f < 9; ++f) acc += S[9 * e + f] * ws->JT[(size_t)f * U + uu];
            T[e * U + uu] = acc;
        }
    for (uu = 0; uu < U; ++uu)
        for (q = uu; q < U; ++q) {
            double acc = 0.0;
            for (e = 0; e < 9; ++e) acc += ws->JT[(size_t)e * U + uu] * T[e * U + q];
            ws->Hu[uu * U + q] += acc;
        }
}
#endif /* NEC_M == 2 */

#endif
