/*
 * nec_initialize.c: the linear initialization of complete tracks, the C mirror of
 * nec_casadi.solvers.initialization.linear_initialization(x, check_translation=True).
 *
 * Per consecutive pair (j, j+1), every rule of the Python kept: Hartley normalization of each
 * view (view_normalization), the 8-point design's smallest right singular vector by Householder
 * QR of the n x 9 design (in chunks, never formed whole: design_svd_stack) and a one-sided Jacobi
 * SVD of the 9 x 9 triangle, the rank test s[7] > RANK_RTOL s[0], the projection onto the
 * essential matrices, the decomposition by positive depths (decompose_essential_stack), the
 * baseline rule (rotation_only_rms_stack below BASELINE_TOL), then the depths
 * (triangulate_depths_stack), the median-ratio scales (median_ratio) and the unit stacked
 * translation (Motion.normalized).
 *
 * One source of error messages: every condition under which the Python raises (n < 8, NaN or
 * inf, identical points, rank below 8, no baseline) returns a positive code and the caller runs
 * the Python path, which raises its own error.  Near each threshold the C defers too (INIT_MARGIN
 * on the safe side of it), and where the Python's choice depends on LAPACK's sign conventions (a
 * tie of the depth counts) or an SVD is ill-determined, so that whenever the C returns 0 its
 * motion is the Python's up to rounding (tests/codegen/test_initialize_c.py).  The QR of the design and
 * the Jacobi SVDs are in nec_init_svd.h (included here alone).
 *
 * References: paper Section 6.1 (the 8-point initialization, scales by triangulation), eq. 4.2.
 */
#include "nec_internal.h"
#include "nec_init_svd.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>

#define INIT_MIN_POINTS 8       /* initialization.MIN_POINTS */
#define INIT_RANK_RTOL 1e-12    /* initialization.RANK_RTOL */
#define INIT_BASELINE_TOL 1e-7  /* initialization.BASELINE_TOL (rad RMS) */
#define INIT_SPREAD_RTOL 1e-12  /* the identical-points rule of view_normalization */
#define INIT_MARGIN 4.0         /* the C defers to the Python within this factor of a threshold */

/* Hartley normalization of view j (view_normalization): centroid c, scale s = sqrt(2) / mean
 * distance to c; T x = (s (x0 - c0 x2), s (x1 - c1 x2), x2).  Returns 0, or 1 when the mean
 * distance is not safely above the identical-points rule of the Python. */
static int view_normalization(int n, const double *x, int j, double *t)
{
    double c0 = 0.0, c1 = 0.0, spread = 0.0, big;
    int i;
    for (i = 0; i < n; ++i) { c0 += x[(size_t)i * (3 * M) + 3 * j]; c1 += x[(size_t)i * (3 * M) + 3 * j + 1]; }
    c0 /= n;
    c1 /= n;
    for (i = 0; i < n; ++i) {
        const double dx = x[(size_t)i * (3 * M) + 3 * j] - c0, dy = x[(size_t)i * (3 * M) + 3 * j + 1] - c1;
        spread += sqrt(dx * dx + dy * dy);
    }
    spread /= n;
    big = fabs(c0) > fabs(c1) ? fabs(c0) : fabs(c1);
    if (!(spread > INIT_MARGIN * INIT_SPREAD_RTOL * (1.0 + big))) return 1;
    t[0] = sqrt(2.0) / spread;
    t[1] = c0;
    t[2] = c1;
    return 0;
}

static void normalized(const double *t, const double *x, double *a)
{
    a[0] = t[0] * x[0] - t[0] * t[1] * x[2];
    a[1] = t[0] * x[1] - t[0] * t[2] * x[2];
    a[2] = x[2];
}

/* The normalization as a matrix (T of view_normalization, row-major). */
static void normalization_matrix(const double *t, double *T)
{
    T[0] = t[0]; T[1] = 0.0;  T[2] = -t[0] * t[1];
    T[3] = 0.0;  T[4] = t[0]; T[5] = -t[0] * t[2];
    T[6] = 0.0;  T[7] = 0.0;  T[8] = 1.0;
}

