/*
 * nec_rotation_only.c: the pure-rotation fit of consecutive pairs, the C mirror of
 * nec_casadi.diagnostics.rotation_only.rotation_only_residuals (the observability test of
 * nec_casadi.diagnostics.degeneracy.judge_degeneracy).
 *
 * Per pair (a_i, b_i), i < n_j: the best pure rotation b ~ pi(R a) (Procrustes on the bearings,
 * project_to_so3(nb^T na), then Gauss-Newton on the whitened transfer residuals
 * r = b - pi(R a), covariance C = D2 + J D1 J^T, J = d pi(R a) / da) and its residual
 * S_R = sum r^T C^-1 r.  The same steps as the Python: the forward-difference probes
 * exp(FD_STEP e_k) R, the Gauss-Newton step of the 3 x 3 normal equations (minimum norm on a
 * numerically rank-deficient system), a point behind the camera (depth at most 1e-12 |a|) rejects
 * a candidate (inf at the start, the end of the steps at a probe), and the stop rules: no
 * decrease, the verdict settled (S_R - stop_above > STOP_MARGIN times the last decrease), steps.
 *
 * The candidate of a step is evaluated alone (one pass: its value and whether a point falls
 * behind); only a candidate that is accepted and steps again gets its probes, in one pass over
 * the points that accumulates J^T J and J^T r directly (no per-point storage).  M plays no part.
 *
 * References: paper eq. 4.9 (D), Section 6.1 (T/R ratio, pure rotation).
 */
#include "nec_internal.h"

#include <float.h>
#include <math.h>
#include <stddef.h>

#define RO_FD_STEP 1e-7      /* rotation_only.FD_STEP */
#define RO_STOP_MARGIN 100.0 /* rotation_only.STOP_MARGIN */
#define RO_BEHIND 1e-12      /* a point is behind when its depth is at most this times |a| */

/* The closest rotation to A3 (3x3 row-major) in the Frobenius norm (geometry.project_to_so3):
 * one-sided Jacobi on the columns of A3 (G = A3 V with orthogonal columns, G = U S), then
 * R = [u1, u2, u1 x u2] [v1, v2, det(V) v3]^T for the singular values s1 >= s2 >= s3, which is
 * U diag(1, 1, det(U V^T)) V^T and needs no u3 (accurate when s3 is 0).  A rank below 2 (fewer
 * than two distinct bearings) has no unique answer: the missing directions are then completed
 * arbitrarily (numpy's SVD picks others). */
