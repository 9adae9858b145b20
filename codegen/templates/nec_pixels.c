/*
 * nec_pixels.c: the pixel entry point nec_solve.
 *
 * Checks K (as nec_casadi.data.tracks.check_K), the initial motion and the pixels,
 * converts them to x = K^-1 [u v 1] with the metric D_j = diag(K2^-1 K2^-T, 0)
 * (nec_casadi.data.tracks.noise_metric), then runs the constraint selection
 * (nec_select.c) and the Newton method (nec_newton.c), for complete tracks
 * (visible NULL) and tracks with missing observations alike.  Too few points for
 * the 6M-7 unknowns (fewer constraints than unknowns, before or after the
 * selection) is an input error, not a "converged" motion.
 *
 * References: paper eq. 4.9, 4.18; Section 5.
 */
#include "nec_internal.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* |K^-1 [u v 1]| beyond this overflows the products of F_n (about |x|^4 |E|^2 / |D|). */
#define NEC_MAX_CALIBRATED 1e50

int nec_i_fail(nec_result *out, int code, const char *msg, int view)
{
    out->status = code;
    if (view >= 0) snprintf(out->message, sizeof(out->message), "%s (view %d)", msg, view + 1);
    else snprintf(out->message, sizeof(out->message), "%s", msg);
    return code;
}

/* K validated as nec_casadi.data.tracks.check_K; x = K^-1 [u v 1]; D_j = diag(K2^-1 K2^-T, 0). */
int nec_i_from_pixels(int n, const double *K, const double *uv, const int *visible, const double *R0,
                      const double *p0, nec_result *out, double *x, double *D, double *Pn)
{
    double Kn[9 * M], nP = 0.0;
    int i, j, a, b;
    if (n < 1) return nec_i_fail(out, NEC_ERR_INPUT, "no points", -1);
    for (j = 0; j < M; ++j) {
        const double *Kj = K + 9 * j;
        double det, k22 = Kj[8];
        if (!nec_i_all_finite(Kj, 9)) return nec_i_fail(out, NEC_ERR_CALIBRATION, "K has NaN or infinite entries", j);
        det = Kj[0] * (Kj[4] * Kj[8] - Kj[5] * Kj[7]) - Kj[1] * (Kj[3] * Kj[8] - Kj[5] * Kj[6])
            + Kj[2] * (Kj[3] * Kj[7] - Kj[4] * Kj[6]);
        if (fabs(k22) < 1e-12 || fabs(det) < 1e-12 * fmax(1.0, fabs(Kj[0] * Kj[4])))
            return nec_i_fail(out, NEC_ERR_CALIBRATION, "K is singular", j);
        for (i = 0; i < 9; ++i) Kn[9 * j + i] = Kj[i] / k22;
        if (fabs(Kn[9 * j + 3]) > 1e-9 || fabs(Kn[9 * j + 6]) > 1e-9 || fabs(Kn[9 * j + 7]) > 1e-9)
            return nec_i_fail(out, NEC_ERR_CALIBRATION, "K is not upper triangular", j);
    }
    for (i = 0; i < M - 1; ++i) {
        const double *Ri = R0 + 9 * i;
        double dev = 0.0, det;
        if (!nec_i_all_finite(Ri, 9) || !nec_i_all_finite(p0 + 3 * i, 3))
            return nec_i_fail(out, NEC_ERR_INPUT, "initial motion has NaN or infinite entries", i);
        for (a = 0; a < 3; ++a)
            for (b = 0; b < 3; ++b) {
                double s = 0.0;
                int c;
                for (c = 0; c < 3; ++c) s += Ri[3 * c + a] * Ri[3 * c + b];
                dev = fmax(dev, fabs(s - (a == b ? 1.0 : 0.0)));
            }
        det = Ri[0] * (Ri[4] * Ri[8] - Ri[5] * Ri[7]) - Ri[1] * (Ri[3] * Ri[8] - Ri[5] * Ri[6])
            + Ri[2] * (Ri[3] * Ri[7] - Ri[4] * Ri[6]);
        if (dev > 1e-6 || det < 0.0)
            return nec_i_fail(out, NEC_ERR_INPUT, "initial rotation is not a rotation matrix", i);
        for (a = 0; a < 3; ++a) nP += p0[3 * i + a] * p0[3 * i + a];
    }
    if (!isfinite(nP)) return nec_i_fail(out, NEC_ERR_INPUT, "initial translation too large (its norm overflows)", -1);
    if (!(nP > 0.0)) return nec_i_fail(out, NEC_ERR_INPUT, "initial motion has zero translation", -1);
    for (i = 0; i < n; ++i)
        for (j = 0; j < M; ++j)
            if ((!visible || visible[(size_t)M * i + j]) && !nec_i_all_finite(uv + (size_t)2 * M * i + 2 * j, 2))
                return nec_i_fail(out, NEC_ERR_INPUT, "pixel coordinates have NaN or infinite entries", -1);
    for (j = 0; j < M; ++j) {
        const double *k = Kn + 9 * j;
        double fx = k[0], s = k[1], fy = k[4];
        /* K2^-1 = [[1/fx, -s/(fx fy)], [0, 1/fy]] */
        double i00 = 1.0 / fx, i01 = -s / (fx * fy), i11 = 1.0 / fy;
        for (a = 0; a < 9; ++a) D[9 * j + a] = 0.0;
        D[9 * j + 0] = i00 * i00 + i01 * i01;
        D[9 * j + 1] = D[9 * j + 3] = i01 * i11;
        D[9 * j + 4] = i11 * i11;
        for (i = 0; i < n; ++i) {
            double *xi = x + (size_t)3 * M * i + 3 * j;
            if (visible && !visible[(size_t)M * i + j]) { xi[0] = xi[1] = xi[2] = 0.0; continue; }
            {
                double u = uv[(size_t)2 * M * i + 2 * j], v = uv[(size_t)2 * M * i + 2 * j + 1];
                double y1 = (v - k[5]) / fy, y0 = (u - k[2] - s * y1) / fx;
                if (!(fabs(y0) <= NEC_MAX_CALIBRATED && fabs(y1) <= NEC_MAX_CALIBRATED))
                    return nec_i_fail(out, NEC_ERR_INPUT, "calibrated point coordinates beyond 1e50 (pixels far outside "
                                      "the image, or a tiny focal length)", j);
                xi[0] = y0;
                xi[1] = y1;
                xi[2] = 1.0;
            }
        }
    }
    for (i = 0; i < NP; ++i) Pn[i] = p0[i] / sqrt(nP);
    return 0;
}

