/*
 * nec_estimate.c: the whole two-view estimate in one call, the C mirror of the clean path of
 * nec_casadi.solvers.estimate._estimate_once and estimate_result.finalize_estimate at M = 2 (complete tracks,
 * the trivial loss, no robust pass; estimator corrected or fn).
 *
 * The steps, each by the C entry the Python's backend "c" calls, with the same inputs:
 *   1. the initialization (nec_initialize) unless a start is given, Motion.normalized();
 *   2. the selection at the start (nec_select_noise); solvers.corrected.keep_noise_flagged;
 *   3. the solve (corrected: nec_corrected_newton_terms, the measured start; fn: nec_newton with the
 *      coarse stop reselection.coarse_rtol), reselection.settled (a second solve when not settled),
 *      reselection.predicted_minimum;
 *   4. the re-selection at the estimate (observability.reselect: 8 sigma^2 H^-1 from the solve's
 *      eigendecomposition, nec_select_noise with it), then fn's second solve;
 *   5. finalize_estimate: the cheirality counts (initialization.signed_front_counts), the flat
 *      directions, degeneracy.judge_degeneracy (the pure-rotation test, nec_rotation_only), the terms
 *      (corrected: the solve's projection; fn: nec_evaluate) and losses.term_outliers.
 * The C returns 0 only in the clean case: no note, no error, no flip, nothing flat, every test decided
 * outside a band around its threshold where the C computes a number in another order than numpy
 * (EST_ROUND_BAND, EST_SELECT_BAND, EST_BAND); otherwise a positive NEC_EST_* code and the Python
 * runs from scratch (it raises, notes or decides; every message from one place).  The start's
 * normalization follows np.linalg.norm's order, so the C's start is the Python's bit for bit; the
 * predicted minimum of fn's coarse stop is not (numpy's products), so fn's second solve starts within
 * rounding of the Python's.  backends/generated_estimate.py builds the result.
 *
 * References: paper Section 6.1 (initialization), eq. 4.14 and Comment 1 (selection), eq. 4.3-4.4,
 * 4.16-4.18 and Section 5 (the solve), Sections 1 and 5 (covariance 8 sigma^2 H^-1).
 */
#include "nec_internal.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define EST_MIN_POINTS 8         /* initialization.MIN_POINTS: fewer, the Python runs */
#define EST_NOISE_K 3.0          /* epipolar_noise.NOISE_K */
#define EST_BAND 1.5             /* the pure-rotation statistic (its stop rule from sigma in another order) */
#define EST_ROUND_BAND (1.0 + 1e-6) /* a number the C sums in another order than numpy (the settled step, the
                                       outlier threshold): decided outside this factor */
#define EST_SELECT_BAND 1.01     /* the re-selection's snr (its covariance and motion in another order) */
#define EST_DEPTH_RTOL 1e-8      /* a triangulated depth this close to 0 (relative): its sign is uncertain */
#define EST_SETTLED_STEP 0.01    /* reselection.SETTLED_STEP */
#define EST_SETTLED_DECREASE 0.25 /* reselection.SETTLED_DECREASE */
#define EST_NULL_RTOL 1e-6       /* observability.motion_covariance null_rtol */
#define EST_Z_ONE_PERCENT 2.326  /* degeneracy.Z_ONE_PERCENT */
#define EST_CAP_FACTOR 5.0       /* rotation_null.CAP_FACTOR: below its cap the Python draws the null */
#define EST_TEST_POINTS 5000     /* degeneracy.TEST_POINTS */
#define EST_ROTATION_STEPS 5     /* generated_rotation_only.rotation_only_packed steps */
#define EST_Z999 3.090           /* losses.Z999 */
#define EST_OUTLIER_FRACTION 0.05 /* notes.OUTLIER_FRACTION */
#define EST_FRONT_FRACTION 0.8   /* notes.cheirality_notes */

#if NEC_M == 2
typedef struct {
    int n, fn, path;
    const double *x, *D;
    double *mask, *terms, *history;
    nec_corrected_info info;
} est_problem;

static int converged(int status)
{
    return status == NEC_CONVERGED_DECREMENT || status == NEC_CONVERGED_STEP;
}

