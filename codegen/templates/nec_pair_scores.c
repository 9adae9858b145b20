/*
 * nec_pair_scores.c: the two-view pieces of the pair-consistency test in C99, the mirror of
 * nec_casadi.diagnostics.two_view (pair_scores, refine_pairs; used by
 * nec_casadi.diagnostics.consistency.pair_consistency with backend "c").
 *
 * A consecutive pair (a, b) of n points with metric blocks Da, Db and motion (R, p), |p| = 1:
 *   - the whitened residuals z_i = 2 c_i / sqrt(G_i), c_i = a_i^T E b_i, E = R^T hat(p) (4.2),
 *     G_i = (E b_i)^T Da (E b_i) + (E^T a_i)^T Db (E^T a_i); sum z_i^2 is the two-view F_n (4.17);
 *   - the forward-difference Jacobian of z on the pair manifold SO(3) x S^2 (step FD_STEP): three
 *     rotation probes exp(h e_k) R and two translation probes (p + h t_j) / |p + h t_j| with (t_0, t_1)
 *     = (u, p x u), u = p x e / |p x e|, e the axis of the smallest |p_i| (two_view._tangent);
 *   - the Gauss-Newton step d = -J^+ z (minimum norm, singular values below eps max(N, 5) s_max
 *     dropped as np.linalg.lstsq does; N the largest point count of the call, the padded size of
 *     the Python stack): Householder QR of J (N x 5), then back substitution when R is surely of
 *     full rank, else a one-sided Jacobi SVD of R;
 *   - the predicted decrease |J d|^2 and the retraction (exp(d_rot) R, (p + T d_tr) / |.|).
 * The forward differences amplify any rounding change by 1 / FD_STEP, so every product and sum of
 * the residuals, probes and retraction is done in the order of the numpy code (two_view's mat3,
 * unit, exp_rotations), with no FMA contraction (ISO C mode, -std=c99, as the library is built; a
 * GNU-mode build for an FMA target may differ from numpy in the Jacobian's last bits): the same bits.
 * The refinement (nec_pair_refine) is two_view.refine_pairs: Gauss-Newton with step halving
 * (accept the first decrease, 10 halvings at most), PAIR_STEPS steps at most, each run with its own
 * stop rule (predicted decrease below stop_below); its least squares use sequential sums, operation
 * by operation as nec_casadi.diagnostics.householder, so both take the same steps.
 *
 * Files: the residuals and the small geometry in nec_pair_residuals.h (static inline: the probes of
 * pair_step inline them), the least squares in nec_pair_lstsq.h; here the Gauss-Newton pass, the
 * refinement and the entry points.
 *
 * References: paper eq. 4.2, 4.17 (two views); 5.8 (Rodrigues).
 */
#include "nec_internal.h"
#include "nec_pair_residuals.h"
#include "nec_pair_lstsq.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define PAIR_STEPS 12  /* two_view.STEPS */
#define M_PI_VALUE 3.14159265358979323846

/* ------------------------------------------------------------------ one Gauss-Newton pass */

/* two_view._gauss_newton_step of one pair at (R, p), |p| = 1: F (value), the step d and its predicted
 * decrease.  sequential: the refinement's least squares (per_pair, sequential sums: the arithmetic
 * numpy mirrors), else the scores' (four-chain sums; numpy's batched SVD agrees to rounding).
 * work: 12 n doubles. */