static void ro_project_to_so3(const double *A3, double *R)
{
    double G[9], V[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1}, s[3], u[9], v[9], det;
    int sweep, p, q, i, c, order[3] = {0, 1, 2};
    for (i = 0; i < 9; ++i) G[i] = A3[i];
    for (sweep = 0; sweep < 60; ++sweep) {
        int rotated = 0;
        for (p = 0; p < 2; ++p)
            for (q = p + 1; q < 3; ++q) {
                double al = 0.0, be = 0.0, ga = 0.0, zeta, t, cs, sn;
                for (i = 0; i < 3; ++i) {
                    al += G[3 * i + p] * G[3 * i + p];
                    be += G[3 * i + q] * G[3 * i + q];
                    ga += G[3 * i + p] * G[3 * i + q];
                }
                if (!(fabs(ga) > DBL_EPSILON * sqrt(al * be))) continue;
                rotated = 1;
                zeta = (be - al) / (2.0 * ga);
                t = (zeta >= 0.0 ? 1.0 : -1.0) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
                cs = 1.0 / sqrt(1.0 + t * t);
                sn = cs * t;
                for (i = 0; i < 3; ++i) {
                    double gp = G[3 * i + p], gq = G[3 * i + q], vp = V[3 * i + p], vq = V[3 * i + q];
                    G[3 * i + p] = cs * gp - sn * gq;
                    G[3 * i + q] = sn * gp + cs * gq;
                    V[3 * i + p] = cs * vp - sn * vq;
                    V[3 * i + q] = sn * vp + cs * vq;
                }
            }
        if (!rotated) break;
    }
    for (c = 0; c < 3; ++c) s[c] = sqrt(G[c] * G[c] + G[3 + c] * G[3 + c] + G[6 + c] * G[6 + c]);
    for (p = 0; p < 2; ++p) /* descending singular values */
        for (q = p + 1; q < 3; ++q)
            if (s[order[q]] > s[order[p]]) {
                c = order[p];
                order[p] = order[q];
                order[q] = c;
            }
    for (c = 0; c < 3; ++c)
        for (i = 0; i < 3; ++i) {
            v[3 * i + c] = V[3 * i + order[c]];
            u[3 * i + c] = s[order[c]] > 0.0 ? G[3 * i + order[c]] / s[order[c]] : 0.0;
        }
    if (!(s[order[0]] > 0.0)) { /* A3 = 0: any rotation fits equally; the identity */
        for (i = 0; i < 9; ++i) R[i] = (i % 4 == 0) ? 1.0 : 0.0;
        return;
    }
    if (!(s[order[1]] > DBL_EPSILON * s[order[0]])) { /* rank 1: u2 any unit vector orthogonal to u1 */
        int k = fabs(u[0]) < fabs(u[3]) ? (fabs(u[0]) < fabs(u[6]) ? 0 : 2) : (fabs(u[3]) < fabs(u[6]) ? 1 : 2);
        double e[3] = {0.0, 0.0, 0.0}, w[3], nw;
        e[k] = 1.0;
        w[0] = u[3] * e[2] - u[6] * e[1];
        w[1] = u[6] * e[0] - u[0] * e[2];
        w[2] = u[0] * e[1] - u[3] * e[0];
        nw = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
        for (i = 0; i < 3; ++i) u[3 * i + 1] = w[i] / nw;
    }
    u[2] = u[3] * u[7] - u[6] * u[4]; /* u3 = u1 x u2 */
    u[5] = u[6] * u[1] - u[0] * u[7];
    u[8] = u[0] * u[4] - u[3] * u[1];
    det = v[0] * (v[4] * v[8] - v[5] * v[7]) - v[1] * (v[3] * v[8] - v[5] * v[6]) + v[2] * (v[3] * v[7] - v[4] * v[6]);
    if (det < 0.0)
        for (i = 0; i < 3; ++i) v[3 * i + 2] = -v[3 * i + 2];
    for (i = 0; i < 3; ++i)
        for (c = 0; c < 3; ++c) R[3 * i + c] = u[3 * i] * v[3 * c] + u[3 * i + 1] * v[3 * c + 1] + u[3 * i + 2] * v[3 * c + 2];
}

/* The pair's noise metrics: d (D1: d11, d12, d22), e (D2), and whether D1 is isotropic and D2
 * diagonal (rotation_only.isotropic: the sums then without the zero terms, as the Python). */
typedef struct {
    double d11, d12, d22, e11, e12, e22;
    int iso;
} ro_metric;

/* The whitened residual z (2) of b ~ pi(y), y = R a, with its depth already checked positive
 * (rotation_only.transfer_block): C = D2 + J D1 J^T, J = d pi(R a) / da = (R_{0:2,:} - u R_{2,:}) / w;
 * z = L^T r with C^-1 = L L^T in closed form. */
static inline void ro_whiten(const double *R, const double *y, const double *b, const ro_metric *g, double *z)
{
    double iw = 1.0 / y[2], u0 = y[0] * iw, u1 = y[1] * iw, r0 = b[0] - u0, r1 = b[1] - u1;
    double j11 = (R[0] - u0 * R[6]) * iw, j12 = (R[1] - u0 * R[7]) * iw;
    double j21 = (R[3] - u1 * R[6]) * iw, j22 = (R[4] - u1 * R[7]) * iw;
    double c11, c12, c22, s22, sdet, inv;
    if (g->iso) {
        c11 = g->e11 + g->d11 * (j11 * j11 + j12 * j12);
        c12 = g->d11 * (j11 * j21 + j12 * j22);
        c22 = g->e22 + g->d11 * (j21 * j21 + j22 * j22);
    } else {
        c11 = g->e11 + j11 * (g->d11 * j11 + g->d12 * j12) + j12 * (g->d12 * j11 + g->d22 * j12);
        c12 = g->e12 + j11 * (g->d11 * j21 + g->d12 * j22) + j12 * (g->d12 * j21 + g->d22 * j22);
        c22 = g->e22 + j21 * (g->d11 * j21 + g->d12 * j22) + j22 * (g->d12 * j21 + g->d22 * j22);
    }
    s22 = sqrt(fmax(c22, 1e-300));
    sdet = sqrt(fmax(c11 * c22 - c12 * c12, 1e-300));
    inv = 1.0 / (s22 * sdet); /* one division: z1 = r1 / s22 = r1 sdet inv */
    z[0] = (c22 * r0 - c12 * r1) * inv;
    z[1] = r1 * sdet * inv;
}

