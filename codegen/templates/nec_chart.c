/*
 * nec_chart.c: the corrected cost of a fully constrained point in the chart of its 3D point
 * (nec_casadi.objective.chart; the rule of docs/codegen.md "The chart evaluation", the same as
 * ConstrainedReducedCost(path="chart") in Python).
 *
 * For a point of a complete track whose 2M-3 constraints are all kept (mask 1), the feasible
 * set of (4.4) is locally the set of projections x~_k = pi(h_k), h_k = [A_k | b_k] X of one
 * homogeneous 3D point X (A_k, b_k: the camera of view k relative to view 0, a_k = (vec A_k
 * column-major, b_k)).  So the per-point minimum t = 4 min sum_k d_k^T W_k d_k (d_k = pi(h_k) - x_k,
 * W_k = D_k2^-1), its gradient and its Hessian in the motion follow from 3 unknowns: in the
 * chart X = Xh + N c (Xh unit, N = the Householder basis of its complement, exactly as
 * solvers/manifold.sphere_basis), per view the derivatives of objective/chart.py's kernel
 * reprojection_chart_4_3 at c = 0, here through h_k (h = (X^T (x) I_3) a is bilinear):
 *     g_c = Jc^T gh, H_cc = Jc^T Hh Jc (Jc = [A_k | b_k] N), g_a = X (x) gh, H_aa = (X X^T) (x) Hh,
 *     H_ac[(r, c), j] = X_c (Hh Jc)_rj + gh_r N_cj,    gh, Hh = the derivatives of 4 d^T W d in h
 * (the kernel itself is in nec_kernels.c; nec_chart_kernel_difference compares the two), then
 *     g_a = dt/da (envelope),   H_red = H_aa - H_ac H_cc^-1 H_ca = H_aa - F F^T,  F = H_ac L^-T,
 * L L^T = H_cc.  Per point: Xh from the triangulated start, polished by up to 5 Newton steps on c
 * (accepted when t does not increase, or when |c| <= 1e-8: below that the decrease of t is under
 * its rounding, as solvers/corrected_chart.py), then a final check (H_cc positive definite with
 * every pivot L_jj^2 > 1e-12 max_j |H_cc[j,j]|, |h_k[2]| > 1e-12 |h_k|, t finite); a point that
 * fails it, or has a mask entry below 1, or a non-finite start, takes the KKT path of
 * nec_corrected.c.  The final check and the derivatives reuse the polish's last chains.
 *
 * The Gauss-Newton model (want == 3; solvers/corrected_chart.py, the same rule): per view Hh -> 8 P2^T W P2
 * (the curvature of pi dropped), the Q^T N term of B6 dropped, L from the model's H_cc (a point whose
 * factorization fails keeps its H6 without reduction), no cameras' curvature: positive semi-definite,
 * the step's Hessian of nec_newton.c where the exact one is indefinite.
 *
 * The cameras, their jets and the motion-level accumulation are in nec_chart_motion.c.
 *
 * References: paper eq. 4.1, 4.3-4.4, 5.6-5.10, 5.15.
 */
#include "nec_internal.h"
#include "nec_dense.h"
#include "nec_kernels.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define NCAM (NEC_M - 1)
#define NA (12 * NCAM)
#define CHART_STEPS 5
#define CHART_CTOL 1e-13
#define CHART_SMALL_STEP 1e-8  /* accepted even if t rises by rounding (HP's solvers/corrected_chart.py) */
#define CHART_PIVOT 1e-12
#define CHART_DEPTH 1e-12
#define NEC_UNROLL _Pragma("GCC unroll 8")  /* the small loops inside a loop over the views (vector lanes) */

/* ------------------------------------------------------------------ one point */

/* N (4x3 column-major) = sphere_basis(X): the Householder construction of solvers/manifold.py. */
static void basis4(const double *X, double *N)
{
    double v[4], nv = 0.0, s;
    int i, c, col, k = 0;
    for (i = 1; i < 4; ++i) if (fabs(X[i]) > fabs(X[k])) k = i;
    s = X[k] >= 0.0 ? 1.0 : -1.0;
    for (i = 0; i < 4; ++i) v[i] = X[i] - (i == k ? s : 0.0);
    for (i = 0; i < 4; ++i) nv += v[i] * v[i];
    for (i = 0; i < 4; ++i) {
        col = 0;
        for (c = 0; c < 4; ++c) {
            double h;
            if (c == k) continue;
            h = (i == c) ? 1.0 : 0.0;
            if (!(nv < 1e-30)) h -= 2.0 * v[i] * v[c] / nv;
            N[i + 4 * col] = h;
            ++col;
        }
    }
}

