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
        /* Hy += Je_a^T (K Je_b) (and its transpose): per row uu, the sums over e in turn along q
         * (contiguous rows of KJ, vectorized), each in the order of e.  A cell (r, c), r <= c (the ones
         * read), still gets its row r's term before its column's, as in the loop over (uu, q). */
        for (uu = mo->lo_a; uu < mo->hi_a; ++uu) {
            double acc[U];
            for (q = mo->lo_b; q < mo->hi_b; ++q) acc[q] = 0.0;
            for (e = 0; e < 9; ++e) {
                const double ja = JTa[(size_t)e * U + uu], *kj = KJ + e * U;
                for (q = mo->lo_b; q < mo->hi_b; ++q) acc[q] += ja * kj[q];
            }
            for (q = mo->lo_b; q < mo->hi_b; ++q) Hy[uu * U + q] += acc[q];
            if (mo->a != mo->b)
                for (q = mo->lo_b; q < mo->hi_b; ++q) Hy[q * U + uu] += acc[q];
        }
    }
    for (uu = 0; uu < U; ++uu)
        for (q = uu; q < U; ++q) ws->Hu[uu * U + q] -= 2.0 * Hy[uu * U + q];
    if (Hy != small) free(Hy);
    return 0;
}

/* hessian = T^T Hu T - gp I_c, Hu <- its symmetric whole (points' upper triangle + the symmetrized
 * curvature Hc).  T (U x DD) is the identity from the omega coordinates 6i + a of u to the tangent's
 * 3i + a and V (5.7) from the dp coordinates 6i + 3 + a to the sphere's 3(M-1) + b: T^T Hu T is Hu on
 * the rotation block, (Hu_{.,dp} V) on the cross block and V^T Hu_{dp,dp} V on the sphere's, the
 * products over the dp rows only (the other rows of T are 0 there; each sum in the order of the dense
 * product, the same numbers).  References: paper eq. 5.7. */
static int project_hessian(double *Hu, const double *Hc, const double *V, double gp, double *hessian)
{
    double *HV, small[2 * NEC_SMALL];
    const int onstack = U * NC <= 2 * NEC_SMALL, R0 = 3 * (M - 1);
    int a, b, i, k;
    HV = onstack ? small : (double *)malloc(sizeof(double) * (size_t)U * NC);
    if (!HV) return NEC_ERR_MEMORY;
    for (a = 0; a < U; ++a)  /* full symmetric Hu = points (upper) + curvature */
        for (b = a; b < U; ++b) {
            double h = Hu[a * U + b] + 0.5 * (Hc[a * U + b] + Hc[b * U + a]);
            Hu[a * U + b] = Hu[b * U + a] = h;
        }
    for (a = 0; a < U; ++a) {  /* HV = Hu_{., dp} V (U x NC) */
        double *hv = HV + a * NC;
        for (b = 0; b < NC; ++b) hv[b] = 0.0;
        for (i = 0; i < M - 1; ++i)
            for (k = 0; k < 3; ++k) {
                const double h = Hu[a * U + 6 * i + 3 + k], *v = V + (3 * i + k) * NC;
                for (b = 0; b < NC; ++b) hv[b] += h * v[b];
            }
    }
    for (i = 0; i < M - 1; ++i)  /* rows of the rotation block: Hu's, then the cross block */
        for (k = 0; k < 3; ++k) {
            const int r = 3 * i + k, ur = 6 * i + k;
            int j, l;
            for (j = i; j < M - 1; ++j)
                for (l = j == i ? k : 0; l < 3; ++l) hessian[r * DD + 3 * j + l] = Hu[ur * U + 6 * j + l];
            for (b = 0; b < NC; ++b) hessian[r * DD + R0 + b] = HV[ur * NC + b];
        }
    for (a = 0; a < NC; ++a)  /* the sphere's block: V^T HV_{dp, .} */
        for (b = a; b < NC; ++b) {
            double s = 0.0;
            for (i = 0; i < M - 1; ++i)
                for (k = 0; k < 3; ++k) s += V[(3 * i + k) * NC + a] * HV[(6 * i + 3 + k) * NC + b];
            if (a == b) s -= gp;
            hessian[(R0 + a) * DD + R0 + b] = s;
        }
    for (a = 0; a < DD; ++a)
        for (b = 0; b < a; ++b) hessian[a * DD + b] = hessian[b * DD + a];
    if (!onstack) free(HV);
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
    /* u-gradient (the rows of JT in turn: each gu[a] summed in the order of i, contiguous), then T^T: omega
     * parts copy, c part = sum_i V_i^T g_{p_i} */
    for (a = 0; a < U; ++a) gu[a] = 0.0;
    for (i = 0; i < ne; ++i) {
        const double *row = ws->JT + (size_t)i * U, si = ws->s[i];
        for (a = 0; a < U; ++a) gu[a] += row[a] * si;
    }
    if (gu_extra)
        for (a = 0; a < U; ++a) gu[a] += gu_extra[a];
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
        int rc = add_moments((nec_ws *)ws);
        if (rc) return rc;
        return project_hessian(ws->Hu, ws->Hc, V, gp, hessian);
    }
    return 0;
}
