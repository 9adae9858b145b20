/*
 * nec_internal.h: what nec_solver.c shares with nec_partial.c (not part of the API).
 *
 * A point's constraint list (nec_pattern) is a run-time list of view pairs: the
 * 2M-3 pairs of (4.4) for a complete track, the 2r-3 pairs of (4.4) on the visible
 * sub-sequence for a track with missing observations.  Each pair reads its
 * essential matrix, Jacobian rows and gradient accumulator from a slot of the
 * workspace (nec_ws): slot l = constraint l for complete tracks, one slot per
 * distinct pair used for partial tracks.
 */
#ifndef NEC_INTERNAL_H
#define NEC_INTERNAL_H

#include "nec_solver.h"

#define M NEC_M
#define L NEC_L
#define U NEC_U
#define DD NEC_D
#define NP (3 * (NEC_M - 1))
#define NC (3 * NEC_M - 4)
#define NE (9 * NEC_L)

/* One point's constraints: pair l = (j[l], k[l]) (global views, j < k) reads slot[l]. */
typedef struct {
    int nl;
    int j[NEC_L], k[NEC_L], slot[NEC_L];
} nec_pattern;

/* The part -2 Y^T D Y of the Hessian, summed over the points by moments: for two pair
 * slots a <= b sharing view v, m = sum_i d1 c_a c_b y_i z_i^T (3x3, row-major) with y, z
 * the points' coordinates in the other view of each pair (docs/codegen.md, "Moments").
 * side 0: v is the pair's first view j (the term d(E x_k)), side 1: its second view k. */
typedef struct {
    int a, b, v, sa, sb;
    int lo_a, hi_a, lo_b, hi_b;  /* u columns of the two slots: [6j, 6k) */
    double m[9];
} nec_moment;

/* Per-evaluation workspace over nslots pair slots. */
typedef struct {
    int nslots;
    double *e;   /* 9 per slot: E entries, column-major */
    double *JT;  /* Je_u transposed: row (9 slot + r + 3c), U columns */
    double *s;   /* 9 per slot: sum_i rho'(t_i) dt_i/de */
    double *Hu;  /* U x U: accumulated Hessian in u (upper triangle used) */
    double *Hc;  /* U x U: curvature of the essential matrices in u */
    int *mkey;   /* nslots^2: 1 + index into mom of the slot pair (a <= b), 0 = not yet used */
    nec_moment *mom;
    int nmom, capmom, oom;
    const double *D;  /* the metric blocks of the evaluation (set by the points) */
    int ntri;         /* complete tracks: the pairs (l <= q, views il, iq) sharing a view, once */
    int tri[4 * NEC_L * NEC_L][5];  /* l, q, il, iq, moment index */
} nec_ws;


nec_ws *nec_i_ws_alloc(int nslots);
void nec_i_ws_free(nec_ws *ws);
void nec_i_point_grammian(const nec_ws *ws, const nec_pattern *pt, const double *x, const double *D,
                          const double *w, double *aj, double *ak, double *b, double *G);
double nec_i_point_terms(nec_ws *ws, const nec_pattern *pt, const double *x, const double *D,
                         const double *w, int loss, double scale,
                         double *rho_out, int want_derivs);
/* gradient / hessian (either may be NULL) from ws->JT, ws->s, ws->Hu and the curvature ws->Hc. */
int nec_i_finish(const nec_ws *ws, const double *P, double *gradient, double *hessian);
/* lambda_min / lambda_max of the diagonally scaled G (nl x nl) restricted to w; ref may be NULL. */
double nec_i_masked_rcond(const double *G, int nl, const double *w, const double *ref);
void nec_i_colmajor3(const double *R, double *Rk);

/* The trust-region Newton iteration on an evaluator (value, gradient, Hessian at (R, P)). */
typedef int (*nec_i_evaluator)(void *ctx, const nec_options *o, const double *R, const double *P,
                               double *F, double *g, double *H);
int nec_i_newton(nec_i_evaluator f, void *ctx, const double *R0, const double *p0,
                 const nec_options *opt, nec_result *out, double *history);
/* Checks of nec_solve and the pixel conversion: x = K^-1 [u v 1] (0 where visible[i M + j] == 0
 * when visible is given), D_j = diag(K2^-1 K2^-T, 0).  x: n * 3M, D: 9M.  0 or an error code. */
int nec_i_from_pixels(int n, const double *K, const double *uv, const int *visible, const double *R0,
                      const double *p0, nec_result *out, double *x, double *D, double *Pn);
int nec_i_fail(nec_result *out, int code, const char *msg, int view);

#endif
