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
 * motion is the Python's up to rounding (tests/codegen/test_initialize_c.py).
 *
 * References: paper Section 6.1 (the 8-point initialization, scales by triangulation), eq. 4.2.
 */
#include "nec_internal.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>

#define INIT_MIN_POINTS 8       /* initialization.MIN_POINTS */
#define INIT_RANK_RTOL 1e-12    /* initialization.RANK_RTOL */
#define INIT_BASELINE_TOL 1e-7  /* initialization.BASELINE_TOL (rad RMS) */
#define INIT_SPREAD_RTOL 1e-12  /* the identical-points rule of view_normalization */
#define INIT_MARGIN 4.0         /* the C defers to the Python within this factor of a threshold */
#define INIT_CHUNK 64           /* rows of the design reduced per QR step */
#define INIT_PRECONDITION 1     /* pivoted QR steps before the Jacobi SVD of the design (more: no gain) */
#define INIT_SWEEPS 60          /* Jacobi sweeps before giving up (about 5 are needed) */

/* One-sided (Hestenes) Jacobi SVD of the rows x cols matrix A stored by columns (A[c rows + r]),
 * cols <= 9: plane rotations of column pairs until every pair is orthogonal to rounding; on exit
 * A's columns are U S, V (V[c cols + r], column c the right singular vector c) and s the singular
 * values, descending (A's and V's columns sorted with them).  Returns 0, or -1 when the sweeps
 * do not settle. */
static inline int jacobi_svd(int rows, int cols, double *A, double *V, double *s)
{
    double nrm[9];  /* the squared column norms, recomputed each sweep and updated by each rotation */
    int sweep, p, q, r, k, rotated = 1;
    for (p = 0; p < cols * cols; ++p) V[p] = 0.0;
    for (p = 0; p < cols; ++p) V[p * cols + p] = 1.0;
    for (sweep = 0; sweep < INIT_SWEEPS && rotated; ++sweep) {
        rotated = 0;
        for (p = 0; p < cols; ++p) {
            double a = 0.0;
            for (r = 0; r < rows; ++r) a += A[p * rows + r] * A[p * rows + r];
            nrm[p] = a;
        }
        for (p = 0; p < cols - 1; ++p)
            for (q = p + 1; q < cols; ++q) {
                double *ap = A + p * rows, *aq = A + q * rows, *vp = V + p * cols, *vq = V + q * cols;
                double g3[3] = {0.0, 0.0, 0.0}, gamma, zeta, t, c, sn;
                for (r = 0; r + 2 < rows; r += 3) {  /* three partial sums: a shorter dependency chain */
                    g3[0] += ap[r] * aq[r];
                    g3[1] += ap[r + 1] * aq[r + 1];
                    g3[2] += ap[r + 2] * aq[r + 2];
                }
                for (; r < rows; ++r) g3[0] += ap[r] * aq[r];
                gamma = (g3[0] + g3[1]) + g3[2];
                if (!(gamma * gamma > (DBL_EPSILON * DBL_EPSILON) * nrm[p] * nrm[q])) continue;  /* |cos| <= eps */
                rotated = 1;
                zeta = (nrm[q] - nrm[p]) / (2.0 * gamma);
                if (fabs(zeta) > 1e150) {
                    t = 0.5 / zeta;
                    c = 1.0;
                } else {  /* with h = sqrt(1 + zeta^2): t = sign(zeta) / (|zeta| + h) and c = 1 / sqrt(1 + t^2)
                           * = sqrt((1 + |zeta| / h) / 2), two chains after h instead of one */
                    const double h = sqrt(1.0 + zeta * zeta), az = fabs(zeta);
                    t = (zeta >= 0.0 ? 1.0 : -1.0) / (az + h);
                    c = sqrt(0.5 + 0.5 * (az / h));
                }
                sn = c * t;
                nrm[p] -= t * gamma;  /* the norms after the rotation (Rutishauser) */
                nrm[q] += t * gamma;
                for (r = 0; r < rows; ++r) {
                    const double x = ap[r], y = aq[r];
                    ap[r] = c * x - sn * y;
                    aq[r] = sn * x + c * y;
                }
                for (r = 0; r < cols; ++r) {
                    const double x = vp[r], y = vq[r];
                    vp[r] = c * x - sn * y;
                    vq[r] = sn * x + c * y;
                }
            }
    }
    if (rotated) return -1;
    for (p = 0; p < cols; ++p) s[p] = nec_i_norm(A + p * rows, rows);
    for (p = 0; p < cols - 1; ++p) {  /* selection sort, descending */
        k = p;
        for (q = p + 1; q < cols; ++q) if (s[q] > s[k]) k = q;
        if (k != p) {
            double tmp = s[p]; s[p] = s[k]; s[k] = tmp;
            for (r = 0; r < rows; ++r) {
                tmp = A[p * rows + r]; A[p * rows + r] = A[k * rows + r]; A[k * rows + r] = tmp;
            }
            for (r = 0; r < cols; ++r) {
                tmp = V[p * cols + r]; V[p * cols + r] = V[k * cols + r]; V[k * cols + r] = tmp;
            }
        }
    }
    return 0;
}