static void pair_step(const double *R, const double *p, int n, int nmax, int sequential, const double *rows,
                      const double *Da, const double *Db, double *work, double *value, double *d, double *predicted)
{
    static const double axes[3][3] = {{FD_STEP, 0.0, 0.0}, {0.0, FD_STEP, 0.0}, {0.0, 0.0, FD_STEP}};
    double *z = work, *J = work + PROBES * (size_t)n, *r = J + PAIR_DOF * (size_t)n;
    double T[6], E[9], Rk[9], Pk[9], q[3], F;
    int k, i, t;
    pair_tangent(p, T);
    pair_essential(R, p, E);
    pair_z(E, n, rows, Da, Db, z);
    for (k = 0; k < 3; ++k) {  /* ROTATION_PROBES[k] @ R */
        pair_exp(axes[k], Pk);
        nec_i_mat3_mul(Pk, R, Rk);
        pair_essential(Rk, p, E);
        pair_z(E, n, rows, Da, Db, z + (size_t)(1 + k) * n);
    }
    for (t = 0; t < 2; ++t) {  /* (p + h t_j) / |p + h t_j| */
        double nq;
        for (i = 0; i < 3; ++i) q[i] = p[i] + FD_STEP * T[2 * i + t];
        nq = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]);
        for (i = 0; i < 3; ++i) q[i] /= nq;
        pair_essential(R, q, E);
        pair_z(E, n, rows, Da, Db, z + (size_t)(4 + t) * n);
    }
    for (k = 0; k < PAIR_DOF; ++k)
        for (i = 0; i < n; ++i) J[(size_t)k * n + i] = (z[(size_t)(k + 1) * n + i] - z[i]) / FD_STEP;
    F = pair_dot(z, z, n);
    memcpy(r, z, sizeof(double) * (size_t)n);
    memcpy(z + n, J, sizeof(double) * PAIR_DOF * (size_t)n);  /* keep J: the QR overwrites it */
    pair_lstsq(J, r, n, nmax, sequential, d);
    {
        const double *J0 = z + n, *J1 = J0 + n, *J2 = J1 + n, *J3 = J2 + n, *J4 = J3 + n;
        for (i = 0; i < n; ++i) r[i] = (((J0[i] * d[0] + J1[i] * d[1]) + J2[i] * d[2]) + J3[i] * d[3]) + J4[i] * d[4];
    }
    *value = F;
    *predicted = pair_dot(r, r, n);  /* |J d|^2 */
}

/* two_view.refine_pairs of one run from (R, p) (|p| = 1), in place: Gauss-Newton with step halving. */
static void pair_refine_one(double *R, double *p, int n, const double *rows, const double *Da, const double *Db,
                            double *ws, double stop_below, double *start, double *best, int *converged)
{
    double bst = NAN, F_end;
    int c, it;
    *start = NAN;
    *converged = 0;
    for (it = 0; it < PAIR_STEPS; ++it) {
        double value, pred, d[PAIR_DOF], t = 1.0;
        int found = 0;
        pair_step(R, p, n, n, 1, rows, Da, Db, ws, &value, d, &pred);  /* per_pair: its own size in the cutoff */
        if (it == 0) *start = value;
        bst = value;
        if (pred < stop_below) {
            *converged = 1;
            break;
        }
        while (t > 1e-3) {  /* step halving: accept the first decrease */
            double dt[PAIR_DOF], Rt[9], pt[3];
            for (c = 0; c < PAIR_DOF; ++c) dt[c] = t * d[c];
            pair_retract(R, p, dt, Rt, pt);
            if (pair_value(Rt, pt, n, rows, Da, Db, ws) < bst) {
                memcpy(R, Rt, sizeof(Rt));
                memcpy(p, pt, sizeof(pt));
                found = 1;
                break;
            }
            t *= 0.5;
        }
        if (!found) break;  /* no step decreased F */
    }
    F_end = pair_value(R, p, n, rows, Da, Db, ws);
    *best = (isnan(bst) || isnan(F_end)) ? NAN : (F_end < bst ? F_end : bst);  /* np.minimum */
}

/* consistency.shift_degs of one pair: the rotation angle of R2 R1^T and the angle between the lines
 * of p1 and p2, degrees. */