/* Hh = 8 P2^T W P2 (3x3 row-major), P2 = dpi/dh (2x3) at h: the part of d2t/dh2 without the residual
 * (the Gauss-Newton part; chart_lanes adds the curvature of pi). */
static void gauss_newton_hh(const double *h, const double *W, double *Hh)
{
    double iz = 1.0 / h[2], p = h[0] * iz, q = h[1] * iz, P2[6], WP[6];
    int r, c;
    P2[0] = iz; P2[1] = 0.0; P2[2] = -p * iz; P2[3] = 0.0; P2[4] = iz; P2[5] = -q * iz;  /* dpi/dh, 2x3 */
    for (c = 0; c < 3; ++c) { WP[c] = W[0] * P2[c] + W[2] * P2[3 + c]; WP[3 + c] = W[1] * P2[c] + W[3] * P2[3 + c]; }
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) Hh[3 * r + c] = 8.0 * (P2[r] * WP[c] + P2[3 + r] * WP[3 + c]);
}

/* The chains of every view at Xh, N = sphere_basis(Xh) (the views are the vector lanes), in v: per view
 * t_k = 4 d^T W d and its chain through h_k = [A_k | b_k] X (X = Xh + N c, c = 0): h, Jc = dh/dc = [A_k | b_k] N,
 * gh = dt/dh, Hh = d2t/dh2 (row-major), HJ = Hh Jc.  Returns t = sum_k t_k, and g_c = sum Jc^T gh (3),
 * H_cc = sum Jc^T Hh Jc (3x3 row-major) summed in the views' order: the kernel's t, g_c, H_cc.
 * aT, WT: the cameras and the metrics by entry then view; xT: the point's x_k, y_k; vT: 1 for a view that sees
 * the point, 0 for one that does not (its x_k, y_k 0: iz = 0 makes its t, gh and Hh 0). */