/* One solve from (R, P): the corrected Newton with its projection (pb->path: refine_corrected's default, the
 * chart path with the start of corrected_cost.default_start(2)) or the F_n Newton; the clean path needs it
 * converged with its eigen pair. */
static int solve(est_problem *pb, const double *R, const double *P, const nec_options *o, int again,
                 nec_result *res)
{
    /* a re-solve (again) starts at a corrected result: the corrected Newton from there, without the F_n stage */
    int path = again ? pb->path & ~NEC_START_FN : pb->path;
    int rc = pb->fn ? nec_newton(pb->n, pb->x, pb->D, NULL, pb->mask, R, P, o, res, pb->history)
                    : nec_corrected_newton_terms(pb->n, pb->x, pb->D, NULL, pb->mask, R, P, o, path, res,
                                                 pb->history, pb->terms, NULL, &pb->info);
    if (rc < 0 || !converged(res->status) || !res->eigen_valid) return NEC_EST_SOLVE;
    return 0;
}

/* reselection.settled: 1 settled, 0 not (a second solve), -1 within the band of the step rule. */
static int settled(const nec_result *r, const double *history)
{
    double step = 0.0, before = 0.0;
    int i, k, found = 0;
    if (!(r->eigenvalues[0] > 1e-7 * fabs(r->eigenvalues[DD - 1]))) return 0;
    for (k = 0; k < DD; ++k) {
        double a = 0.0;
        for (i = 0; i < DD; ++i) a += r->eigenvectors[i * DD + k] * r->gradient[i];
        a /= r->eigenvalues[k];
        step += a * a;
    }
    step = sqrt(step);
    if (step > EST_SETTLED_STEP * EST_ROUND_BAND) return 0;
    if (step > EST_SETTLED_STEP / EST_ROUND_BAND) return -1;
    for (i = 0; i < r->history_length; ++i)
        if (history[3 * i] > r->value) { before = history[3 * i]; found = 1; }
    return found && before - r->value <= EST_SETTLED_DECREASE * fabs(r->value);
}

/* reselection.predicted_minimum: (R, P) moved by -H^-1 g along the geodesic (unchanged when H is not
 * positive definite or g not finite). */
static void predicted_minimum(const nec_result *r, double *R, double *P)
{
    double a[DD], step[DD];
    int i, k;
    memcpy(R, r->R, sizeof(r->R));
    memcpy(P, r->p, sizeof(r->p));
    if (!(r->eigenvalues[0] > 0.0) || !nec_i_all_finite(r->gradient, DD)) return;
    for (k = 0; k < DD; ++k) {
        a[k] = 0.0;
        for (i = 0; i < DD; ++i) a[k] += r->eigenvectors[i * DD + k] * r->gradient[i];
        a[k] /= r->eigenvalues[k];
    }
    for (i = 0; i < DD; ++i) {
        step[i] = 0.0;
        for (k = 0; k < DD; ++k) step[i] -= r->eigenvectors[i * DD + k] * a[k];
    }
    nec_i_manifold_exp(&r->R[0][0], &r->p[0][0], step, R, P);
}

/* The selection decides nothing: no point singular (reciprocal condition, noise rule), the noise rule
 * on (its k as asked), every decision outside the band; then every mask is 1 (keep_noise_flagged keeps
 * it, selection_notes and noise_kept_notes say nothing). */
static int selection_clean(int n, double threshold, const double *rcond, const double *snr, const double *info,
                           double band)
{
    int i;
    if (info[1] != EST_NOISE_K) return 0;
    for (i = 0; i < n; ++i)
        if (!(rcond[i] >= threshold * band) || !(snr[i] >= EST_NOISE_K * EST_NOISE_K * band)) return 0;
    return 1;
}

/* observability.reselect at (R, P) with the covariance 8 sigma^2 H^-1 of r (motion_covariance): 0 when
 * the masks stay and nothing is flagged, NEC_EST_RESELECTION otherwise. */
