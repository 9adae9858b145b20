/*
 * nec_corrected_newton.c: the trust-region Newton on the corrected estimator's reduced objective
 * f(R, P) (nec_corrected.c evaluates it): nec_i_newton of nec_newton.c with the corrected evaluator and,
 * on the chart path, its Gauss-Newton model (nec_casadi.solvers.corrected.refine_corrected).
 *
 * nec_corrected_newton_terms also returns the projection (terms, corrected points, info) at the motion
 * it returns: its evaluator keeps each evaluation's projection in one of two slots (keyed by the
 * nec_point it evaluates) and the slot whose motion equals the result bit for bit is the answer, so
 * that the caller needs no extra evaluation (backends/generated_corrected.solve_c_corrected_projected).
 *
 * NEC_START_FN in the path: F_n's Newton (4.18) first (fn_stage: nec_newton, the same mask and options, its
 * decrement tolerance at least NEC_FN_STAGE_RTOL), then the corrected Newton from its minimum, whose first step
 * is taken on F_n's Hessian there (its first evaluation without the Hessian: at m = 2, n = 100, 1 px F_n's
 * Hessian at its minimum is the corrected one to 2e-5..9e-5 relative) and whose later evaluations are exact;
 * a result at that first point is evaluated once more with the exact Hessian (refine_corrected
 * newton_start="fn"; docs/optimality.md, "The F_n stage").
 *
 * References: paper eq. 4.3-4.4, Section 5.
 */
#include "nec_internal.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define NEC_FN_STAGE_RTOL 1e-8  /* corrected_cost.FN_STAGE_RTOL: the F_n stage's decrement tolerance (at least) */

/* The projection of one evaluation kept by the Newton (nec_corrected_newton_terms): the motion it was
 * evaluated at (bit for bit), the terms, the corrected points (or none) and the info. */
typedef struct {
    const double *key;  /* the R the evaluator was called with (cur->R or nxt->R of nec_i_newton) */
    double R[9 * (M - 1)], P[NP];
    double *terms, *points;
    nec_corrected_info info;
    int valid;
} kept_projection;

typedef struct {
    int n, path;
    const double *x, *D, *mask;
    const int *visible;     /* NULL: complete tracks */
    kept_projection *kept;  /* two slots (NULL: nec_corrected_newton_path keeps nothing) */
    int latest;             /* the slot written last */
    const double *first_H;  /* NEC_START_FN: F_n's Hessian at its minimum, the first evaluation's H (then NULL) */
    double first_R[9 * (M - 1)], first_P[NP];  /* the point of that first evaluation */
} corrected_problem;

/* The slot for an evaluation at R: the one last written at the same address (the Newton evaluates its
 * current and its trial point, two nec_point that swap on acceptance), else the older one. */
static kept_projection *slot_for(corrected_problem *pb, const double *R)
{
    int s = pb->kept[0].key == R ? 0 : pb->kept[1].key == R ? 1 : 1 - pb->latest;
    pb->latest = s;
    return pb->kept + s;
}

static int evaluate_corrected(void *ctx, const nec_options *o, const double *R, const double *P, double *F,
                              double *g, double *H)
{
    corrected_problem *pb = (corrected_problem *)ctx;
    kept_projection *kp;
    double *Hx = H;  /* the Hessian evaluated, or NULL: the first evaluation of the F_n stage's corrected Newton */
    int rc;
    (void)o;
    if (pb->first_H) {
        memcpy(H, pb->first_H, sizeof(double) * DD * DD);
        memcpy(pb->first_R, R, sizeof(pb->first_R));
        memcpy(pb->first_P, P, sizeof(pb->first_P));
        pb->first_H = NULL;
        Hx = NULL;
    }
    if (!pb->kept)
        return nec_i_corrected_evaluate(pb->n, pb->x, pb->D, pb->visible, pb->mask, R, P, pb->path, 0, F, g, Hx, NULL, NULL, NULL,
                                        NULL);
    kp = slot_for(pb, R);
    kp->valid = 0;
    kp->key = R;
    memcpy(kp->R, R, sizeof(kp->R));
    memcpy(kp->P, P, sizeof(kp->P));
    rc = nec_i_corrected_evaluate(pb->n, pb->x, pb->D, pb->visible, pb->mask, R, P, pb->path, 0, F, g, Hx, kp->terms,
                                  kp->points,
                                  &kp->info, NULL);
    kp->valid = rc == 0;
    return rc;
}

