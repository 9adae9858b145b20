/*
 * nec_point_terms.h: one point's term t of F_n (4.18) with its exact derivatives, the per-point
 * loops of nec_objective.c (nec_casadi.objective.functions.normalized_epipolar_4_18_derivatives):
 *   A = E.X (masked), b = A^T x, G = A^T D A + diag(1 - w), alpha = G^-1 b,
 *   t = b^T alpha, r = D A alpha,
 *   dt/dE_l = 2 alpha_l w_l (2 x_j x_k^T - r_j x_k^T - x_j r_k^T),
 *   Y = (dA) alpha, W = b' - (dA)^T r - A^T D Y,
 *   H1 = 2 W^T G^-1 W - 2 Y^T D Y,
 * added as rho'(t) dt/de, rho'(t) H1 (+ rho''(t) g g^T) to the workspace, the part -2 Y^T D Y as
 * moments (nec_i_moment_of, nec_assemble.c).  Every function is static (the per-point ones NEC_INLINE:
 * always inlined) and the header is included by nec_objective.c alone: nec_evaluate inlines point_terms
 * with the 2M-3 pairs of (4.4) known at compile time (full = 1), nec_i_point_terms runs it on a run-time
 * pair list (full = 0, nec_visibility.c); the library is built without LTO, so in another translation
 * unit these loops would be calls.
 *
 * References: paper eq. 4.2, 4.4, 4.9-4.18, 5.10-5.15.
 */
#ifndef NEC_POINT_TERMS_H
#define NEC_POINT_TERMS_H

#include "nec_internal.h"
#include "nec_dense.h"

#include <math.h>

/* The per-point code reads its pairs through these: with `full` a constant 1 (the complete-track
 * path, inlined) they are the compile-time pairs of (4.4), else the run-time list pt. */
#define P_NL (full ? L : (pt->nl < L ? pt->nl : L))
#define P_J(l) (full ? PJ(l) : pt->j[l])
#define P_K(l) (full ? PK(l) : pt->k[l])
#define P_SLOT(l) (full ? (l) : pt->slot[l])
#if defined(__GNUC__)
#define NEC_INLINE static inline __attribute__((always_inline))
#else
#define NEC_INLINE static inline
#endif

/* rho, rho', rho'' of nec_casadi.backends.casadi_vm.NormalizedEpipolarCost._rho. */
static void loss_of(int loss, double c, double t, double *rho, double *d1, double *d2)
{
    if (loss == NEC_LOSS_HUBER) {
        double tt = t > 1e-300 ? t : 1e-300, st = sqrt(tt);
        if (t <= c) { *rho = t; *d1 = 1.0; *d2 = 0.0; }
        else {
            *rho = 2.0 * sqrt(c) * st - c;
            *d1 = sqrt(c) / st;
            *d2 = -0.5 * sqrt(c) / (st * tt);
        }
    } else if (loss == NEC_LOSS_CAUCHY) {
        double q = 1.0 + t / c;
        *rho = c * log1p(t / c);
        *d1 = 1.0 / q;
        *d2 = -1.0 / (c * q * q);
    } else { *rho = t; *d1 = 1.0; *d2 = 0.0; }
}

/* Per-point Grammian: columns a (block at view j: w E x_k, at view k: w E^T x_j), b, G (nl x nl).
 * References: paper eq. 4.10-4.14. */
