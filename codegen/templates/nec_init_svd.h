/*
 * nec_init_svd.h: the dense factorizations of the linear initialization (nec_initialize.c): the 8-point
 * design of a pair reduced to its 9 x 9 triangle by Householder QR in chunks of INIT_CHUNK rows
 * (qr_update, LAPACK's dlarfg / dlarf on the stacked matrix: the n x 9 design is never formed whole), and
 * its smallest right singular vector by a one-sided Jacobi SVD on a factor preconditioned by QR with
 * column pivoting (design_svd, Drmac and Veselic); jacobi_svd also serves the 3 x 3 Procrustes fits.
 * Static, included by nec_initialize.c alone (one translation unit: the chunk loop of its design and
 * these loops inline together).
 *
 * References: paper Section 6.1 (the 8-point initialization), eq. 4.2.
 */
#ifndef NEC_INIT_SVD_H
#define NEC_INIT_SVD_H

#include "nec_internal.h"

#include <float.h>
#include <math.h>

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

/* R <- the triangle of the QR of [R; B]: R 9 x 9 upper triangular (row-major), B k x 9 stored by
 * columns (B[c INIT_CHUNK + r]), overwritten.  One Householder reflector per column acting on R's
 * row c and B's rows (R is zero below its diagonal): LAPACK's dlarfg / dlarf on the stacked matrix. */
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

#endif
