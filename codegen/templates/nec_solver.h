/*
 * nec_solver.h: motion estimation from m views by the normalized epipolar
 * constraint F_n (Ma, Vidal, Hsu, Sastry 2001, eq. 4.18), minimized by a
 * Riemannian Newton method with a trust region on SO(3)^(m-1) x S^(3m-4).
 *
 * C99, standard library and libm only.  The number of views NEC_M is fixed at
 * generation time (nec_config.h); the number of points n is a run-time
 * argument and the code size does not depend on it.
 *
 * Conventions
 *   - motion i (0-based, i = 0..m-2) maps frame i to frame i+1:
 *     q_{i+1} = R_i q_i + p_i (the paper's R_{i+1,i}, p_{i+1,i});
 *   - rotations are 3x3 row-major (9 doubles each), translations 3 doubles;
 *   - the stacked translation P = [p_0; ...; p_{m-2}] has unit norm on output
 *     (the overall scale is not observable);
 *   - K of view j is 3x3 row-major, upper triangular [[fx,s,cx],[0,fy,cy],[0,0,1]];
 *   - pixel coordinates of point i: uv[i*2m + 2j], uv[i*2m + 2j + 1] for view j;
 *   - tangent coordinates delta = (omega_0, ..., omega_{m-2}, c) with
 *     R_i <- R_i exp(hat(omega_i)) and P <- sphere geodesic along V c, V the
 *     Householder basis of P's orthogonal complement (nec_casadi.solvers.manifold);
 *     gradient and Hessian are given in these coordinates (NEC_D = 6m-7).
 *   - visibility: visible is NULL (every view sees every point: the fast path of
 *     complete tracks) or n * NEC_M ints, visible[i * NEC_M + j] != 0 when view j
 *     sees point i (see "Missing observations" below);
 *   - masks: n * NEC_L doubles; point i seen in views v_0 < ... < v_{r-1} uses its
 *     first 2r-3 entries, for the pairs of (4.4) on that sub-sequence in the order of
 *     nec_casadi.objective.constraints.constraint_pairs(r) (l = 2a: (v_a, v_{a+1}),
 *     l = 2a+1: (v_a, v_{a+2})); the rest are ignored.  For a complete track these
 *     are the 2m-3 constraints of (4.4) in the order of (4.8).
 *
 * Status codes (>= 0, nec_casadi.status.Status; the NEC_<NAME> defines below):
 *   0 converged_decrement, 1 converged_step, 2 max_iterations,
 *   3 trust_region_collapsed, 4 non_finite, 5 stalled_ill_conditioned.
 * Error codes (< 0): see NEC_ERR_*; nec_result.message says what was wrong.
 */
#ifndef NEC_SOLVER_H
#define NEC_SOLVER_H

#include "nec_config.h"

#ifdef __cplusplus
extern "C" {
#endif

#define NEC_CONVERGED_DECREMENT 0
#define NEC_CONVERGED_STEP 1
#define NEC_MAX_ITERATIONS 2
#define NEC_TRUST_REGION_COLLAPSED 3
#define NEC_NON_FINITE 4
#define NEC_STALLED_ILL_CONDITIONED 5

#define NEC_ERR_INPUT (-1)       /* bad counts, NaN / inf, not a rotation, zero translation,
                                    fewer constraints than the NEC_D unknowns */
#define NEC_ERR_CALIBRATION (-2) /* singular or non-upper-triangular K */
#define NEC_ERR_MEMORY (-3)      /* malloc failed */
#define NEC_ERR_UNSUPPORTED (-4) /* the corrected estimator at a point with gaps that must take the KKT path (a
                                    reduced constraint set, or a failed chart check): not in this C; the caller
                                    runs the Python (nec_casadi.solvers.corrected) */

/* Loss applied to each point's term t_i (nec_casadi.backends.casadi_vm): rho(t) summed. */
#define NEC_LOSS_TRIVIAL 0
#define NEC_LOSS_HUBER 1
#define NEC_LOSS_CAUCHY 2

/* What nec_select_constraints does with a point whose Grammian is singular. */
#define NEC_REDUCE_NONE 0 /* leave it out */
#define NEC_REDUCE_EACH 1 /* keep a greedy independent subset of its constraints (the default) */

