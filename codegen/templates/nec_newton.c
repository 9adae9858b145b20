/*
 * nec_newton.c: the trust-region Riemannian Newton method of nec_casadi.solvers.newton,
 * in C99.
 *
 * nec_i_newton iterates on any evaluator of (F, gradient, Hessian): the exact
 * trust-region step by eigendecomposition (More-Sorensen; the Newton step and the
 * decrement by Cholesky where H is safely positive definite and the step fits), the update along the
 * geodesic (nec_linalg.c), the decrement, step, trust-region and stall rules that
 * end in the status codes of nec_solver.h.  nec_newton runs it on nec_evaluate
 * (complete tracks or, with visible, missing observations).  Also the default
 * options and the status names.
 *
 * References: paper Section 5 (Newton), eq. 5.8-5.13.
 */
#include "nec_internal.h"
#include "nec_dense.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define NEC_STALL_RING 128
#define NEC_NOISE_RTOL 1e-11  /* newton.NOISE_RTOL: a rejected step predicting less than this x |F|: converged */
#define NEC_NOISE_FACTOR 100.0 /* newton.NOISE_FACTOR: ... or less than this x the absolute tolerance */

void nec_default_options(nec_options *opt)
{
    opt->max_iterations = 100;
    opt->decrement_rtol = 1e-13;
    opt->decrement_atol = 1e-24;
    opt->step_tol = 1e-12;
    opt->initial_radius = 0.3;
    opt->max_radius = 1.5;
    opt->eta = 1e-4;
    opt->degenerate_rtol = 1e-7;
    opt->grammian_threshold = 1e-9;
    opt->loss = NEC_LOSS_TRIVIAL;
    opt->loss_scale = 1.0;
    opt->stall_window = 20;
    opt->stall_rtol = 1e-2;
    opt->stall_radius = 0.1;
    opt->reduce = NEC_REDUCE_EACH;
    opt->model = 1;
}

const char *nec_status_name(int status)
{
    switch (status) {
    case NEC_CONVERGED_DECREMENT: return "converged_decrement";
    case NEC_CONVERGED_STEP: return "converged_step";
    case NEC_MAX_ITERATIONS: return "max_iterations";
    case NEC_TRUST_REGION_COLLAPSED: return "trust_region_collapsed";
    case NEC_NON_FINITE: return "non_finite";
    case NEC_STALLED_ILL_CONDITIONED: return "stalled_ill_conditioned";
    case NEC_ERR_INPUT: return "input_error";
    case NEC_ERR_CALIBRATION: return "calibration_error";
    case NEC_ERR_MEMORY: return "memory_error";
    case NEC_ERR_UNSUPPORTED: return "unsupported";
    default: return "unknown";
    }
}

/* ------------------------------------------------------------------ Newton */

/* Exact minimizer of g^T p + p^T H p / 2 over |p| <= radius, given H = Q diag(lam) Q^T:
 * nec_casadi.solvers.newton.trust_region_step (More-Sorensen by eigendecomposition). */
static void trust_region_step(const double *g, const double *lam, const double *Q, double radius,
                              double *p)
{
    double a[DD], y[DD], lmin = lam[0], scale = fabs(lam[DD - 1]), lo, hi, nrm;
    int i, k, it;
    if (scale < 1e-300) scale = 1e-300;
    for (k = 0; k < DD; ++k) {
        a[k] = 0.0;
        for (i = 0; i < DD; ++i) a[k] += Q[i * DD + k] * g[i];
    }
#define NORM_AT(mu, out) do { double s_ = 0.0; int q_; \
        for (q_ = 0; q_ < DD; ++q_) { double z_ = a[q_] / (lam[q_] + (mu)); s_ += z_ * z_; } \
        (out) = sqrt(s_); } while (0)
    if (lmin > 1e-14 * scale) {
        for (k = 0; k < DD; ++k) y[k] = -a[k] / lam[k];
        if (nec_i_norm(y, DD) <= radius) goto back;
    }
    lo = (lmin < 0.0 ? -lmin : 0.0) + 1e-14 * scale;
    NORM_AT(lo, nrm);
    if (nrm <= radius) { /* hard case: to the boundary along the lowest eigenvector */
        double pp = 0.0, tau;
        for (k = 0; k < DD; ++k) { y[k] = -a[k] / (lam[k] + lo); pp += y[k] * y[k]; }
        tau = radius * radius - pp;
        tau = sqrt(tau > 0.0 ? tau : 0.0);
        for (i = 0; i < DD; ++i) {
            double s = 0.0;
            for (k = 0; k < DD; ++k) s += Q[i * DD + k] * y[k];
            p[i] = s + tau * Q[i * DD];
        }
        return;
    }
    hi = lo + nec_i_norm(g, DD) / radius + scale;
    for (it = 0; it < 200; ++it) {
        double mid = 0.5 * (lo + hi);
        NORM_AT(mid, nrm);
        if (nrm > radius) lo = mid; else hi = mid;
        if (hi - lo <= 1e-13 * hi) break;
    }
    for (k = 0; k < DD; ++k) y[k] = -a[k] / (lam[k] + hi);
