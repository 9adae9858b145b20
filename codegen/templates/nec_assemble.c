/*
 * nec_assemble.c: the Riemannian gradient and Hessian of F_n from the workspace of
 * an evaluation (nec_ws), and the moments the points accumulate for it.
 *
 * The points (nec_objective.c) add to the workspace s = sum_i rho'(t_i) dt_i/de,
 * the part sum_i (2 W^T G^-1 W (+ rho'' g g^T)) of the Hessian in the natural
 * coordinates u = (omega_0, dp_0, omega_1, dp_1, ...) and, per pair of slots
 * sharing a view, the 3x3 moment of -2 Y^T D Y (nec_i_moment_of); the curvature
 * H_u(s) of the essential matrices comes from the kernels.  nec_i_finish adds the
 * moments (add_moments) and gives grad = T^T Je_u^T s and
 * Hess = T^T (sum H1 + H_u(s)) T - (g_p . P) I_c with u = T delta, T from the
 * sphere basis V (5.7).
 *
 * References: paper eq. 5.7, 5.10-5.15.
 */
#include "nec_internal.h"

#include <stdlib.h>
#include <string.h>

#define NEC_SMALL 1024  /* U * U and U * DD up to this many doubles live on the stack (M <= 6) */

/* ------------------------------------------------------------------ moments */

/* The moment of slots a <= b at their shared view (a == b: two, side 0 then 1), created
 * on first use; NULL when out of memory (ws->oom is set). */
double *nec_i_moment_of(nec_ws *ws, int a, int b, int ja, int ka, int jb, int kb, int v, int sa, int sb)
{
    int *key = ws->mkey + (size_t)a * ws->nslots + b, idx, c, k;
    if (!*key) {
        int need = ws->nmom + (a == b ? 2 : 1);
        if (need > ws->capmom) {
            int cap = ws->capmom ? 2 * ws->capmom : 4 * L + 4;
            nec_moment *nm;
            while (cap < need) cap *= 2;
            nm = (nec_moment *)realloc(ws->mom, sizeof(nec_moment) * (size_t)cap);
            if (!nm) { ws->oom = 1; return NULL; }
            ws->mom = nm;
            ws->capmom = cap;
        }
        for (c = 0; c < (a == b ? 2 : 1); ++c) {
            nec_moment *mo = ws->mom + ws->nmom + c;
            mo->a = a; mo->b = b;
            mo->sa = a == b ? c : sa;
            mo->sb = a == b ? c : sb;
            mo->v = a == b ? (c ? ka : ja) : v;
            mo->lo_a = 6 * ja; mo->hi_a = 6 * ka; mo->lo_b = 6 * jb; mo->hi_b = 6 * kb;
            for (k = 0; k < 9; ++k) mo->m[k] = 0.0;
        }
        *key = ws->nmom + 1;
        ws->nmom = need;
    }
    idx = *key - 1 + (a == b ? sa : 0);
    return ws->mom[idx].m;
}

/* Hu -= 2 sum_i d1 Y^T Dsym Y from the moments: per moment, Je_a^T K Je_b with
 * K[(r,c),(r',c')] = Dsym_v[d, d'] m[o, o'] ((d, o) = (r, c) on side 0, (c, r) on side 1),
 * and its transpose when a != b.  Exact: Y_v = sum_q c_q B_qv Je_q, and B_av^T Dsym_v B_bv
 * is Dsym_v on one index of E and y z^T on the other (docs/codegen.md, "Moments"). */
static int add_moments(nec_ws *ws)
{
    double *Hy, KJ[9 * U], Ds[9], small[NEC_SMALL];
    int t, e, f, uu, q, d, o, k;
    if (ws->oom) return NEC_ERR_MEMORY;
    if (!ws->nmom || !ws->D) return 0;
    Hy = U * U <= NEC_SMALL ? small : (double *)malloc(sizeof(double) * (size_t)U * U);
    if (!Hy) return NEC_ERR_MEMORY;
    memset(Hy, 0, sizeof(double) * (size_t)U * U);
    for (t = 0; t < ws->nmom; ++t) {
        const nec_moment *mo = ws->mom + t;
        const double *Dv = ws->D + 9 * mo->v, *Mo = mo->m, *JTa = ws->JT + (size_t)9 * mo->a * U,
                     *JTb = ws->JT + (size_t)9 * mo->b * U;
        for (e = 0; e < 3; ++e)
            for (f = 0; f < 3; ++f) Ds[3 * e + f] = 0.5 * (Dv[3 * e + f] + Dv[3 * f + e]);
        /* KJ[e][u] = (K Je_b)[e][u] by the Kronecker structure of K: with Jb the 3x3 matrix
         * Jb[d][o] = Je_b[(d, o) on side sb][u], (K Je_b)[(d, o) on side sa] = (Ds Jb Mo^T)[d][o] */
        for (uu = mo->lo_b; uu < mo->hi_b; ++uu) {
            double Jb[9], DJ[9];
            for (d = 0; d < 3; ++d)
                for (o = 0; o < 3; ++o) Jb[3 * d + o] = JTb[(size_t)(mo->sb ? o + 3 * d : d + 3 * o) * U + uu];
            for (d = 0; d < 3; ++d)
                for (o = 0; o < 3; ++o) {
                    double acc = 0.0;
                    for (k = 0; k < 3; ++k) acc += Ds[3 * d + k] * Jb[3 * k + o];
                    DJ[3 * d + o] = acc;
                }
            for (d = 0; d < 3; ++d)
                for (o = 0; o < 3; ++o) {
                    double acc = 0.0;
                    for (k = 0; k < 3; ++k) acc += DJ[3 * d + k] * Mo[3 * o + k];
                    KJ[(mo->sa ? o + 3 * d : d + 3 * o) * U + uu] = acc;
                }
        }
        for (uu = mo->lo_a; uu < mo->hi_a; ++uu)
            for (q = mo->lo_b; q < mo->hi_b; ++q) {
                double acc = 0.0;
                for (e = 0; e < 9; ++e) acc += JTa[(size_t)e * U + uu] * KJ[e * U + q];
                Hy[uu * U + q] += acc;
                if (mo->a != mo->b) Hy[q * U + uu] += acc;
            }
    }
    for (uu = 0; uu < U; ++uu)
        for (q = uu; q < U; ++q) ws->Hu[uu * U + q] -= 2.0 * Hy[uu * U + q];
    if (Hy != small) free(Hy);
    return 0;
}

