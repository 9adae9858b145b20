/*
 * nec_select.c: the per-point constraint selection (Comment 1), one rule for
 * complete tracks and tracks with missing observations (the rule of
 * nec_casadi.objective.constraints).
 *
 * Each point's Grammian G (4.14) over its constraints (the 2M-3 of (4.4), or the
 * 2r-3 of its visible sub-sequence) is diagonally scaled; a point is singular when
 * the reciprocal condition is below the threshold or a column vanishes against its
 * reference size (a point at an epipole).  With reduce (NEC_REDUCE_EACH) a singular
 * point keeps the constraints a greedy pass (consecutive pairs first, then
 * next-but-one) can add while G stays well conditioned; without, or when none can
 * be kept, it is left out.  degenerate_configuration: at least half of the points
 * are singular (rectilinear-like motion).
 *
 * References: paper eq. 4.4, 4.8, 4.14, Comment 1.
 */
#include "nec_internal.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

int nec_i_all_visible(int n, const int *visible)
{
    size_t i, nv = (size_t)n * M;
    if (!visible) return 1;
    for (i = 0; i < nv; ++i) if (!visible[i]) return 0;
    return 1;
}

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

/* lambda_min / lambda_max of the diagonally scaled G restricted to the constraints in w:
 * nec_casadi.objective.constraints._masked_rcond / reciprocal_condition. */
double nec_i_masked_rcond(const double *G, int nl, const double *w, const double *ref)
{
    int idx[L] = {0}, nk = 0, a, b;  /* = {0}: gcc -Wmaybe-uninitialized at L = 1 */
    double C[DD * DD], lam[DD], Qw[DD * DD], d[L], rc;
    for (a = 0; a < nl; ++a) if (w[a] != 0.0) idx[nk++] = a;
    if (nk == 0) return 0.0;
    for (a = 0; a < nk; ++a) {
        double g = G[idx[a] * nl + idx[a]];
        d[a] = sqrt(g > 0.0 ? g : 0.0);
        if (d[a] <= 1e-300 || (ref && g <= 1e-14 * ref[idx[a]])) return 0.0;
    }
    for (a = 0; a < nk; ++a)
        for (b = 0; b < nk; ++b) C[a * nk + b] = G[idx[a] * nl + idx[b]] / d[a] / d[b];
    nec_eigh(nk, C, lam, Qw);
    rc = (lam[0] > 0.0 ? lam[0] : 0.0) / (lam[nk - 1] > 1e-300 ? lam[nk - 1] : 1e-300);
    return rc;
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
    nec_i_point_grammian(pa->ws, pt, xi, D, ones, aj, ak, b, G);
    column_scales(pa->ws, pt, xi, D, ref);
}

/* The greedy independent subset of a singular point's constraints: consecutive pairs (even l),
 * then next-but-one (odd l), each kept when G restricted to the kept set stays well conditioned. */
static int greedy_subset(const double *G, const double *ref, int nl, double threshold, double *keep)
{
    double trial[L];
    int l, pass, kept = 0;
    for (l = 0; l < nl; ++l) keep[l] = 0.0;
    for (pass = 0; pass < 2; ++pass)
        for (l = pass; l < nl; l += 2) {
            memcpy(trial, keep, sizeof(double) * nl);
            trial[l] = 1.0;
            if (nec_i_masked_rcond(G, nl, trial, ref) >= threshold) { memcpy(keep, trial, sizeof(double) * nl); ++kept; }
        }
    return kept;
}

int nec_select_constraints(int n, const double *x, const double *D, const int *visible, const double *R,
                           const double *P, double threshold, int reduce, double *mask, nec_result *out)
{
    pairs_at pa;
    unsigned char *singular = (unsigned char *)malloc(n > 0 ? (size_t)n : 1);
    double G[L * L], ref[L], ones[L];
    int i, l, nsing = 0, nall = 0, degenerate, rc;
    nec_pattern pt;
    memset(&pa, 0, sizeof(pa));
    rc = singular ? pairs_at_open(&pa, n, D, visible, R, P) : NEC_ERR_MEMORY;
    if (rc) { pairs_at_close(&pa); free(singular); return rc; }
    for (l = 0; l < L; ++l) ones[l] = 1.0;
    out->points_used = out->points_left_out = out->points_reduced = 0;
    for (i = 0; i < n; ++i) {
        double *mi = mask + (size_t)L * i;
        pattern_of(&pa, i, &pt);
        for (l = 0; l < L; ++l) mi[l] = l < pt.nl ? 1.0 : 0.0;
        singular[i] = 0;
        if (pt.nl == 0) continue;  /* seen in fewer than 2 views */
        ++nall;
        point_system(&pa, &pt, x + (size_t)3 * M * i, D, G, ref);
        singular[i] = nec_i_masked_rcond(G, pt.nl, ones, ref) < threshold;
        nsing += singular[i];
    }
    degenerate = nall > 0 && 2 * nsing >= nall;
    out->degenerate_configuration = degenerate;
    for (i = 0; i < n; ++i) {
        double *mi = mask + (size_t)L * i;
        pattern_of(&pa, i, &pt);
        if (pt.nl == 0) { out->points_left_out++; continue; }
        if (!singular[i]) { out->points_used++; continue; }
        if (reduce) {
            point_system(&pa, &pt, x + (size_t)3 * M * i, D, G, ref);
            if (greedy_subset(G, ref, pt.nl, threshold, mi) > 0) {
                out->points_reduced++;
                out->points_used++;
                continue;
            }
        }
        for (l = 0; l < L; ++l) mi[l] = 0.0;
        out->points_left_out++;
    }
    pairs_at_close(&pa);
    free(singular);
    return 0;
}
