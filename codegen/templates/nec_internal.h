/*
 * nec_internal.h: what the C files of the solver share (not part of the API).
 *
 * A point's constraint list (nec_pattern) is a run-time list of view pairs: the
 * 2M-3 pairs of (4.4) for a complete track, the 2r-3 pairs of (4.4) on the visible
 * sub-sequence for a track with missing observations.  Each pair reads its
 * essential matrix, Jacobian rows and gradient accumulator from a slot of the
 * workspace (nec_ws): slot l = constraint l for complete tracks, one slot per
 * distinct pair used for tracks with missing observations.
 *
 * Files: nec_linalg.c (3x3 helpers, sphere basis, geodesic), nec_eigen.c (nec_eigh),
 * nec_objective.c (workspace, kernels of complete tracks, nec_evaluate; the per-point terms in
 * nec_point_terms.h and nec_point_terms_m2.h), nec_assemble.c (moments, gradient and Hessian),
 * nec_newton.c, nec_select.c and nec_select_noise.c (the two selection rules, what they share in
 * nec_select.h; the epipoles' uncertainty in nec_noise_forms.c), nec_pixels.c (nec_solve),
 * nec_composed_jets.c (E_jk of any span), nec_visibility.c (missing observations: the visible != NULL
 * branch of the API), nec_triangulation.c, nec_corrected_points.c and nec_measured_lanes2.c, nec_chart.c
 * and nec_chart_motion.c, nec_corrected.c (nec_corrected_kkt.h, nec_corrected_lanes2.h),
 * nec_corrected_newton.c (the corrected estimator), nec_initialize.c (nec_init_svd.h), nec_rotation_only.c,
 * nec_pair_scores.c (nec_pair_residuals.h, nec_pair_lstsq.h) and nec_estimate.c.  Those concept headers
 * hold static code, included by the files named with them (its loops stay in their callers' translation
 * units: the library is built without LTO).
 */
#ifndef NEC_INTERNAL_H
#define NEC_INTERNAL_H

#include "nec_solver.h"

#include <stddef.h>

#define M NEC_M
#define L NEC_L
#define U NEC_U
#define DD NEC_D
#define NP (3 * (NEC_M - 1))
#define NC (3 * NEC_M - 4)
#define NE (9 * NEC_L)

/* constraint l of (4.4) in the order of (4.8): l = 2j -> (j, j+1), l = 2j+1 -> (j, j+2) */
#define PJ(l) ((l) / 2)
#define PK(l) ((l) / 2 + 1 + ((l) & 1))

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

/* The distinct view pairs used by the points of a visibility pattern (one workspace slot each). */
typedef struct {
    int np;                  /* distinct pairs used (slots) */
    int j[NEC_M * NEC_M], k[NEC_M * NEC_M];  /* slot -> pair */
    int slot[NEC_M * NEC_M]; /* j * M + k -> slot, or -1 */
    int maxspan;
} nec_pair_table;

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
    const double *D;  /* the metric blocks of the evaluation (given to nec_i_ws_alloc) */
    int ntri;         /* complete tracks: the pairs (l <= q, views il, iq) sharing a view, once */
    int tri[4 * NEC_L * NEC_L][5];  /* l, q, il, iq, moment index */
} nec_ws;

/* nec_linalg.c */
/* Orthonormal V (NP x NC, row-major) with V^T P = 0 (5.7). */
void nec_i_sphere_basis(const double *P, double *V);
/* (Rn, Pn) = the geodesic (5.8)-(5.9) from (R, P) along the tangent vector delta (DD). */
void nec_i_manifold_exp(const double *R, const double *P, const double *delta, double *Rn, double *Pn);
/* nec_corrected.c for nec_corrected_newton.c: one evaluation of the corrected objective (model: the
 * Gauss-Newton model in hessian; chart: which points took the chart path, or NULL) and the checks of
 * its entries (0 or NEC_ERR_INPUT with the message in msg). */
int nec_i_corrected_evaluate(int n, const double *x, const double *D, const int *visible, const double *mask,
                             const double *R, const double *P, int path, int model, double *value, double *gradient,
                             double *hessian, double *terms, double *points, nec_corrected_info *info, int *chart);
