/*
 * nec_objective.c: F_n (4.18) point by point with its exact derivatives, and
 * nec_evaluate (value, Riemannian gradient and Hessian).
 *
 * The workspace of an evaluation (nec_ws) is filled per motion by the CasADi
 * kernels (nec_kernels.c, codegen/kernels.py), called once per constraint: the
 * essential matrices e, their Jacobian Je_u and the curvature H_u in natural
 * coordinates u = (omega_0, dp_0, omega_1, dp_1, ...).  Per point the loops below
 * compute, as nec_casadi.objective.functions.normalized_epipolar_4_18_derivatives:
 *   A = E.X (masked), b = A^T x, G = A^T D A + diag(1 - w), alpha = G^-1 b,
 *   t = b^T alpha, r = D A alpha,
 *   dt/dE_l = 2 alpha_l w_l (2 x_j x_k^T - r_j x_k^T - x_j r_k^T),
 *   Y = (dA) alpha, W = b' - (dA)^T r - A^T D Y,
 *   H1 = 2 W^T G^-1 W - 2 Y^T D Y,
 * and add rho'(t) dt/de, rho'(t) H1 (+ rho''(t) g g^T) to the workspace, the part
 * -2 Y^T D Y as moments; nec_i_finish (nec_assemble.c) turns it into the gradient
 * and Hessian.  point_terms, its NEC_INLINE helpers and the Cholesky solves stay
 * in this file: nec_evaluate inlines them with the 2M-3 pairs of (4.4) known at
 * compile time (full = 1) when every view sees every point (visible NULL or all
 * nonzero); nec_i_point_terms runs them on a run-time pair list (nec_visibility.c).
 *
 * References: paper eq. 4.2, 4.4, 4.9-4.18, 5.10-5.15.
 */
#include "nec_internal.h"
#include "nec_kernels.h"
#include "nec_dense.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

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

/* ------------------------------------------------------------------ workspace and kernels */

/* Here with the per-point code: in another translation unit they make nec_evaluate about 2%
 * slower at M = 2 (the compiler sees less of what the point loop may assume). */

nec_ws *nec_i_ws_alloc(int nslots, const double *D)
{
    size_t ne = (size_t)9 * (nslots > 0 ? nslots : 1), ns = (size_t)(nslots > 0 ? nslots : 1);
    nec_ws *ws = (nec_ws *)malloc(sizeof(nec_ws) + sizeof(double) * (2 * ne + ne * U + 2 * U * U));
    if (!ws) return NULL;
    ws->nslots = nslots;
    ws->e = (double *)(ws + 1);
    ws->s = ws->e + ne;
    ws->JT = ws->s + ne;
    ws->Hu = ws->JT + ne * U;
    ws->Hc = ws->Hu + U * U;
    ws->mkey = (int *)calloc(ns * ns, sizeof(int));  /* zero pages: touched only where used */
    ws->mom = NULL;
    ws->nmom = ws->capmom = ws->oom = 0;
    ws->D = D;
    ws->ntri = -1;
    if (!ws->mkey) { free(ws); return NULL; }
    return ws;
}

void nec_i_ws_free(nec_ws *ws)
{
    if (!ws) return;
    free(ws->mkey);
    free(ws->mom);
    free(ws);
}

/* The 2M-3 constraints of (4.4) of a complete track, slot l = constraint l. */
void nec_i_full_pattern(nec_pattern *pt)
{
    int l;
    pt->nl = L;
    for (l = 0; l < L; ++l) { pt->j[l] = PJ(l); pt->k[l] = PK(l); pt->slot[l] = l; }
}

/* e, JT (Je_u transposed) and, when s is given, Hc += curvature, by the per-constraint
 * kernels: essential_jets_4_2 / _5_14 and essential_curvature_4_2 / _5_14 (codegen/kernels.py).
 * Constraint (j, k) owns the u columns [6j, 6k).  References: paper eq. 4.2, 5.14, 5.15. */