/* Stopping rules and trust-region parameters (defaults of nec_casadi.solvers.newton.NewtonOptions). */
typedef struct {
    int max_iterations;     /* 100 */
    double decrement_rtol;  /* 1e-13: predicted decrease <= rtol * F */
    double decrement_atol;  /* 1e-24: ... or <= atol * mean |Hessian eigenvalue| */
    double step_tol;        /* 1e-12: step norm */
    double initial_radius;  /* 0.3 */
    double max_radius;      /* 1.5 */
    double eta;             /* 1e-4: accept a step when actual/predicted > eta */
    double degenerate_rtol; /* 1e-7: eigenvalue below rtol * max is a flat direction */
    double grammian_threshold; /* 1e-9: reciprocal condition of the scaled Grammian (nec_solve only) */
    int loss;               /* NEC_LOSS_TRIVIAL */
    double loss_scale;      /* 1.0 */
    int stall_window;       /* 20: iterations over which progress is judged */
    double stall_rtol;      /* 1e-2: stalled when F fell by less than this fraction in the window */
    double stall_radius;    /* 0.1: ... while the trust region stayed below this radius */
    int reduce;             /* NEC_REDUCE_EACH: what nec_solve's selection does with a singular point */
    int model;              /* 1: step on the cost's positive semi-definite model where H is indefinite */
} nec_options;

typedef struct {
    double R[NEC_M - 1][9];   /* rotations, row-major */
    double p[NEC_M - 1][3];   /* translations, unit stacked norm */
    double value;             /* F_n at the result */
    double gradient[NEC_D];   /* Riemannian gradient (tangent coordinates) */
    double hessian[NEC_D * NEC_D]; /* exact Riemannian Hessian, row-major */
    int iterations;
    int status;               /* NEC_CONVERGED_* ... or NEC_ERR_* */
    int history_length;       /* entries written to the history buffer, if any */
    int points_used;          /* points with at least one constraint (nec_solve) */
    int points_left_out;      /* points with a singular Grammian, left out */
    int points_reduced;       /* points using a reduced constraint set */
    int degenerate_configuration; /* 1 when most points had a singular Grammian */
    char message[160];        /* what went wrong, for error codes */
    int eigen_valid;          /* 1: eigenvalues/eigenvectors are those of `hessian` (the Newton's last eigh) */
    double eigenvalues[NEC_D];    /* ascending, of the symmetrized hessian (nec_eigh), when eigen_valid */
    double eigenvectors[NEC_D * NEC_D]; /* row-major, eigenvectors as columns, when eigen_valid */
} nec_result;

/* Defaults of nec_casadi.solvers.newton.NewtonOptions. */
void nec_default_options(nec_options *opt);

/* Name of a status or error code ("converged_decrement", ..., "input_error"). */
const char *nec_status_name(int status);

/*
 * The whole pipeline from pixels: calibrated points x = K^-1 [u v 1], pixel
 * noise metric D_j = diag(K2^-1 K2^-T, 0) (nec_casadi.data.tracks.noise_metric
 * "pixel"), per-point constraint masks chosen at the initial motion by
 * nec_select_constraints with opt->reduce (default: reduce each singular point), then
 * Riemannian Newton.
 * K: NEC_M * 9, uv: n * 2 * NEC_M, visible: NULL or n * NEC_M, R0: (NEC_M-1) * 9,
 * p0: (NEC_M-1) * 3.  uv entries of unseen views are not read (may be NaN); seen
 * ones must be finite.  Points seen in fewer than 2 views are counted in
 * points_left_out; it is an input error when no point is seen twice, or when the
 * points give (or the selection keeps) fewer constraints than the NEC_D unknowns.
 * opt may be NULL (defaults).  Returns the status (>= 0) or an error code (< 0).
 */
int nec_solve(int n, const double *K, const double *uv, const int *visible, const double *R0,
              const double *p0, const nec_options *opt, nec_result *out);

/*
 * Lower level: fixed calibrated points x (n * 3 * NEC_M, point-major, view
 * blocks of 3; entries of unseen views are not read), metric blocks D
 * (NEC_M * 9, row-major), visible (NULL or n * NEC_M) and masks (n * NEC_L) as
 * in the conventions above.
 *
 * Missing observations.  A point seen in views v_0 < ... < v_{r-1} with r >= 2
 * uses (4.4) on that visible sub-sequence (nec_casadi.objective.visibility): the
 * pairs (v_a, v_{a+1}) and (v_a, v_{a+2}), 2r-3 constraints.  Points with r < 2
 * contribute nothing (their term is 0).  E_jk of a pair that skips views is
 * composed exactly from the consecutive motions: E_jk = R_kj^T hat(p_kj),
 * R_kj = R_{k-1}...R_j.  A visible array with every entry nonzero takes the
 * complete-track path, as NULL does (same results).
 */