int nec_i_corrected_input_check(int n, const int *visible, const nec_options *opt, int path, char *msg, size_t len);
/* E = exp(hat(w)) by Rodrigues' formula (geometry.so3_exp), row-major. */
void nec_i_so3_exp(const double *w, double *E);
void nec_i_mat3_mul(const double *A, const double *B, double *C);  /* C = A B, 3x3 row-major */
void nec_i_cross3(const double *a, const double *b, double *c);     /* c = a x b */
double nec_i_norm(const double *v, int n);
int nec_i_all_finite(const double *v, int n);
void nec_i_colmajor3(const double *R, double *Rk);

/* nec_objective.c (the per-point terms: nec_point_terms.h) */
nec_ws *nec_i_ws_alloc(int nslots, const double *D);
void nec_i_ws_free(nec_ws *ws);
/* The doubles of a workspace over nslots slots (nec_i_ws_alloc's, or in a nec_ws_local). */
#define NEC_WS_DOUBLES(nslots) ((size_t)9 * ((nslots) > 0 ? (nslots) : 1) * (2 + U) + 2 * U * U)
/* The workspace of a complete track's L slots for one call: held in the caller's nec_ws_local (on its stack)
 * at two views, where it is a few kB (no allocation per call), allocated beyond.  nec_i_ws_open: the
 * workspace, NULL when out of memory (M > 2 only); nec_i_ws_close releases it (NULL: nothing). */
typedef struct {
#if NEC_M == 2
    nec_ws ws;
    double mem[NEC_WS_DOUBLES(L)];
    int key[L * L];
#else
    char unused;
#endif
} nec_ws_local;
nec_ws *nec_i_ws_open(nec_ws_local *local, const double *D);
void nec_i_ws_close(nec_ws *ws);
/* nec_evaluate of complete tracks in a workspace of nec_i_ws_alloc(L, D) reused across the calls (the
 * same D), reset here: nec_newton's evaluations without an allocation each. */
int nec_i_evaluate_complete(nec_ws *ws, int n, const double *x, const double *D, const double *mask, int loss,
                            double loss_scale, const double *R, const double *P, double *value, double *gradient,
                            double *hessian, double *terms);
void nec_i_full_pattern(nec_pattern *pt);
/* Complete tracks: e and JT, or (s given) Hc += the curvature H_u(s), by the CasADi kernels. */
void nec_i_motion_kernels(nec_ws *ws, const double *R, const double *P, const double *s, double *Hc);
void nec_i_point_grammian(const nec_ws *ws, const nec_pattern *pt, const double *x, const double *D,
                          const double *w, double *aj, double *ak, double *b, double *G);
/* The same for a complete track (the 2M-3 pairs of (4.4), slot l = constraint l), pairs known at compile time. */
void nec_i_point_grammian_full(const nec_ws *ws, const double *x, const double *D, const double *w, double *aj,
                               double *ak, double *b, double *G);
double nec_i_point_terms(nec_ws *ws, const nec_pattern *pt, const double *x, const double *D,
                         const double *w, int loss, double scale,
                         double *rho_out, int want_derivs);

/* nec_assemble.c */
/* The moment of slots a <= b (pairs (ja, ka), (jb, kb)) at view v on sides (sa, sb), created on
 * first use; NULL when out of memory (ws->oom is set). */
double *nec_i_moment_of(nec_ws *ws, int a, int b, int ja, int ka, int jb, int kb, int v, int sa, int sb);
/* gradient / hessian (either may be NULL) from ws->JT, ws->s, ws->Hu and the curvature ws->Hc. */
int nec_i_finish(const nec_ws *ws, const double *P, double *gradient, double *hessian);

/* nec_eigen.c: lambda_min and lambda_max of the symmetric n x n a (row-major, overwritten), n <= L;
 * psd != 0 when a is known positive semi-definite (its range is then read from the diagonal). */
void nec_i_extreme_eigenvalues(int n, double *a, int psd, double *lmin, double *lmax);

/* nec_select.c */
/* lambda_min / lambda_max of the diagonally scaled G (nl x nl) restricted to w; ref may be NULL. */
double nec_i_masked_rcond(const double *G, int nl, const double *w, const double *ref);
/* 1 when visible is NULL or every entry of visible (n * M) is nonzero: the complete-track path. */
int nec_i_all_visible(int n, const int *visible);
/* nec_noise_forms.c: nec_noise_forms without the checks of its pairs (0 or NEC_ERR_MEMORY). */
int nec_i_noise_forms(int np, const int *js, const int *ks, const double *R, const double *P, const double *D,
                      const double *cov, double *forms);