static int reselect(est_problem *pb, const double *R, const double *P, const nec_result *r, double threshold,
                    int reduce)
{
    double cov[DD * DD], info[2], top = fabs(r->eigenvalues[DD - 1]), sigma2 = NAN, s;
    double *work = malloc(3 * (size_t)pb->n * sizeof(double));
    int i, k, c, dof = pb->n - (6 * M - 7), rc, ok;
    if (!work) return NEC_EST_MEMORY;
    if (top < 1e-300) top = 1e-300;
    if (dof > 0) {
        s = sqrt((r->value > 0.0 ? r->value : 0.0) / 4.0 / dof);
        sigma2 = s * s;
    }
    for (i = 0; i < DD; ++i)
        for (k = 0; k < DD; ++k) {
            double v = 0.0;
            for (c = 0; c < DD; ++c)
                if (!(r->eigenvalues[c] <= EST_NULL_RTOL * top))
                    v += r->eigenvectors[i * DD + c] / r->eigenvalues[c] * r->eigenvectors[k * DD + c];
            cov[i * DD + k] = 8.0 * sigma2 * v;
        }
    rc = nec_select_noise(pb->n, pb->x, pb->D, NULL, NULL, 1, R, P, threshold, reduce, EST_NOISE_K, NAN,
                          nec_i_all_finite(cov, DD * DD) ? cov : NULL, work, work + pb->n, work + 2 * pb->n, info);
    ok = rc == 0 && selection_clean(pb->n, threshold, work + pb->n, work + 2 * pb->n, info, EST_SELECT_BAND);
    free(work);
    return ok ? 0 : NEC_EST_RESELECTION;
}

/* initialization.signed_front_counts and orient_by_cheirality, cheirality_notes: 0 when the sign stays and
 * at least 80% of the points are in front whatever the sign of the depths within rounding of 0. */
static int cheirality(int n, const double *x, const double *R, const double *p)
{
    int i, pos = 0, neg = 0, unsure = 0;
    for (i = 0; i < n; ++i) {
        const double *x1 = x + 6 * i, *x2 = x1 + 3;
        double s[5], a11, a12, a22, b1, b2, det, l1, l2;
        nec_i_depth_system(R, p, x1, x2, s);
        a11 = s[0], a12 = s[1], a22 = s[2], b1 = s[3], b2 = s[4];
        det = a11 * a22 - a12 * a12;
        if (!(fabs(det) > EST_DEPTH_RTOL * a11 * a22)) { unsure++; continue; }
        l1 = (a22 * b1 - a12 * b2) / det;
        l2 = (a11 * b2 - a12 * b1) / det;
        if (!(fabs(l1) > EST_DEPTH_RTOL * (fabs(a22 * b1) + fabs(a12 * b2)) / fabs(det)) ||
            !(fabs(l2) > EST_DEPTH_RTOL * (fabs(a11 * b2) + fabs(a12 * b1)) / fabs(det))) { unsure++; continue; }
        pos += l1 > 0.0 && l2 > 0.0;
        neg += l1 < 0.0 && l2 < 0.0;
    }
    if (neg + unsure > 2 * pos) return NEC_EST_CHEIRALITY;           /* a flip, or maybe one */
    if ((double)pos / (double)n < EST_FRONT_FRACTION) return NEC_EST_CHEIRALITY;  /* a note, or maybe one */
    return 0;
}

/* degeneracy.judge_degeneracy at M = 2: the pure-rotation statistic of the pair against its cap
 * (pair_plans, rotation_only_c; rotation_null.cap: below it the Python draws the pair's null threshold,
 * so the C defers); 0 when above the cap by the band (or untested: sigma not positive). */
static int rotation_only(int n, const double *x, const double *D, double value)
{
    int dof = n - (6 * M - 7), step = n / EST_TEST_POINTS > 1 ? n / EST_TEST_POINTS : 1, size, i, j, rc;
    double sigma, thr, stop, S, D1[4], D2[4], *ab;
    if (dof <= 0) return 0;
    sigma = sqrt((value > 0.0 ? value : 0.0) / 4.0 / dof);
    if (!(sigma > 0.0)) return 0;
    size = (n + step - 1) / step;
    thr = 1.0 + EST_CAP_FACTOR * EST_Z_ONE_PERCENT * sqrt(2.0 / (2 * size - 3) + 2.0 / dof);  /* the cap */
    stop = thr * (2 * size - 3) * (sigma * sigma);
    ab = malloc(6 * (size_t)size * sizeof(double));
    if (!ab) return NEC_EST_MEMORY;
    for (i = 0; i < size; ++i)
        for (j = 0; j < 3; ++j) {
            ab[3 * i + j] = x[6 * (i * step) + j];
            ab[3 * (size + i) + j] = x[6 * (i * step) + 3 + j];
        }
    for (j = 0; j < 2; ++j)
        for (i = 0; i < 2; ++i) { D1[2 * j + i] = D[3 * j + i]; D2[2 * j + i] = D[9 + 3 * j + i]; }
    rc = nec_rotation_only(1, &size, ab, ab + 3 * size, D1, D2, EST_ROTATION_STEPS, &stop, &S);
    free(ab);
    if (rc != 0) return NEC_EST_ROTATION_ONLY;
    return S / (2 * size - 3) / (sigma * sigma) > EST_BAND * thr ? 0 : NEC_EST_ROTATION_ONLY;
}