void nec_i_motion_kernels(nec_ws *ws, const double *R, const double *P, const double *s, double *Hc)
{
    const double *arg[NEC_KERNEL_SZ_ARG + 1];
    double *res[NEC_KERNEL_SZ_RES + 1];
    casadi_int iw[NEC_KERNEL_SZ_IW + 1];
    double w[NEC_KERNEL_SZ_W + 1], Rk[9 * (M - 1)], J[9 * 12], H[12 * 12];
    int i, l, a, b;
    for (i = 0; i < M - 1; ++i) nec_i_colmajor3(R + 9 * i, Rk + 9 * i);
    if (!s) memset(ws->JT, 0, sizeof(double) * NE * U);
    for (l = 0; l < L; ++l) {
        int j = PJ(l), skip = PK(l) == j + 2, nz = skip ? 12 : 6;
        arg[0] = Rk + 9 * j; arg[1] = P + 3 * j;
        arg[2] = Rk + 9 * (j + 1); arg[3] = P + 3 * (j + 1);
        if (!s) {
            res[0] = ws->e + 9 * l; res[1] = J;
            if (skip) essential_jets_5_14(arg, res, iw, w, 0);
            else essential_jets_4_2(arg, res, iw, w, 0);
            for (a = 0; a < 9; ++a)
                for (b = 0; b < nz; ++b) ws->JT[(size_t)(9 * l + a) * U + 6 * j + b] = J[a + 9 * b];
        } else {
            arg[skip ? 4 : 2] = s + 9 * l;
            res[0] = H;
            if (skip) essential_curvature_5_14(arg, res, iw, w, 0);
            else essential_curvature_4_2(arg, res, iw, w, 0);
            for (a = 0; a < nz; ++a)
                for (b = 0; b < nz; ++b) Hc[(6 * j + a) * U + 6 * j + b] += H[a + nz * b];
        }
    }
}


/* ------------------------------------------------------------------ Cholesky */

/* ------------------------------------------------------------------ per point */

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
#endif

#if NEC_M == 2
/* points per block of point_terms_m2_block: one vector register of doubles per quantity (AVX-512: 8,
 * with nec_i_evaluate_complete compiled for 512-bit vectors and with a * b + c contracted to fused
 * multiply-adds, NEC_EVALUATE_TUNING: about 1.5x and 1.1x faster; the sums' rounding differs by a few
 * ulps, -std=c99 contracts nothing elsewhere; else 4, AVX2) */
#if defined(__AVX512F__) && defined(__GNUC__) && !defined(__clang__)
#define M2_LANES 8
#define NEC_EVALUATE_TUNING __attribute__((target("prefer-vector-width=512"), optimize("fp-contract=fast")))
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
#endif

#if NEC_M == 2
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
#endif

void nec_i_point_grammian(const nec_ws *ws, const nec_pattern *pt, const double *x, const double *D,
                          const double *w, double *aj, double *ak, double *b, double *G)
{
    point_grammian(ws, pt, 0, x, D, w, aj, ak, b, G);
}

void nec_i_point_grammian_full(const nec_ws *ws, const double *x, const double *D, const double *w, double *aj,
                               double *ak, double *b, double *G)
{
    point_grammian(ws, NULL, 1, x, D, w, aj, ak, b, G);
}

double nec_i_point_terms(nec_ws *ws, const nec_pattern *pt, const double *x, const double *D,
                         const double *w, int loss, double scale,
                         double *rho_out, int want_derivs)
{
    return point_terms(ws, pt, 0, x, D, w, loss, scale, rho_out, want_derivs);
}

#ifndef NEC_EVALUATE_TUNING
#define NEC_EVALUATE_TUNING
#endif

/* nec_evaluate for complete tracks: point_terms inlined with the compile-time pairs of (4.4), in ws (reset
 * first: no moments, pairs not listed). */
