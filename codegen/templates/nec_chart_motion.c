/*
 * nec_chart_motion.c: the motion level of the chart evaluation of nec_chart.c (docs/codegen.md, "The
 * chart evaluation"): the cameras a_k = (vec A_k, b_k) of views 1..M-1 relative to view 0 and their
 * jets in the motion (nec_i_chart_setup), the sums of the chart points mapped to the motion
 * (nec_i_chart_motion) and the curvature of s_a^T a(u), and nec_camera_poses_jets (the same in the
 * tangent coordinates, for the tests).
 *
 * Speed (the motion level): the columns of Ja_k = da_k/du are tangent to SE(3) at (A_k, b_k), so
 * Ja_k = T6_k Jphi_k with T6_k = [vec(A_k hat(e_i)) | e_b,i] and Jphi_k = diag(I/2, I) T6_k^T Ja_k.
 * Per point only F6 = T6^T F (6 x 3 per camera) and S6 += F6 F6^T (6(M-1) square) are formed;
 * sum H_aa stays 12 x 12 per camera.  Once per evaluation, as Ja_k = T6_k Jphi_k:
 *     Ja^T (sum H_red) Ja = Jphi^T (blockdiag(T6_k^T sum H_aa,k T6_k) - S6) Jphi,
 * plus the curvature of s_a^T a(u) (s_a = sum g_a) in u.  The cameras' jets in the natural
 * coordinates u of kernels.py (R_i(u) = R_i (I + W + W^2/2), p_i(u) = p_i + dp_i):
 *     A_{k+1} = R_k(u) A_k,  b_{k+1} = R_k(u) b_k + p_k(u)  (A_0 = I, b_0 = 0),
 * forward for Ja, and by the adjoints Lambda_i = S_{i+1} + R_{i+1}^T Lambda_{i+1} (S_k = the 3x3 of s
 * on A_k), lambda_i likewise on b, for the Hessian of s^T a:
 *     block i (omega_a, omega_b):  <G_i, Sym_ab A_i> + gamma_i . Sym_ab b_i,  Sym_ab = (h_a h_b + h_b h_a)/2,
 *     blocks i < j (omega_a of j, column q of i):  [sum_c dA_j,c/du_q x G_j,c + db_j/du_q x gamma_j]_a,
 * G_i = R_i^T Lambda_i, gamma_i = R_i^T lambda_i, h_a = hat(e_a).  nec_camera_poses_jets maps them to the
 * tangent coordinates as the essentials (Je = Je_u T, Hess = T^T H_u T - (g_p . P) I_c) and is checked
 * against camera_poses_jets / camera_poses_curvature (tests/codegen/test_chart_c.py).
 *
 * The Gauss-Newton model (want == 3 in nec_chart.c) has no cameras' curvature (Hc NULL).
 *
 * References: paper eq. 4.1, 4.3-4.4, 5.6-5.10, 5.15.
 */
#include "nec_internal.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define NCAM (NEC_M - 1)
#define NA (12 * NCAM)

/* ------------------------------------------------------------------ the cameras and their jets */

static void hat_of(int a, double *h)  /* hat(e_a), row-major */
{
    memset(h, 0, 9 * sizeof(double));
    if (a == 0) { h[5] = -1.0; h[7] = 1.0; }
    else if (a == 1) { h[2] = 1.0; h[6] = -1.0; }
    else { h[1] = -1.0; h[3] = 1.0; }
}

/* Y (column-major 3x3, a vec(A) block) = R Z, R row-major, Z column-major. */
static void rmul(const double *R, const double *Z, double *Y)
{
    int r, c;
    for (c = 0; c < 3; ++c)
        for (r = 0; r < 3; ++r) Y[r + 3 * c] = R[3 * r] * Z[3 * c] + R[3 * r + 1] * Z[1 + 3 * c] + R[3 * r + 2] * Z[2 + 3 * c];
}