static double chart_lanes(const double *restrict aT, const double *restrict WT, const double *restrict xT,
                          const double *restrict vT, const double *restrict Xh, const double *restrict N, double *g,
                          double *H, nec_chart_views *restrict v)
{
    double gl[3][M], Hl[9][M], t = 0.0;
    const double X0 = Xh[0], X1 = Xh[1], X2 = Xh[2], X3 = Xh[3];
    int k, r, j;
#define A_(e) aT[(e) * M + k]
#define JC_(r, j) (A_(r) * N[4 * (j)] + A_((r) + 3) * N[1 + 4 * (j)] + A_((r) + 6) * N[2 + 4 * (j)] + A_(9 + (r)) * N[3 + 4 * (j)])
    for (k = 0; k < M; ++k) {  /* every statement per view: one vector over the views */
        double h0 = A_(0) * X0 + A_(3) * X1 + A_(6) * X2 + A_(9) * X3;
        double h1 = A_(1) * X0 + A_(4) * X1 + A_(7) * X2 + A_(10) * X3;
        double h2 = A_(2) * X0 + A_(5) * X1 + A_(8) * X2 + A_(11) * X3;
        double J00 = JC_(0, 0), J01 = JC_(0, 1), J02 = JC_(0, 2), J10 = JC_(1, 0), J11 = JC_(1, 1), J12 = JC_(1, 2);
        double J20 = JC_(2, 0), J21 = JC_(2, 1), J22 = JC_(2, 2);
        double W0 = WT[k], W1 = WT[M + k], W2 = WT[2 * M + k], W3 = WT[3 * M + k];
        double iz = vT[k] != 0.0 ? 1.0 / h2 : 0.0, p = h0 * iz, q = h1 * iz, d0 = p - xT[k], d1 = q - xT[M + k];
        double r0 = W0 * d0 + W2 * d1, r1 = W1 * d0 + W3 * d1;
        double gh0 = 8.0 * r0 * iz, gh1 = 8.0 * r1 * iz, gh2 = -8.0 * (p * r0 + q * r1) * iz;
        /* Hh = 8 P2^T W P2 (P2 = dpi/dh = [[iz, 0, -p iz], [0, iz, -q iz]]), then the curvature of pi */
        double P02 = -p * iz, P12 = -q * iz;
        double WP00 = W0 * iz, WP01 = W2 * iz, WP02 = W0 * P02 + W2 * P12;
        double WP10 = W1 * iz, WP11 = W3 * iz, WP12 = W1 * P02 + W3 * P12;
        double H00 = 8.0 * (iz * WP00), H01 = 8.0 * (iz * WP01), H02 = 8.0 * (iz * WP02);
        double H10 = 8.0 * (iz * WP10), H11 = 8.0 * (iz * WP11), H12 = 8.0 * (iz * WP12);
        double H20 = 8.0 * (P02 * WP00 + P12 * WP10), H21 = 8.0 * (P02 * WP01 + P12 * WP11);
        double H22 = 8.0 * (P02 * WP02 + P12 * WP12);
        H02 -= 8.0 * r0 * iz * iz; H20 -= 8.0 * r0 * iz * iz;
        H12 -= 8.0 * r1 * iz * iz; H21 -= 8.0 * r1 * iz * iz;
        H22 += 16.0 * (p * r0 + q * r1) * iz * iz;
        v->h[0][k] = h0; v->h[1][k] = h1; v->h[2][k] = h2;
        v->Jc[0][k] = J00; v->Jc[1][k] = J01; v->Jc[2][k] = J02; v->Jc[3][k] = J10; v->Jc[4][k] = J11;
        v->Jc[5][k] = J12; v->Jc[6][k] = J20; v->Jc[7][k] = J21; v->Jc[8][k] = J22;
        v->Hh[0][k] = H00; v->Hh[1][k] = H01; v->Hh[2][k] = H02; v->Hh[3][k] = H10; v->Hh[4][k] = H11;
        v->Hh[5][k] = H12; v->Hh[6][k] = H20; v->Hh[7][k] = H21; v->Hh[8][k] = H22;
        v->gh[0][k] = gh0; v->gh[1][k] = gh1; v->gh[2][k] = gh2;
        v->t[k] = 4.0 * (d0 * r0 + d1 * r1);
        gl[0][k] = J00 * gh0 + J10 * gh1 + J20 * gh2;
        gl[1][k] = J01 * gh0 + J11 * gh1 + J21 * gh2;
        gl[2][k] = J02 * gh0 + J12 * gh1 + J22 * gh2;
    }
#undef JC_
#undef A_
    for (k = 0; k < M; ++k) {  /* HJ = Hh Jc, H_cc contributions Jc^T HJ */
#define HH_(r, s) v->Hh[3 * (r) + (s)][k]
#define JJ_(s, j) v->Jc[3 * (s) + (j)][k]
#define HJ_(r, j) (HH_(r, 0) * JJ_(0, j) + HH_(r, 1) * JJ_(1, j) + HH_(r, 2) * JJ_(2, j))
        double B00 = HJ_(0, 0), B01 = HJ_(0, 1), B02 = HJ_(0, 2), B10 = HJ_(1, 0), B11 = HJ_(1, 1), B12 = HJ_(1, 2);
        double B20 = HJ_(2, 0), B21 = HJ_(2, 1), B22 = HJ_(2, 2);
        v->HJ[0][k] = B00; v->HJ[1][k] = B01; v->HJ[2][k] = B02; v->HJ[3][k] = B10; v->HJ[4][k] = B11;
        v->HJ[5][k] = B12; v->HJ[6][k] = B20; v->HJ[7][k] = B21; v->HJ[8][k] = B22;
#define HC_(r, j, B0, B1, B2) Hl[3 * (r) + (j)][k] = JJ_(0, r) * B0 + JJ_(1, r) * B1 + JJ_(2, r) * B2
        HC_(0, 0, B00, B10, B20); HC_(0, 1, B01, B11, B21); HC_(0, 2, B02, B12, B22);
        HC_(1, 0, B00, B10, B20); HC_(1, 1, B01, B11, B21); HC_(1, 2, B02, B12, B22);
        HC_(2, 0, B00, B10, B20); HC_(2, 1, B01, B11, B21); HC_(2, 2, B02, B12, B22);
#undef HC_
#undef HJ_
#undef JJ_
#undef HH_
    }
    for (r = 0; r < 3; ++r) g[r] = 0.0;
    for (r = 0; r < 9; ++r) H[r] = 0.0;
    for (k = 0; k < M; ++k) {  /* the sums in the views' order */
        t += v->t[k];
        for (r = 0; r < 3; ++r) g[r] += gl[r][k];
        for (j = 0; j < 9; ++j) H[j] += Hl[j][k];
    }
    return t;
}