static void pair_shift(const double *R1, const double *p1, const double *R2, const double *p2, double *shift)
{
    double tr = 0.0, c, q;
    int i;
    for (i = 0; i < 9; ++i) tr += R2[i] * R1[i];
    c = (tr - 1.0) / 2.0;
    c = c < -1.0 ? -1.0 : (c > 1.0 ? 1.0 : c);
    q = fabs(p1[0] * p2[0] + p1[1] * p2[1] + p1[2] * p2[2]) / (pair_norm(p1) * pair_norm(p2));
    shift[0] = acos(c) * (180.0 / M_PI_VALUE);
    shift[1] = acos(q < 1.0 ? q : 1.0) * (180.0 / M_PI_VALUE);
}

/* Where pair i's points are: rows of a and b (x == NULL), or x[idx[o_i + t], views[i]] and
 * x[idx[o_i + t], views[i] + 1] of x (n x m x 3) with o_i the offset of pair i in idx. */
typedef struct {
    const double *a, *b;            /* the pairs' points one after another (x == NULL) */
    const double *x;                /* or the points of every view */
    const int *views, *idx;
    int n, m;
} pair_source;

static void pair_gather(const pair_source *src, int i, size_t offset, int count, double *rows)
{
    int t, c;
    if (!src->x) {
        pair_rows(count, src->a + 3 * offset, src->b + 3 * offset, rows);
        return;
    }
    for (t = 0; t < count; ++t) {
        const double *xa = src->x + 3 * ((size_t)src->idx[offset + t] * src->m + src->views[i]);
        for (c = 0; c < 3; ++c) {
            rows[(size_t)c * count + t] = xa[c];
            rows[(size_t)(3 + c) * count + t] = xa[3 + c];
        }
    }
}

/* Offsets of each pair's points, the largest count; NEC_ERR_INPUT on a count < 1 or, with x, a view
 * or point index out of range. */
static int pair_offsets(const pair_source *src, int k, const int *counts, size_t *offset, int *nmax)
{
    int i, t;
    size_t at = 0;
    *nmax = 0;
    for (i = 0; i < k; ++i) {
        if (counts[i] < 1) return NEC_ERR_INPUT;
        if (src->x && (src->views[i] < 0 || src->views[i] > src->m - 2)) return NEC_ERR_INPUT;
        offset[i] = at;
        if (src->x)
            for (t = 0; t < counts[i]; ++t)
                if (src->idx[at + t] < 0 || src->idx[at + t] >= src->n) return NEC_ERR_INPUT;
        at += (size_t)counts[i];
        if (counts[i] > *nmax) *nmax = counts[i];
    }
    return 0;
}

/* The scores (refine == 0) or refinements of k pairs; the metric blocks of pair i at Da + 9 da[i],
 * Db + 9 db[i] (da, db NULL: i).  shift (2k) may be NULL. */
static int pair_run(const pair_source *src, int k, const int *counts, const double *Da, const double *Db,
                    const int *da, const int *db, const double *R, const double *p, int refine,
                    const double *stop_below, double *start, double *best, double *Rn, double *pn, int *converged,
                    double *shift)
{
    size_t *offset;
    double *work;
    int i, nmax, rc;
    if (k < 0 || (k > 0 && !counts)) return NEC_ERR_INPUT;
    if (k == 0) return 0;
    offset = malloc(sizeof(size_t) * (size_t)k);
    if (!offset) return NEC_ERR_MEMORY;
    rc = pair_offsets(src, k, counts, offset, &nmax);
    work = rc ? NULL : malloc(sizeof(double) * 18 * (size_t)nmax);  /* rows (6 n), then pair_step's 12 n */
    if (!rc && !work) rc = NEC_ERR_MEMORY;
    for (i = 0; i < k && !rc; ++i) {
        const double *Dai = Da + 9 * (da ? da[i] : i), *Dbi = Db + 9 * (db ? db[i] : i);
        double *Ri = Rn + 9 * i, *pi = pn + 3 * i, *rows = work, *ws = work + 6 * (size_t)counts[i];
        double q[3], d[PAIR_DOF], np_ = pair_norm(p + 3 * i);
        int c, n = counts[i];
        pair_gather(src, i, offset[i], n, rows);
        for (c = 0; c < 3; ++c) q[c] = p[3 * i + c] / np_;
        if (!refine) {
            pair_step(R + 9 * i, q, n, nmax, 0, rows, Dai, Dbi, ws, start + i, d, best + i);
            pair_retract(R + 9 * i, q, d, Ri, pi);
        } else {
            memcpy(Ri, R + 9 * i, sizeof(double) * 9);
            memcpy(pi, q, sizeof(q));
            pair_refine_one(Ri, pi, n, rows, Dai, Dbi, ws, stop_below[i], start + i, best + i, converged + i);
        }
        if (shift) pair_shift(R + 9 * i, p + 3 * i, Ri, pi, shift + 2 * i);
    }
    free(work);
    free(offset);
    return rc;
}