void nec_i_chart_setup(nec_chart *ch, const double *R, const double *P, const double *D, int derivs)
{
    int k, i, a, q, r, c;
    memset(ch->a, 0, sizeof(ch->a));
    ch->a[0] = ch->a[4] = ch->a[8] = 1.0;
    for (k = 1; k < M; ++k) {  /* a_k = (R A_{k-1}, R b_{k-1} + p) */
        const double *Ri = R + 9 * (k - 1), *pi = P + 3 * (k - 1), *ap = ch->a + 12 * (k - 1);
        double *ak = ch->a + 12 * k;
        rmul(Ri, ap, ak);
        for (r = 0; r < 3; ++r) ak[9 + r] = Ri[3 * r] * ap[9] + Ri[3 * r + 1] * ap[10] + Ri[3 * r + 2] * ap[11] + pi[r];
    }
    for (k = 0; k < M; ++k) {
        const double *Dk = D + 9 * k;
        double det = Dk[0] * Dk[4] - Dk[1] * Dk[3];
        ch->W[4 * k] = Dk[4] / det; ch->W[4 * k + 1] = -Dk[3] / det;
        ch->W[4 * k + 2] = -Dk[1] / det; ch->W[4 * k + 3] = Dk[0] / det;
    }
    for (k = 0; k < M; ++k) {  /* by entry then view: the lanes of chart_lanes */
        for (r = 0; r < 12; ++r) ch->aT[r][k] = ch->a[12 * k + r];
        for (r = 0; r < 4; ++r) ch->WT[r][k] = ch->W[4 * k + r];
    }
    for (k = 1; k < M; ++k)  /* T6 rotation rows: vec(A_k hat(e_i)) */
        for (i = 0; i < 3; ++i) {
            double h[9], *o = ch->RT + 27 * (k - 1) + 9 * i;
            const double *A = ch->a + 12 * k;
            hat_of(i, h);
            for (c = 0; c < 3; ++c)
                for (r = 0; r < 3; ++r) o[r + 3 * c] = A[r] * h[c] + A[r + 3] * h[3 + c] + A[r + 6] * h[6 + c];
        }
    for (k = 0; k < NCAM; ++k)
        for (r = 0; r < 27; ++r) ch->RTT[r * NCAM + k] = ch->RT[27 * k + r];
    memset(ch->ga, 0, sizeof(ch->ga));
    ch->derivs = derivs;
    if (!derivs) return;
    memset(ch->Haa, 0, sizeof(ch->Haa));
    memset(ch->S6, 0, sizeof(ch->S6));
    memset(ch->Ja, 0, sizeof(ch->Ja));
    for (k = 1; k < M; ++k) {  /* rows of camera k from those of k-1 (forward) */
        const double *Ri = R + 9 * (k - 1), *ap = ch->a + 12 * (k - 1);
        double *Jk = ch->Ja + (size_t)12 * (k - 1) * U;
        const double *Jp = k > 1 ? ch->Ja + (size_t)12 * (k - 2) * U : NULL;
        for (q = 0; q < 6 * (k - 1); ++q) {  /* earlier blocks: R times the previous camera's column */
            double Z[12], Y[9];
            for (r = 0; r < 12; ++r) Z[r] = Jp[(size_t)r * U + q];
            rmul(Ri, Z, Y);
            for (r = 0; r < 9; ++r) Jk[(size_t)r * U + q] = Y[r];
            for (r = 0; r < 3; ++r) Jk[(size_t)(9 + r) * U + q] = Ri[3 * r] * Z[9] + Ri[3 * r + 1] * Z[10] + Ri[3 * r + 2] * Z[11];
        }
        for (a = 0; a < 3; ++a) {  /* block k-1: omega_a -> R hat(e_a) (A_{k-1}, b_{k-1}); dp_a -> e_a on b */
            double h[9], Rh[9], Y[9];
            int col = 6 * (k - 1) + a;
            hat_of(a, h);
            nec_i_mat3_mul(Ri, h, Rh);
            rmul(Rh, ap, Y);
            for (r = 0; r < 9; ++r) Jk[(size_t)r * U + col] = Y[r];
            for (r = 0; r < 3; ++r) Jk[(size_t)(9 + r) * U + col] = Rh[3 * r] * ap[9] + Rh[3 * r + 1] * ap[10] + Rh[3 * r + 2] * ap[11];
            Jk[(size_t)(9 + a) * U + col + 3] = 1.0;
        }
    }
}