/* One view of the lanes as a nec_chart_view. */
static void lane_view(const nec_chart_views *v, int k, nec_chart_view *o)
{
    int r;
    for (r = 0; r < 3; ++r) { o->h[r] = v->h[r][k]; o->gh[r] = v->gh[r][k]; }
    for (r = 0; r < 9; ++r) { o->Jc[r] = v->Jc[r][k]; o->Hh[r] = v->Hh[r][k]; o->HJ[r] = v->HJ[r][k]; }
}

/* The kernel's g_a (12), H_aa (12x12, column-major) and H_ac (12x3, column-major) of one view from its
 * chain: h = (Xh^T (x) I_3) a, so g_a[r + 3c] = X_c gh_r, H_aa = (X X^T) (x) Hh and
 * H_ac[(r, c), j] = X_c (Hh Jc)_rj + gh_r N_cj (c = 3: b). */
static void view_a_jets(const nec_chart_view *v, const double *Xh, const double *N, double *ga, double *Haa,
                        double *Hac)
{
    int r, c, r2, c2, j;
    for (c = 0; c < 4; ++c)
        for (r = 0; r < 3; ++r) {
            int e = c < 3 ? r + 3 * c : 9 + r;
            if (ga) ga[e] = Xh[c] * v->gh[r];
            if (!Haa) continue;
            for (c2 = 0; c2 < 4; ++c2)
                for (r2 = 0; r2 < 3; ++r2) {
                    int e2 = c2 < 3 ? r2 + 3 * c2 : 9 + r2;
                    Haa[e + 12 * e2] = Xh[c] * Xh[c2] * v->Hh[3 * r + r2];
                }
            for (j = 0; j < 3; ++j) Hac[e + 12 * j] = Xh[c] * v->HJ[3 * r + j] + v->gh[r] * N[c + 4 * j];
        }
}

static void normalize4(double *X)
{
    double s = sqrt(X[0] * X[0] + X[1] * X[1] + X[2] * X[2] + X[3] * X[3]);
    int i;
    for (i = 0; i < 4; ++i) X[i] /= s;
}

/* The same in the cameras' SE(3) tangent coordinates phi (a = T6 phi to first order): with
 * G = dh/dphi = (X^T (x) I_3) T6 (3x6: columns A_k hat(e_i) X_{1:3}, then X_4 I), T6^T H_aa T6 = G^T Hh G
 * (added to H6, 6x6 row-major) and B6 = T6^T H_ac = G^T Hh Jc + Q^T N (6x3 row-major), Q = T6^T (gh (x) I_4)
 * (Q[c][i] = (A_k hat(e_i))^T gh at row c < 3, Q[3][3 + i] = gh_i); the model drops Q^T N.  Every camera
 * k = 1..M-1 at once (the vector lanes), the structural zeros of G and Q left out; H6 in HaaT (by entry
 * 6 p + q, q >= p, then camera: ch->Haa), B6 in B6T (by entry 3 p + j, then camera). */
