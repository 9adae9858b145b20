/*
 * nec_corrected.c: the corrected estimator in C (nec_casadi.solvers.corrected): the reduced
 * constrained objective
 *     f(R, P) = sum_i t_i(xbar_i*(R, P)) = 4 min_{x~ on (4.4)} sum_i |x~_i - x_i|^2_D,
 * its exact Riemannian gradient and Hessian.
 * Complete tracks and the trivial loss only.
 *
 * Per point, nec_corrected_points.c gives xbar = x~ and the multipliers lambda = G^-1 bt at xbar;
 * the point's part of the exact Hessian, -4 B^T K^-1 B of its KKT system (the sensitivity of x~ to the
 * essentials), is point_hessian of nec_corrected_kkt.h (two views: nec_corrected_lanes2.h); here the
 * loop over the points, the gradient Je^T (4 sum l_e) (envelope), the Hessian's curvature_5_15(4 sum l_e)
 * and the entry points.
 *
 * Path (NEC_PATH_CHART, the default): a point whose constraints are all kept and whose triangulated
 * point passes the checks of nec_chart.c is evaluated in the chart of its 3D point (3 unknowns; no
 * passes, no KKT system) and enters the Hessian through nec_i_chart_motion; the others take the
 * KKT path (point_hessian).  NEC_PATH_KKT: every point by the KKT path.  NEC_START_MEASURED (or-ed into either):
 * a point whose passes from xbar = x settle at a strict local minimum (nec_i_measured_point) is a
 * KKT-path point without triangulation; the others as without the flag.
 *
 * The trust-region Newton on f (nec_corrected_newton*) is in nec_corrected_newton.c.
 *
 * References: paper eq. 4.3-4.7, 4.10-4.18, 5.10-5.15.
 */
#include "nec_internal.h"
#include "nec_dense.h"
#include "nec_corrected_kkt.h"
#include "nec_corrected_lanes2.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int nec_i_corrected_input_check(int n, const int *visible, const nec_options *opt, int path, char *msg, size_t len)
{
    if (n < 1) { snprintf(msg, len, "corrected estimator: need at least one point (n = %d)", n); return NEC_ERR_INPUT; }
    if (visible && !nec_i_all_visible(n, visible) && (NEC_M == 2 || NEC_PATH_BASE(path) != NEC_PATH_CHART)) {
        /* at two views a gap leaves a point no constraint, and the measured start's lanes take every point */
        snprintf(msg, len, "estimator 'corrected' %s needs complete tracks (every point in every view)",
                 NEC_M == 2 ? "at two views" : "on the KKT path");
        return NEC_ERR_INPUT;
    }
    if (opt && opt->loss != NEC_LOSS_TRIVIAL) {
        snprintf(msg, len, "estimator 'corrected' supports loss 'trivial' only");
        return NEC_ERR_INPUT;
    }
    return 0;
}

/* One evaluation's scratch: the KKT blocks and the chart accumulators (one malloc). */
typedef struct {
    kkt_scratch k;
    nec_chart ch;
} corrected_scratch;

/* model: the Gauss-Newton model in hessian instead of the exact Hessian (chart points by nec_chart.c's
 * model, measured-start points by their Gauss-Newton KKT model (the same model), the other KKT-path points
 * exact, no curvature of the essentials or the cameras: corrected_cost.model_hessian). */