/* Hc (U x U, full) += Hessian in u of s^T a(u) (s: NA, the cameras of views 1..M-1). */
static void camera_curvature(const nec_chart *ch, const double *R, const double *s, double *Hc)
{
    double Lam[9], lam[3], G[9 * NCAM], gam[3 * NCAM];
    int i, j, a, b, r, c, q;
    memset(Lam, 0, sizeof(Lam));
    memset(lam, 0, sizeof(lam));
    for (i = M - 2; i >= 0; --i) {  /* Lambda_i = S_{i+1} + R_{i+1}^T Lambda_{i+1}; G_i = R_i^T Lambda_i */
        const double *S = s + 12 * i, *Ri = R + 9 * i;
        double *Gi = G + 9 * i, *gi = gam + 3 * i;
        if (i < M - 2) {
            const double *Rn = R + 9 * (i + 1);
            double T[9], t3[3];
            for (c = 0; c < 3; ++c)
                for (r = 0; r < 3; ++r) T[r + 3 * c] = Rn[r] * Lam[3 * c] + Rn[3 + r] * Lam[1 + 3 * c] + Rn[6 + r] * Lam[2 + 3 * c];
            for (r = 0; r < 3; ++r) t3[r] = Rn[r] * lam[0] + Rn[3 + r] * lam[1] + Rn[6 + r] * lam[2];
            memcpy(Lam, T, sizeof(T));
            memcpy(lam, t3, sizeof(t3));
        } else {
            memset(Lam, 0, sizeof(Lam));
            memset(lam, 0, sizeof(lam));
        }
        for (r = 0; r < 9; ++r) Lam[r] += S[r];
        for (r = 0; r < 3; ++r) lam[r] += S[9 + r];
        for (c = 0; c < 3; ++c)
            for (r = 0; r < 3; ++r) Gi[r + 3 * c] = Ri[r] * Lam[3 * c] + Ri[3 + r] * Lam[1 + 3 * c] + Ri[6 + r] * Lam[2 + 3 * c];
        for (r = 0; r < 3; ++r) gi[r] = Ri[r] * lam[0] + Ri[3 + r] * lam[1] + Ri[6 + r] * lam[2];
    }
    for (i = 0; i < M - 1; ++i) {  /* block i, omega-omega: <G_i, Sym_ab A_i> + gamma_i . Sym_ab b_i */
        const double *A = ch->a + 12 * i, *Gi = G + 9 * i, *gi = gam + 3 * i;
        for (a = 0; a < 3; ++a)
            for (b = 0; b < 3; ++b) {
                double ha[9], hb[9], Sy[9], v = 0.0;
                hat_of(a, ha);
                hat_of(b, hb);
                for (r = 0; r < 3; ++r)
                    for (c = 0; c < 3; ++c) {
                        double x = 0.0;
                        for (q = 0; q < 3; ++q) x += ha[3 * r + q] * hb[3 * q + c] + hb[3 * r + q] * ha[3 * q + c];
                        Sy[3 * r + c] = 0.5 * x;
                    }
                for (r = 0; r < 3; ++r)
                    for (c = 0; c < 3; ++c) {
                        double sa = Sy[3 * r] * A[3 * c] + Sy[3 * r + 1] * A[1 + 3 * c] + Sy[3 * r + 2] * A[2 + 3 * c];
                        v += Gi[r + 3 * c] * sa;
                    }
                for (r = 0; r < 3; ++r) v += gi[r] * (Sy[3 * r] * A[9] + Sy[3 * r + 1] * A[10] + Sy[3 * r + 2] * A[11]);
                Hc[(6 * i + a) * U + 6 * i + b] += v;
            }
    }
    for (j = 1; j < M - 1; ++j) {  /* blocks i < j: omega_a of j against column q < 6j */
        const double *Gj = G + 9 * j, *gj = gam + 3 * j, *Jj = ch->Ja + (size_t)12 * (j - 1) * U;
        for (q = 0; q < 6 * j; ++q) {
            double v[3] = {0.0, 0.0, 0.0}, Y[12];
            for (r = 0; r < 12; ++r) Y[r] = Jj[(size_t)r * U + q];
            for (c = 0; c < 4; ++c) {  /* Y_c x G_c (c = 3: db x gamma) */
                const double *y = Y + 3 * c, *g = c < 3 ? Gj + 3 * c : gj;
                v[0] += y[1] * g[2] - y[2] * g[1];
                v[1] += y[2] * g[0] - y[0] * g[2];
                v[2] += y[0] * g[1] - y[1] * g[0];
            }
            for (a = 0; a < 3; ++a) {
                Hc[(6 * j + a) * U + q] += v[a];
                Hc[q * U + 6 * j + a] += v[a];
            }
        }
    }
}