/* nec_newton.c: the trust-region Newton iteration on an evaluator (value, gradient, Hessian at (R, P)). */
typedef int (*nec_i_evaluator)(void *ctx, const nec_options *o, const double *R, const double *P,
                               double *F, double *g, double *H);
/* A positive semi-definite model of the Hessian at (R, P) (DD x DD, row-major), for the steps where the
 * exact one is indefinite (NULL: none; solvers/newton.py step_hessian). */
typedef int (*nec_i_modeler)(void *ctx, const nec_options *o, const double *R, const double *P, double *H);
int nec_i_newton(nec_i_evaluator f, nec_i_modeler model, void *ctx, const double *R0, const double *p0,
                 const nec_options *opt, nec_result *out, double *history);
/* nec_newton of complete tracks without the result's eigen pair where the loop did not decompose the Hessian
 * (eigen_valid 0 then; the same iterates and result): the F_n stage of nec_corrected_newton.c (NEC_START_FN). */
int nec_i_newton_stage(int n, const double *x, const double *D, const double *mask, const double *R0, const double *p0,
                       const nec_options *opt, nec_result *out, double *history);

/* nec_pixels.c: checks of nec_solve and the pixel conversion: x = K^-1 [u v 1] (0 where
 * visible[i M + j] == 0 when visible is given), D_j = diag(K2^-1 K2^-T, 0).  x: n * 3M, D: 9M.
 * 0 or an error code. */
int nec_i_from_pixels(int n, const double *K, const double *uv, const int *visible, const double *R0,
                      const double *p0, nec_result *out, double *x, double *D, double *Pn);
int nec_i_fail(nec_result *out, int code, const char *msg, int view);

/* nec_visibility.c: tracks with missing observations (visible != NULL, not all visible). */
/* A point's pattern: (4.4) on its visible sub-sequence; slots from tab (-1 when tab is NULL). */
void nec_i_point_pattern(const int *vis, const nec_pair_table *tab, nec_pattern *pt);
/* The distinct pairs used by the n points. */
void nec_i_build_table(int n, const int *visible, nec_pair_table *tab);
/* e, JT or (with s) Hc += curvature for every slot of the table; 0 or NEC_ERR_MEMORY. */
int nec_i_pair_kernels(nec_ws *ws, const nec_pair_table *tab, const double *R, const double *P, const double *s,
                       double *Hc);
/* nec_evaluate for visible != NULL. */
int nec_i_evaluate_visible(int n, const double *x, const double *D, const int *visible, const double *mask,
                           int loss, double loss_scale, const double *R, const double *P, double *value,
                           double *gradient, double *hessian, double *terms);

/* nec_composed_jets.c: e, J (9 x 6 span) and, with s, the Hessian of s^T e of the composed E_jk
 * (layout of nec_essential_jets); work: 24 jets of N = 6 (k - j), 24 (1 + N + N^2) doubles. */
void nec_i_composed_jets(int j, int k, const double *R, const double *P, const double *s, double *e,
                         double *J, double *H, double *work);

/* nec_linalg.c: the pivoted LU of the KKT systems (nec_corrected_kkt.h). */
int nec_i_lu(double *A, int n, int *piv);  /* partial pivoting, in place; -1 when singular */
void nec_i_lu_solve(const double *A, int n, const int *piv, double *b, int ncol);
/* nec_triangulation.c: the cameras' frames and the optimally triangulated point (the corrected points' start). */
/* Poses relative to view 0 (Rs, ps), metric factors C_j (C_j^T C_j = D_j2^-1, upper 2x2 row-major) and
 * Kmeas_j R_j, Kmeas_j p_j (Kmeas_j = diag(C_j, 1): the metric units of the reprojection error), these two
 * by entry then view (KR[(3 a + b) M + j], Kp[a M + j]). */
typedef struct {
    double Rs[9 * NEC_M], ps[3 * NEC_M], C2[4 * NEC_M], KR[9 * NEC_M], Kp[3 * NEC_M];
    double RsT[9 * NEC_M], psT[3 * NEC_M];  /* Rs, ps by entry then view (RsT[(3 a + b) M + j]) */
} nec_frames;
void nec_i_camera_frames(const double *R, const double *P, const double *D, nec_frames *fr);
/* The projections (3M) of the optimally triangulated point (DLT + Levenberg-Marquardt). */
void nec_i_triangulated_start(const double *x, const nec_frames *fr, double *start);
/* The same, with the 3D point X (3, view 0's frame) also returned; vis (M factors, 1 seen, 0 not; NULL: every
 * view seen): a point with gaps triangulated from its seen views (its unseen views' x must be 0, their start
 * entries are 0, as the Python corrected cost's X of an unseen view). */