int nec_i_corrected_evaluate(int n, const double *x, const double *D, const int *visible, const double *mask,
                             const double *R, const double *P, int path, int model, double *value, double *gradient,
                             double *hessian, double *terms, double *points, nec_corrected_info *info, int *chart)
{
    nec_ws_local ws_local;  /* the evaluation's workspace (nec_i_ws_open: on this stack at two views) */
    nec_ws *ws = nec_i_ws_open(&ws_local, D);
    corrected_scratch *sc = NULL;
    kkt_scratch *k = NULL;
    nec_chart *ch = NULL;
    nec_frames fr;
    double start[3 * M], xb[3 * M], lam[L], X[3], F = 0.0, gu[U];
    int i, rc = 0, want = gradient != NULL || hessian != NULL, stuck = 0, maxit = 0, singular = 0, ncharted = 0;
    int frames = 0;  /* fr computed (at the first point that needs its triangulation) */
#if NEC_M == 2
    corrected_scratch local;  /* small at two views: on the stack (no allocation per evaluation) */
    struct { double xb[6 * NEC_MEASURED_LANES], lam[NEC_MEASURED_LANES], t[NEC_MEASURED_LANES];
             int it[NEC_MEASURED_LANES], ok[NEC_MEASURED_LANES], hd[NEC_MEASURED_LANES];
             double hl[NUT][NEC_MEASURED_LANES], sl[9][NEC_MEASURED_LANES]; } lane;
#endif
    int use_chart = NEC_PATH_BASE(path) == NEC_PATH_CHART, measured = (path & NEC_START_MEASURED) != 0, level = hessian ? (model ? 3 : 2) : want ? 1 : 0;
    if (!ws) return NEC_ERR_MEMORY;
#if NEC_M == 2
    if (hessian || use_chart) sc = &local;
#else
    if ((hessian || use_chart) && !(sc = (corrected_scratch *)malloc(sizeof(corrected_scratch)))) {
        nec_i_ws_close(ws);
        return NEC_ERR_MEMORY;
    }
#endif
    if (sc && hessian) { k = &sc->k; memset(k->Hp, 0, sizeof(k->Hp)); }
    /* the chart (ch) and the camera frames (fr) are set up at the first point that takes the triangulated start:
     * with the measured start at two views usually none */
    nec_i_motion_kernels(ws, R, P, NULL, NULL);
    memset(ws->Hu, 0, sizeof(double) * U * U);
#if NEC_M == 2
    if (measured && hessian) { memset(lane.hl, 0, sizeof(lane.hl)); memset(lane.sl, 0, sizeof(lane.sl)); }
#endif
    memset(ws->s, 0, sizeof(double) * NE);
    if (visible && nec_i_all_visible(n, visible)) visible = NULL;
    for (i = 0; i < n; ++i) {
        const double *xi = x + (size_t)3 * M * i, *wi = mask + (size_t)L * i;
        double t, vis[M], xz[3 * M];
        int it, l, settled, gn, seen = M, j;
        if (visible) {  /* a point with gaps: its unseen views' x as 0, in the chart of its seen views only */
            for (j = 0, seen = 0; j < M; ++j) {
                int v = visible[(size_t)i * M + j] != 0;
                vis[j] = v ? 1.0 : 0.0;
                seen += v;
                for (l = 0; l < 3; ++l) xz[3 * j + l] = v ? xi[3 * j + l] : 0.0;
            }
            if (seen < M) xi = xz;
        }
        if (seen < 2) {  /* no constraint (4.4): no term, as the Python cost's (no block) */
            if (chart) chart[i] = 0;
            if (terms) terms[i] = 0.0;
            if (points) memset(points + (size_t)3 * M * i, 0, sizeof(xb));
            continue;
        }
#if NEC_M == 2
        int lanes = 0, measured_lane = 0;
        settled = 0;
        if (measured) {  /* the two-view passes, NEC_MEASURED_LANES points at a time */
            int p = i % NEC_MEASURED_LANES;
            if (p == 0) {
                int count = n - i < NEC_MEASURED_LANES ? n - i : NEC_MEASURED_LANES;
                /* the exact Hessian makes the second-order test of the settled points with its factorization */
                int fused = hessian && !model;
                nec_i_measured_points2(ws->e, xi, D, wi, count, lane.xb, lane.lam, lane.t, lane.it, lane.ok, !fused);
                if (hessian)
                    lanes_hessian2(ws, lane.xb, D, wi, lane.lam, lane.ok, count, model, fused, lane.hl, lane.sl, lane.hd);
            }
            lanes = hessian && lane.ok[p] && lane.hd[p];
            if ((settled = measured_lane = lane.ok[p]) != 0) {
                memcpy(xb, lane.xb + 6 * p, sizeof(xb));
                lam[0] = lane.lam[p]; t = lane.t[p]; it = lane.it[p];
            }
        }
#else
        settled = seen == M && measured && nec_i_measured_point(ws->e, xi, D, wi, xb, lam, &t, &it);
#endif
        gn = settled && model;
        if (!settled) {  /* a point with gaps always here (the chart path; gaps are refused at two views) */
            const double *vp = seen < M ? vis : NULL;  /* the seen views, or NULL: every view */
            if (!frames) { nec_i_camera_frames(R, P, D, &fr); frames = 1; }
            if (sc && use_chart && !ch) { ch = &sc->ch; nec_i_chart_setup(ch, R, P, D, level); }
            nec_i_triangulated_point(xi, vp, &fr, start, X);
            if (ch && nec_i_chart_point(ch, xi, vp, vp ? 2 * seen - 3 : L, wi, X, level, &t, xb, &it)) {
                ++ncharted;
                if (chart) chart[i] = 1;
                if (terms) terms[i] = t;
                if (points) memcpy(points + (size_t)3 * M * i, xb, sizeof(xb));
                F += t;
                continue;
            }
            if (vp) { rc = NEC_ERR_UNSUPPORTED; break; }  /* the KKT path of a point with gaps: not in this C */
            settled = nec_i_project_point(ws->e, xi, D, wi, start, xb, lam, &t, &it);
        }
        if (chart) chart[i] = 0;
        if (settled != 1) ++stuck;
        if (it > maxit) maxit = it;
        if (terms) terms[i] = t;
        if (points) memcpy(points + (size_t)3 * M * i, xb, sizeof(xb));
        F += t;
        if (settled == -1) {
            /* lost: G singular at the start, the term without derivative */
        } else if (hessian) {
#if NEC_M == 2
            if (lanes) {  /* its Hessian and its part of s added by lanes_hessian2 */
            } else if (measured_lane ? point_hessian2(ws, xb, D, wi[0], lam[0], ws->s, ws->Hu, gn) != 0
                                     : point_hessian(ws, xb, D, wi, lam, ws->s, ws->Hu, k, gn) != 0)
                ++singular;  /* point_hessian2 for a measured point its lane left, the general path for the others */
#else
            if (point_hessian(ws, xb, D, wi, lam, ws->s, ws->Hu, k, gn) != 0) ++singular;
#endif
        } else if (gradient) {
            for (l = 0; l < L; ++l) {
                int jj = PJ(l), kk = PK(l), a, c;
                double xj[3] = {xb[3 * jj], xb[3 * jj + 1], 1.0}, xk[3] = {xb[3 * kk], xb[3 * kk + 1], 1.0};
                for (a = 0; a < 3; ++a)
                    for (c = 0; c < 3; ++c) ws->s[9 * l + a + 3 * c] += 4.0 * wi[l] * lam[l] * xj[a] * xk[c];
            }
        }
    }
    if (rc) {  /* NEC_ERR_UNSUPPORTED: a point with gaps off the chart */
#if NEC_M != 2
        free(sc);
#endif
        nec_i_ws_close(ws);
        return rc;
    }
#if NEC_M == 2
    if (measured && hessian) fold_lanes2(lane.hl, lane.sl, ws->Hu, ws->s);
#endif
    if (k) {  /* the tiles of the rank updates, upper triangle */
        int a, b;
        for (a = 0; a < U; ++a)
            for (b = a; b < U; ++b) ws->Hu[a * U + b] += k->Hp[a * UP + b];
    }
    *value = singular ? NAN : F;
    if (info) { info->stuck = stuck; info->iterations = maxit; info->singular = singular; }
    if (want) {
        if (hessian) {
            memset(ws->Hc, 0, sizeof(double) * U * U);
            if (!model) nec_i_motion_kernels(ws, R, P, ws->s, ws->Hc);
        }
        if (ch && ncharted) nec_i_chart_motion(ch, R, gu, hessian ? ws->Hu : NULL, model ? NULL : ws->Hc);
        rc = nec_i_finish_with(ws, P, ch && ncharted ? gu : NULL, gradient, hessian);
    }
#if NEC_M != 2
    free(sc);
#endif
    nec_i_ws_close(ws);
    return rc;
}