/* ------------------------------------------------------------------ the motion level */

void nec_i_chart_motion(nec_chart *ch, const double *R, double *gu, double *Hu, double *Hc)
{
    double *M6 = ch->S6, *Y = ch->Y;
    int k, a, b, e, r, q;
    for (a = 0; a < U; ++a) {  /* gu = Ja^T s_a */
        double s = 0.0;
        for (e = 0; e < NA; ++e) s += ch->Ja[(size_t)e * U + a] * ch->ga[e];
        gu[a] = s;
    }
    if (!Hu) return;
    for (a = 0; a < U; ++a)  /* M6 = -S6, full */
        for (b = a; b < U; ++b) M6[(size_t)a * U + b] = M6[(size_t)b * U + a] = -M6[(size_t)a * U + b];
    for (k = 0; k < NCAM; ++k) {  /* M6 += blockdiag H6_k (= T6_k^T sum H_aa,k T6_k); Jphi_k = diag(I/2, I) T6_k^T Ja_k */
        const double *Jk = ch->Ja + (size_t)12 * k * U, *Hk = ch->Haa + k, *RT = ch->RT + 27 * k;
        int hi = 6 * (k + 1);    /* camera k+1 depends on the blocks 0..k of u */
        for (a = 0; a < 6; ++a)
            for (q = 0; q < 6; ++q) M6[(size_t)(6 * k + a) * U + 6 * k + q] += Hk[(a <= q ? 6 * a + q : 6 * q + a) * NCAM];
        for (a = 0; a < 3; ++a)
            for (b = 0; b < U; ++b) {
                double s = 0.0;
                if (b < hi) for (r = 0; r < 9; ++r) s += RT[9 * a + r] * Jk[(size_t)r * U + b];
                ch->Jphi[(size_t)(6 * k + a) * U + b] = 0.5 * s;
                ch->Jphi[(size_t)(6 * k + 3 + a) * U + b] = b < hi ? Jk[(size_t)(9 + a) * U + b] : 0.0;
            }
    }
    for (a = 0; a < U; ++a) {  /* Y = M6 Jphi (row r of Jphi: columns below 6 (r / 6 + 1)) */
        double *Ya = Y + (size_t)a * U;
        for (b = 0; b < U; ++b) Ya[b] = 0.0;
        for (r = 0; r < U; ++r) {
            double f = M6[(size_t)a * U + r];
            const double *Jr = ch->Jphi + (size_t)r * U;
            int hi = 6 * (r / 6 + 1);
            if (f == 0.0) continue;
            for (b = 0; b < hi; ++b) Ya[b] += f * Jr[b];
        }
    }
    for (r = 0; r < U; ++r) {  /* Hu += Jphi^T Y (upper) */
        const double *Yr = Y + (size_t)r * U, *Jr = ch->Jphi + (size_t)r * U;
        int hi = 6 * (r / 6 + 1);
        for (a = 0; a < hi; ++a) {
            double f = Jr[a];
            double *Ha = Hu + (size_t)a * U;
            if (f == 0.0) continue;
            for (b = a; b < U; ++b) Ha[b] += f * Yr[b];
        }
    }
    if (Hc) camera_curvature(ch, R, ch->ga, Hc);  /* (none in the model) */
}