/* F_n value, gradient (NEC_D) and Hessian (NEC_D^2, row-major) at (R, P);
 * any of gradient, hessian, terms (n, unweighted t_i) may be NULL.
 * Returns 0, or NEC_ERR_MEMORY. */
int nec_evaluate(int n, const double *x, const double *D, const int *visible, const double *mask, int loss,
                 double loss_scale, const double *R, const double *P, double *value,
                 double *gradient, double *hessian, double *terms);

/* Riemannian Newton from (R0, p0) (p0 is normalized first).  history, if not
 * NULL, receives up to 3 * max_iterations doubles (F, |g|, radius) per iteration. */
int nec_newton(int n, const double *x, const double *D, const int *visible, const double *mask,
               const double *R0, const double *p0, const nec_options *opt, nec_result *out, double *history);

/*
 * The corrected estimator (nec_casadi.solvers.corrected; docs/codegen.md, "The corrected
 * estimator"): the reduced constrained objective
 *     f(R, P) = sum_i t_i = 4 min_{x~ on (4.4)} sum_i |x~_i - x_i|^2_D
 * (4.3)-(4.4) with the corrected points x~ eliminated exactly: per point, the correction
 * (4.16) re-linearized at xbar and iterated to its fixed point (at most
 * NEC_CORRECTED_ITERATIONS passes, until no coordinate moves by more than NEC_CORRECTED_RTOL)
 * from the projections of the optimally triangulated point; a point that does not settle keeps
 * that start ("stuck", nearly singular Grammian).  Exact gradient (envelope theorem) and exact
 * Hessian (sensitivity of each point's KKT system).  By default a point with all constraints
 * kept is evaluated instead in the chart of its 3D point (NEC_PATH_CHART below; the same numbers).
 * The trivial loss only; x, D, mask, visible as for nec_evaluate.  Tracks with gaps on the chart path only
 * (NEC_PATH_KKT with gaps: NEC_ERR_INPUT): a point seen in r >= 2 views is evaluated in the chart of its
 * seen views (one seen once has no term); one that must take the KKT path (a constraint dropped, or a failed
 * chart check) makes the evaluation NEC_ERR_UNSUPPORTED (docs/codegen.md, "Tracks with gaps and the C backend").
 */
#define NEC_CORRECTED_ITERATIONS 12 /* project_points max_iterations */
#define NEC_CORRECTED_RTOL 1e-10   /* project_points rtol (calibrated units) */

typedef struct {
    int stuck;      /* points whose correction did not settle (they keep the triangulated start) */
    int iterations; /* most correction passes any point needed */
    int singular;   /* points whose KKT matrix was singular (the value is then NaN) */
} nec_corrected_info;

/* f, its gradient (NEC_D), Hessian (NEC_D^2, row-major), the terms t_i (n), the corrected
 * points (n * 3 * NEC_M, layout of x) and info at (R, P); any output but value may be NULL
 * (without gradient and Hessian only the points are projected).  Returns 0, NEC_ERR_INPUT
 * (n < 1, gaps on the KKT path), NEC_ERR_UNSUPPORTED or NEC_ERR_MEMORY. */
int nec_corrected_evaluate(int n, const double *x, const double *D, const int *visible, const double *mask,
                           const double *R, const double *P, double *value, double *gradient, double *hessian,
                           double *terms, double *points, nec_corrected_info *info);

/* The trust-region Riemannian Newton of nec_newton on f from (R0, p0): same options, result
 * and history; out->value is f.  opt->loss must be NEC_LOSS_TRIVIAL (else NEC_ERR_INPUT with
 * a message, as for gaps). */
int nec_corrected_newton(int n, const double *x, const double *D, const int *visible, const double *mask,
                         const double *R0, const double *p0, const nec_options *opt, nec_result *out,
                         double *history);

/* Which per-point evaluation the corrected estimator uses (docs/codegen.md, "The chart evaluation"):
 * NEC_PATH_CHART (the default of the two functions above): a point whose constraints are all kept
 * (mask 1) and whose triangulated point passes the checks is evaluated in the chart of its 3D point
 * (3 unknowns), the others by the fixed-point passes and their KKT system; NEC_PATH_KKT: every point
 * by the KKT path (tests, measurements).  Same numbers to rounding. */