NEC_INLINE void point_grammian(const nec_ws *ws, const nec_pattern *pt, int full, const double *x,
                               const double *D, const double *w, double *aj, double *ak, double *b,
                               double *G)
{
    const int nl = P_NL;
    int l, q, r, c;
    for (l = 0; l < nl; ++l) {
        const double *E = ws->e + 9 * P_SLOT(l), *xj = x + 3 * P_J(l), *xk = x + 3 * P_K(l);
        double bl = 0.0;
        for (r = 0; r < 3; ++r) {
            double s1 = 0.0, s2 = 0.0;
            for (c = 0; c < 3; ++c) {
                s1 += E[r + 3 * c] * xk[c];  /* (E x_k)_r */
                s2 += E[c + 3 * r] * xj[c];  /* (E^T x_j)_r */
            }
            aj[3 * l + r] = w[l] * s1;
            ak[3 * l + r] = w[l] * s2;
        }
        for (r = 0; r < 3; ++r) bl += xj[r] * aj[3 * l + r] + xk[r] * ak[3 * l + r];
        b[l] = bl;
    }
    for (l = 0; l < nl; ++l) {
        /* constraints more than 4 apart in the order of (4.8) share no view (l = 2a: (v_a, v_a+1),
         * 2a+1: (v_a, v_a+2)): G is banded, and the entries outside the band are 0 */
        for (q = l + 5; q < nl; ++q) G[l * nl + q] = G[q * nl + l] = 0.0;
        for (q = l; q < nl && q <= l + 4; ++q) {
            /* sum over views shared by constraints l and q of a_l[v]^T D_v a_q[v] */
            int vl[2], vq[2], il, iq;
            const double *al[2], *aq[2];
            double g = 0.0;
            vl[0] = P_J(l); vl[1] = P_K(l); al[0] = aj + 3 * l; al[1] = ak + 3 * l;
            vq[0] = P_J(q); vq[1] = P_K(q); aq[0] = aj + 3 * q; aq[1] = ak + 3 * q;
            for (il = 0; il < 2; ++il)
                for (iq = 0; iq < 2; ++iq) {
                    const double *Dv;
                    if (vl[il] != vq[iq]) continue;
                    Dv = D + 9 * vl[il];
                    for (r = 0; r < 3; ++r)
                        for (c = 0; c < 3; ++c) g += al[il][r] * Dv[3 * r + c] * aq[iq][c];
                }
            if (q == l) g += 1.0 - w[l];
            G[l * nl + q] = G[q * nl + l] = g;
        }
    }
}

/* h += coef (g x_k^T) (side 0: the view j of pair (j, k)) or coef (x_j g^T) (side 1), as a
 * column-major 3x3: then h . vec(dE) = coef g^T d(E x_k) (side 0) or coef g^T d(E^T x_j). */
NEC_INLINE void vec_form(const double *x, int j, int k, int side, const double *g, double coef, double *h)
{
    const double *u = side ? x + 3 * j : g, *v = side ? g : x + 3 * k;
    int r, c;
    for (c = 0; c < 3; ++c) {
        double vc = coef * v[c];
        for (r = 0; r < 3; ++r) h[r + 3 * c] += u[r] * vc;
    }
}

/* out[u] += sum_e h[e] Je_slot[e][u] over the u columns [6j, 6k) of the slot's pair (j, k). */
NEC_INLINE void add_row(const double *JT, int slot, int j, int k, const double *h, double *out)
{
    int e, uu, lo = 6 * j, hi = 6 * k;
    for (e = 0; e < 9; ++e) {
        const double *Jrow = JT + (size_t)(9 * slot + e) * U;
        double he = h[e];
        if (he == 0.0) continue;
        for (uu = lo; uu < hi; ++uu) out[uu] += he * Jrow[uu];
    }
}

/* The moment of constraint slots a, b (either order) at the view shared on sides (il, iq). */
static double *pair_moment(nec_ws *ws, int a, int b, int jl, int kl, int jq, int kq, int il, int iq)
{
    int v = il ? kl : jl;
    if (a > b) return nec_i_moment_of(ws, b, a, jq, kq, jl, kl, v, iq, il);
    return nec_i_moment_of(ws, a, b, jl, kl, jq, kq, v, il, iq);
}

/* Complete tracks: the list of constraint pairs (l <= q) sharing a view, with their moments. */
static void list_pairs(nec_ws *ws, const nec_pattern *pt)
{
    int l, q, il, iq;
    (void)pt;
    ws->ntri = 0;
    for (l = 0; l < L; ++l)
        for (q = l; q < L; ++q)
            for (il = 0; il < 2; ++il)
                for (iq = 0; iq < 2; ++iq) {
                    int vl = il ? PK(l) : PJ(l), vq = iq ? PK(q) : PJ(q), *tr = ws->tri[ws->ntri];
                    if (vl != vq || (q == l && il != iq)) continue;
                    if (!pair_moment(ws, l, q, PJ(l), PK(l), PJ(q), PK(q), il, iq)) { ws->ntri = 0; return; }
                    tr[0] = l; tr[1] = q; tr[2] = il; tr[3] = iq;
                    tr[4] = ws->mkey[l * ws->nslots + q] - 1 + (l == q ? il : 0);
                    ws->ntri++;
                }
}