/* R <- the triangle of the QR of [R; B]: R 9 x 9 upper triangular (row-major), B k x 9 stored by
 * columns (B[c INIT_CHUNK + r]), overwritten.  One Householder reflector per column acting on R's
 * row c and B's rows (R is zero below its diagonal): LAPACK's dlarfg / dlarf on the stacked matrix. */
/* sum_r a[r] b[r], r < k, in eight partial sums (vectorizable: an order of the sum of its own). */
static inline double dot_chunk(const double *a, const double *b, int k)
{
    double s[8] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    int r, i;
    for (r = 0; r + 8 <= k; r += 8)
        for (i = 0; i < 8; ++i) s[i] += a[r + i] * b[r + i];
    for (; r < k; ++r) s[r & 7] += a[r] * b[r];
    return ((s[0] + s[1]) + (s[2] + s[3])) + ((s[4] + s[5]) + (s[6] + s[7]));
}

static void qr_update(double *R, double *B, int k)
{
    int c, j, r;
    for (c = 0; c < 9; ++c) {
        double *bc = B + c * INIT_CHUNK, alpha = R[c * 9 + c], xn = dot_chunk(bc, bc, k), beta, tau, scale;
        if (xn == 0.0) continue;  /* nothing below the diagonal: H = I */
        beta = sqrt(alpha * alpha + xn);
        if (alpha > 0.0) beta = -beta;
        tau = (beta - alpha) / beta;
        scale = 1.0 / (alpha - beta);
        for (r = 0; r < k; ++r) bc[r] *= scale;  /* v = (1, bc) */
        for (j = c + 1; j < 9; ++j) {
            double *bj = B + j * INIT_CHUNK, w = (R[c * 9 + j] + dot_chunk(bc, bj, k)) * tau;
            R[c * 9 + j] -= w;
            for (r = 0; r < k; ++r) bj[r] -= w * bc[r];
        }
        R[c * 9 + c] = beta;
    }
}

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

/* Householder QR with column pivoting of the 9 x 9 A stored by columns (A[9c + r]), in place:
 * on exit A's upper triangle is R of A P = Q R; the reflectors H_k = I - tau_k h_k h_k^T
 * (h_k[r] = 0 for r < k, h_k[k] = 1) give Q = H_0 ... H_8. */
static void qr_pivoted9(double *A, double hv[9][9], double *tau)
{
    int k, c, r;
    for (k = 0; k < 9; ++k) {
        double *ak = A + 9 * k, alpha, xn = 0.0, beta, best = -1.0;
        int piv = k;
        for (c = k; c < 9; ++c) {  /* the column of largest remaining norm */
            double nc = 0.0;
            for (r = k; r < 9; ++r) nc += A[9 * c + r] * A[9 * c + r];
            if (nc > best) { best = nc; piv = c; }
        }
        if (piv != k)
            for (r = 0; r < 9; ++r) { double tmp = ak[r]; ak[r] = A[9 * piv + r]; A[9 * piv + r] = tmp; }
        alpha = ak[k];
        for (r = k + 1; r < 9; ++r) xn += ak[r] * ak[r];
        tau[k] = 0.0;
        for (r = 0; r < 9; ++r) hv[k][r] = 0.0;
        if (xn == 0.0) continue;
        beta = sqrt(alpha * alpha + xn);
        if (alpha > 0.0) beta = -beta;
        tau[k] = (beta - alpha) / beta;
        hv[k][k] = 1.0;
        for (r = k + 1; r < 9; ++r) hv[k][r] = ak[r] / (alpha - beta);
        for (c = k + 1; c < 9; ++c) {
            double *ac = A + 9 * c, w = 0.0;
            for (r = k; r < 9; ++r) w += hv[k][r] * ac[r];
            w *= tau[k];
            for (r = k; r < 9; ++r) ac[r] -= w * hv[k][r];
        }
        ak[k] = beta;
        for (r = k + 1; r < 9; ++r) ak[r] = 0.0;
    }
}