/* ------------------------------------------------------------------ gradient and Hessian */

int nec_i_finish(const nec_ws *ws, const double *P, double *gradient, double *hessian)
{
    return nec_i_finish_with(ws, P, NULL, gradient, hessian);
}

int nec_i_finish_with(const nec_ws *ws, const double *P, const double *gu_extra, double *gradient, double *hessian)
{
    double V[NP * NC], gu[U], gp = 0.0;
    const int ne = 9 * ws->nslots;
    int i, a, b;
    /* u-gradient, then T^T: omega parts copy, c part = sum_i V_i^T g_{p_i} */
    for (a = 0; a < U; ++a) {
        double s = 0.0;
        for (i = 0; i < ne; ++i) s += ws->JT[(size_t)i * U + a] * ws->s[i];
        gu[a] = gu_extra ? s + gu_extra[a] : s;
    }
    nec_i_sphere_basis(P, V);
    for (i = 0; i < M - 1; ++i)
        for (a = 0; a < 3; ++a) gp += gu[6 * i + 3 + a] * P[3 * i + a];
    if (gradient) {
        for (i = 0; i < M - 1; ++i)
            for (a = 0; a < 3; ++a) gradient[3 * i + a] = gu[6 * i + a];
        for (b = 0; b < NC; ++b) {
            double s = 0.0;
            for (i = 0; i < M - 1; ++i)
                for (a = 0; a < 3; ++a) s += V[(3 * i + a) * NC + b] * gu[6 * i + 3 + a];
            gradient[3 * (M - 1) + b] = s;
        }
    }
    if (hessian) {
        double *T, *HT, small[2 * NEC_SMALL];
        int rc = add_moments((nec_ws *)ws), onstack = U * DD <= NEC_SMALL;
        if (rc) return rc;
        T = onstack ? small : (double *)malloc(sizeof(double) * (size_t)U * DD);
        HT = onstack ? small + NEC_SMALL : (double *)malloc(sizeof(double) * (size_t)U * DD);
        if (!T || !HT) { if (!onstack) { free(T); free(HT); } return NEC_ERR_MEMORY; }
        memset(T, 0, sizeof(double) * (size_t)U * DD);
        for (a = 0; a < U; ++a)  /* full symmetric Hu = points (upper) + curvature */
            for (b = a; b < U; ++b) {
                double h = ws->Hu[a * U + b] + 0.5 * (ws->Hc[a * U + b] + ws->Hc[b * U + a]);
                ws->Hu[a * U + b] = ws->Hu[b * U + a] = h;
            }
        for (i = 0; i < M - 1; ++i)
            for (a = 0; a < 3; ++a) {
                T[(6 * i + a) * DD + 3 * i + a] = 1.0;
                for (b = 0; b < NC; ++b) T[(6 * i + 3 + a) * DD + 3 * (M - 1) + b] = V[(3 * i + a) * NC + b];
            }
        for (a = 0; a < U; ++a)
            for (b = 0; b < DD; ++b) {
                double s = 0.0;
                int k;
                for (k = 0; k < U; ++k) s += ws->Hu[a * U + k] * T[k * DD + b];
                HT[a * DD + b] = s;
            }
        for (a = 0; a < DD; ++a)
            for (b = a; b < DD; ++b) {
                double s = 0.0;
                int k;
                for (k = 0; k < U; ++k) s += T[k * DD + a] * HT[k * DD + b];
                if (a == b && a >= 3 * (M - 1)) s -= gp;
                hessian[a * DD + b] = s;
            }
        for (a = 0; a < DD; ++a)
            for (b = 0; b < a; ++b) hessian[a * DD + b] = hessian[b * DD + a];
        if (!onstack) { free(T); free(HT); }
    }
    return 0;
}
