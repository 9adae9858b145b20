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
 * rule only (the pipeline of nec_solve); nec_select_noise adds the noise-grounded rule of
 * nec_casadi.objective.constraints.select (a gradient within noise_k standard deviations of
 * its noise, sigma estimated from the residuals, the epipoles' uncertainty as quadratic forms
 * computed here from the motion's covariance, nec_noise_forms) and is what
 * estimate_motion(backend="c") uses.  The reciprocal condition needs the extreme
 * eigenvalues only (nec_i_extreme_eigenvalues, nec_eigen.c).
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

/* ------------------------------------------------------------------ the noise-grounded rule */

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

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* The median of v[0..n) (sorted in place), as numpy.median: the mean of the two middle values.
 * Insertion sort for a point's constraints (n <= L), qsort over the points.  Shared (nec_internal.h). */
double nec_i_median(double *v, int n)
{
    if (n <= 32) {
        int i, j;
        for (i = 1; i < n; ++i) {
            double t = v[i];
            for (j = i - 1; j >= 0 && v[j] > t; --j) v[j + 1] = v[j];
            v[j + 1] = t;
        }
    } else qsort(v, (size_t)n, sizeof(double), cmp_double);
    return (n % 2) ? v[n / 2] : (v[n / 2 - 1] + v[n / 2]) / 2.0;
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

/* ------------------------------------------------------------------ the epipoles' uncertainty */

/* C = A B (trans_a: A^T B; trans_b: A B^T), 3x3 row-major, added to C when acc. */
static void mul3(const double *A, const double *B, int trans_a, int trans_b, int acc, double *C)
{
    int r, c, q;
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) {
            double s = 0.0;
            for (q = 0; q < 3; ++q) s += (trans_a ? A[3 * q + r] : A[3 * r + q]) * (trans_b ? B[3 * c + q] : B[3 * q + c]);
            C[3 * r + c] = acc ? C[3 * r + c] + s : s;
        }
}

/* R_i hat(e_c) (3x3 row-major): column s is R_i (e_c x e_s). */
static void rot_hat_unit(const double *Ri, int c, double *out)
{
    double H[9] = {0.0};
    H[3 * ((c + 1) % 3) + (c + 2) % 3] = -1.0;  /* hat(e_c)[c+1, c+2] = -1, [c+2, c+1] = 1 */
    H[3 * ((c + 2) % 3) + (c + 1) % 3] = 1.0;
    mul3(Ri, H, 0, 0, 0, out);
}

/* dE/d delta_a (9 row-major each) of the pair (j, k) along the tangent basis (5.6)-(5.7) for the
 * directions that move it (act: the rotations of views j..k-1, then the NC sphere directions;
 * the others give dE = 0): dR_i = R_i hat(omega_i), dP = V c, carried through the composition
 * (R, p) -> (R_i R, R_i p + p_i) of Motion.pair and E = R^T hat(p), dE = dR^T hat(p) + R^T hat(dp)
 * (nec_casadi.objective.epipolar_noise.essential_derivatives).  work: 12 DD doubles.  Returns the
 * number of directions.  References: paper eq. 4.2, 5.6-5.9. */
static int pair_derivatives(int j, int k, const double *R, const double *P, const double *V, int *act,
                            double *dE, double *work)
{
    double *dRc = work, *dpc = work + 9 * DD, Rc[9], pc[3], T[9];
    int na = 0, a, i, r;
    for (a = 3 * j; a < 3 * k; ++a) act[na++] = a;
    for (a = 0; a < NC; ++a) act[na++] = 3 * (M - 1) + a;
    memcpy(Rc, R + 9 * j, sizeof Rc);
    memcpy(pc, P + 3 * j, sizeof pc);
    for (a = 0; a < na; ++a) {  /* view j itself */
        int rot = act[a] < 3 * (M - 1);
        if (rot && act[a] / 3 == j) rot_hat_unit(R + 9 * j, act[a] % 3, dRc + 9 * a);
        else memset(dRc + 9 * a, 0, sizeof(double) * 9);
        for (r = 0; r < 3; ++r) dpc[3 * a + r] = rot ? 0.0 : V[(3 * j + r) * NC + act[a] - 3 * (M - 1)];
    }
    for (i = j + 1; i < k; ++i) {  /* composed with views j+1, ..., k-1 */
        const double *Ri = R + 9 * i, *pi = P + 3 * i;
        double Rn[9];
        for (a = 0; a < na; ++a) {
            int rot = act[a] < 3 * (M - 1);
            double *dr = dRc + 9 * a, *dp = dpc + 3 * a, np3[3];
            mul3(Ri, dr, 0, 0, 0, T);  /* dRc = dR_i Rc + R_i dRc */
            for (r = 0; r < 3; ++r)    /* dpc = dR_i pc + R_i dpc + dp_i */
                np3[r] = Ri[3 * r] * dp[0] + Ri[3 * r + 1] * dp[1] + Ri[3 * r + 2] * dp[2]
                         + (rot ? 0.0 : V[(3 * i + r) * NC + act[a] - 3 * (M - 1)]);
            if (rot && act[a] / 3 == i) {
                double dRi[9];
                rot_hat_unit(Ri, act[a] % 3, dRi);
                mul3(dRi, Rc, 0, 0, 1, T);
                for (r = 0; r < 3; ++r) np3[r] += dRi[3 * r] * pc[0] + dRi[3 * r + 1] * pc[1] + dRi[3 * r + 2] * pc[2];
            }
            memcpy(dr, T, sizeof T);
            memcpy(dp, np3, sizeof np3);
        }
        mul3(Ri, Rc, 0, 0, 0, Rn);
        for (r = 0; r < 3; ++r) T[r] = Ri[3 * r] * pc[0] + Ri[3 * r + 1] * pc[1] + Ri[3 * r + 2] * pc[2] + pi[r];
        memcpy(Rc, Rn, sizeof Rn);
        memcpy(pc, T, sizeof pc);
    }
    for (a = 0; a < na; ++a) {  /* row r of X hat(v) is X_r x v: dE_r = (dRc^T)_r x p + (R^T)_r x dp */
        const double *dr = dRc + 9 * a, *dp = dpc + 3 * a;
        double *e = dE + 9 * a;
        for (r = 0; r < 3; ++r) {
            double u0 = dr[r], u1 = dr[3 + r], u2 = dr[6 + r], w0 = Rc[r], w1 = Rc[3 + r], w2 = Rc[6 + r];
            e[3 * r] = u1 * pc[2] - u2 * pc[1] + w1 * dp[2] - w2 * dp[1];
            e[3 * r + 1] = u2 * pc[0] - u0 * pc[2] + w2 * dp[0] - w0 * dp[2];
            e[3 * r + 2] = u0 * pc[1] - u1 * pc[0] + w0 * dp[1] - w1 * dp[0];
        }
    }
    return na;
}

/* The forms (A, B) (18: 3x3 row-major each) of the pairs (j[s], k[s]): with S = dE^T Cov dE,
 * A = sum_ab Cov_ab dE_a^T D_j dE_b and B = sum_ab Cov_ab dE_a D_k dE_b^T
 * (nec_casadi.objective.epipolar_noise.noise_forms): W_b = sum_a Cov_ab dE_a, then
 * A = sum_b W_b^T (D_j dE_b), B = sum_b (W_b D_k) dE_b^T over the directions that move the pair. */
static int forms_of_pairs(int np, const int *js, const int *ks, const double *R, const double *P, const double *D,
                          const double *cov, double *forms)
{
    double *buf = (double *)malloc(sizeof(double) * (size_t)(30 * DD + NP * NC));
    double *dE = buf, *Wb = buf + 9 * DD, *work = buf + 18 * DD, *V = buf + 30 * DD, T[9];
    int act[DD], s, a, b, r, na;
    if (!buf) return NEC_ERR_MEMORY;
    nec_i_sphere_basis(P, V);
    for (s = 0; s < np; ++s) {
        const double *Dj = D + 9 * js[s], *Dk = D + 9 * ks[s];
        double *A = forms + 18 * s, *B = A + 9;
        na = pair_derivatives(js[s], ks[s], R, P, V, act, dE, work);
        memset(A, 0, sizeof(double) * 18);
        for (b = 0; b < na; ++b) {
            const double *cb = cov + act[b];
            for (r = 0; r < 9; ++r) Wb[r] = 0.0;
            for (a = 0; a < na; ++a) {
                double c = cb[(size_t)DD * act[a]];
                const double *ea = dE + 9 * a;
                for (r = 0; r < 9; ++r) Wb[r] += c * ea[r];
            }
            mul3(Dj, dE + 9 * b, 0, 0, 0, T);
            mul3(Wb, T, 1, 0, 1, A);
            mul3(Wb, Dk, 0, 0, 0, T);
            mul3(T, dE + 9 * b, 0, 1, 1, B);
        }
    }
    free(buf);
    return 0;
}

int nec_noise_forms(int np, const int *j, const int *k, const double *R, const double *P, const double *D,
                    const double *cov, double *forms)
{
    int s;
    for (s = 0; s < np; ++s)
        if (j[s] < 0 || j[s] >= k[s] || k[s] >= M) return NEC_ERR_INPUT;
    return forms_of_pairs(np, j, k, R, P, D, cov, forms);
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
        rc = forms ? forms_of_pairs(nslots, pa.tab ? pa.tab->j : pa.full.j, pa.tab ? pa.tab->k : pa.full.k, R, P,
                                    D, cov, forms) : NEC_ERR_MEMORY;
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