/* Singular values s (descending) and the smallest right singular vector v of the 9 x 9 upper
 * triangle R (row-major), by Jacobi on a preconditioned factor (Drmac and Veselic): the QR with
 * column pivoting Y^T P = Q R' gives Y = P R'^T Q^T, so Y's right singular vectors are Q times
 * those of R'^T.  From Y = R, INIT_PRECONDITION such steps, then one-sided Jacobi on the last
 * R'^T, whose columns are nearly orthogonal (fewer sweeps than on R itself).  Orthogonal
 * transformations only: V as accurate as Jacobi on R.  Returns 0, or -1 when the sweeps do not
 * settle. */
static int design_svd(const double *R, double *s, double *v)
{
    double A[81], X[81], Vx[81], hv[INIT_PRECONDITION][9][9], tau[INIT_PRECONDITION][9];
    int k, c, r, step;
    for (k = 0; k < 81; ++k) A[k] = R[k];  /* Y^T by columns (A[9c + r] = Y[c][r]) is Y row-major */
    for (step = 0; step < INIT_PRECONDITION; ++step) {
        qr_pivoted9(A, hv[step], tau[step]);
        /* the next Y = R'^T: Y^T = R' by columns is R' itself, the upper triangle of A */
        for (c = 0; c < 9; ++c)
            for (r = c + 1; r < 9; ++r) A[9 * c + r] = 0.0;
    }
    /* X = R'^T by columns: X[9c + r] = R'[c][r] = A[9r + c] */
    for (c = 0; c < 9; ++c)
        for (r = 0; r < 9; ++r) X[9 * c + r] = A[9 * r + c];
    if (jacobi_svd(9, 9, X, Vx, s) != 0) return -1;
    for (r = 0; r < 9; ++r) v[r] = Vx[72 + r];
    for (step = INIT_PRECONDITION - 1; step >= 0; --step)
        for (k = 8; k >= 0; --k) {  /* v <- Q v = H_0 ... H_8 v */
            double w = 0.0;
            if (tau[step][k] == 0.0) continue;
            for (r = k; r < 9; ++r) w += hv[step][k][r] * v[r];
            w *= tau[step][k];
            for (r = k; r < 9; ++r) v[r] -= w * hv[step][k][r];
        }
    return 0;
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

/* The k-th smallest of a[0..n-1] (Wirth's selection; a is reordered, a[0..k-1] <= a[k]). */
static double kth_smallest(double *a, int n, int k)
{
    int l = 0, h = n - 1;
    while (l < h) {
        const double piv = a[k];
        int i = l, j = h;
        do {
            while (a[i] < piv) ++i;
            while (piv < a[j]) --j;
            if (i <= j) { double t = a[i]; a[i] = a[j]; a[j] = t; ++i; --j; }
        } while (i <= j);
        if (j < k) l = i;
        if (k < i) h = j;
    }
    return a[k];
}

/* median_ratio of the k ratios in v (reordered). */
static double median_ratio(double *v, int k)
{
    double ratio;
    if (k < 3) return 1.0;
    ratio = kth_smallest(v, k, k / 2);
    if (k % 2 == 0) {
        double lo = v[0];
        int i;
        for (i = 1; i < k / 2; ++i) if (v[i] > lo) lo = v[i];
        ratio = (lo + ratio) / 2.0;
    }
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