#define NEC_PATH_CHART 0 /* the default */
#define NEC_PATH_KKT 1   /* every point by the KKT system */
/* A flag or-ed into the path (ConstrainedReducedCost(start="measured"), docs/optimality.md, "The two-view
 * start"): every point first iterates the passes from xbar = x (no 3D point; at NEC_M = 2 Kanatani's iterated
 * Sampson correction) and is a KKT-path point there when it settles at a strict local minimum (the augmented
 * Lagrangian Hessian positive definite); the others take the path as without the flag. */
#define NEC_START_MEASURED 2 /* or-ed into NEC_PATH_CHART or NEC_PATH_KKT */
/* A flag or-ed into the path of the Newton entries (nec_corrected_newton_path, _terms; refine_corrected
 * newton_start="fn", docs/optimality.md, "The F_n stage"): F_n's Newton (4.18, nec_newton with the same mask and
 * options) from (R0, p0) first, then the corrected Newton from its minimum; iterations and history count both
 * stages (the history then needs room for 2 max_iterations rows).  The evaluation entries ignore it. */
#define NEC_START_FN 4 /* or-ed into the path of nec_corrected_newton_path, _terms */

/* nec_corrected_evaluate with the path; chart (n ints, may be NULL) receives 1 for the points
 * evaluated in the chart.  path: NEC_PATH_CHART or NEC_PATH_KKT, or-ed with NEC_START_MEASURED or not;
 * another value is NEC_ERR_INPUT. */
int nec_corrected_evaluate_path(int n, const double *x, const double *D, const int *visible, const double *mask,
                                const double *R, const double *P, int path, double *value, double *gradient,
                                double *hessian, double *terms, double *points, nec_corrected_info *info, int *chart);

/* The Gauss-Newton model of the corrected cost's Hessian at (R, P) (NEC_D^2, row-major; chart path):
 * what nec_corrected_newton steps on where the exact Hessian is indefinite (ConstrainedReducedCost.model_hessian). */
int nec_corrected_model(int n, const double *x, const double *D, const int *visible, const double *mask,
                        const double *R, const double *P, double *hessian);
/* nec_corrected_model with the path (NEC_PATH_CHART, or-ed with NEC_START_MEASURED or not; else NEC_ERR_INPUT). */
int nec_corrected_model_path(int n, const double *x, const double *D, const int *visible, const double *mask,
                             const double *R, const double *P, int path, double *hessian);

/* nec_corrected_newton with the path. */
int nec_corrected_newton_path(int n, const double *x, const double *D, const int *visible, const double *mask,
                              const double *R0, const double *p0, const nec_options *opt, int path, nec_result *out,
                              double *history);

/* nec_corrected_newton_path that also returns the projection at the returned motion (out->R, out->p):
 * the terms (n), the corrected points (n * 3 * NEC_M, may be NULL) and the info of the Newton's own
 * evaluation there (no extra evaluation; the same iterates as nec_corrected_newton_path, bit for bit).
 * terms and points equal nec_corrected_evaluate_path's at that motion bit for bit; info's stuck and
 * iterations too, info.singular counts the singular KKT matrices of that evaluation's Hessian. */
int nec_corrected_newton_terms(int n, const double *x, const double *D, const int *visible, const double *mask,
                               const double *R0, const double *p0, const nec_options *opt, int path, nec_result *out,
                               double *history, double *terms, double *points, nec_corrected_info *info);

/* The cameras of views 2..M relative to view 1 (a: 12 (M-1), vec(A_k) column-major then b_k; q_k =
 * A_k q_1 + b_k), Ja = da/ddelta (12 (M-1) x NEC_D, row-major) along the geodesics and, when s (12 (M-1))
 * and H are given, H = the Hessian of s^T a(delta) at delta = 0 (NEC_D^2): objective/chart.py
 * camera_poses_jets / camera_poses_curvature, as nec_corrected uses them.  0 or NEC_ERR_MEMORY. */
int nec_camera_poses_jets(const double *R, const double *P, const double *s, double *a, double *Ja, double *H);

/* The largest absolute difference between nec_chart.c's chain and the CasADi kernel reprojection_chart_4_3
 * (objective/chart.py) at one (point, view): x (2), W (2x2), Xh (4), N (4x3 column-major), a (12). */