static void phi_lanes(const nec_chart_views *restrict v, const double *restrict Xh, const double *restrict N,
                      const double *restrict RTT, double *restrict HaaT, double *restrict B6T, int model)
{
    const double X0 = Xh[0], X1 = Xh[1], X2 = Xh[2], X3 = Xh[3], qn = model ? 0.0 : 1.0;  /* the Q^T N term or not */
    int k;
    for (k = 1; k < M; ++k) {
        const int kc = k - 1;
        double G[3][3], HG[3][6], Q[3][3];
        int r, p, q, j;
#define gh(r) v->gh[r][k]
#define Hh(e) v->Hh[e][k]
#define HJ(e) v->HJ[e][k]
        NEC_UNROLL
        for (p = 0; p < 3; ++p)  /* G[r][p] (p < 3; G[r][3 + p] = X3 delta_rp), Q[c][p] (the rest of Q: gh at (3, 3 + p)) */
            NEC_UNROLL
            for (r = 0; r < 3; ++r) {
                const double *T = RTT + (size_t)NCAM * 9 * p;
                G[r][p] = T[r * NCAM + kc] * X0 + T[(r + 3) * NCAM + kc] * X1 + T[(r + 6) * NCAM + kc] * X2;
                Q[r][p] = T[3 * r * NCAM + kc] * gh(0) + T[(3 * r + 1) * NCAM + kc] * gh(1)
                          + T[(3 * r + 2) * NCAM + kc] * gh(2);
            }
        NEC_UNROLL
        for (r = 0; r < 3; ++r) {
            NEC_UNROLL
            for (q = 0; q < 3; ++q) HG[r][q] = Hh(3 * r) * G[0][q] + Hh(3 * r + 1) * G[1][q] + Hh(3 * r + 2) * G[2][q];
            NEC_UNROLL
            for (q = 0; q < 3; ++q) HG[r][3 + q] = Hh(3 * r + q) * X3;
        }
        NEC_UNROLL
        for (p = 0; p < 3; ++p) {
            NEC_UNROLL
            for (q = p; q < 3; ++q)
                HaaT[(6 * p + q) * NCAM + kc] += G[0][p] * HG[0][q] + G[1][p] * HG[1][q] + G[2][p] * HG[2][q];
            NEC_UNROLL
            for (q = 3; q < 6; ++q)
                HaaT[(6 * p + q) * NCAM + kc] += G[0][p] * HG[0][q] + G[1][p] * HG[1][q] + G[2][p] * HG[2][q];
            NEC_UNROLL
            for (j = 0; j < 3; ++j)
                B6T[(3 * p + j) * NCAM + kc] = G[0][p] * HJ(j) + G[1][p] * HJ(3 + j) + G[2][p] * HJ(6 + j)
                                               + qn * (Q[0][p] * N[4 * j] + Q[1][p] * N[1 + 4 * j] + Q[2][p] * N[2 + 4 * j]);
        }
        NEC_UNROLL
        for (p = 3; p < 6; ++p) {
            NEC_UNROLL
            for (q = p; q < 6; ++q) HaaT[(6 * p + q) * NCAM + kc] += X3 * HG[p - 3][q];
            NEC_UNROLL
            for (j = 0; j < 3; ++j)
                B6T[(3 * p + j) * NCAM + kc] = X3 * HJ(3 * (p - 3) + j) + qn * (gh(p - 3) * N[3 + 4 * j]);
        }
    }
#undef gh
#undef Hh
#undef HJ
}

/* The model's chains (want == 3): per seen view Hh <- 8 P2^T W P2 (no curvature of pi), HJ <- Hh Jc, and the
 * Cholesky factor of H_cc = sum_k Jc^T Hh Jc over the views (in H, their order); 0 when it fails. */
static int gauss_newton_factor(const nec_chart *ch, const double *vT, nec_chart_views *v, double *H)
{
    double Hl[9][M];
    int k, r, j;
    for (k = 0; k < M; ++k) {
        double h[3], Hh[9];
        for (r = 0; r < 3; ++r) h[r] = v->h[r][k];
        if (vT[k] != 0.0) gauss_newton_hh(h, ch->W + 4 * k, Hh);
        else for (r = 0; r < 9; ++r) Hh[r] = 0.0;  /* an unseen view: no term */
        for (r = 0; r < 3; ++r)
            for (j = 0; j < 3; ++j) {
                v->Hh[3 * r + j][k] = Hh[3 * r + j];
                v->HJ[3 * r + j][k] = Hh[3 * r] * v->Jc[j][k] + Hh[3 * r + 1] * v->Jc[3 + j][k] + Hh[3 * r + 2] * v->Jc[6 + j][k];
            }
    }
    for (k = 0; k < M; ++k)
        for (r = 0; r < 3; ++r)
            for (j = 0; j < 3; ++j)
                Hl[3 * r + j][k] = v->Jc[r][k] * v->HJ[j][k] + v->Jc[3 + r][k] * v->HJ[3 + j][k]
                                   + v->Jc[6 + r][k] * v->HJ[6 + j][k];
    for (r = 0; r < 9; ++r) H[r] = 0.0;
    for (k = 0; k < M; ++k)
        for (r = 0; r < 9; ++r) H[r] += Hl[r][k];
    return nec_d_chol(H, 3) == 0;
}