/* The 2 x 2 normal equations of l2 x2 = R l1 x1 + p (triangulate_depths_stack): the numerators
 * n1, n2 of l1 = n1 / det, l2 = n2 / det and the determinant det (unclamped). */
static inline void depth_terms(const double *R, const double *p, const double *x1, const double *x2, double *n1,
                               double *n2, double *det)
{
    double s[5];
    nec_i_depth_system(R, p, x1, x2, s);
    *det = s[0] * s[2] - s[1] * s[1];
    *n1 = s[2] * s[3] - s[1] * s[4];
    *n2 = s[0] * s[4] - s[1] * s[3];
}

/* Depths (l1, l2), as triangulate_depths_stack (the same formula and the same clamp of the determinant). */
static void depths(const double *R, const double *p, const double *x1, const double *x2, double *l1, double *l2)
{
    double n1, n2, det;
    depth_terms(R, p, x1, x2, &n1, &n2, &det);
    if (fabs(det) < 1e-300) det = 1e-300;
    *l1 = n1 / det;
    *l2 = n2 / det;
}

/* The signs of the depths of depths() without its divisions: l = num / det with det clamped to
 * 1e-300 where |det| < 1e-300 (det >= 0 but for rounding), so l > 0 exactly when num and det
 * have one strict sign (but for an underflow of the quotient to 0).  *pos: both depths > 0,
 * *neg: both < 0 (the points in front with -p). */
static inline void depth_signs(const double *R, const double *p, const double *x1, const double *x2, int *pos,
                               int *neg)
{
    double n1, n2, det;
    depth_terms(R, p, x1, x2, &n1, &n2, &det);
    if (det <= -1e-300) { n1 = -n1; n2 = -n2; }  /* det < 0 and not clamped */
    *pos += (n1 > 0.0) & (n2 > 0.0);
    *neg += (n1 < 0.0) & (n2 < 0.0);
}

/* The design of pair j reduced to its 9 x 9 triangle R, and Mr = sum_i b_i a_i^T of the unit
 * rays a = x_j / |x_j|, b = x_{j+1} / |x_{j+1}| (rotation_only_rms's b^T a), in one pass. */
static void pair_design(int n, const double *x, int j, const double *ta, const double *tb, double *R, double *Mr)
{
    double B[9 * INIT_CHUNK];
    int i, r, c, k = 0;
    for (r = 0; r < 81; ++r) R[r] = 0.0;
    for (r = 0; r < 9; ++r) Mr[r] = 0.0;
    for (i = 0; i < n; ++i) {
        const double *x1 = x + (size_t)i * (3 * M) + 3 * j, *x2 = x1 + 3;
        double a[3], b[3], ua[3], ub[3], na, nb;
        normalized(ta, x1, a);
        normalized(tb, x2, b);
        for (r = 0; r < 3; ++r)
            for (c = 0; c < 3; ++c) B[(3 * r + c) * INIT_CHUNK + k] = b[r] * a[c];
        if (++k == INIT_CHUNK) { qr_update(R, B, k); k = 0; }
        na = sqrt(x1[0] * x1[0] + x1[1] * x1[1] + x1[2] * x1[2]);
        nb = sqrt(x2[0] * x2[0] + x2[1] * x2[1] + x2[2] * x2[2]);
        na = 1.0 / na;  /* the unit rays (a rounding apart from the Python's quotients: a bound is taken) */
        nb = 1.0 / nb;
        for (r = 0; r < 3; ++r) { ua[r] = x1[r] * na; ub[r] = x2[r] * nb; }
        for (r = 0; r < 3; ++r)
            for (c = 0; c < 3; ++c) Mr[3 * r + c] += ub[r] * ua[c];
    }
    if (k > 0) qr_update(R, B, k);
}

/* The baseline rule (check_baseline) on the safe side: returns 1 when the pure-rotation fit of
 * the pair may be below BASELINE_TOL.  With R the Procrustes rotation of Mr and c_i = b_i^T R a_i,
 * sum_i c_i = tr(R Mr^T) = s1 + s2 + sign(det Mr) s3, and 2 (1 - c) <= acos(c)^2, so
 * sqrt(2 mean(1 - c)) is a lower bound of rotation_only_rms (no arccos per point). */