static int model_corrected(void *ctx, const nec_options *o, const double *R, const double *P, double *H)
{
    const corrected_problem *pb = (const corrected_problem *)ctx;
    double F, g[DD];
    (void)o;
    return nec_i_corrected_evaluate(pb->n, pb->x, pb->D, pb->visible, pb->mask, R, P, pb->path, 1, &F, g, H, NULL, NULL,
                                    NULL, NULL);
}

/* Input and path checks of the Newton entries; 0 or the error (out->status and message set). */
static int newton_check(int n, const int *visible, const nec_options *opt, int path, nec_result *out)
{
    int rc = nec_i_corrected_input_check(n, visible, opt, path, out->message, sizeof(out->message));
    if (!rc && (path & NEC_START_FN) && visible && !nec_i_all_visible(n, visible)) {
        snprintf(out->message, sizeof(out->message), "corrected estimator: the F_n stage needs complete tracks");
        rc = NEC_ERR_INPUT;
    }
    if (!rc && !NEC_PATH_VALID(path)) {
        snprintf(out->message, sizeof(out->message),
                 "corrected estimator: unknown path %d (0 chart, 1 kkt; + 2 for the measured start, + 4 for the F_n "
                 "stage)", path);
        rc = NEC_ERR_INPUT;
    }
    if (rc) out->status = rc;
    return rc;
}

/* The F_n stage (NEC_START_FN): F_n's Newton from (*R, *P) with the same mask and options (the decrement
 * tolerance at least NEC_FN_STAGE_RTOL), its history rows at *history; then *R, *P point at its minimum (in
 * first), *history past its rows, pb->first_H at its Hessian.  0, or its error (out set). */
static int fn_stage(corrected_problem *pb, const nec_options *opt, nec_result *first, const double **R,
                    const double **P, double **history, nec_result *out)
{
    nec_options o;
    int rc;
    if (opt) o = *opt; else nec_default_options(&o);
    if (o.decrement_rtol < NEC_FN_STAGE_RTOL) o.decrement_rtol = NEC_FN_STAGE_RTOL;
    rc = nec_i_newton_stage(pb->n, pb->x, pb->D, pb->mask, *R, *P, &o, first, *history);  /* its eigen pair is not used */
    if (rc < 0) { *out = *first; return rc; }
    *R = first->R[0];
    *P = first->p[0];
    if (*history) *history += 3 * first->history_length;
    pb->first_H = nec_i_all_finite(first->hessian, DD * DD) ? first->hessian : NULL;
    return 0;
}

/* out counts both stages (the F_n stage's iterations and history rows before the corrected Newton's); a result
 * at the first point of the corrected Newton (no step accepted: its Hessian is F_n's) gets the exact Hessian
 * there, and its eigen pair.  0, or the evaluation's error (out->status set). */
static int merge_stages(corrected_problem *pb, const nec_result *first, nec_result *out)
{
    out->iterations += first->iterations;
    out->history_length += first->history_length;
    if (memcmp(out->R, pb->first_R, sizeof(pb->first_R)) == 0 && memcmp(out->p, pb->first_P, sizeof(pb->first_P)) == 0) {
        double F, g[DD];
        int rc = nec_i_corrected_evaluate(pb->n, pb->x, pb->D, pb->visible, pb->mask, pb->first_R, pb->first_P, pb->path, 0,
                                          &F, g,
                                          out->hessian, NULL, NULL, NULL, NULL);
        if (rc) { out->status = rc; return rc; }
        out->value = F;
        memcpy(out->gradient, g, sizeof(g));
        nec_eigh(DD, out->hessian, out->eigenvalues, out->eigenvectors);
        out->eigen_valid = 1;
    }
    return 0;
}

/* The corrected problem of the Newton entries (no kept slots, no F_n stage yet). */
static void problem_init(corrected_problem *pb, int n, const double *x, const double *D, const int *visible,
                         const double *mask, int path)
{
    memset(pb, 0, sizeof(*pb));
    pb->n = n; pb->x = x; pb->D = D; pb->mask = mask; pb->path = path; pb->latest = 1;
    pb->visible = visible && !nec_i_all_visible(n, visible) ? visible : NULL;
}