void nec_i_triangulated_point(const double *x, const double *vis, const nec_frames *fr, double *start, double *X);
/* nec_corrected_points.c: the corrected points of one point.  One correction pass at xbar (complete track,
 * e of the L constraints); returns t. */
double nec_i_correction_pass(const double *e, const double *x, const double *xbar, const double *D, const double *w,
                             double *aj, double *ak, double *G, double *alpha, double *xt);
/* The correction iterated from start: xbar, multipliers alpha, term t; 1 when settled, 0 when
 * stuck (the start kept), -1 when lost (G singular at the start: its distance, no derivative). */
int nec_i_project_point(const double *e, const double *x, const double *D, const double *w, const double *start,
                        double *xbar, double *alpha, double *t, int *iterations);
/* The correction iterated from xbar = x (NEC_START_MEASURED): 1 when it settled at a strict local minimum
 * (xbar, alpha, t, iterations as nec_i_project_point), else 0 (the caller takes the triangulated start). */
int nec_i_measured_point(const double *e, const double *x, const double *D, const double *w, double *xbar,
                         double *alpha, double *t, int *iterations);
#if NEC_M == 2
/* nec_measured_lanes2.c: nec_i_measured_point for up to NEC_MEASURED_LANES consecutive points (x, w, xbar of
 * point p at 6 p, p); check 0: ok is "settled", the second-order test left to the caller (lanes_hessian2 of nec_corrected_lanes2.h). */
#define NEC_MEASURED_LANES 8
/* The lane loops (nec_measured_lanes2.c, lanes_hessian2) select with a ? b : c where an arm holds a division or
 * a comparison of a lane that may be NaN, and keep a lane's state with s[p] = c ? v : s[p], which gcc turns into
 * a conditional store.  gcc if-converts such a loop, and so vectorizes it, only where the target masks (AVX-512;
 * AVX2 masks the stores but not the arithmetic) or where it may assume no trap and write a location the source
 * writes conditionally: without AVX-512 (AVX2; SSE2, the portable -O3 build) the loops stayed scalar.  Both
 * assumptions hold here: no trap handler is ever installed, and the conditionally stored arrays are the lanes'
 * own (on the caller's stack, seen by no other thread).  The same numbers either way (benchmarks/compare_c_bits.py:
 * the same bits); the speed: benchmarks/bench_isa_builds.py.  Clang assumes no traps by default. */
#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 10
#define NEC_LANE_MATH_BEGIN \
    _Pragma("GCC push_options") _Pragma("GCC optimize(\"no-trapping-math\", \"allow-store-data-races\")")
#define NEC_LANE_MATH_END _Pragma("GCC pop_options")
#else
#define NEC_LANE_MATH_BEGIN
#define NEC_LANE_MATH_END
#endif
void nec_i_measured_points2(const double *e, const double *x, const double *D, const double *w, int count,
                            double *xbar, double *alpha, double *t, int *iterations, int *ok, int check);
#endif
/* A valid path argument of the corrected entries (NEC_PATH_* or-ed with NEC_START_MEASURED, NEC_START_FN or not). */
#define NEC_PATH_BASE(p) ((p) & ~(NEC_START_MEASURED | NEC_START_FN))
#define NEC_PATH_VALID(p) (NEC_PATH_BASE(p) == NEC_PATH_CHART || NEC_PATH_BASE(p) == NEC_PATH_KKT)

/* nec_chart.c: the chart evaluation of a fully constrained point (docs/codegen.md, "The chart
 * evaluation").  One view's chain through h_k at the chart centre (row-major 3x3s). */
