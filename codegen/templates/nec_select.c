/*
 * nec_select.c: the constraint selection for complete tracks, as
 * nec_casadi.constraints.
 *
 * A point whose diagonally scaled Grammian G (4.14) has a reciprocal condition
 * below the threshold is left out, unless at least half of the points are (a
 * degenerate configuration): then each such point keeps the constraints that a
 * greedy pass (pairs (j, j+1) first, then (j, j+2)) can add while G stays well
 * conditioned.  nec_i_masked_rcond also serves nec_select_constraints_partial.
 *
 * References: paper eq. 4.4, 4.8, 4.14.
 */
#include "nec_internal.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* Reference size of each diagonal entry of G (nec_casadi.constraints.column_scales):
 * |E_l|^2 |x_j|^2 |x_k|^2 (tr D_j + tr D_k) / 2; an entry below 1e-14 of it is a vanished
 * column (a point at an epipole). */
static void column_scales(const nec_ws *ws, const double *x, const double *D, double *ref)
{
    int l, r;
    for (l = 0; l < L; ++l) {
        const double *E = ws->e + 9 * l, *xj = x + 3 * PJ(l), *xk = x + 3 * PK(l);
        const double *Dj = D + 9 * PJ(l), *Dk = D + 9 * PK(l);
        double e2 = 0.0, nj = 0.0, nk = 0.0;
        for (r = 0; r < 9; ++r) e2 += E[r] * E[r];
        for (r = 0; r < 3; ++r) { nj += xj[r] * xj[r]; nk += xk[r] * xk[r]; }
        ref[l] = e2 * nj * nk * 0.5 * (Dj[0] + Dj[4] + Dj[8] + Dk[0] + Dk[4] + Dk[8]);
    }
}

/* lambda_min / lambda_max of the diagonally scaled G restricted to the constraints in w:
 * nec_casadi.constraints._masked_rcond / reciprocal_condition. */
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

int nec_select_constraints(int n, const double *x, const double *D, const double *R,
                           const double *P, double threshold, double *mask, nec_result *out)
{
    nec_ws *ws = nec_i_ws_alloc(L, D);
    unsigned char *singular = (unsigned char *)malloc(n > 0 ? (size_t)n : 1);
    double aj[3 * L], ak[3 * L], b[L], G[L * L], ones[L], ref[L];
    int i, l, nsing = 0, order[L], no = 0, degenerate;
    nec_pattern pt;
    if (!ws || !singular) { nec_i_ws_free(ws); free(singular); return NEC_ERR_MEMORY; }
    nec_i_full_pattern(&pt);
    nec_i_motion_kernels(ws, R, P, NULL, NULL);
    for (l = 0; l < L; ++l) ones[l] = 1.0;
    for (l = 0; l < L; ++l) if (PK(l) == PJ(l) + 1) order[no++] = l;
    for (l = 0; l < L; ++l) if (PK(l) == PJ(l) + 2) order[no++] = l;
    for (i = 0; i < n; ++i) {
        nec_i_point_grammian(ws, &pt, x + (size_t)3 * M * i, D, ones, aj, ak, b, G);
        column_scales(ws, x + (size_t)3 * M * i, D, ref);
        singular[i] = nec_i_masked_rcond(G, L, ones, ref) < threshold;
        nsing += singular[i];
        for (l = 0; l < L; ++l) mask[(size_t)L * i + l] = 1.0;
    }
    degenerate = n > 0 && 2 * nsing >= n;
    out->points_left_out = out->points_reduced = 0;
    out->degenerate_configuration = degenerate;
    for (i = 0; i < n; ++i) {
        double keep[L], trial[L];
        int q, kept = 0;
        if (!singular[i]) continue;
        if (!degenerate) {
            for (l = 0; l < L; ++l) mask[(size_t)L * i + l] = 0.0;
            out->points_left_out++;
            continue;
        }
        nec_i_point_grammian(ws, &pt, x + (size_t)3 * M * i, D, ones, aj, ak, b, G);
        column_scales(ws, x + (size_t)3 * M * i, D, ref);
        for (l = 0; l < L; ++l) keep[l] = 0.0;
        for (q = 0; q < no; ++q) {
            memcpy(trial, keep, sizeof(keep));
            trial[order[q]] = 1.0;
            if (nec_i_masked_rcond(G, L, trial, ref) >= threshold) { memcpy(keep, trial, sizeof(keep)); ++kept; }
        }
        if (kept == 0) out->points_left_out++; else out->points_reduced++;
        for (l = 0; l < L; ++l) mask[(size_t)L * i + l] = keep[l];
    }
    out->points_used = n - out->points_left_out;
    nec_i_ws_free(ws);
    free(singular);
    return 0;
}