/* The constraints the points give: 2r-3 per point seen in r >= 2 views (all masked ones when
 * mask is given).  Fewer than the NEC_D unknowns of the motion cannot determine it. */
static long constraint_count(int n, const int *visible, const double *mask)
{
    long total = 0;
    int i, j, l;
    for (i = 0; i < n; ++i) {
        if (mask) {
            for (l = 0; l < L; ++l) total += mask[(size_t)L * i + l] != 0.0;
            continue;
        }
        if (!visible) { total += L; continue; }
        for (l = 0, j = 0; j < M; ++j) l += visible[(size_t)M * i + j] != 0;
        if (l >= 2) total += 2 * l - 3;
    }
    return total;
}

static int too_few(nec_result *out, long have, const char *what)
{
    char msg[160];
    snprintf(msg, sizeof(msg), "too few points: %s %ld constraints, the motion has %d unknowns", what, have,
             DD);
    return nec_i_fail(out, NEC_ERR_INPUT, msg, -1);
}

/* Pixel checks, calibrated points and metric, constraint masks at the initial motion (the rule
 * opt->reduce), Newton.  visible NULL: every view sees every point. */
int nec_solve(int n, const double *K, const double *uv, const int *visible, const double *R0,
              const double *p0, const nec_options *opt, nec_result *out)
{
    nec_options o;
    double D[9 * M], *x, *mask, P[NP];
    int i, j, rc, usable = 0;
    long have;
    memset(out, 0, sizeof(*out));
    if (opt) o = *opt; else nec_default_options(&o);
    if (n < 1) return nec_i_fail(out, NEC_ERR_INPUT, "no points", -1);
    if (nec_i_all_visible(n, visible)) visible = NULL;
    if (visible) {
        for (i = 0; i < n; ++i) {
            int r = 0;
            for (j = 0; j < M; ++j) r += visible[(size_t)M * i + j] != 0;
            usable += r >= 2;
        }
        if (usable == 0) return nec_i_fail(out, NEC_ERR_INPUT, "no point is seen in two or more views", -1);
    }
    have = constraint_count(n, visible, NULL);
    if (have < DD) return too_few(out, have, "the tracks give");
    x = (double *)malloc(sizeof(double) * (size_t)3 * M * n);
    mask = (double *)malloc(sizeof(double) * (size_t)L * n);
    if (!x || !mask) { free(x); free(mask); return nec_i_fail(out, NEC_ERR_MEMORY, "out of memory", -1); }
    rc = nec_i_from_pixels(n, K, uv, visible, R0, p0, out, x, D, P);
    if (rc == 0) {
        rc = nec_select_constraints(n, x, D, visible, R0, P, o.grammian_threshold, o.reduce, mask, out);
        if (rc != 0) nec_i_fail(out, rc, "out of memory", -1);
        else if ((have = constraint_count(n, NULL, mask)) < DD) rc = too_few(out, have, "the selection keeps");
        else {
            nec_result sel = *out;
            rc = nec_newton(n, x, D, visible, mask, R0, p0, &o, out, NULL);
            out->points_used = sel.points_used;
            out->points_left_out = sel.points_left_out;
            out->points_reduced = sel.points_reduced;
            out->degenerate_configuration = sel.degenerate_configuration;
        }
    }
    free(x);
    free(mask);
    return rc;
}