#undef NORM_AT
back:
    for (i = 0; i < DD; ++i) {
        double s = 0.0;
        for (k = 0; k < DD; ++k) s += Q[i * DD + k] * y[k];
        p[i] = s;
    }
}

/* The Newton step -H^-1 g and the decrement g^T H^-1 g by Cholesky, where that is enough: returns 1 when
 * H (symmetric part) is positive definite with lambda_min > rtol lambda_max for certain, by the bounds
 * lambda_max <= tr H and lambda_min = 1 / |H^-1|_2 >= 1 / |C^-1|_F^2 (H = C C^T); 0 otherwise (the
 * caller decomposes H).  Then the eigendecomposition's uses in nec_i_newton are all known without it:
 * no eigenvalue is degenerate (gflat = 0), sum |lambda| = tr H, and the trust-region step is the Newton
 * step when it fits (trust_region_step's first case); the same quantities to rounding. */
static int newton_by_cholesky(const double *H, const double *g, double rtol, double *pn, double *dec,
                              double *trace)
{
    double C[DD * DD], Ci[DD * DD], y[DD], tr = 0.0, f = 0.0, s;
    int i, j, k;
    for (i = 0; i < DD; ++i) {
        for (j = 0; j <= i; ++j) C[i * DD + j] = 0.5 * (H[i * DD + j] + H[j * DD + i]);
        tr += C[i * DD + i];
    }
    if (nec_d_chol(C, DD) != 0) return 0;
    for (j = 0; j < DD; ++j) {  /* Ci = C^-1 (lower), column by column */
        for (i = 0; i < j; ++i) Ci[i * DD + j] = 0.0;
        Ci[j * DD + j] = 1.0 / C[j * DD + j];
        for (i = j + 1; i < DD; ++i) {
            s = 0.0;
            for (k = j; k < i; ++k) s += C[i * DD + k] * Ci[k * DD + j];
            Ci[i * DD + j] = -s / C[i * DD + i];
        }
    }
    for (i = 0; i < DD * DD; ++i) f += Ci[i] * Ci[i];
    if (!(f * tr * (rtol > 1e-14 ? rtol : 1e-14) < 1.0) || !isfinite(f * tr)) return 0;
    for (i = 0; i < DD; ++i) y[i] = g[i];
    nec_d_forward(C, DD, y, 1, 1);
    *dec = 0.0;
    for (i = 0; i < DD; ++i) *dec += y[i] * y[i];
    nec_d_backward(C, DD, y);
    for (i = 0; i < DD; ++i) pn[i] = -y[i];
    *trace = tr;
    return 1;
}

typedef struct {
    double R[9 * (M - 1)], P[NP], F, g[DD], H[DD * DD];
} nec_point;

/* The loop's two iterates: on the stack up to four views (at most a few kB; no allocation per solve, which
 * a cold call pays for), allocated beyond. */
#define NEC_POINTS_ON_STACK (NEC_M <= 4)

static void release_points(nec_point *a, nec_point *b)
{
#if NEC_POINTS_ON_STACK
    (void)a; (void)b;
#else
    free(a);
    free(b);
#endif
}