/* Depth w at most RO_BEHIND |a| (len2 = |a|^2), without the square root: the point is behind. */
static inline int ro_behind(double w, double len2)
{
    return w <= 0.0 || w * w <= RO_BEHIND * RO_BEHIND * len2;
}

static inline void ro_rotate(const double *R, const double *a, double *y)
{
    y[0] = R[0] * a[0] + R[1] * a[1] + R[2] * a[2];
    y[1] = R[3] * a[0] + R[4] * a[1] + R[5] * a[2];
    y[2] = R[6] * a[0] + R[7] * a[1] + R[8] * a[2];
}

/* sum |z|^2 at R over the n points; 0 when a point falls behind (value then unset). */
static int ro_value(int n, const double *a, const double *b, const ro_metric *g, const double *R, double *value)
{
    double s = 0.0, y[3], z[2];
    int i;
    for (i = 0; i < n; ++i) {
        const double *ai = a + 3 * i;
        ro_rotate(R, ai, y);
        if (ro_behind(y[2], ai[0] * ai[0] + ai[1] * ai[1] + ai[2] * ai[2])) return 0;
        ro_whiten(R, y, b + 3 * i, g, z);
        s += z[0] * z[0] + z[1] * z[1];
    }
    *value = s;
    return 1;
}

/* ro_whiten of the four rotations of Rq (Rq[e][q]: entry e of rotation q, SoA) at one point a, b:
 * depth w[q] and whitened residual (z0[q], z1[q]); straight-line code over the four lanes (the
 * compiler's SIMD).  A lane whose depth is not positive gets non-finite z, which its caller drops. */
static inline void ro_lanes(const double Rq[9][4], const double *a, const double *b, const ro_metric *g,
                            double *w, double *z0, double *z1)
{
    double y0[4], y1[4], iw[4], u0[4], u1[4], r0[4], r1[4], j11[4], j12[4], j21[4], j22[4];
    double c11[4], c12[4], c22[4];
    int q;
    for (q = 0; q < 4; ++q) {
        y0[q] = Rq[0][q] * a[0] + Rq[1][q] * a[1] + Rq[2][q] * a[2];
        y1[q] = Rq[3][q] * a[0] + Rq[4][q] * a[1] + Rq[5][q] * a[2];
        w[q] = Rq[6][q] * a[0] + Rq[7][q] * a[1] + Rq[8][q] * a[2];
        iw[q] = 1.0 / w[q];
        u0[q] = y0[q] * iw[q];
        u1[q] = y1[q] * iw[q];
        r0[q] = b[0] - u0[q];
        r1[q] = b[1] - u1[q];
        j11[q] = (Rq[0][q] - u0[q] * Rq[6][q]) * iw[q];
        j12[q] = (Rq[1][q] - u0[q] * Rq[7][q]) * iw[q];
        j21[q] = (Rq[3][q] - u1[q] * Rq[6][q]) * iw[q];
        j22[q] = (Rq[4][q] - u1[q] * Rq[7][q]) * iw[q];
    }
    if (g->iso)
        for (q = 0; q < 4; ++q) {
            c11[q] = g->e11 + g->d11 * (j11[q] * j11[q] + j12[q] * j12[q]);
            c12[q] = g->d11 * (j11[q] * j21[q] + j12[q] * j22[q]);
            c22[q] = g->e22 + g->d11 * (j21[q] * j21[q] + j22[q] * j22[q]);
        }
    else
        for (q = 0; q < 4; ++q) {
            c11[q] = g->e11 + j11[q] * (g->d11 * j11[q] + g->d12 * j12[q]) + j12[q] * (g->d12 * j11[q] + g->d22 * j12[q]);
            c12[q] = g->e12 + j11[q] * (g->d11 * j21[q] + g->d12 * j22[q]) + j12[q] * (g->d12 * j21[q] + g->d22 * j22[q]);
            c22[q] = g->e22 + j21[q] * (g->d11 * j21[q] + g->d12 * j22[q]) + j22[q] * (g->d12 * j21[q] + g->d22 * j22[q]);
        }
    for (q = 0; q < 4; ++q) {
        double s22 = sqrt(fmax(c22[q], 1e-300)), sdet = sqrt(fmax(c11[q] * c22[q] - c12[q] * c12[q], 1e-300));
        double inv = 1.0 / (s22 * sdet);
        z0[q] = (c22[q] * r0[q] - c12[q] * r1[q]) * inv;
        z1[q] = r1[q] * sdet * inv;
    }
}