static int no_baseline(int n, const double *Mr)
{
    double A[9], V[9], s[3], det, low;
    int r, c;
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) A[3 * c + r] = Mr[3 * r + c];
    det = Mr[0] * (Mr[4] * Mr[8] - Mr[5] * Mr[7]) - Mr[1] * (Mr[3] * Mr[8] - Mr[5] * Mr[6])
        + Mr[2] * (Mr[3] * Mr[7] - Mr[4] * Mr[6]);
    if (jacobi_svd(3, 3, A, V, s) != 0) return 1;
    low = 2.0 * (1.0 - (s[0] + s[1] + (det < 0.0 ? -s[2] : s[2])) / n);
    return !(low > 0.0 && sqrt(low) >= INIT_MARGIN * INIT_BASELINE_TOL);
}

/* The essential matrix of pair j from the design's triangle: F = the smallest right singular
 * vector (F[r][c] = v[3r + c]), E = Tb^T F Ta.  Returns 0, or 1 when the rank test s[7] >
 * RANK_RTOL s[0] is not passed with margin, or the SVD does not settle. */
static int pair_essential(const double *R, const double *ta, const double *tb, double *E)
{
    double s[9], F[9], Ta[9], Tb[9], TbF[9], TbT[9];
    int r, c;
    if (design_svd(R, s, F) != 0) return 1;
    if (!(s[7] > INIT_MARGIN * INIT_RANK_RTOL * s[0])) return 1;
    normalization_matrix(ta, Ta);
    normalization_matrix(tb, Tb);
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) TbT[3 * r + c] = Tb[3 * c + r];
    nec_i_mat3_mul(TbT, F, TbF);
    nec_i_mat3_mul(TbF, Ta, E);
    return 0;
}

/* decompose_essential_stack of one pair: the SVD E = U S V^T (u3 = u1 x u2 and det V = +1, so
 * that E's projection U diag(1, 1, 0) V^T is kept), the candidates U W V^T and U W^T V^T with
 * p = +-u3, the one with most points in front of both cameras (the count stops once the leader
 * is ahead of every other by more than the points left: the same argmax).  Returns 0, or 1 when
 * E's second singular value is not well above 0 or two candidates tie for the most (the Python's
 * choice then depends on LAPACK's signs: it decides). */
static int decompose(int n, const double *x, int j, const double *E, double *Rout, double *pout)
{
    double A[9], V[9], s[3], u1[3], u2[3], u3[3], v3[3], cand[2][9], np_;
    int count[4] = {0, 0, 0, 0}, r, c, i, best = 0;
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) A[3 * c + r] = E[3 * r + c];
    if (jacobi_svd(3, 3, A, V, s) != 0 || !(s[1] > 1e-8 * s[0])) return 1;
    for (r = 0; r < 3; ++r) { u1[r] = A[r] / s[0]; u2[r] = A[3 + r] / s[1]; }
    nec_i_cross3(u1, u2, u3);
    nec_i_cross3(V, V + 3, v3);  /* det V = +1 */
    np_ = nec_i_norm(u3, 3);
    for (r = 0; r < 3; ++r) u3[r] /= np_;
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) {  /* U W = [u2, -u1, u3], U W^T = [-u2, u1, u3] */
            const double a = u2[r] * V[c] - u1[r] * V[3 + c], b = u3[r] * v3[c];
            cand[0][3 * r + c] = a + b;
            cand[1][3 * r + c] = -a + b;
        }
    for (i = 0; i < n; ++i) {
        const double *x1 = x + (size_t)i * (3 * M) + 3 * j, *x2 = x1 + 3;
        depth_signs(cand[0], u3, x1, x2, count, count + 1);
        depth_signs(cand[1], u3, x1, x2, count + 2, count + 3);
        if ((i & 63) == 63) {  /* the leader's margin over the others above the points left: decided */
            int hi = count[0], hi2 = -1;
            for (c = 1; c < 4; ++c) {
                if (count[c] > hi) { hi2 = hi; hi = count[c]; }
                else if (count[c] > hi2) hi2 = count[c];
            }
            if (hi - hi2 > n - 1 - i) break;
        }
    }
    for (c = 1; c < 4; ++c) if (count[c] > count[best]) best = c;
    for (c = 0; c < 4; ++c) if (c != best && count[c] == count[best]) return 1;
    for (r = 0; r < 9; ++r) Rout[r] = cand[best / 2][r];
    for (r = 0; r < 3; ++r) pout[r] = best % 2 ? -u3[r] : u3[r];
    return 0;
}

