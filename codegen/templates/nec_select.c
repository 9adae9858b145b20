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
 * are singular (rectilinear-like motion).  nec_select_constraints applies this absolute
 * rule only (the pipeline of nec_solve); nec_select_noise (nec_select_noise.c) adds the
 * noise-grounded rule of nec_casadi.objective.constraints.select (a gradient within noise_k
 * standard deviations of its noise, sigma estimated from the residuals, the epipoles' uncertainty
 * as quadratic forms of the motion's covariance, nec_noise_forms.c) and is what
 * estimate_motion(backend="c") uses; both read the points' Grammians through nec_select.h.  The
 * reciprocal condition needs the extreme eigenvalues only (nec_i_extreme_eigenvalues, nec_eigen.c).
 *
 * References: paper eq. 4.4, 4.8, 4.14, Comment 1.
 */
#include "nec_internal.h"
#include "nec_select.h"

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

/* lambda_min / lambda_max of the diagonally scaled G restricted to the constraints in w:
 * nec_casadi.objective.constraints._masked_rcond / reciprocal_condition. */
double nec_i_masked_rcond(const double *G, int nl, const double *w, const double *ref)
{
    int idx[L] = {0}, nk = 0, a, b;  /* = {0}: gcc -Wmaybe-uninitialized at L = 1 */
    double C[L * L], inv[L], lmin, lmax;
    for (a = 0; a < nl; ++a) if (w[a] != 0.0) idx[nk++] = a;
    if (nk == 0) return 0.0;
    for (a = 0; a < nk; ++a) {
        double g = G[idx[a] * nl + idx[a]], d = sqrt(g > 0.0 ? g : 0.0);
        if (d <= 1e-300 || (ref && g <= 1e-14 * ref[idx[a]])) return 0.0;
        inv[a] = 1.0 / d;
    }
    for (a = 0; a < nk; ++a) {  /* the scaling of reciprocal_condition, by the inverse scales */
        const double *Ga = G + idx[a] * nl;
        for (b = 0; b < nk; ++b) C[a * nk + b] = Ga[idx[b]] * inv[a] * inv[b];
    }
    nec_i_extreme_eigenvalues(nk, C, 1, &lmin, &lmax);  /* C = S G S: positive semi-definite */
    return (lmin > 0.0 ? lmin : 0.0) / (lmax > 1e-300 ? lmax : 1e-300);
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