/* At R and its probes P_k R (P: the three exp(FD_STEP e_k)), one pass over the points: the value
 * sum |z|^2 (returns 0 when a point of R falls behind), and, unless a probe's point falls behind
 * (*probe_behind = 1, A and g then unset), A = J^T J and g = J^T z of the forward-difference
 * Jacobian J_k = (z(P_k R) - z(R)) / FD_STEP (A row-major 3x3; the differences summed unscaled,
 * then scaled by 1 / FD_STEP^2 and 1 / FD_STEP). */
static int ro_full(int n, const double *a, const double *b, const ro_metric *g, const double *R, const double *P,
                   double *value, int *probe_behind, double *A, double *gr)
{
    double Rq[9][4], Rp[9], s = 0.0, w[4], z0[4], z1[4], J[3][2];
    double a00 = 0, a01 = 0, a02 = 0, a11 = 0, a12 = 0, a22 = 0, g0 = 0, g1 = 0, g2 = 0, h2;
    int i, k, e, probes = 1;
    for (e = 0; e < 9; ++e) Rq[e][0] = R[e];
    for (k = 0; k < 3; ++k) {
        nec_i_mat3_mul(P + 9 * k, R, Rp);
        for (e = 0; e < 9; ++e) Rq[e][k + 1] = Rp[e];
    }
    for (i = 0; i < n; ++i) {
        const double *ai = a + 3 * i;
        double len2 = ai[0] * ai[0] + ai[1] * ai[1] + ai[2] * ai[2];
        ro_lanes(Rq, ai, b + 3 * i, g, w, z0, z1);
        if (ro_behind(w[0], len2)) return 0;
        s += z0[0] * z0[0] + z1[0] * z1[0];
        if (!probes || ro_behind(w[1], len2) || ro_behind(w[2], len2) || ro_behind(w[3], len2)) {
            probes = 0;
            continue;
        }
        for (k = 0; k < 3; ++k) { /* FD_STEP J: the scale applied once to the sums */
            J[k][0] = z0[k + 1] - z0[0];
            J[k][1] = z1[k + 1] - z1[0];
        }
        a00 += J[0][0] * J[0][0] + J[0][1] * J[0][1];
        a01 += J[0][0] * J[1][0] + J[0][1] * J[1][1];
        a02 += J[0][0] * J[2][0] + J[0][1] * J[2][1];
        a11 += J[1][0] * J[1][0] + J[1][1] * J[1][1];
        a12 += J[1][0] * J[2][0] + J[1][1] * J[2][1];
        a22 += J[2][0] * J[2][0] + J[2][1] * J[2][1];
        g0 += J[0][0] * z0[0] + J[0][1] * z1[0];
        g1 += J[1][0] * z0[0] + J[1][1] * z1[0];
        g2 += J[2][0] * z0[0] + J[2][1] * z1[0];
    }
    *value = s;
    *probe_behind = !probes;
    h2 = 1.0 / (RO_FD_STEP * RO_FD_STEP);
    A[0] = a00 * h2, A[1] = a01 * h2, A[2] = a02 * h2, A[4] = a11 * h2, A[5] = a12 * h2, A[8] = a22 * h2;
    A[3] = A[1], A[6] = A[2], A[7] = A[5];
    gr[0] = g0 / RO_FD_STEP, gr[1] = g1 / RO_FD_STEP, gr[2] = g2 / RO_FD_STEP;
    return 1;
}