typedef struct {
    int n;
    const double *x, *D, *mask;
    const int *visible;  /* NULL for complete tracks (resolved once, before the iteration) */
    nec_ws *ws;          /* complete tracks: the workspace of every evaluation */
} problem;

static int evaluate_problem(void *ctx, const nec_options *o, const double *R, const double *P, double *F,
                            double *g, double *H)
{
    const problem *pb = (const problem *)ctx;
    if (pb->ws)
        return nec_i_evaluate_complete(pb->ws, pb->n, pb->x, pb->D, pb->mask, o->loss, o->loss_scale, R, P, F, g,
                                       H, NULL);
    return nec_evaluate(pb->n, pb->x, pb->D, pb->visible, pb->mask, o->loss, o->loss_scale, R, P, F, g, H,
                        NULL);
}

static int newton_loop(nec_i_evaluator evaluate, nec_i_modeler model, void *ctx, const double *R0, const double *p0,
                       const nec_options *opt, nec_result *out, double *history, int eigen);

/* nec_newton; eigen 0: the result's eigen pair is not computed where the loop did not decompose its Hessian
 * (out->eigen_valid 0 then; the same iterates and result otherwise). */
static int newton_fn(int n, const double *x, const double *D, const int *visible, const double *mask,
                     const double *R0, const double *p0, const nec_options *opt, nec_result *out, double *history,
                     int eigen)
{
    problem pb;
    int rc;
    nec_ws_local ws_local;  /* the evaluations' workspace (nec_i_ws_open: on this stack at two views) */
    pb.n = n; pb.x = x; pb.D = D; pb.mask = mask;
    pb.visible = nec_i_all_visible(n, visible) ? NULL : visible;
    pb.ws = NULL;
    if (!pb.visible && !(pb.ws = nec_i_ws_open(&ws_local, D))) { out->status = NEC_ERR_MEMORY; return NEC_ERR_MEMORY; }
    rc = newton_loop(evaluate_problem, NULL, &pb, R0, p0, opt, out, history, eigen);
    nec_i_ws_close(pb.ws);
    return rc;
}

int nec_newton(int n, const double *x, const double *D, const int *visible, const double *mask,
               const double *R0, const double *p0, const nec_options *opt, nec_result *out, double *history)
{
    return newton_fn(n, x, D, visible, mask, R0, p0, opt, out, history, 1);
}

int nec_i_newton_stage(int n, const double *x, const double *D, const double *mask, const double *R0, const double *p0,
                       const nec_options *opt, nec_result *out, double *history)
{
    return newton_fn(n, x, D, NULL, mask, R0, p0, opt, out, history, 0);
}

int nec_i_newton(nec_i_evaluator evaluate, nec_i_modeler model, void *ctx, const double *R0, const double *p0,
                 const nec_options *opt, nec_result *out, double *history)
{
    return newton_loop(evaluate, model, ctx, R0, p0, opt, out, history, 1);
}

