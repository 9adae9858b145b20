/*
 * nec_select_noise.c: the noise-grounded selection rule (nec_select_noise), the C mirror of
 * nec_casadi.objective.constraints.select and what estimate_motion(backend="c") uses: the absolute rule
 * of nec_select.c (reciprocal condition of the scaled Grammian G (4.14) below the threshold) and a
 * gradient within noise_k standard deviations of its noise, G_ll < noise_k^2 (sigma^2 u_l + x_k^T A x_k +
 * x_j^T B x_j), u_l = 2 tr(D_j E_l D_k E_l^T), sigma^2 estimated from the residuals as the median over
 * the points of median_l (b_l / 2)^2 / G_ll / 0.4549, A and B the epipoles' uncertainty
 * (nec_noise_forms.c).  A group (visibility pattern) whose noise is not finite and positive everywhere
 * has the noise part off; when at least half the points have a gradient in the noise it is off for all
 * (the configuration, not points).  Singular points keep a greedy subset of their informative
 * constraints.
 *
 * References: paper eq. 4.4, 4.14, Comment 1.
 */
#include "nec_internal.h"
#include "nec_select.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* u = 2 tr(D_j E D_k E^T) (nec_casadi.objective.constraints.gradient_noise); E column-major. */
static double gradient_noise(const double *E, const double *Dj, const double *Dk)
{
    double A[9], B[9], t = 0.0;
    int r, c, q;
    for (r = 0; r < 3; ++r)  /* A = E D_k */
        for (c = 0; c < 3; ++c) {
            double s = 0.0;
            for (q = 0; q < 3; ++q) s += E[r + 3 * q] * Dk[3 * q + c];
            A[3 * r + c] = s;
        }
    for (r = 0; r < 3; ++r)  /* B = A E^T */
        for (c = 0; c < 3; ++c) {
            double s = 0.0;
            for (q = 0; q < 3; ++q) s += A[3 * r + q] * E[c + 3 * q];
            B[3 * r + c] = s;
        }
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) t += Dj[3 * r + c] * B[3 * c + r];
    return 2.0 * t;
}

static double quad3(const double *A, const double *v)
{
    double s = 0.0;
    int r, c;
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) s += v[r] * A[3 * r + c] * v[c];
    return s;
}

/* The greedy subset of greedy_subset restricted to the informative constraints (inf[l] != 0). */
static void greedy_informative(const double *G, const double *ref, int nl, double threshold,
                               const unsigned char *inf, double *keep)
{
    double trial[L];
    int l, pass;
    for (l = 0; l < nl; ++l) keep[l] = 0.0;
    for (pass = 0; pass < 2; ++pass)
        for (l = pass; l < nl; l += 2) {
            if (!inf[l]) continue;
            memcpy(trial, keep, sizeof(double) * nl);
            trial[l] = 1.0;
            if (nec_i_masked_rcond(G, nl, trial, ref) >= threshold) memcpy(keep, trial, sizeof(double) * nl);
        }
}

/* The noise-grounded rule of nec_casadi.objective.constraints.select (its C mirror; the Python
 * select is the reference, tests/objective/test_constraints_fast.py compares them). */