double nec_chart_kernel_difference(const double *x, const double *W, const double *Xh, const double *N, const double *a);

/* Per-point masks at a motion, one rule for every track (nec_casadi.objective.constraints): a
 * point whose Grammian over its constraints has reciprocal condition (diagonally scaled) below
 * threshold, or a vanished column, is singular; it keeps a greedy independent subset of its
 * constraints (consecutive pairs first, then next-but-one) when reduce is NEC_REDUCE_EACH, and
 * is left out when reduce is NEC_REDUCE_NONE (or when no constraint can be kept).  out->points_left_out
 * counts those left out and the points seen in fewer than 2 views; degenerate_configuration
 * is set when at least half the points with r >= 2 are singular.  Returns 0 or NEC_ERR_MEMORY. */
int nec_select_constraints(int n, const double *x, const double *D, const int *visible, const double *R,
                           const double *P, double threshold, int reduce, double *mask, nec_result *out);

/* The selection with the noise-grounded rule (nec_casadi.objective.constraints.select, its C
 * mirror): a point is singular when its reciprocal condition is below threshold or a constraint
 * gradient is within noise_k standard deviations of its noise, G_ll < noise_k^2 (sigma^2 u_l +
 * x_k^T A x_k + x_j^T B x_j) with u_l = 2 tr(D_j E_l D_k E_l^T); sigma2 NaN: estimated as the median
 * over the points of median_l (b_l / 2)^2 / G_ll / 0.4549.  cov: NULL or the motion's covariance
 * (NEC_D x NEC_D row-major, tangent basis): the epipoles' uncertainty, the forms A, B of each used
 * pair computed as nec_noise_forms does (ignored when noise_k <= 0).  group: NULL (one
 * group) or n ids < ngroups (the visibility patterns): a group whose noise is not finite and positive
 * everywhere has the noise part off; when at least half the points seen twice have a gradient in the
 * noise the noise part is off (the configuration, not points).  Outputs mask (n * NEC_L), rcond (n),
 * snr (n: min_l G_ll / noise_l, inf when off), info = {sigma2, noise_k used}.  Returns 0 or an error. */
int nec_select_noise(int n, const double *x, const double *D, const int *visible, const int *group, int ngroups,
                     const double *R, const double *P, double threshold, int reduce, double noise_k,
                     double sigma2, const double *cov, double *mask, double *rcond, double *snr, double *info);

/* The epipoles' uncertainty of the pairs (j[s], k[s]) (0 <= j < k < NEC_M), the quadratic forms of
 * nec_casadi.objective.epipolar_noise.noise_forms: with dE_a = dE/d delta_a along the tangent basis
 * (5.6)-(5.7) and cov (NEC_D x NEC_D row-major) the motion's covariance, A = sum_ab cov_ab dE_a^T D_j dE_b,
 * B = sum_ab cov_ab dE_a D_k dE_b^T; forms: 18 np doubles, A then B (3x3 row-major) per pair.
 * Returns 0, NEC_ERR_INPUT (a bad pair) or NEC_ERR_MEMORY. */
int nec_noise_forms(int np, const int *j, const int *k, const double *R, const double *P, const double *D,
                    const double *cov, double *forms);

/* The essential matrix E_jk (0 <= j < k < NEC_M) of arbitrary span at (R, P), composed
 * as above: e (9, column-major), J (9 x 6(k-j), J[a + 9 b]) in the local coordinates
 * z = (omega_j, dp_j, ..., omega_{k-1}, dp_{k-1}) (the u columns [6j, 6k)), and, when
 * s (9) is given, H = Hessian of s^T e in z (6(k-j) squared, H[a + 6(k-j) b]).
 * Returns 0, NEC_ERR_INPUT or NEC_ERR_MEMORY. */
int nec_essential_jets(int j, int k, const double *R, const double *P, const double *s, double *e,
                       double *J, double *H);

/* ------------------------------------------------------------------ linear initialization */
/* The C mirror of nec_casadi.solvers.initialization.linear_initialization(x, check_translation=True)
 * for complete tracks (nec_initialize.c): per consecutive pair the normalized 8-point estimate, its
 * decomposition by positive depths and the baseline rule, then the relative scales by the median
 * ratio of the middle-frame depths.  x: n * 3 NEC_M doubles (point i, view j at x[i 3M + 3j]).
 * Outputs R ((NEC_M-1) * 9, row-major) and P ((NEC_M-1) * 3, unit norm).  Returns NEC_INIT_OK, or a
 * positive code where the Python raises or decides (the caller then runs the Python path, which
 * raises its own error or decides): */