static int newton_loop(nec_i_evaluator evaluate, nec_i_modeler model, void *ctx, const double *R0, const double *p0,
                       const nec_options *opt, nec_result *out, double *history, int eigen)
{
    nec_options o;
#if NEC_POINTS_ON_STACK
    nec_point iterates[2];
    nec_point *cur = iterates, *nxt = iterates + 1;
#else
    nec_point *cur = (nec_point *)malloc(sizeof(nec_point));
    nec_point *nxt = (nec_point *)malloc(sizeof(nec_point));
#endif
    double *Hs;  /* the Hessian of the step's model: cur->H, or the model where cur->H is indefinite */
    double lam[DD], Q[DD * DD], a[DD], p[DD], pnewton[DD], radius, nP, tol = 0.0;
    double Fh[NEC_STALL_RING], Rh[NEC_STALL_RING]; /* last F and radius: the stall rule (newton._stalled) */
    /* eig_cur: 1 lam, Q are of cur->H, 2 cur->H was not decomposed (Cholesky) but would have been */
    int i, k, it = 0, status = NEC_MAX_ITERATIONS, rc, hl = 0, eig_cur = 0, chol;
    if (opt) o = *opt; else nec_default_options(&o);
    if (!cur || !nxt) { release_points(cur, nxt); out->status = NEC_ERR_MEMORY; return NEC_ERR_MEMORY; }
    nP = nec_i_norm(p0, NP);
    if (!(nP > 0.0) || !isfinite(nP)) {
        release_points(cur, nxt);
        out->status = NEC_ERR_INPUT;
        snprintf(out->message, sizeof(out->message), "initial motion has zero translation");
        return NEC_ERR_INPUT;
    }
    memcpy(cur->R, R0, sizeof(cur->R));
    for (i = 0; i < NP; ++i) cur->P[i] = p0[i] / nP;
    rc = evaluate(ctx, &o, cur->R, cur->P, &cur->F, cur->g, cur->H);
    if (rc) { release_points(cur, nxt); out->status = rc; return rc; }
    radius = o.initial_radius;
    for (it = 1; it <= o.max_iterations; ++it) {
        double top, dec = 0.0, gflat = 0.0, meanl = 0.0, gn, pred, actual, rho, pn, gp = 0.0, pHp = 0.0;
        gn = nec_i_norm(cur->g, DD);
        if (history) { history[3 * hl] = cur->F; history[3 * hl + 1] = gn; history[3 * hl + 2] = radius; }
        Fh[hl % NEC_STALL_RING] = cur->F;
        Rh[hl % NEC_STALL_RING] = radius;
        ++hl;
        if (!(isfinite(cur->F) && nec_i_all_finite(cur->g, DD) && nec_i_all_finite(cur->H, DD * DD))) {
            status = NEC_NON_FINITE;
            break;
        }
        Hs = cur->H;
        /* H safely positive definite: the decrement and the Newton step by Cholesky, H decomposed only
         * when the step meets the trust region (or for the result, eig_cur = 2) */
        chol = newton_by_cholesky(cur->H, cur->g, o.degenerate_rtol, pnewton, &dec, &meanl);
        if (chol) {
            eig_cur = 2;
            top = 1e-300;
        } else {
            nec_eigh(DD, cur->H, lam, Q);
            eig_cur = 1;
            top = fabs(lam[DD - 1]);
            if (top < 1e-300) top = 1e-300;
        }
        if (!chol && model && o.model && !(lam[0] > o.degenerate_rtol * top)) {  /* newton.step_hessian */
            rc = model(ctx, &o, cur->R, cur->P, nxt->H);  /* nxt->H is free until the trial evaluation below */
            if (rc) { release_points(cur, nxt); out->status = rc; return rc; }
            if (nec_i_all_finite(nxt->H, DD * DD)) {
                Hs = nxt->H;
                eig_cur = 0;  /* lam, Q now of the model */
                nec_eigh(DD, Hs, lam, Q);
                top = fabs(lam[DD - 1]);
                if (top < 1e-300) top = 1e-300;
            }
        }
        for (k = 0; k < DD && !chol; ++k) {
            a[k] = 0.0;
            for (i = 0; i < DD; ++i) a[k] += Q[i * DD + k] * cur->g[i];
            if (lam[k] > o.degenerate_rtol * top) dec += a[k] * a[k] / lam[k];
            else gflat += a[k] * a[k];
            meanl += fabs(lam[k]);
        }
        if (it == 1 && (chol || lam[0] > o.degenerate_rtol * top)) { /* newton.first_radius (H positive definite) */
            double pplus = 0.0;
            if (chol) pplus = nec_i_norm(pnewton, DD);
            else {
                for (k = 0; k < DD; ++k) pplus += (a[k] / lam[k]) * (a[k] / lam[k]);
                pplus = sqrt(pplus);
            }
            if (pplus < 1e-3 * o.initial_radius) pplus = 1e-3 * o.initial_radius;
            radius = pplus < o.initial_radius ? pplus : o.initial_radius;
            if (history) history[3 * (hl - 1) + 2] = radius;
            Rh[(hl - 1) % NEC_STALL_RING] = radius;
        }
        meanl /= DD;
        tol = o.decrement_rtol * fabs(cur->F);
        if (o.decrement_atol * meanl > tol) tol = o.decrement_atol * meanl;
        if (gn == 0.0 || (0.5 * dec <= tol && gflat <= tol * top)) {
            status = NEC_CONVERGED_DECREMENT;
            it -= 1;
            break;
        }
        if (chol && nec_i_norm(pnewton, DD) <= radius) memcpy(p, pnewton, sizeof(p));
        else {
            if (chol) {  /* the step meets the trust region: the exact step needs the decomposition */
                nec_eigh(DD, cur->H, lam, Q);
                eig_cur = 1;
            }
            trust_region_step(cur->g, lam, Q, radius, p);
        }
        for (i = 0; i < DD; ++i) {
            double hp = 0.0;
            for (k = 0; k < DD; ++k) hp += Hs[i * DD + k] * p[k];
            gp += cur->g[i] * p[i];
            pHp += p[i] * hp;
        }
        pred = -(gp + 0.5 * pHp);
        nec_i_manifold_exp(cur->R, cur->P, p, nxt->R, nxt->P);
        rc = evaluate(ctx, &o, nxt->R, nxt->P, &nxt->F, nxt->g, nxt->H);
        if (rc) { release_points(cur, nxt); out->status = rc; return rc; }
        actual = cur->F - nxt->F;
        rho = pred > 0.0 ? actual / pred : (actual >= 0.0 ? 1.0 : -1.0);
        pn = nec_i_norm(p, DD);
        if (rho < 0.25) radius = 0.25 * pn;
        else if (rho > 0.75 && pn >= 0.99 * radius) {
            radius = 2.0 * radius;
            if (radius > o.max_radius) radius = o.max_radius;
        }
        if (rho > o.eta && isfinite(nxt->F)) {
            nec_point *tmp = cur; cur = nxt; nxt = tmp;
            eig_cur = 0;
            if (pn <= o.step_tol) { status = NEC_CONVERGED_STEP; break; }
        } else if (pred > 0.0 && (pred <= NEC_NOISE_RTOL * fabs(cur->F) || pred <= NEC_NOISE_FACTOR * o.decrement_atol * meanl)) {
            /* the model's decrease is below the precision of F: converged (newton.riemannian_newton) */
            status = NEC_CONVERGED_DECREMENT;
            break;
        }
        if (o.stall_window > 0 && o.stall_window < NEC_STALL_RING && hl > o.stall_window) {
            double F_old = Fh[(hl - 1 - o.stall_window) % NEC_STALL_RING], F_new = Fh[(hl - 1) % NEC_STALL_RING];
            double rmax = 0.0;
            for (k = hl - o.stall_window; k < hl; ++k) if (Rh[k % NEC_STALL_RING] > rmax) rmax = Rh[k % NEC_STALL_RING];
            if (rmax < o.stall_radius && F_old - F_new <= o.stall_rtol * fabs(F_new)) {
                status = NEC_STALLED_ILL_CONDITIONED;
                break;
            }
        }
        if (radius < o.step_tol) {
            double lim = tol > 1e-300 ? tol : 1e-300;
            status = pred <= lim * 1e3 ? NEC_CONVERGED_STEP : NEC_TRUST_REGION_COLLAPSED;
            break;
        }
    }
    if (it > o.max_iterations) it = o.max_iterations;
    if (o.max_iterations < 1) it = 0;
    for (i = 0; i < M - 1; ++i) {
        memcpy(out->R[i], cur->R + 9 * i, 9 * sizeof(double));
        memcpy(out->p[i], cur->P + 3 * i, 3 * sizeof(double));
    }
    out->value = cur->F;
    memcpy(out->gradient, cur->g, sizeof(out->gradient));
    memcpy(out->hessian, cur->H, sizeof(out->hessian));
    out->iterations = it;
    out->status = status;
    out->history_length = hl;
    out->message[0] = '\0';
    if (eig_cur == 2 && eigen) {  /* as if decomposed at the top of the last iteration */
        nec_eigh(DD, cur->H, lam, Q);
        eig_cur = 1;
    } else if (eig_cur == 2) {
        eig_cur = 0;
    }
    out->eigen_valid = eig_cur;  /* the last decomposition, free for the caller (reselection.hessian_eigen) */
    if (eig_cur) {
        memcpy(out->eigenvalues, lam, sizeof(lam));
        memcpy(out->eigenvectors, Q, sizeof(Q));
    }
    release_points(cur, nxt);
    return status;
}