int nec_select_noise(int n, const double *x, const double *D, const int *visible, const int *group, int ngroups,
                     const double *R, const double *P, double threshold, int reduce, double noise_k,
                     double sigma2, const double *cov, double *mask, double *rcond, double *snr, double *info)
{
    pairs_at pa;
    size_t nL = (size_t)n * L;
    double *diag = (double *)malloc(sizeof(double) * (nL ? nL : 1));
    double *u = (double *)malloc(sizeof(double) * (nL ? nL : 1));
    double *extra = (double *)malloc(sizeof(double) * (nL ? nL : 1));
    double *level = (double *)malloc(sizeof(double) * (n > 0 ? (size_t)n : 1));
    double *uslot = NULL, *forms = NULL;
    unsigned char *bad = (unsigned char *)calloc(ngroups > 0 ? (size_t)ngroups : 1, 1);
    double G[L * L], ref[L], b[L], ones[L], aj[3 * L], ak[3 * L], c2[L];
    unsigned char inf[L];
    int i, l, s, nlev = 0, seen = 0, flagged = 0, rc = 0, nslots = 0;
    nec_pattern pt;
    memset(&pa, 0, sizeof(pa));
    if (!diag || !u || !extra || !level || !bad) rc = NEC_ERR_MEMORY;
    if (!rc) rc = pairs_at_open(&pa, n, D, visible, R, P);
    if (!rc) {
        nslots = pa.tab ? pa.tab->np : L;
        uslot = (double *)malloc(sizeof(double) * (size_t)(nslots > 0 ? nslots : 1));
        if (!uslot) rc = NEC_ERR_MEMORY;
    }
    if (!rc && cov && noise_k > 0.0 && nslots > 0) {  /* the epipoles' uncertainty, per slot */
        forms = (double *)malloc(sizeof(double) * 18 * (size_t)nslots);
        rc = forms ? nec_i_noise_forms(nslots, pa.tab ? pa.tab->j : pa.full.j, pa.tab ? pa.tab->k : pa.full.k, R,
                                       P, D, cov, forms) : NEC_ERR_MEMORY;
    }
    if (rc) goto done;
    for (s = 0; s < nslots; ++s) {
        int j = pa.tab ? pa.tab->j[s] : pa.full.j[s], k = pa.tab ? pa.tab->k[s] : pa.full.k[s];
        uslot[s] = gradient_noise(pa.ws->e + 9 * s, D + 9 * j, D + 9 * k);
    }
    for (l = 0; l < L; ++l) ones[l] = 1.0;
    /* pass 1: G, its reciprocal condition, the residual level, the gradients' noise per unit sigma^2 */
    for (i = 0; i < n; ++i) {
        const double *xi = x + (size_t)3 * M * i;
        int ok;
        pattern_of(&pa, i, &pt);
        for (l = 0; l < L; ++l) mask[(size_t)L * i + l] = l < pt.nl ? 1.0 : 0.0;
        rcond[i] = 0.0;
        snr[i] = INFINITY;
        level[i] = NAN;
        if (pt.nl == 0) continue;
        ++seen;
        if (pa.visible) nec_i_point_grammian(pa.ws, &pt, xi, D, ones, aj, ak, b, G);
        else nec_i_point_grammian_full(pa.ws, xi, D, ones, aj, ak, b, G);
        column_scales(pa.ws, &pt, xi, D, ref);
        rcond[i] = nec_i_masked_rcond(G, pt.nl, ones, ref);
        ok = rcond[i] > 0.0;
        for (l = 0; l < pt.nl; ++l) {
            double g = G[l * pt.nl + l];
            size_t il = (size_t)L * i + l;
            diag[il] = g;
            ok = ok && g > 0.0;
            u[il] = uslot[pa.tab ? pt.slot[l] : l];
            extra[il] = 0.0;
            if (forms) {
                const double *f = forms + (size_t)18 * (pa.tab ? pt.slot[l] : l);
                extra[il] = quad3(f, xi + 3 * pt.k[l]) + quad3(f + 9, xi + 3 * pt.j[l]);
            }
            c2[l] = (b[l] / 2.0) * (b[l] / 2.0) / g;
        }
        if (ok) { level[i] = nec_i_median(c2, pt.nl) / 0.4549; ++nlev; }
    }
    if (noise_k > 0.0 && isnan(sigma2)) {  /* sigma^2 = the median level over the points (noise_level) */
        double *tmp = (double *)malloc(sizeof(double) * (nlev > 0 ? (size_t)nlev : 1));
        int t = 0;
        if (!tmp) { rc = NEC_ERR_MEMORY; goto done; }
        for (i = 0; i < n; ++i) if (isfinite(level[i])) tmp[t++] = level[i];
        sigma2 = t ? nec_i_median(tmp, t) : NAN;
        free(tmp);
    }
    if (noise_k <= 0.0) sigma2 = NAN;
    /* pass 2: noise = sigma^2 u + extra; a group (visibility pattern) with any noise not finite and
     * positive has the noise part off (gradient_snr); then the configuration check */
    if (noise_k > 0.0) {
        for (i = 0; i < n; ++i) {
            int g = group ? group[i] : 0;
            pattern_of(&pa, i, &pt);
            for (l = 0; l < pt.nl; ++l) {
                size_t il = (size_t)L * i + l;
                double z = sigma2 * u[il] + extra[il];
                u[il] = z;
                if (!(isfinite(z) && z > 0.0)) bad[g] = 1;
            }
        }
        for (i = 0; i < n; ++i) {
            int g = group ? group[i] : 0, any = 0;
            pattern_of(&pa, i, &pt);
            for (l = 0; l < pt.nl; ++l) {
                size_t il = (size_t)L * i + l;
                double per = bad[g] ? INFINITY : diag[il] / u[il];
                diag[il] = per;  /* diag now holds the gradient snr */
                if (!(per >= noise_k * noise_k)) any = 1;
            }
            flagged += pt.nl > 0 && any;
        }
        if (2 * flagged >= seen && seen > 0) noise_k = 0.0;  /* configuration_noise: not points */
    }
    /* pass 3: singular points keep a greedy subset of their informative constraints */
    for (i = 0; i < n; ++i) {
        double *mi = mask + (size_t)L * i;
        int all = 1;
        pattern_of(&pa, i, &pt);
        if (pt.nl == 0) continue;
        for (l = 0; l < pt.nl; ++l) {
            double per = noise_k > 0.0 ? diag[(size_t)L * i + l] : INFINITY;
            inf[l] = per >= noise_k * noise_k;
            all = all && inf[l];
            if (l == 0 || per < snr[i]) snr[i] = per;
        }
        if (rcond[i] >= threshold && all) continue;
        if (reduce) {
            point_system(&pa, &pt, x + (size_t)3 * M * i, D, G, ref);
            greedy_informative(G, ref, pt.nl, threshold, inf, mi);
        } else {
            for (l = 0; l < L; ++l) mi[l] = 0.0;
        }
    }
    info[0] = sigma2;
    info[1] = noise_k;
done:
    free(diag); free(u); free(extra); free(level); free(uslot); free(forms); free(bad);
    pairs_at_close(&pa);
    return rc;
}
