/*
 * nec_objective.c: F_n (4.18) with its exact derivatives, nec_evaluate (value, Riemannian
 * gradient and Hessian).
 *
 * The workspace of an evaluation (nec_ws) is filled per motion by the CasADi
 * kernels (nec_kernels.c, codegen/kernels.py), called once per constraint: the
 * essential matrices e, their Jacobian Je_u and the curvature H_u in natural
 * coordinates u = (omega_0, dp_0, omega_1, dp_1, ...).  Per point the loops of
 * nec_point_terms.h (point_terms; at M = 2 nec_point_terms_m2.h) add each point's
 * rho'(t) dt/de and Hessian terms to the workspace; nec_i_finish (nec_assemble.c) turns
 * it into the gradient and Hessian.  Those headers are included here alone: nec_evaluate
 * inlines the per-point code with the 2M-3 pairs of (4.4) known at compile time (full = 1)
 * when every view sees every point (visible NULL or all nonzero); nec_i_point_terms runs
 * it on a run-time pair list (nec_visibility.c).
 *
 * References: paper eq. 4.2, 4.4, 4.9-4.18, 5.10-5.15.
 */
#include "nec_internal.h"
#include "nec_kernels.h"
#include "nec_point_terms.h"
#include "nec_point_terms_m2.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------------ workspace and kernels */

/* Here with the per-point code: in another translation unit they make nec_evaluate about 2%
 * slower at M = 2 (the compiler sees less of what the point loop may assume). */


/* The fields of a workspace over nslots slots whose doubles start at mem (NEC_WS_DOUBLES(nslots) of them). */
static void ws_setup(nec_ws *ws, double *mem, int *mkey, int nslots, const double *D)
{
    size_t ne = (size_t)9 * (nslots > 0 ? nslots : 1);
    ws->nslots = nslots;
    ws->e = mem;
    ws->s = ws->e + ne;
    ws->JT = ws->s + ne;
    ws->Hu = ws->JT + ne * U;
    ws->Hc = ws->Hu + U * U;
    ws->mkey = mkey;
    ws->mom = NULL;
    ws->nmom = ws->capmom = ws->oom = 0;
    ws->D = D;
    ws->ntri = -1;
}

nec_ws *nec_i_ws_alloc(int nslots, const double *D)
{
    size_t ns = (size_t)(nslots > 0 ? nslots : 1);
    nec_ws *ws = (nec_ws *)malloc(sizeof(nec_ws) + sizeof(double) * NEC_WS_DOUBLES(nslots));
    int *mkey;
    if (!ws) return NULL;
    mkey = (int *)calloc(ns * ns, sizeof(int));  /* zero pages: touched only where used */
    if (!mkey) { free(ws); return NULL; }
    ws_setup(ws, (double *)(ws + 1), mkey, nslots, D);
    return ws;
}

void nec_i_ws_free(nec_ws *ws)
{
    if (!ws) return;
    free(ws->mkey);
    free(ws->mom);
    free(ws);
}

#if NEC_M == 2
/* The workspace of nec_i_ws_alloc in the caller's memory (mem: NEC_WS_DOUBLES(nslots) doubles, mkey:
 * nslots^2 ints, zeroed here), released by ws_release (its moments).  M = 2 only (nec_i_ws_open). */
static nec_ws *ws_place(nec_ws *ws, double *mem, int *mkey, int nslots, const double *D)
{
    size_t ns = (size_t)(nslots > 0 ? nslots : 1);
    memset(mkey, 0, sizeof(int) * ns * ns);
    ws_setup(ws, mem, mkey, nslots, D);
    return ws;
}

static void ws_release(nec_ws *ws)
{
    free(ws->mom);
}
#endif

nec_ws *nec_i_ws_open(nec_ws_local *local, const double *D)
{
#if NEC_M == 2
    return ws_place(&local->ws, local->mem, local->key, L, D);
#else
    (void)local;
    return nec_i_ws_alloc(L, D);
#endif
}

void nec_i_ws_close(nec_ws *ws)
{
#if NEC_M == 2
    if (ws) ws_release(ws);
#else
    nec_i_ws_free(ws);
#endif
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

/* ------------------------------------------------------------------ the evaluation */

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
        if (want && ws->ntri == 2 && !ws->oom && n > 0) {  /* blocks of M2_LANES points, the last one padded */
            m2_lanes lanes, *acc = &lanes;
            memset(acc, 0, sizeof(lanes));
            for (; i < n; i += M2_LANES) {
                double t[M2_LANES], rho[M2_LANES], xp[6 * M2_LANES], wp[M2_LANES];
                const double *xb = x + (size_t)3 * M * i, *wb = mask + (size_t)L * i;
                int k, r = n - i < M2_LANES ? n - i : M2_LANES;
                if (r < M2_LANES) {  /* lanes beyond the last point: x = 0 and weight 0 (aj = ak = b = 0, G = 1):
                                      * no term, every derivative 0, added to their lanes' sums as zeros */
                    memset(xp, 0, sizeof(xp));
                    memcpy(xp, xb, sizeof(double) * 6 * (size_t)r);
                    for (k = 0; k < M2_LANES; ++k) wp[k] = k < r ? wb[k] : 0.0;
                    xb = xp;
                    wb = wp;
                }
                point_terms_m2_block(ws, xb, D, wb, loss, loss_scale, t, rho, acc);
                for (k = 0; k < r; ++k) {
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
