/*
 * nec_select.h: what the two selection rules share (nec_select.c: nec_select_constraints, the absolute
 * rule; nec_select_noise.c: nec_select_noise, the noise-grounded one): the workspace with every used
 * pair's essential matrix at the motion (pairs_at), each point's pattern, its Grammian G (4.14) over the
 * pattern and the reference sizes of G's diagonal.  Static functions, each rule's file its own copy: the
 * per-point loops keep them in their translation unit (the library is built without LTO), and both rules
 * use every one.
 *
 * References: paper eq. 4.4, 4.14, Comment 1.
 */
#ifndef NEC_SELECT_H
#define NEC_SELECT_H

#include "nec_internal.h"

#include <stdlib.h>

/* Reference size of each diagonal entry of G (nec_casadi.objective.constraints.column_scales):
 * |E_l|^2 |x_j|^2 |x_k|^2 (tr D_j + tr D_k) / 2 for the point's pairs; an entry below 1e-14 of
 * it is a vanished column (a point at an epipole). */
static void column_scales(const nec_ws *ws, const nec_pattern *pt, const double *x, const double *D,
                          double *ref)
{
    int l, r;
    for (l = 0; l < pt->nl; ++l) {
        const double *E = ws->e + 9 * pt->slot[l], *xj = x + 3 * pt->j[l], *xk = x + 3 * pt->k[l];
        const double *Dj = D + 9 * pt->j[l], *Dk = D + 9 * pt->k[l];
        double e2 = 0.0, nj = 0.0, nk = 0.0;
        for (r = 0; r < 9; ++r) e2 += E[r] * E[r];
        for (r = 0; r < 3; ++r) { nj += xj[r] * xj[r]; nk += xk[r] * xk[r]; }
        ref[l] = e2 * nj * nk * 0.5 * (Dj[0] + Dj[4] + Dj[8] + Dk[0] + Dk[4] + Dk[8]);
    }
}


/* The workspace with every used pair's E at (R, P), and each point's pattern. */
typedef struct {
    nec_ws *ws;
    nec_pair_table *tab;  /* NULL for complete tracks */
    const int *visible;
    nec_pattern full;
} pairs_at;

static int pairs_at_open(pairs_at *pa, int n, const double *D, const int *visible, const double *R,
                         const double *P)
{
    pa->tab = NULL;
    pa->visible = nec_i_all_visible(n, visible) ? NULL : visible;
    nec_i_full_pattern(&pa->full);
    if (!pa->visible) {
        pa->ws = nec_i_ws_alloc(L, D);
        if (!pa->ws) return NEC_ERR_MEMORY;
        nec_i_motion_kernels(pa->ws, R, P, NULL, NULL);
        return 0;
    }
    pa->tab = (nec_pair_table *)malloc(sizeof(nec_pair_table));
    if (!pa->tab) return NEC_ERR_MEMORY;
    nec_i_build_table(n, pa->visible, pa->tab);
    pa->ws = nec_i_ws_alloc(pa->tab->np, D);
    if (!pa->ws) return NEC_ERR_MEMORY;
    return nec_i_pair_kernels(pa->ws, pa->tab, R, P, NULL, NULL);
}

static void pairs_at_close(pairs_at *pa)
{
    nec_i_ws_free(pa->ws);
    free(pa->tab);
}

static void pattern_of(const pairs_at *pa, int i, nec_pattern *pt)
{
    if (pa->visible) nec_i_point_pattern(pa->visible + (size_t)M * i, pa->tab, pt);
    else *pt = pa->full;
}

/* G and the column references of point i over its pattern. */
static void point_system(const pairs_at *pa, const nec_pattern *pt, const double *xi, const double *D,
                         double *G, double *ref)
{
    double aj[3 * L], ak[3 * L], b[L], ones[L];
    int l;
    for (l = 0; l < L; ++l) ones[l] = 1.0;
    if (pa->visible) nec_i_point_grammian(pa->ws, pt, xi, D, ones, aj, ak, b, G);
    else nec_i_point_grammian_full(pa->ws, xi, D, ones, aj, ak, b, G);
    column_scales(pa->ws, pt, xi, D, ref);
}

#endif