/* ------------------------------------------------------------------ the cameras' jets, public (tests) */

int nec_camera_poses_jets(const double *R, const double *P, const double *s, double *a, double *Ja, double *H)
{
    nec_chart *ch = (nec_chart *)calloc(1, sizeof(nec_chart));
    double V[NP * NC], *Hc = NULL, gp = 0.0;
    int i, b, c, q, k;
    if (!ch) return NEC_ERR_MEMORY;
    {
        double D1[9 * NEC_M];
        for (i = 0; i < 9 * M; ++i) D1[i] = (i % 9 == 0 || i % 9 == 4) ? 1.0 : 0.0;
        nec_i_chart_setup(ch, R, P, D1, 1);
    }
    nec_i_sphere_basis(P, V);
    memcpy(a, ch->a + 12, sizeof(double) * NA);
    for (i = 0; i < NA; ++i) {  /* Ja T: omega columns copy; c columns = sum_k dp_k V_k */
        const double *Ji = ch->Ja + (size_t)i * U;
        for (k = 0; k < M - 1; ++k)
            for (b = 0; b < 3; ++b) Ja[(size_t)i * DD + 3 * k + b] = Ji[6 * k + b];
        for (c = 0; c < NC; ++c) {
            double v = 0.0;
            for (k = 0; k < M - 1; ++k)
                for (b = 0; b < 3; ++b) v += Ji[6 * k + 3 + b] * V[(3 * k + b) * NC + c];
            Ja[(size_t)i * DD + 3 * (M - 1) + c] = v;
        }
    }
    if (s && H) {
        double *T = (double *)calloc((size_t)U * DD, sizeof(double));
        Hc = (double *)calloc((size_t)U * U, sizeof(double));
        if (!Hc || !T) { free(T); free(Hc); free(ch); return NEC_ERR_MEMORY; }
        camera_curvature(ch, R, s, Hc);
        for (k = 0; k < M - 1; ++k)
            for (b = 0; b < 3; ++b) {
                double gpk = 0.0;
                for (i = 0; i < NA; ++i) gpk += ch->Ja[(size_t)i * U + 6 * k + 3 + b] * s[i];
                gp += gpk * P[3 * k + b];
            }
        for (k = 0; k < M - 1; ++k)
            for (b = 0; b < 3; ++b) {
                T[(6 * k + b) * DD + 3 * k + b] = 1.0;
                for (c = 0; c < NC; ++c) T[(6 * k + 3 + b) * DD + 3 * (M - 1) + c] = V[(3 * k + b) * NC + c];
            }
        for (i = 0; i < DD; ++i)
            for (q = 0; q < DD; ++q) {
                double v = 0.0;
                int x1, x2;
                for (x1 = 0; x1 < U; ++x1) {
                    double t1 = T[x1 * DD + i];
                    if (t1 == 0.0) continue;
                    for (x2 = 0; x2 < U; ++x2) v += t1 * Hc[x1 * U + x2] * T[x2 * DD + q];
                }
                if (i == q && i >= 3 * (M - 1)) v -= gp;
                H[i * DD + q] = v;
            }
        free(Hc);
        free(T);
    }
    free(ch);
    return 0;
}