/* Constraints l <= q of one point sharing the view on sides (il, iq): their terms of W
 * (h-vectors times Je, see point_terms) and the moment d1 c_l c_q y z^T (mo may be NULL
 * after a failed allocation: ws->oom reports it). */
NEC_INLINE void pair_terms(nec_ws *ws, const double *x, int l, int q, int jl, int kl, int jq, int kq,
                           int il, int iq, int a, int b, const double *alpha, const double *w,
                           const double *gv, double d1, double *hs, double *Wm, double *mo)
{
    const double *gl = gv + 6 * l + 3 * il, *gq = gv + 6 * q + 3 * iq, *y, *z;
    double cl = alpha[l] * w[l], cq = alpha[q] * w[q], hv[9], f;
    int c;
    if (q == l) vec_form(x, jq, kq, iq, gl, -cq, hs + 9 * l);
    else {
        for (c = 0; c < 9; ++c) hv[c] = 0.0;
        vec_form(x, jq, kq, iq, gl, -cq, hv);
        add_row(ws->JT, b, jq, kq, hv, Wm + l * U);
        for (c = 0; c < 9; ++c) hv[c] = 0.0;
        vec_form(x, jl, kl, il, gq, -cl, hv);
        add_row(ws->JT, a, jl, kl, hv, Wm + q * U);
    }
    f = d1 * cl * cq;
    if (f == 0.0 || !mo) return;
    y = x + 3 * (il ? jl : kl);  /* the other view of pair l */
    z = x + 3 * (iq ? jq : kq);
    if (a > b) { const double *tmp = y; y = z; z = tmp; }
    {
        double f0 = f * y[0], f1 = f * y[1], f2 = f * y[2];
        mo[0] += f0 * z[0]; mo[1] += f0 * z[1]; mo[2] += f0 * z[2];
        mo[3] += f1 * z[0]; mo[4] += f1 * z[1]; mo[5] += f1 * z[2];
        mo[6] += f2 * z[0]; mo[7] += f2 * z[1]; mo[8] += f2 * z[2];
    }
}

/* One point: t, and (when want_derivs) ws->s += d1 dt/de and ws->Hu += d1 H1 (+ d2 g g^T).
 * Returns t (NaN when G is not positive definite). */