/* losses.term_outliers with one constraint per point (dof 1) and notes.outlier_notes: 0 when the count
 * beyond the chi-square quantile, counted at a threshold lowered by the band, is at most 5% of the points. */
static int outliers(int n, const double *terms)
{
    double c = 1.0 - 2.0 / 9.0, a = 2.0 / 9.0, q, s2, thr, *v = malloc((size_t)n * sizeof(double));
    int i, count = 0;
    if (!v) return NEC_EST_MEMORY;
    for (i = 0; i < n; ++i) {
        if (!isfinite(terms[i])) { free(v); return NEC_EST_OUTLIERS; }
        v[i] = terms[i] / (c * c * c);
    }
    s2 = nec_i_median(v, n);
    free(v);
    if (s2 < 1e-300) s2 = 1e-300;
    q = 1.0 - a + EST_Z999 * sqrt(a);
    thr = q * q * q * s2;
    for (i = 0; i < n; ++i) count += terms[i] > thr / EST_ROUND_BAND;
    return count <= EST_OUTLIER_FRACTION * n ? 0 : NEC_EST_OUTLIERS;
}

/* The steps after the initialization (the module comment), on pb with the normalized start (R0, P0). */
static int estimate(est_problem *pb, const double *R0, const double *P0, const nec_options *opt, double threshold,
                    int reduce, double *out)
{
    nec_options o = *opt;
    nec_result res;
    double Rg[9 * (M - 1)], Pg[NP], info[2], value, *rcond = out + NEC_EST_RCOND(pb->n);
    double coarse = pb->fn ? 1.0 / (pb->n - (6 * M - 7) > 1 ? pb->n - (6 * M - 7) : 1) : opt->decrement_rtol;
    int rc, iterations, finished = coarse <= opt->decrement_rtol, s, i;
    rc = nec_select_noise(pb->n, pb->x, pb->D, NULL, NULL, 1, R0, P0, threshold, reduce, EST_NOISE_K, NAN, NULL,
                          pb->mask, rcond, out + NEC_EST_SNR(pb->n), info);
    if (rc != 0 || !selection_clean(pb->n, threshold, rcond, out + NEC_EST_SNR(pb->n), info, 1.0))
        return NEC_EST_SELECTION;
    out[NEC_EST_SIGMA2] = info[0];
    out[NEC_EST_NOISE_K] = info[1];
    if (coarse > o.decrement_rtol) o.decrement_rtol = coarse;
    if ((rc = solve(pb, R0, P0, &o, 0, &res))) return rc;
    iterations = res.iterations;
    if ((s = settled(&res, pb->history)) < 0) return NEC_EST_SOLVE;
    if (!s) {  /* not in the quadratic region: the whole solve from there */
        memcpy(Rg, res.R, sizeof(Rg));
        memcpy(Pg, res.p, sizeof(Pg));
        if ((rc = solve(pb, Rg, Pg, opt, 1, &res))) return rc;
        iterations += res.iterations;
        finished = 1;
    }
    if (finished) {
        memcpy(Rg, res.R, sizeof(Rg));
        memcpy(Pg, res.p, sizeof(Pg));
    } else {
        predicted_minimum(&res, Rg, Pg);
    }
    if ((rc = reselect(pb, Rg, Pg, &res, threshold, reduce))) return rc;
    if (!finished) {
        if ((rc = solve(pb, Rg, Pg, opt, 1, &res))) return rc;
        iterations += res.iterations;
    }
    if (!pb->fn && pb->info.stuck != 0) return NEC_EST_PROJECTION;  /* corrected_notes */
    if ((rc = cheirality(pb->n, pb->x, &res.R[0][0], &res.p[0][0]))) return rc;
    for (i = 0; i < DD; ++i)  /* the flat directions of finalize_estimate */
        if (res.eigenvalues[i] <= opt->degenerate_rtol * (fabs(res.eigenvalues[DD - 1]) > 1e-300
                                                          ? fabs(res.eigenvalues[DD - 1]) : 1e-300))
            return NEC_EST_FLAT;
    if ((rc = rotation_only(pb->n, pb->x, pb->D, res.value))) return rc;
    if (pb->fn && nec_evaluate(pb->n, pb->x, pb->D, NULL, pb->mask, NEC_LOSS_TRIVIAL, 1.0, &res.R[0][0],
                               &res.p[0][0], &value, NULL, NULL, pb->terms) != 0)
        return NEC_EST_MEMORY;
    if ((rc = outliers(pb->n, pb->terms))) return rc;
    memcpy(out + NEC_EST_R, res.R, sizeof(res.R));
    memcpy(out + NEC_EST_P, res.p, sizeof(res.p));
    out[NEC_EST_VALUE] = res.value;
    memcpy(out + NEC_EST_GRADIENT, res.gradient, sizeof(res.gradient));
    memcpy(out + NEC_EST_HESSIAN, res.hessian, sizeof(res.hessian));
    memcpy(out + NEC_EST_EIGENVALUES, res.eigenvalues, sizeof(res.eigenvalues));
    out[NEC_EST_ITERATIONS] = iterations;
    out[NEC_EST_STATUS] = res.status;
    return 0;
}