#define NEC_INIT_OK 0         /* R and P are the motion (not Status codes: these are the C's deferrals) */
#define NEC_INIT_FEW_POINTS 1 /* n < 8 */
#define NEC_INIT_NON_FINITE 2 /* NaN or inf in x or in the result */
#define NEC_INIT_IDENTICAL 3  /* a view's points (nearly) all at one point */
#define NEC_INIT_RANK 4       /* a pair's design has rank below 8 (or close to it) */
#define NEC_INIT_BASELINE 5   /* a pure rotation (nearly) explains a pair */
#define NEC_INIT_AMBIGUOUS 6  /* a tie of the depth counts, an ill-determined SVD */
#define NEC_INIT_MEMORY 7     /* malloc failed */
int nec_initialize(int n, const double *x, double *R, double *P);

/* Symmetric eigen-decomposition (cyclic Jacobi): ascending lam, Q row-major with
 * eigenvectors as columns.  A is dim x dim row-major, dim <= NEC_D. */
void nec_eigh(int dim, const double *A, double *lam, double *Q);

/* ---- pure-rotation test (nec_rotation_only.c; Python mirror:
 * nec_casadi.diagnostics.rotation_only.rotation_only_residuals) ----
 * S_R of k pairs: pair j has counts[j] points, its points a (3 doubles each: homogeneous
 * calibrated, view j) and b (the same points in view j+1, image coordinates b[0], b[1] with
 * b[2] = 1), the pairs' points one after the other; D1, D2: the pairs' 2x2 noise metrics (4
 * doubles each, row-major) of views j and j+1.  S[j] = sum r^T (D2 + J D1 J^T)^-1 r of the best
 * pure rotation b ~ pi(R a) (Procrustes start, then at most ``steps`` forward-difference
 * Gauss-Newton steps, each pair with its own stop rules; stop_above NULL or k thresholds of the
 * settled verdict); inf when a point of the start falls behind.  Does not depend on NEC_M.
 * Returns 0 or NEC_ERR_INPUT (k, steps or a count negative, a NULL array). */
int nec_rotation_only(int k, const int *counts, const double *a, const double *b, const double *D1,
                      const double *D2, int steps, const double *stop_above, double *S);

/* ---- The pair-consistency scores (nec_pair_scores.c; the C mirror of
 * nec_casadi.diagnostics.two_view.pair_scores and refine_pairs).  k consecutive pairs, pair i with
 * counts[i] >= 1 points: its points a, b (3 doubles a point, the pairs one after another), its
 * metric blocks Da, Db (9 each, row-major), its motion R (9, row-major), p (3, any nonzero length).
 * nec_pair_scores: the two-view F_n (4.17) at (R, p / |p|), the predicted decrease of its
 * Gauss-Newton step (forward-difference Jacobian on SO(3) x S^2, minimum-norm step) and (R, p) after
 * that step: value, predicted (k), Rn (9k), pn (3k).  nec_pair_refine: Gauss-Newton with step halving
 * from (R, p), at most 12 steps, run i converged when its predicted decrease is below stop_below[i]:
 * start (F at the start), best (F at the end), Rn, pn, converged (k ints).
 * Return 0, NEC_ERR_INPUT (k < 0, a count < 1, an index out of range) or NEC_ERR_MEMORY. */
int nec_pair_scores(int k, const int *counts, const double *a, const double *b, const double *Da,
                    const double *Db, const double *R, const double *p, double *value, double *predicted,
                    double *Rn, double *pn);
int nec_pair_refine(int k, const int *counts, const double *a, const double *b, const double *Da,
                    const double *Db, const double *R, const double *p, const double *stop_below, double *start,
                    double *best, double *Rn, double *pn, int *converged);
/* The same for pairs (views[i], views[i] + 1) of x (n x m x 3, row-major: the points of every view;
 * m >= 2 views, not necessarily NEC_M) with the metric D (m x 9): pair i's points are the rows
 * idx[o_i], ..., idx[o_i + counts[i] - 1] (o_i = counts[0] + ... + counts[i-1]), each in [0, n).
 * out: nec_pair_scores_views value | predicted | Rn | pn | shift (16k doubles), nec_pair_refine_views
 * start | best | Rn | pn | shift | converged (1 or 0; 17k doubles); shift (2 per pair): the rotation
 * angle of Rn R^T and the angle between the lines of p and pn, degrees. */