NEC_INLINE double point_terms(nec_ws *ws, const nec_pattern *pt, int full, const double *x,
                              const double *D, const double *w, int loss,
                              double scale, double *rho_out, int want_derivs)
{
    double aj[3 * L], ak[3 * L], b[L], G[L * L], alpha[L] = {0.0}, r[3 * M];  /* alpha: gcc -Wmaybe-uninitialized */
    double dE[9 * L], hs[9 * L], gv[6 * L], Wm[L * U], gi[U];
    double t = 0.0, rho, d1, d2;
    const int nl = P_NL;
    double *restrict sv = ws->s, *restrict Hu = ws->Hu;  /* distinct workspace arrays */
    const double *restrict JT = ws->JT;
    int l, i, v, c, q, uu, rr;

    point_grammian(ws, pt, full, x, D, w, aj, ak, b, G);
    if (nec_d_chol(G, nl) != 0) { *rho_out = NAN; return NAN; }
    for (l = 0; l < nl; ++l) alpha[l] = b[l];
    nec_d_forward(G, nl, alpha, 1, 1);
    nec_d_backward(G, nl, alpha);
    for (l = 0; l < nl; ++l) t += b[l] * alpha[l];
    loss_of(loss, scale, t, &rho, &d1, &d2);
    *rho_out = rho;
    if (!want_derivs) return t;

    /* r = D A alpha, per view */
    {
        double Aa[3 * M];
        for (i = 0; i < 3 * M; ++i) Aa[i] = 0.0;
        for (l = 0; l < nl; ++l)
            for (i = 0; i < 3; ++i) {
                Aa[3 * P_J(l) + i] += aj[3 * l + i] * alpha[l];
                Aa[3 * P_K(l) + i] += ak[3 * l + i] * alpha[l];
            }
        for (v = 0; v < M; ++v)
            for (i = 0; i < 3; ++i) {
                double s = 0.0;
                for (c = 0; c < 3; ++c) s += D[9 * v + 3 * i + c] * Aa[3 * v + c];
                r[3 * v + i] = s;
            }
    }
    /* dt/dE_l (dE), the own 9-vector of W_l (hs) and g_{l,v} = D_v^T a_{l,v} at both views */
    for (l = 0; l < nl; ++l) {
        int j = P_J(l), k = P_K(l), sl = P_SLOT(l);
        const double *xj = x + 3 * j, *xk = x + 3 * k, *rj = r + 3 * j, *rk = r + 3 * k;
        const double *Dj = D + 9 * j, *Dk = D + 9 * k;
        double f = 2.0 * alpha[l] * w[l];
        for (rr = 0; rr < 3; ++rr)
            for (c = 0; c < 3; ++c) {
                double qv = 2.0 * xj[rr] * xk[c] - rj[rr] * xk[c] - xj[rr] * rk[c];
                dE[9 * l + rr + 3 * c] = f * qv;  /* column-major (entry r + 3c) */
                hs[9 * l + rr + 3 * c] = w[l] * qv;
            }
        for (i = 0; i < 9; ++i) sv[9 * sl + i] += d1 * dE[9 * l + i];
        for (c = 0; c < 3; ++c) {
            double gj = 0.0, gk = 0.0;
            for (i = 0; i < 3; ++i) { gj += Dj[3 * i + c] * aj[3 * l + i]; gk += Dk[3 * i + c] * ak[3 * l + i]; }
            gv[6 * l + c] = gj;
            gv[6 * l + 3 + c] = gk;
        }
    }
    /* W_l = sum_q h_lq^T Je_q (the row of constraint l of W = B' - dA^T r - A^T D Y): the own
     * term hs_l and, for each constraint q sharing a view v with l, -c_q (g_{l,v} x_k^T) when
     * v = j_q or -c_q (x_j g_{l,v}^T) when v = k_q, with c_q = alpha_q w_q.  The same pairs
     * (l, q, v) accumulate the moments of -2 Y^T D Y (add_moments). */
    for (i = 0; i < nl * U; ++i) Wm[i] = 0.0;
    if (full && ws->ntri < 0) list_pairs(ws, pt);
    if (full) {
        for (i = 0; i < ws->ntri; ++i) {
            const int *tr = ws->tri[i];
            pair_terms(ws, x, tr[0], tr[1], PJ(tr[0]), PK(tr[0]), PJ(tr[1]), PK(tr[1]), tr[2], tr[3],
                       tr[0], tr[1], alpha, w, gv, d1, hs, Wm, ws->mom[tr[4]].m);
        }
    } else {
        for (l = 0; l < nl; ++l)
            for (q = l; q < nl; ++q) {
                int il, iq;
                for (il = 0; il < 2; ++il)
                    for (iq = 0; iq < 2; ++iq) {
                        int vl = il ? P_K(l) : P_J(l), vq = iq ? P_K(q) : P_J(q);
                        double *mo;
                        if (vl != vq || (q == l && il != iq)) continue;
                        mo = pair_moment(ws, P_SLOT(l), P_SLOT(q), P_J(l), P_K(l), P_J(q), P_K(q), il, iq);
                        pair_terms(ws, x, l, q, P_J(l), P_K(l), P_J(q), P_K(q), il, iq, P_SLOT(l), P_SLOT(q),
                                   alpha, w, gv, d1, hs, Wm, mo);
                    }
            }
    }
    for (l = 0; l < nl; ++l) add_row(JT, P_SLOT(l), P_J(l), P_K(l), hs + 9 * l, Wm + l * U);
    /* Hu += 2 d1 Z^T Z with Z = C^-1 W (G = C C^T), upper triangle, rank-one updates by rows */
    nec_d_forward(G, nl, Wm, U, U);
    for (l = 0; l < nl; ++l) {
        const double *Zl = Wm + l * U;
        for (uu = 0; uu < U; ++uu) {
            double z = 2.0 * d1 * Zl[uu];
            double *Hr = Hu + uu * U;
            if (z == 0.0) continue;
            for (q = uu; q < U; ++q) Hr[q] += z * Zl[q];
        }
    }
    if (loss != NEC_LOSS_TRIVIAL && d2 != 0.0) {
        for (uu = 0; uu < U; ++uu) gi[uu] = 0.0;
        for (l = 0; l < nl; ++l) add_row(JT, P_SLOT(l), P_J(l), P_K(l), dE + 9 * l, gi);
        for (uu = 0; uu < U; ++uu)
            for (q = uu; q < U; ++q) Hu[uu * U + q] += d2 * gi[uu] * gi[q];
    }
    return t;
}

#endif