int nec_i_chart_point(nec_chart *ch, const double *x, const double *vis, int nc, const double *w, const double *X,
                      int want, double *t, double *xb, int *steps)
{
    double Xh[4], N[12], g[3], H[9], tt, big = 0.0, xT[2 * M], vT[M];
    nec_chart_views *cur = &ch->va, *cand = &ch->vb;
    int i, k, r, j, c, it, reduce = 1;
    *steps = 0;
    for (i = 0; i < nc; ++i) if (w[i] != 1.0) return 0;
    for (i = 0; i < 3; ++i) if (!isfinite(X[i])) return 0;
    for (k = 0; k < M; ++k) {
        vT[k] = vis ? vis[k] : 1.0;
        xT[k] = vT[k] != 0.0 ? x[3 * k] : 0.0;
        xT[M + k] = vT[k] != 0.0 ? x[3 * k + 1] : 0.0;
    }
    Xh[0] = X[0]; Xh[1] = X[1]; Xh[2] = X[2]; Xh[3] = 1.0;
    normalize4(Xh);
    basis4(Xh, N);
    tt = chart_lanes(ch->aT[0], ch->WT[0], xT, vT, Xh, N, g, H, cur);
    for (it = 0; it < CHART_STEPS; ++it) {  /* polish: Newton on c, accepted when t does not increase */
        double Lc[9], c[3], Xn[4], Nn[12], gn[3], Hn[9], tn, cn;
        nec_chart_views *sw;
        memcpy(Lc, H, sizeof(Lc));
        if (nec_d_chol(Lc, 3) != 0) break;
        memcpy(c, g, sizeof(c));
        nec_d_forward(Lc, 3, c, 1, 1);
        c[2] /= Lc[8];  /* back substitution L^T c = y */
        c[1] = (c[1] - Lc[7] * c[2]) / Lc[4];
        c[0] = (c[0] - Lc[3] * c[1] - Lc[6] * c[2]) / Lc[0];
        for (r = 0; r < 3; ++r) c[r] = -c[r];
        cn = sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
        if (cn <= CHART_CTOL) break;
        for (r = 0; r < 4; ++r) Xn[r] = Xh[r] + N[r] * c[0] + N[4 + r] * c[1] + N[8 + r] * c[2];
        normalize4(Xn);
        basis4(Xn, Nn);
        tn = chart_lanes(ch->aT[0], ch->WT[0], xT, vT, Xn, Nn, gn, Hn, cand);
        ++*steps;
        if (!(tn <= tt) && !(cn <= CHART_SMALL_STEP)) break;
        memcpy(Xh, Xn, sizeof(Xh)); memcpy(N, Nn, sizeof(N)); memcpy(g, gn, sizeof(g)); memcpy(H, Hn, sizeof(H));
        sw = cur; cur = cand; cand = sw;
        tt = tn;
    }
    /* the final check at the last accepted Xh */
    for (j = 0; j < 3; ++j) if (fabs(H[4 * j]) > big) big = fabs(H[4 * j]);
    if (!isfinite(tt) || nec_d_chol_floor(H, 3, CHART_PIVOT * big) != 0) return 0;  /* H <- L */
    for (k = 0; k < M; ++k) {  /* the seen views */
        double h0 = cur->h[0][k], h1 = cur->h[1][k], h2 = cur->h[2][k];
        if (vT[k] != 0.0 && !(fabs(h2) > CHART_DEPTH * sqrt(h0 * h0 + h1 * h1 + h2 * h2))) return 0;
    }
    for (k = 0; k < M; ++k) {  /* an unseen view's corrected point 0, as the Python cost's */
        if (vT[k] == 0.0) { xb[3 * k] = xb[3 * k + 1] = xb[3 * k + 2] = 0.0; continue; }
        xb[3 * k] = cur->h[0][k] / cur->h[2][k]; xb[3 * k + 1] = cur->h[1][k] / cur->h[2][k]; xb[3 * k + 2] = 1.0;
    }
    *t = tt;
    if (!want) return 1;
    if (want == 3 && !gauss_newton_factor(ch, vT, cur, H)) reduce = 0;
    for (k = 1; k < M; ++k) {
        double *gs = ch->ga + 12 * (k - 1);
        for (c = 0; c < 4; ++c)  /* g_a = X (x) gh */
            for (r = 0; r < 3; ++r) gs[c < 3 ? r + 3 * c : 9 + r] += Xh[c] * cur->gh[r][k];
    }
    if (want < 2) return 1;
    phi_lanes(cur, Xh, N, ch->RTT, ch->Haa, ch->B6T, want == 3);
    for (k = 0; k < NCAM; ++k)  /* B6 by columns: F6 below */
        for (r = 0; r < 6; ++r)
            for (j = 0; j < 3; ++j) ch->F6[j * U + 6 * k + r] = ch->B6T[(3 * r + j) * NCAM + k];
    if (!reduce) return 1;
    {
        double *f0 = ch->F6, *f1 = ch->F6 + U, *f2 = ch->F6 + 2 * U;
        for (r = 0; r < U; ++r) {  /* F6 = T6^T H_ac L^-T: every row's forward substitution at once */
            f0[r] = f0[r] / H[0];
            f1[r] = (f1[r] - H[3] * f0[r]) / H[4];
            f2[r] = (f2[r] - H[6] * f0[r] - H[7] * f1[r]) / H[8];
        }
        for (r = 0; r < U; ++r) {  /* S6 += F6 F6^T, upper triangle */
            double a0 = f0[r], a1 = f1[r], a2 = f2[r], *Sr = ch->S6 + (size_t)r * U;
            for (j = r; j < U; ++j) Sr[j] += a0 * f0[j] + a1 * f1[j] + a2 * f2[j];
        }
    }
    return 1;
}