int nec_pair_scores_views(int n, int m, const double *x, const double *D, int k, const int *views,
                          const int *counts, const int *idx, const double *R, const double *p, double *out);
int nec_pair_refine_views(int n, int m, const double *x, const double *D, int k, const int *views,
                          const int *counts, const int *idx, const double *R, const double *p,
                          const double *stop_below, double *out);

/* ---- The whole two-view estimate in one call (nec_estimate.c; the C mirror of the clean path of
 * nec_casadi.solvers.estimate._estimate_once at M = 2: backends/generated_estimate.py) ----
 * x (n * 6), D (18) as for nec_evaluate (complete tracks); R0, p0: the start, or NULL (the
 * initialization, nec_initialize); opt: the Newton options (loss trivial); estimator NEC_EST_CORRECTED
 * or NEC_EST_FN; path: the corrected solve's (NEC_PATH_*, or-ed with NEC_START_MEASURED or not); threshold,
 * reduce: the selection's.  out: NEC_EST_SIZE(n) doubles at the offsets
 * below (the normalized start, the final motion and its value, gradient, Hessian and eigenvalues, the
 * iterations of every solve, the status, the start's selection: sigma^2, noise_k, mask, rcond, snr; the
 * terms).  Returns 0 when the estimate is clean (no note, no error, no flip, nothing flat, every test
 * outside a band around its threshold), else a positive NEC_EST_* code (the caller runs the Python:
 * out then holds nothing of use).  Every M compiles it; M != 2 returns NEC_EST_UNSUPPORTED. */
#define NEC_EST_CORRECTED 0     /* the estimators */
#define NEC_EST_FN 1            /* F_n (4.18) */
#define NEC_EST_UNSUPPORTED 1   /* M != 2, n < 8, a non-finite x, another loss or estimator */
#define NEC_EST_INITIALIZE 2    /* nec_initialize deferred, or the start has no translation */
#define NEC_EST_SELECTION 3     /* a singular or noise-flagged point at the start, or the noise rule off */
#define NEC_EST_SOLVE 4         /* an error, no convergence, no eigen pair, the settled test in its band */
#define NEC_EST_RESELECTION 5   /* the selection at the estimate flags a point (or is near doing so) */
#define NEC_EST_PROJECTION 6    /* corrected: points whose correction did not settle (a note) */
#define NEC_EST_CHEIRALITY 7    /* a flip, a cheirality note, or a depth within rounding of 0 */
#define NEC_EST_FLAT 8          /* a flat Hessian direction */
#define NEC_EST_ROTATION_ONLY 9 /* the pure-rotation statistic not decisively above its threshold */
#define NEC_EST_OUTLIERS 10     /* many chi-square outliers among the terms (or near it) */
#define NEC_EST_MEMORY 11       /* malloc failed */
#define NEC_EST_R0 0            /* 9: the normalized start */
#define NEC_EST_P0 9            /* 3 */
#define NEC_EST_R 12            /* 9: the estimate */
#define NEC_EST_P 21            /* 3 */
#define NEC_EST_VALUE 24        /* its objective */
#define NEC_EST_GRADIENT 25     /* 5 */
#define NEC_EST_HESSIAN 30      /* 25, row-major */
#define NEC_EST_EIGENVALUES 55  /* 5, ascending */
#define NEC_EST_ITERATIONS 60   /* of every solve */
#define NEC_EST_STATUS 61       /* the last solve's NEC_CONVERGED_* */
#define NEC_EST_SIGMA2 62       /* the selection's noise level (squared) */
#define NEC_EST_NOISE_K 63      /* the noise rule's k as used */
#define NEC_EST_MASK(n) 64      /* n */
#define NEC_EST_RCOND(n) (64 + (n))
#define NEC_EST_SNR(n) (64 + 2 * (n))
#define NEC_EST_TERMS(n) (64 + 3 * (n))
#define NEC_EST_SIZE(n) (64 + 4 * (n))
int nec_estimate_two_view(int n, const double *x, const double *D, const double *R0, const double *p0,
                          const nec_options *opt, int estimator, int path, double threshold, int reduce, double *out);

#ifdef __cplusplus
}
#endif
#endif