int nec_corrected_evaluate_path(int n, const double *x, const double *D, const int *visible, const double *mask,
                                const double *R, const double *P, int path, double *value, double *gradient,
                                double *hessian, double *terms, double *points, nec_corrected_info *info, int *chart)
{
    char msg[160];
    int rc = nec_i_corrected_input_check(n, visible, NULL, path, msg, sizeof(msg));
    if (rc) return rc;
    if (!NEC_PATH_VALID(path)) return NEC_ERR_INPUT;
    return nec_i_corrected_evaluate(n, x, D, visible, mask, R, P, path, 0, value, gradient, hessian, terms, points, info,
                                    chart);
}

int nec_corrected_model_path(int n, const double *x, const double *D, const int *visible, const double *mask,
                             const double *R, const double *P, int path, double *hessian)
{
    char msg[160];
    double F, g[DD];
    int rc = nec_i_corrected_input_check(n, visible, NULL, path, msg, sizeof(msg));
    if (rc) return rc;
    if (NEC_PATH_BASE(path) != NEC_PATH_CHART || !NEC_PATH_VALID(path)) return NEC_ERR_INPUT;
    return nec_i_corrected_evaluate(n, x, D, visible, mask, R, P, path, 1, &F, g, hessian, NULL, NULL, NULL, NULL);
}

int nec_corrected_model(int n, const double *x, const double *D, const int *visible, const double *mask,
                        const double *R, const double *P, double *hessian)
{
    return nec_corrected_model_path(n, x, D, visible, mask, R, P, NEC_PATH_CHART, hessian);
}

int nec_corrected_evaluate(int n, const double *x, const double *D, const int *visible, const double *mask,
                           const double *R, const double *P, double *value, double *gradient, double *hessian,
                           double *terms, double *points, nec_corrected_info *info)
{
    return nec_corrected_evaluate_path(n, x, D, visible, mask, R, P, NEC_PATH_CHART, value, gradient, hessian,
                                       terms, points, info, NULL);
}