/* The Gauss-Newton step d = -A^+ g of the normal equations A = J^T J (3x3) through the eigenvalues
 * of A: those at most rows * DBL_EPSILON times the largest (J numerically rank-deficient; lstsq's
 * cutoff in the singular values of J, squared, would sit below A's rounding) are dropped, which
 * gives lstsq's minimum-norm step (two_view.gauss_newton_steps). */
static void ro_step(const double *A, const double *gr, int rows, double *d)
{
    double lam[3], Q[9], top, cut, c;
    int i, k;
    nec_eigh(3, A, lam, Q);
    top = fmax(fabs(lam[0]), fabs(lam[2]));
    cut = (double)rows * DBL_EPSILON * top;
    d[0] = d[1] = d[2] = 0.0;
    for (k = 0; k < 3; ++k) {
        if (!(lam[k] > cut)) continue;
        c = (Q[k] * gr[0] + Q[3 + k] * gr[1] + Q[6 + k] * gr[2]) / lam[k];
        for (i = 0; i < 3; ++i) d[i] -= c * Q[3 * i + k];
    }
}

/* S_R of one pair (rotation_only.rotation_only_residual): see the file comment. */
static double ro_pair(int n, const double *a, const double *b, const ro_metric *g, int steps, int has_stop,
                      double stop_above, const double *P)
{
    double B[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0}, R[9], Rn[9], E[9], A[9], gr[3], d[3], best, value, decrease;
    int i, r, c, it, probe_behind;
    for (i = 0; i < n; ++i) { /* B = nb^T na */
        const double *ai = a + 3 * i, *bi = b + 3 * i;
        double la = sqrt(ai[0] * ai[0] + ai[1] * ai[1] + ai[2] * ai[2]);
        double lb = sqrt(bi[0] * bi[0] + bi[1] * bi[1] + bi[2] * bi[2]);
        for (r = 0; r < 3; ++r)
            for (c = 0; c < 3; ++c) B[3 * r + c] += (bi[r] / lb) * (ai[c] / la);
    }
    ro_project_to_so3(B, R);
    if (!ro_full(n, a, b, g, R, P, &best, &probe_behind, A, gr)) return INFINITY;
    for (it = 0; it < steps; ++it) {
        int more = it + 1 < steps;
        if (probe_behind) break;
        ro_step(A, gr, 2 * n, d);
        nec_i_so3_exp(d, E);
        nec_i_mat3_mul(E, R, Rn);
        if (!ro_value(n, a, b, g, Rn, &value) || !(value < best)) break;
        decrease = best - value;
        for (i = 0; i < 9; ++i) R[i] = Rn[i];
        best = value;
        if (has_stop && best - stop_above > RO_STOP_MARGIN * decrease) break;
        if (more && !ro_full(n, a, b, g, R, P, &value, &probe_behind, A, gr)) break; /* not reached: R was checked */
    }
    return best;
}

int nec_rotation_only(int k, const int *counts, const double *a, const double *b, const double *D1,
                      const double *D2, int steps, const double *stop_above, double *S)
{
    double P[27];
    size_t off = 0;
    int j;
    if (k < 0 || steps < 0 || (k > 0 && (!counts || !a || !b || !D1 || !D2 || !S))) return NEC_ERR_INPUT;
    for (j = 0; j < k; ++j)
        if (counts[j] < 0) return NEC_ERR_INPUT;
    for (j = 0; j < 3; ++j) { /* the probes exp(FD_STEP e_k) (rotation_only.PROBES) */
        double w[3] = {0.0, 0.0, 0.0};
        w[j] = RO_FD_STEP;
        nec_i_so3_exp(w, P + 9 * j);
    }
    for (j = 0; j < k; ++j) {
        const double *d = D1 + 4 * j, *e = D2 + 4 * j;
        ro_metric g = {d[0], d[1], d[3], e[0], e[1], e[3], d[1] == 0.0 && e[1] == 0.0 && d[0] == d[3]};
        S[j] = ro_pair(counts[j], a + 3 * off, b + 3 * off, &g, steps, stop_above != NULL,
                       stop_above ? stop_above[j] : 0.0, P);
        off += (size_t)counts[j];
    }
    return 0;
}