/* The chain of nec_chart.c against the CasADi kernel reprojection_chart_4_3 at one (point, view): the
 * largest absolute difference over its six outputs (tests/codegen/test_chart_c.py). */
double nec_chart_kernel_difference(const double *x, const double *W, const double *Xh, const double *N, const double *a)
{
    const double *arg[NEC_KERNEL_SZ_ARG + 1];
    double *res[NEC_KERNEL_SZ_RES + 1];
    casadi_int iw[NEC_KERNEL_SZ_IW + 1];
    double wk[NEC_KERNEL_SZ_W + 1], kt, kg[3], kH[9], kga[12], kHaa[144], kHac[36];
    double ga[12], Haa[144], Hac[36], gc[3] = {0.0, 0.0, 0.0}, Hcc[9], t, big = 0.0;
    double aT[12 * M], WT[4 * M], xT[2 * M], vT[M], gs[3], Hs[9];
    nec_chart_view v;
    nec_chart_views *vs = (nec_chart_views *)malloc(sizeof(nec_chart_views));
    int r, j, k;
    if (!vs) return NAN;
    arg[0] = x; arg[1] = W; arg[2] = Xh; arg[3] = N; arg[4] = a;
    res[0] = &kt; res[1] = kg; res[2] = kH; res[3] = kga; res[4] = kHaa; res[5] = kHac;
    reprojection_chart_4_3(arg, res, iw, wk, 0);
    for (k = 0; k < M; ++k) {  /* chart_lanes with every view (a, W, x): lane 0 */
        for (r = 0; r < 12; ++r) aT[r * M + k] = a[r];
        for (r = 0; r < 4; ++r) WT[r * M + k] = W[r];
        xT[k] = x[0]; xT[M + k] = x[1];
        vT[k] = 1.0;
    }
    chart_lanes(aT, WT, xT, vT, Xh, N, gs, Hs, vs);
    lane_view(vs, 0, &v);
    t = vs->t[0];
    free(vs);
    for (j = 0; j < 3; ++j) gc[j] = v.Jc[j] * v.gh[0] + v.Jc[3 + j] * v.gh[1] + v.Jc[6 + j] * v.gh[2];
    for (r = 0; r < 3; ++r)
        for (j = 0; j < 3; ++j) Hcc[3 * r + j] = v.Jc[r] * v.HJ[j] + v.Jc[3 + r] * v.HJ[3 + j] + v.Jc[6 + r] * v.HJ[6 + j];
    view_a_jets(&v, Xh, N, ga, Haa, Hac);
#define NEC_CHART_DIFF(p, q) do { double dd = fabs((p) - (q)); if (!(dd <= big)) big = dd; } while (0)
    NEC_CHART_DIFF(t, kt);
    for (r = 0; r < 3; ++r) NEC_CHART_DIFF(gc[r], kg[r]);
    for (r = 0; r < 9; ++r) NEC_CHART_DIFF(Hcc[r], kH[r]);  /* symmetric */
    for (r = 0; r < 12; ++r) NEC_CHART_DIFF(ga[r], kga[r]);
    for (r = 0; r < 144; ++r) NEC_CHART_DIFF(Haa[r], kHaa[r]);
    for (r = 0; r < 36; ++r) NEC_CHART_DIFF(Hac[r], kHac[r]);
#undef NEC_CHART_DIFF
    return big;
}
