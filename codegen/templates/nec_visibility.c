/*
 * nec_visibility.c: F_n for tracks with missing observations
 * (nec_casadi.objective.visibility), in C99: the visible != NULL branch of
 * nec_evaluate, nec_newton, nec_select_constraints and nec_solve.
 *
 * A point seen in views v_0 < ... < v_{r-1} (r >= 2) uses (4.4) on its visible
 * sub-sequence: pairs (v_a, v_{a+1}) and (v_a, v_{a+2}), 2r-3 constraints, in the
 * order of nec_casadi.objective.constraints.constraint_pairs(r).  The per-point code
 * is the one of nec_objective.c (nec_i_point_terms) on that run-time pair list; each
 * distinct pair (j, k) used by some point has one workspace slot holding E_jk, its
 * Jacobian in u and, for the Hessian, its curvature: spans k - j = 1, 2 by the
 * CasADi kernels (essential_jets_4_2 / _5_14, essential_curvature_4_2 / _5_14),
 * longer spans by the composed jets (nec_composed_jets.c).
 *
 * References: paper eq. 4.2, 4.4, 4.14, 4.18, 5.10, 5.14, 5.15.
 */
#include "nec_internal.h"
#include "nec_kernels.h"

#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------------ pair table */

/* A point's pattern: (4.4) on its visible sub-sequence (constraint_pairs(r) order). */
void nec_i_point_pattern(const int *vis, const nec_pair_table *tab, nec_pattern *pt)
{
    int v[M], r = 0, a, l = 0;
    for (a = 0; a < M; ++a) if (vis[a]) v[r++] = a;
    pt->nl = 0;
    if (r < 2) return;
    for (a = 0; a + 1 < r; ++a) {
        pt->j[l] = v[a]; pt->k[l] = v[a + 1]; ++l;
        if (a + 2 < r) { pt->j[l] = v[a]; pt->k[l] = v[a + 2]; ++l; }
    }
    pt->nl = l;
    for (l = 0; l < pt->nl; ++l) pt->slot[l] = tab ? tab->slot[pt->j[l] * M + pt->k[l]] : -1;
}

void nec_i_build_table(int n, const int *visible, nec_pair_table *tab)
{
    nec_pattern pt;
    int i, l, a, b;
    for (a = 0; a < M * M; ++a) tab->slot[a] = 0;
    for (i = 0; i < n; ++i) {
        nec_i_point_pattern(visible + (size_t)M * i, NULL, &pt);
        for (l = 0; l < pt.nl; ++l) tab->slot[pt.j[l] * M + pt.k[l]] = 1;
    }
    tab->np = 0;
    tab->maxspan = 0;
    for (a = 0; a < M; ++a)
        for (b = 0; b < M; ++b) {
            if (!tab->slot[a * M + b]) { tab->slot[a * M + b] = -1; continue; }
            tab->slot[a * M + b] = tab->np;
            tab->j[tab->np] = a; tab->k[tab->np] = b;
            if (b - a > tab->maxspan) tab->maxspan = b - a;
            tab->np++;
        }
}