/* ------------------------------------------------------------------ API */

int nec_pair_scores(int k, const int *counts, const double *a, const double *b, const double *Da,
                    const double *Db, const double *R, const double *p, double *value, double *predicted,
                    double *Rn, double *pn)
{
    pair_source src = {a, b, NULL, NULL, NULL, 0, 0};
    return pair_run(&src, k, counts, Da, Db, NULL, NULL, R, p, 0, NULL, value, predicted, Rn, pn, NULL, NULL);
}

int nec_pair_refine(int k, const int *counts, const double *a, const double *b, const double *Da,
                    const double *Db, const double *R, const double *p, const double *stop_below, double *start,
                    double *best, double *Rn, double *pn, int *converged)
{
    pair_source src = {a, b, NULL, NULL, NULL, 0, 0};
    if (k > 0 && !stop_below) return NEC_ERR_INPUT;
    return pair_run(&src, k, counts, Da, Db, NULL, NULL, R, p, 1, stop_below, start, best, Rn, pn, converged, NULL);
}

int nec_pair_scores_views(int n, int m, const double *x, const double *D, int k, const int *views,
                          const int *counts, const int *idx, const double *R, const double *p, double *out)
{
    pair_source src = {NULL, NULL, x, views, idx, n, m};
    int *nxt, i, rc;
    if (n < 1 || m < 2 || k < 0 || !x || !D || (k > 0 && (!views || !idx))) return NEC_ERR_INPUT;
    if (k == 0) return 0;
    nxt = malloc(sizeof(int) * (size_t)k);
    if (!nxt) return NEC_ERR_MEMORY;
    for (i = 0; i < k; ++i) nxt[i] = views[i] + 1;
    rc = pair_run(&src, k, counts, D, D, views, nxt, R, p, 0, NULL, out, out + k, out + 2 * (size_t)k,
                  out + 11 * (size_t)k, NULL, out + 14 * (size_t)k);
    free(nxt);
    return rc;
}

int nec_pair_refine_views(int n, int m, const double *x, const double *D, int k, const int *views,
                          const int *counts, const int *idx, const double *R, const double *p,
                          const double *stop_below, double *out)
{
    pair_source src = {NULL, NULL, x, views, idx, n, m};
    int *nxt, i, rc;
    if (n < 1 || m < 2 || k < 0 || !x || !D || (k > 0 && (!views || !idx || !stop_below))) return NEC_ERR_INPUT;
    if (k == 0) return 0;
    nxt = malloc(sizeof(int) * (size_t)k * 2);
    if (!nxt) return NEC_ERR_MEMORY;
    for (i = 0; i < k; ++i) nxt[i] = views[i] + 1;
    rc = pair_run(&src, k, counts, D, D, views, nxt, R, p, 1, stop_below, out, out + k, out + 2 * (size_t)k,
                  out + 11 * (size_t)k, nxt + k, out + 14 * (size_t)k);
    for (i = 0; i < k && !rc; ++i) out[16 * (size_t)k + i] = nxt[k + i];
    free(nxt);
    return rc;
}