/* The Newton of both entries on pb from (R0, p0): the F_n stage first when the path has NEC_START_FN, then the
 * corrected Newton (nec_i_newton), both stages counted in out (merge_stages).  Its status, or an error (< 0). */
static int corrected_stages(corrected_problem *pb, const double *R0, const double *p0, const nec_options *opt,
                            nec_result *out, double *history)
{
    nec_result first;
    const double *R = R0, *P = p0;
    int rc, status, staged = (pb->path & NEC_START_FN) != 0;
    if (staged && (rc = fn_stage(pb, opt, &first, &R, &P, &history, out)) != 0) return rc;
    status = nec_i_newton(evaluate_corrected, NEC_PATH_BASE(pb->path) == NEC_PATH_CHART ? model_corrected : NULL, pb,
                          R, P, opt, out, history);
    if (status >= 0 && staged && (rc = merge_stages(pb, &first, out)) != 0) return rc;
    return status;
}

int nec_corrected_newton_path(int n, const double *x, const double *D, const int *visible, const double *mask,
                              const double *R0, const double *p0, const nec_options *opt, int path, nec_result *out,
                              double *history)
{
    corrected_problem pb;
    int rc = newton_check(n, visible, opt, path, out);
    if (rc) return rc;
    problem_init(&pb, n, x, D, visible, mask, path);
    return corrected_stages(&pb, R0, p0, opt, out, history);
}

/* The kept slot evaluated at the returned motion (out->R, out->p bit for bit), or NULL. */
static const kept_projection *final_slot(const kept_projection *kept, const nec_result *out)
{
    int s;
    for (s = 0; s < 2; ++s) {
        const kept_projection *kp = kept + s;
        if (kp->valid && memcmp(kp->R, out->R, sizeof(kp->R)) == 0 && memcmp(kp->P, out->p, sizeof(kp->P)) == 0)
            return kp;
    }
    return NULL;
}

int nec_corrected_newton_terms(int n, const double *x, const double *D, const int *visible, const double *mask,
                               const double *R0, const double *p0, const nec_options *opt, int path, nec_result *out,
                               double *history, double *terms, double *points, nec_corrected_info *info)
{
    corrected_problem pb;
    kept_projection kept[2];
    const kept_projection *fin;
    size_t np = points ? (size_t)3 * M * n : 0;
    double *buf;
    int rc = newton_check(n, visible, opt, path, out), s, status;
    if (rc) return rc;
    problem_init(&pb, n, x, D, visible, mask, path);
    if (!(buf = (double *)malloc(sizeof(double) * 2 * ((size_t)n + np)))) { out->status = NEC_ERR_MEMORY; return NEC_ERR_MEMORY; }
    memset(kept, 0, sizeof(kept));
    for (s = 0; s < 2; ++s) {
        kept[s].terms = buf + (size_t)s * (n + np);
        kept[s].points = points ? kept[s].terms + n : NULL;
    }
    pb.kept = kept;
    status = corrected_stages(&pb, R0, p0, opt, out, history);
    if (status < 0) { free(buf); return status; }
    fin = final_slot(kept, out);
    if (fin) {
        if (terms) memcpy(terms, fin->terms, sizeof(double) * n);
        if (points) memcpy(points, fin->points, sizeof(double) * np);
        if (info) *info = fin->info;
    } else {  /* not kept (an evaluator call pattern other than nec_i_newton's): once more, without derivatives */
        double F, R[9 * (M - 1)], P[NP];
        nec_corrected_info in;
        memcpy(R, out->R, sizeof(R));
        memcpy(P, out->p, sizeof(P));
        rc = nec_i_corrected_evaluate(n, x, D, pb.visible, mask, R, P, path, 0, &F, NULL, NULL, terms, points, &in, NULL);
        if (rc) { free(buf); out->status = rc; return rc; }
        if (info) *info = in;
    }
    free(buf);
    return status;
}

int nec_corrected_newton(int n, const double *x, const double *D, const int *visible, const double *mask,
                         const double *R0, const double *p0, const nec_options *opt, nec_result *out,
                         double *history)
{
    return nec_corrected_newton_path(n, x, D, visible, mask, R0, p0, opt, NEC_PATH_CHART, out, history);
}