/* e, JT or (with s) Hc += curvature for every slot of the table. */
int nec_i_pair_kernels(nec_ws *ws, const nec_pair_table *tab, const double *R, const double *P, const double *s,
                        double *Hc)
{
    const double *arg[NEC_KERNEL_SZ_ARG + 1];
    double *res[NEC_KERNEL_SZ_RES + 1];
    casadi_int iw[NEC_KERNEL_SZ_IW + 1];
    double w[NEC_KERNEL_SZ_W + 1], Rk[9 * (M - 1)], *J, *H, *work = NULL;
    int i, sl, a, b, Nmax = 6 * (tab->maxspan > 2 ? tab->maxspan : 2);
    J = (double *)malloc(sizeof(double) * ((size_t)9 * Nmax + (size_t)Nmax * Nmax));
    if (!J) return NEC_ERR_MEMORY;
    H = J + 9 * Nmax;
    if (tab->maxspan > 2) {
        work = (double *)malloc(sizeof(double) * 24 * (1 + Nmax + (size_t)Nmax * Nmax));
        if (!work) { free(J); return NEC_ERR_MEMORY; }
    }
    for (i = 0; i < M - 1; ++i) nec_i_colmajor3(R + 9 * i, Rk + 9 * i);
    if (!s) memset(ws->JT, 0, sizeof(double) * 9 * (size_t)ws->nslots * U);
    for (sl = 0; sl < tab->np; ++sl) {
        int j = tab->j[sl], span = tab->k[sl] - j, nz = 6 * span;
        if (span <= 2) {
            arg[0] = Rk + 9 * j; arg[1] = P + 3 * j;
            arg[2] = Rk + 9 * (j + 1); arg[3] = P + 3 * (j + 1);
        }
        if (!s) {
            if (span == 2) { res[0] = ws->e + 9 * sl; res[1] = J; essential_jets_5_14(arg, res, iw, w, 0); }
            else if (span == 1) { res[0] = ws->e + 9 * sl; res[1] = J; essential_jets_4_2(arg, res, iw, w, 0); }
            else nec_i_composed_jets(j, tab->k[sl], R, P, NULL, ws->e + 9 * sl, J, NULL, work);
            for (a = 0; a < 9; ++a)
                for (b = 0; b < nz; ++b) ws->JT[(size_t)(9 * sl + a) * U + 6 * j + b] = J[a + 9 * b];
        } else {
            if (span <= 2) {
                arg[span == 2 ? 4 : 2] = s + 9 * sl;
                res[0] = H;
                if (span == 2) essential_curvature_5_14(arg, res, iw, w, 0);
                else essential_curvature_4_2(arg, res, iw, w, 0);
            } else {
                double e[9];
                nec_i_composed_jets(j, tab->k[sl], R, P, s + 9 * sl, e, J, H, work);
            }
            for (a = 0; a < nz; ++a)
                for (b = 0; b < nz; ++b) Hc[(6 * j + a) * U + 6 * j + b] += H[a + nz * b];
        }
    }
    free(work);
    free(J);
    return 0;
}

/* ------------------------------------------------------------------ F_n */

int nec_i_evaluate_visible(int n, const double *x, const double *D, const int *visible, const double *mask,
                           int loss, double loss_scale, const double *R, const double *P, double *value,
                           double *gradient, double *hessian, double *terms)
{
    nec_pair_table *tab = (nec_pair_table *)malloc(sizeof(nec_pair_table));
    nec_ws *ws = NULL;
    nec_pattern pt;
    double F = 0.0;
    int i, rc = 0, want = (gradient != NULL || hessian != NULL);
    if (!tab) return NEC_ERR_MEMORY;
    nec_i_build_table(n, visible, tab);
    ws = nec_i_ws_alloc(tab->np, D);
    if (!ws) { free(tab); return NEC_ERR_MEMORY; }
    rc = nec_i_pair_kernels(ws, tab, R, P, NULL, NULL);
    if (rc) goto done;
    memset(ws->Hu, 0, sizeof(double) * U * U);
    memset(ws->s, 0, sizeof(double) * 9 * (size_t)(tab->np > 0 ? tab->np : 1));
    for (i = 0; i < n; ++i) {
        double rho = 0.0, t = 0.0;
        nec_i_point_pattern(visible + (size_t)M * i, tab, &pt);
        if (pt.nl > 0)
            t = nec_i_point_terms(ws, &pt, x + (size_t)3 * M * i, D, mask + (size_t)L * i, loss,
                                  loss_scale, &rho, want);
        if (terms) terms[i] = t;
        F += rho;
    }
    *value = F;
    if (!want) goto done;
    if (hessian) {
        memset(ws->Hc, 0, sizeof(double) * U * U);
        rc = nec_i_pair_kernels(ws, tab, R, P, ws->s, ws->Hc);
        if (rc) goto done;
    }
    rc = nec_i_finish(ws, P, gradient, hessian);
done:
    nec_i_ws_free(ws);
    free(tab);
    return rc;
}