typedef struct {
    double h[3], Jc[9], gh[3], Hh[9], HJ[9];
} nec_chart_view;
/* The same of every view at once, by entry then view (the views are the vector lanes), and each view's t. */
typedef struct {
    double h[3][NEC_M], Jc[9][NEC_M], gh[3][NEC_M], Hh[9][NEC_M], HJ[9][NEC_M], t[NEC_M];
} nec_chart_views;
/* Scratch and accumulators of one evaluation; a = the cameras of views 0..M-1. */
typedef struct {
    double a[12 * NEC_M];                    /* vec(A_k) column-major, b_k; view 0: (I, 0) */
    double W[4 * NEC_M];                     /* D_k2^-1, column-major */
    double RT[27 * (NEC_M - 1)];             /* per camera k >= 1: vec(A_k hat(e_i)), i = 0..2 */
    double Ja[12 * (NEC_M - 1) * NEC_U];     /* da/du: row 12 (k-1) + e, NEC_U columns */
    double ga[12 * (NEC_M - 1)];             /* s_a = sum over chart points of g_a */
    double Haa[36 * (NEC_M - 1)];            /* H6_k = T6_k^T (sum of H_aa) T6_k (6 x 6, upper): Haa[(6 p + q) (M-1) + k-1] */
    double RTT[27 * (NEC_M - 1)], B6T[18 * (NEC_M - 1)];  /* RT by entry then camera; one point's B6 likewise */
    double S6[NEC_U * NEC_U];                /* sum of F6 F6^T (upper triangle) */
    double F6[3 * NEC_U];                    /* one point's F6 by columns (3 x NEC_U) */
    double Jphi[NEC_U * NEC_U], Y[NEC_U * (NEC_U + 12)];
    double aT[12][NEC_M], WT[4][NEC_M];      /* a and W by entry then view (the lanes of the chains) */
    nec_chart_views va, vb;                  /* the chains at the accepted and at the trial point */
    int derivs;
} nec_chart;
/* nec_chart_motion.c: the cameras, W_k and (derivs) Ja at (R, P); accumulators cleared. */
void nec_i_chart_setup(nec_chart *ch, const double *R, const double *P, const double *D, int derivs);
/* One point (x: 3M, w: its mask, X: its triangulated 3D point in view 0's frame): 1 when it takes the
 * chart (t, xb (3M) set; want 1: s_a, want 2: also sum H_aa and S6 accumulated, want 3: the same for
 * the Gauss-Newton model), 0 when it takes the KKT path.  *steps: the polish steps accepted.  vis (M factors,
 * 1 seen, 0 not; NULL: every view) and nc (its constraints, 2r - 3 for r seen views: the first nc of w must be
 * 1): a point with gaps in the chart of its seen views (an unseen view's xb 0). */
int nec_i_chart_point(nec_chart *ch, const double *x, const double *vis, int nc, const double *w, const double *X,
                      int want, double *t, double *xb, int *steps);
/* nec_chart_motion.c: gu = Ja^T s_a (U); with Hu: Hu (upper) += Ja^T (sum H_red) Ja, Hc (full, unless
 * NULL) += the curvature of s_a^T a(u). */
void nec_i_chart_motion(nec_chart *ch, const double *R, double *gu, double *Hu, double *Hc);
/* nec_i_finish with gu_extra (U, may be NULL) added to the u-gradient JT^T s. */
int nec_i_finish_with(const nec_ws *ws, const double *P, const double *gu_extra, double *gradient, double *hessian);

/* The median of the finite v[0..n) as numpy.median (v reordered in place) and the k-th smallest of a[0..n)
 * (Wirth's selection, a reordered); both nec_linalg.c. */
double nec_i_median(double *v, int n);
double nec_i_kth_smallest(double *a, int n, int k);

/* The 2 x 2 normal equations of l2 x2 = R l1 x1 + p (initialization.triangulate_depths_stack):
 * s = (a11, a12, a22, b1, b2) of [a11 a12; a12 a22] (l1, l2) = (b1, b2); shared by nec_initialize.c and
 * nec_estimate.c (the same expressions in the same order as the numpy). */
static inline void nec_i_depth_system(const double *R, const double *p, const double *x1, const double *x2,
                                      double *s)
{
    double Rx[3];
    int r;
    for (r = 0; r < 3; ++r) Rx[r] = R[3 * r] * x1[0] + R[3 * r + 1] * x1[1] + R[3 * r + 2] * x1[2];
    s[0] = Rx[0] * Rx[0] + Rx[1] * Rx[1] + Rx[2] * Rx[2];
    s[1] = -(Rx[0] * x2[0] + Rx[1] * x2[1] + Rx[2] * x2[2]);
    s[2] = x2[0] * x2[0] + x2[1] * x2[1] + x2[2] * x2[2];
    s[3] = -(Rx[0] * p[0] + Rx[1] * p[1] + Rx[2] * p[2]);
    s[4] = x2[0] * p[0] + x2[1] * p[1] + x2[2] * p[2];
}

#endif