NEC_EVALUATE_TUNING int nec_i_evaluate_complete(nec_ws *ws, int n, const double *x, const double *D, const double *mask,
                                            int loss, double loss_scale, const double *R, const double *P,
                                            double *value, double *gradient, double *hessian, double *terms)
{
    nec_pattern pt;
    double F = 0.0;
    int i, want = (gradient != NULL || hessian != NULL);
    ws->nmom = ws->oom = 0;
    ws->ntri = -1;
    memset(ws->mkey, 0, sizeof(int) * (size_t)ws->nslots * (size_t)ws->nslots);
    nec_i_full_pattern(&pt);
    nec_i_motion_kernels(ws, R, P, NULL, NULL);
    memset(ws->Hu, 0, sizeof(double) * U * U);
    memset(ws->s, 0, sizeof(double) * NE);
#if NEC_M == 2
    {
        double S[81] = {0.0};
        if (want && n > 0) list_pairs(ws, &pt);  /* the moments of point_terms_m2 */
        i = 0;
        if (want && ws->ntri == 2 && !ws->oom && n >= M2_LANES) {  /* blocks of M2_LANES points, then the rest */
            m2_lanes lanes, *acc = &lanes;
            memset(acc, 0, sizeof(lanes));
            for (; i + M2_LANES <= n; i += M2_LANES) {
                double t[M2_LANES], rho[M2_LANES];
                int k;
                point_terms_m2_block(ws, x + (size_t)3 * M * i, D, mask + (size_t)L * i, loss, loss_scale, t, rho,
                                     acc);
                for (k = 0; k < M2_LANES; ++k) {
                    if (terms) terms[i + k] = t[k];
                    F += rho[k];
                }
            }
            m2_reduce(ws, acc, S);
        }
        for (; i < n; ++i) {
            double rho, t = ws->ntri == 2 ? point_terms_m2(ws, x + (size_t)3 * M * i, D, mask + (size_t)L * i, loss,
                                                           loss_scale, &rho, want, S)
                                          : point_terms(ws, &pt, 1, x + (size_t)3 * M * i, D, mask + (size_t)L * i,
                                                        loss, loss_scale, &rho, want);
            if (terms) terms[i] = t;
            F += rho;
        }
        if (want) m2_finish(ws, S);
    }
#else
    for (i = 0; i < n; ++i) {
        double rho, t = point_terms(ws, &pt, 1, x + (size_t)3 * M * i, D, mask + (size_t)L * i,
                                    loss, loss_scale, &rho, want);
        if (terms) terms[i] = t;
        F += rho;
    }
#endif
    *value = F;
    if (!want) return 0;
    if (hessian) {
        memset(ws->Hc, 0, sizeof(double) * U * U);
        nec_i_motion_kernels(ws, R, P, ws->s, ws->Hc);
    }
    return nec_i_finish(ws, P, gradient, hessian);
}

static int evaluate_complete(int n, const double *x, const double *D, const double *mask, int loss,
                             double loss_scale, const double *R, const double *P, double *value,
                             double *gradient, double *hessian, double *terms)
{
    nec_ws *ws = nec_i_ws_alloc(L, D);
    int rc;
    if (!ws) return NEC_ERR_MEMORY;
    rc = nec_i_evaluate_complete(ws, n, x, D, mask, loss, loss_scale, R, P, value, gradient, hessian, terms);
    nec_i_ws_free(ws);
    return rc;
}

int nec_evaluate(int n, const double *x, const double *D, const int *visible, const double *mask, int loss,
                 double loss_scale, const double *R, const double *P, double *value,
                 double *gradient, double *hessian, double *terms)
{
    if (!visible || nec_i_all_visible(n, visible))  /* NULL first: no call on the fast path */
        return evaluate_complete(n, x, D, mask, loss, loss_scale, R, P, value, gradient, hessian, terms);
    return nec_i_evaluate_visible(n, x, D, visible, mask, loss, loss_scale, R, P, value, gradient, hessian,
                                  terms);
}