#endif

int nec_estimate_two_view(int n, const double *x, const double *D, const double *R0, const double *p0,
                          const nec_options *opt, int estimator, int path, double threshold, int reduce, double *out)
{
#if NEC_M == 2
    est_problem pb;
    double Ri[9], Pi[3], nrm;
    int rc, hl = 6 * (opt->max_iterations > 1 ? opt->max_iterations : 1);  /* NEC_START_FN: two stages' rows */
    if (n < EST_MIN_POINTS || (estimator != NEC_EST_CORRECTED && estimator != NEC_EST_FN) ||
        !nec_i_all_finite(x, 6 * n) || opt->loss != NEC_LOSS_TRIVIAL || !NEC_PATH_VALID(path))
        return NEC_EST_UNSUPPORTED;
    if (!R0) {
        if (nec_initialize(n, x, Ri, Pi) != NEC_INIT_OK) return NEC_EST_INITIALIZE;
    } else {
        memcpy(Ri, R0, sizeof(Ri));
        memcpy(Pi, p0, sizeof(Pi));
    }
    nrm = sqrt(fma(Pi[2], Pi[2], fma(Pi[1], Pi[1], Pi[0] * Pi[0])));  /* np.linalg.norm's order (OpenBLAS ddot) */
    if (!(nrm > 0.0) || !isfinite(nrm)) return NEC_EST_INITIALIZE;
    for (rc = 0; rc < 3; ++rc) Pi[rc] /= nrm;
    memcpy(out + NEC_EST_R0, Ri, sizeof(Ri));
    memcpy(out + NEC_EST_P0, Pi, sizeof(Pi));
    pb.n = n;
    pb.fn = estimator == NEC_EST_FN;
    pb.path = path;
    pb.x = x;
    pb.D = D;
    pb.mask = out + NEC_EST_MASK(n);
    pb.terms = out + NEC_EST_TERMS(n);
    pb.history = malloc((size_t)hl * sizeof(double));
    if (!pb.history) return NEC_EST_MEMORY;
    memset(&pb.info, 0, sizeof(pb.info));
    rc = estimate(&pb, Ri, Pi, opt, threshold, reduce, out);
    free(pb.history);
    return rc;
#else
    (void)n; (void)x; (void)D; (void)R0; (void)p0; (void)opt; (void)estimator; (void)path; (void)threshold;
    (void)reduce;
    (void)out;
    return NEC_EST_UNSUPPORTED;
#endif
}
