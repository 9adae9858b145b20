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
 * References: paper eq. 4.3-4.4, Section 5.
 */
#include "nec_internal.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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
    kept_projection *kept;  /* two slots (NULL: nec_corrected_newton_path keeps nothing) */
    int latest;             /* the slot written last */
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
    int rc;
    (void)o;
    if (!pb->kept)
        return nec_i_corrected_evaluate(pb->n, pb->x, pb->D, pb->mask, R, P, pb->path, 0, F, g, H, NULL, NULL, NULL, NULL);
    kp = slot_for(pb, R);
    kp->valid = 0;
    kp->key = R;
    memcpy(kp->R, R, sizeof(kp->R));
    memcpy(kp->P, P, sizeof(kp->P));
    rc = nec_i_corrected_evaluate(pb->n, pb->x, pb->D, pb->mask, R, P, pb->path, 0, F, g, H, kp->terms, kp->points,
                            &kp->info, NULL);
    kp->valid = rc == 0;
    return rc;
}

static int model_corrected(void *ctx, const nec_options *o, const double *R, const double *P, double *H)
{
    const corrected_problem *pb = (const corrected_problem *)ctx;
    double F, g[DD];
    (void)o;
    return nec_i_corrected_evaluate(pb->n, pb->x, pb->D, pb->mask, R, P, pb->path, 1, &F, g, H, NULL, NULL, NULL, NULL);
}

/* Input and path checks of the Newton entries; 0 or the error (out->status and message set). */
static int newton_check(int n, const int *visible, const nec_options *opt, int path, nec_result *out)
{
    int rc = nec_i_corrected_input_check(n, visible, opt, out->message, sizeof(out->message));
    if (!rc && !NEC_PATH_VALID(path)) {
        snprintf(out->message, sizeof(out->message),
                 "corrected estimator: unknown path %d (0 chart, 1 kkt; + 2 for the measured start)", path);
        rc = NEC_ERR_INPUT;
    }
    if (rc) out->status = rc;
    return rc;
}

int nec_corrected_newton_path(int n, const double *x, const double *D, const int *visible, const double *mask,
                              const double *R0, const double *p0, const nec_options *opt, int path, nec_result *out,
                              double *history)
{
    corrected_problem pb;
    int rc = newton_check(n, visible, opt, path, out);
    if (rc) return rc;
    pb.n = n; pb.x = x; pb.D = D; pb.mask = mask; pb.path = path; pb.kept = NULL; pb.latest = 1;
    return nec_i_newton(evaluate_corrected, NEC_PATH_BASE(path) == NEC_PATH_CHART ? model_corrected : NULL, &pb, R0, p0, opt, out,
                        history);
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
    if (!(buf = (double *)malloc(sizeof(double) * 2 * ((size_t)n + np)))) { out->status = NEC_ERR_MEMORY; return NEC_ERR_MEMORY; }
    memset(kept, 0, sizeof(kept));
    for (s = 0; s < 2; ++s) {
        kept[s].terms = buf + (size_t)s * (n + np);
        kept[s].points = points ? kept[s].terms + n : NULL;
    }
    pb.n = n; pb.x = x; pb.D = D; pb.mask = mask; pb.path = path; pb.kept = kept; pb.latest = 1;
    status = nec_i_newton(evaluate_corrected, NEC_PATH_BASE(path) == NEC_PATH_CHART ? model_corrected : NULL, &pb, R0, p0, opt, out,
                          history);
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
        rc = nec_i_corrected_evaluate(n, x, D, mask, R, P, path, 0, &F, NULL, NULL, terms, points, &in, NULL);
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