/* median_ratio of the k ratios in v (reordered): their median (nec_i_median), 1 for fewer than 3 or a median that
 * is not finite and positive. */
static double median_ratio(double *v, int k)
{
    double ratio;
    if (k < 3) return 1.0;
    ratio = nec_i_median(v, k);
    return isfinite(ratio) && ratio > 0.0 ? ratio : 1.0;
}

/* The scales (linear_initialization): P_j = p_j prod_{i <= j} median_ratio(l2 of pair i-1,
 * l1 of pair i) over the points with both middle-frame depths positive and finite. */
static int scale_translations(int n, const double *x, const double *R, double *P)
{
    double *l2prev = malloc(sizeof(double) * 2 * (size_t)n), *v = l2prev + n, scale = 1.0;
    int i, j;
    if (!l2prev) return NEC_INIT_MEMORY;
    for (j = 0; j < M - 1; ++j) {
        int k = 0;
        for (i = 0; i < n; ++i) {
            const double *x1 = x + (size_t)i * (3 * M) + 3 * j;
            double l1, l2;
            depths(R + 9 * j, P + 3 * j, x1, x1 + 3, &l1, &l2);
            if (j > 0) {  /* branch-free: the ratio is written, kept when both depths are positive and finite */
                v[k] = l2prev[i] / l1;
                k += (l2prev[i] > 0.0) & (l1 > 0.0) & (l2prev[i] <= DBL_MAX) & (l1 <= DBL_MAX);
            }
            l2prev[i] = l2;
        }
        if (j > 0) scale *= median_ratio(v, k);
        for (i = 0; i < 3; ++i) P[3 * j + i] *= scale;
    }
    free(l2prev);
    return NEC_INIT_OK;
}

/* API: nec_solver.h. */
int nec_initialize(int n, const double *x, double *R, double *P)
{
    double t[NEC_M][3], Rd[81], Mr[9], E[9], norm;
    int j, rc;
    if (n < INIT_MIN_POINTS) return NEC_INIT_FEW_POINTS;
    for (j = 0; j < n; ++j)  /* by point: n 3M may exceed an int */
        if (!nec_i_all_finite(x + (size_t)j * (3 * M), 3 * M)) return NEC_INIT_NON_FINITE;
    for (j = 0; j < M; ++j)
        if (view_normalization(n, x, j, t[j]) != 0) return NEC_INIT_IDENTICAL;
    for (j = 0; j < M - 1; ++j) {
        pair_design(n, x, j, t[j], t[j + 1], Rd, Mr);
        if (pair_essential(Rd, t[j], t[j + 1], E) != 0) return NEC_INIT_RANK;
        if (no_baseline(n, Mr)) return NEC_INIT_BASELINE;
        if (decompose(n, x, j, E, R + 9 * j, P + 3 * j) != 0) return NEC_INIT_AMBIGUOUS;
    }
    if (M > 2 && (rc = scale_translations(n, x, R, P)) != NEC_INIT_OK) return rc;
    norm = nec_i_norm(P, 3 * (M - 1));
    if (!(norm > 0.0) || !isfinite(norm)) return NEC_INIT_NON_FINITE;
    for (j = 0; j < 3 * (M - 1); ++j) P[j] /= norm;
    return nec_i_all_finite(R, 9 * (M - 1)) && nec_i_all_finite(P, 3 * (M - 1)) ? NEC_INIT_OK : NEC_INIT_NON_FINITE;
}
