/*
 * nec_corrected_lanes2.h: the point Hessian of nec_corrected_kkt.h for two views (one constraint):
 * point_hessian2 (one point, K (5 x 5) by Gaussian elimination) and, for the measured start's groups of
 * NEC_MEASURED_LANES points (nec_i_measured_points2, nec_measured_lanes2.c), lanes_hessian2 (the augmented
 * K', its LDL^T over the lanes, vectorized) with fold_lanes2 (its sums folded into Hu and s once per
 * evaluation).  The same numbers as point_hessian to rounding (derivations/corrected.py, "augmented").
 * Every function is static and the header is included by nec_corrected.c alone, so that these loops
 * stay in nec_i_corrected_evaluate's translation unit (the library is built without LTO).
 *
 * References: paper eq. 4.3-4.7, 4.10, 5.10-5.15.
 */
#ifndef NEC_CORRECTED_LANES2_H
#define NEC_CORRECTED_LANES2_H

#include "nec_internal.h"

#include <math.h>
#include <string.h>

#if NEC_M == 2
#define NUT (U * (U + 1) / 2)  /* entries of the upper triangle of Hu */

/* lanes_hessian2's loops in one 8-wide vector where the target has them (AVX-512: gcc's default for
 * -march=native there is 4-wide, two registers per lane group; noinline: a function of another target
 * setting is not inlined into its caller anyway); elsewhere nothing.  Lane by lane the same operations, so
 * the same numbers.  Measured (m = 2, n = 100, C driver): the exact evaluation 7.5 -> 6.5 us.  Not for the
 * passes of nec_measured_lanes2.c: slower in one register than in two (3.8 -> 4.3 us per evaluation).  gcc 8 on
 * (the target option's first version). */
#if defined(__GNUC__) && __GNUC__ >= 8 && !defined(__clang__) && defined(__AVX512F__) && NEC_MEASURED_LANES == 8
#define NEC_LANES_WIDE __attribute__((noinline, target("prefer-vector-width=512")))
#else
#define NEC_LANES_WIDE
#endif

/* point_hessian for two views (one constraint): K (5 x 5) and B (5 x U) assembled as assemble_kkt does
 * (the same entries), K X = B by Gaussian elimination with partial pivoting, Hu (upper) -= 4 B^T X; no
 * augmentation, Schur complement or scratch (the same numbers to rounding).  0, or -1 (K singular). */
static int point_hessian2(const nec_ws *ws, const double *xb, const double *D, double w, double lam, double *s,
                          double *Hu, int gn)
{
    const double *E = ws->e, *JT = ws->JT;
    const double x1[3] = {xb[0], xb[1], 1.0}, x2[3] = {xb[3], xb[4], 1.0};
    double K[5][5], B[5][U], X[5][U], cl = gn ? 0.0 : w * lam, h[9];
    int a, b, c, r, u;
    for (a = 0; a < 3; ++a)
        for (c = 0; c < 3; ++c) {
            h[a + 3 * c] = w * x1[a] * x2[c];
            s[a + 3 * c] += 4.0 * lam * h[a + 3 * c];
        }
    if (w == 0.0) return 0;  /* no constraint: no derivative (assemble_kkt: no active constraint) */
    for (r = 0; r < 2; ++r) {  /* 2 W_j = 2 D_j2^-1 */
        const double *Dj = D + 9 * r;
        double det = Dj[0] * Dj[4] - Dj[1] * Dj[3];
        for (a = 0; a < 5; ++a) K[2 * r][a] = K[2 * r + 1][a] = 0.0;
        K[2 * r][2 * r] = 2.0 * Dj[4] / det;
        K[2 * r][2 * r + 1] = -2.0 * Dj[1] / det;
        K[2 * r + 1][2 * r] = -2.0 * Dj[3] / det;
        K[2 * r + 1][2 * r + 1] = 2.0 * Dj[0] / det;
    }
    for (a = 0; a < 2; ++a) {
        double s1 = 0.0, s2 = 0.0;
        for (b = 0; b < 2; ++b) K[a][2 + b] = K[2 + b][a] = cl * E[a + 3 * b];
        for (c = 0; c < 3; ++c) { s1 += E[a + 3 * c] * x2[c]; s2 += E[c + 3 * a] * x1[c]; }
        K[a][4] = K[4][a] = w * s1;
        K[2 + a][4] = K[4][2 + a] = w * s2;
    }
    K[4][4] = 1.0 - w;
    for (u = 0; u < U; ++u) {
        double bl = 0.0;
        for (a = 0; a < 2; ++a) {
            B[a][u] = cl * (x2[0] * JT[a * U + u] + x2[1] * JT[(a + 3) * U + u] + x2[2] * JT[(a + 6) * U + u]);
            B[2 + a][u] = cl * (x1[0] * JT[3 * a * U + u] + x1[1] * JT[(3 * a + 1) * U + u]
                                + x1[2] * JT[(3 * a + 2) * U + u]);
        }
        for (c = 0; c < 9; ++c) bl += h[c] * JT[c * U + u];
        B[4][u] = bl;
    }
    memcpy(X, B, sizeof(X));
    for (c = 0; c < 5; ++c) {  /* elimination with partial pivoting on K, applied to X */
        int p = c;
        for (r = c + 1; r < 5; ++r) if (fabs(K[r][c]) > fabs(K[p][c])) p = r;
        if (!(fabs(K[p][c]) > 0.0)) return -1;
        if (p != c) {
            for (a = 0; a < 5; ++a) { double tk = K[c][a]; K[c][a] = K[p][a]; K[p][a] = tk; }
            for (u = 0; u < U; ++u) { double tx = X[c][u]; X[c][u] = X[p][u]; X[p][u] = tx; }
        }
        for (r = c + 1; r < 5; ++r) {
            double f = K[r][c] / K[c][c];
            if (f == 0.0) continue;
            for (a = c + 1; a < 5; ++a) K[r][a] -= f * K[c][a];
            for (u = 0; u < U; ++u) X[r][u] -= f * X[c][u];
        }
    }
    for (c = 4; c >= 0; --c) {
        double inv = 1.0 / K[c][c];
        for (a = c + 1; a < 5; ++a)
            for (u = 0; u < U; ++u) X[c][u] -= K[c][a] * X[a][u];
        for (u = 0; u < U; ++u) X[c][u] *= inv;
    }
    {  /* B^T X in registers, then one update of Hu (no chain through memory from point to point) */
        double Hl[U][U];
        for (a = 0; a < U; ++a)
            for (b = a; b < U; ++b) {
                double acc = 0.0;
                for (r = 0; r < 5; ++r) acc += B[r][a] * X[r][b];
                Hl[a][b] = acc;
            }
        for (a = 0; a < U; ++a)
            for (b = a; b < U; ++b) Hu[a * U + b] -= 4.0 * Hl[a][b];
    }
    return 0;
}

/* point_hessian2 for the settled lanes of a group of measured points at once (ok[p]; xb 6 per lane, w and lam
 * one per lane): the augmented K' = [[Kuu + g c c^T, c], [c^T, 1 - w]] (g as measured_check's: Kuu + g c c^T is
 * what that check found positive definite) and B' = [Bu + g c B_lambda; B_lambda], LDL^T of K' without pivoting,
 * Z = L^-1 B', and Hu (upper) -= 4 (sum_r Z_r^T Z_r / d_r - g B_lambda^T B_lambda) (the augmented identity of
 * derivations/corrected.py; the same numbers as point_hessian2 to rounding).  One branch-free loop over the lanes
 * whose body is one lane's point (gcc vectorizes it over the lanes); the sums kept per lane in HL (entry e of the
 * upper triangle, row by row) and SL (s += 4 l_e, the entries of vec(E)), folded into Hu and s once per
 * evaluation by fold_lanes2 (a sum over the lanes here would be a sequential reduction left scalar).
 * done[p] = 1 for the lanes so added; a lane whose pivots fail (done 0) is left to point_hessian2.  check: ok comes
 * from nec_i_measured_points2 without its second-order test (lanes_check), made here instead: the first four
 * pivots of this LDL^T are that test's (the same expressions when not gn), ok[p] cleared where they fail. */
NEC_LANE_MATH_BEGIN
NEC_LANES_WIDE static void lanes_hessian2(const nec_ws *ws, const double *xb, const double *D, const double *w, const double *lam,
                           int *ok, int count, int gn, int check, double HL[NUT][NEC_MEASURED_LANES],
                           double SL[9][NEC_MEASURED_LANES], int *done)
{
    enum { P = NEC_MEASURED_LANES };
    const double *E = ws->e, *JT = ws->JT;
    const double E0 = E[0], E1 = E[1], E2 = E[2], E3 = E[3], E4 = E[4], E5 = E[5], E6 = E[6], E7 = E[7];
    double W2[2][4], X1[3][P], X2[3][P], WL[P], LM[P], OK[P], GD[P], PD[P], ID[5][P], LF[10][P], GC[4][P], GG[P];
    double XX[9][P], C1[3][P], C2[3][P], Z[5][U][P], B0[U][P];
    int p, j, r, u, a, b, e;
    for (j = 0; j < 2; ++j) {
        const double *Dj = D + 9 * j;
        double det = Dj[0] * Dj[4] - Dj[1] * Dj[3];
        W2[j][0] = 2.0 * Dj[4] / det; W2[j][1] = -2.0 * Dj[1] / det;
        W2[j][2] = -2.0 * Dj[3] / det; W2[j][3] = 2.0 * Dj[0] / det;
    }
    for (p = 0; p < P; ++p) {  /* a lane not settled (or padding) computes a point without constraint: zero */
        int q = p < count && ok[p] ? p : -1;
        for (r = 0; r < 3; ++r) {
            X1[r][p] = q < 0 ? (r == 2) : xb[6 * q + r];
            X2[r][p] = q < 0 ? (r == 2) : xb[6 * q + 3 + r];
        }
        WL[p] = q < 0 ? 0.0 : w[q];
        LM[p] = q < 0 ? 0.0 : lam[q];
        OK[p] = q < 0 ? 0.0 : 1.0;
    }
    for (p = 0; p < P; ++p) {  /* K', its LDL^T and the pivots' test, lane by lane */
        const double x10 = X1[0][p], x11 = X1[1][p], x12 = X1[2][p], x20 = X2[0][p], x21 = X2[1][p], x22 = X2[2][p];
        const double wl = WL[p], cl = gn ? 0.0 : wl * LM[p];
        double c0, c1, c2, c3, cc, sc, g, gc0, gc1, gc2, gc3, id0, id1, id2, id3;
        double K00, K10, K11, K20, K21, K22, K30, K31, K32, K33, d0, d1, d2, d3, d4;
        double L10, L20, L21, L30, L31, L32, L40, L41, L42, L43;
        c0 = wl * (E0 * x20 + E3 * x21 + E6 * x22);
        c1 = wl * (E1 * x20 + E4 * x21 + E7 * x22);
        c2 = wl * (E0 * x10 + E1 * x11 + E2 * x12);
        c3 = wl * (E3 * x10 + E4 * x11 + E5 * x12);
        cc = c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3;
        sc = (W2[0][0] + W2[0][3] + W2[1][0] + W2[1][3]) / 4.0;
        g = sc / (cc > 0.0 ? cc : 1.0);  /* the division unconditional (a conditional one is not if-converted) */
        g = (wl == 1.0) & (cc > 0.0) ? g : 0.0;
        gc0 = g * c0; gc1 = g * c1; gc2 = g * c2; gc3 = g * c3;
        K00 = W2[0][0] + gc0 * c0; K10 = W2[0][2] + gc1 * c0; K11 = W2[0][3] + gc1 * c1;
        K20 = cl * E0 + gc2 * c0; K21 = cl * E1 + gc2 * c1; K22 = W2[1][0] + gc2 * c2;
        K30 = cl * E3 + gc3 * c0; K31 = cl * E4 + gc3 * c1; K32 = W2[1][2] + gc3 * c2; K33 = W2[1][3] + gc3 * c3;
        d0 = K00; id0 = 1.0 / d0;
        L10 = K10 * id0; L20 = K20 * id0; L30 = K30 * id0; L40 = c0 * id0;
        d1 = K11 - L10 * L10 * d0; id1 = 1.0 / d1;
        L21 = (K21 - L20 * L10 * d0) * id1; L31 = (K31 - L30 * L10 * d0) * id1; L41 = (c1 - L40 * L10 * d0) * id1;
        d2 = K22 - L20 * L20 * d0 - L21 * L21 * d1; id2 = 1.0 / d2;
        L32 = (K32 - L30 * L20 * d0 - L31 * L21 * d1) * id2;
        L42 = (c2 - L40 * L20 * d0 - L41 * L21 * d1) * id2;
        d3 = K33 - L30 * L30 * d0 - L31 * L31 * d1 - L32 * L32 * d2; id3 = 1.0 / d3;
        L43 = (c3 - L40 * L30 * d0 - L41 * L31 * d1 - L42 * L32 * d2) * id3;
        d4 = (1.0 - wl) - L40 * L40 * d0 - L41 * L41 * d1 - L42 * L42 * d2 - L43 * L43 * d3;
        PD[p] = (d0 > 0.0) & (d1 > 0.0) & (d2 > 0.0) & (d3 > 0.0) ? 1.0 : 0.0;  /* lanes_check's test */
        GD[p] = (PD[p] != 0.0) & (d4 != 0.0) & (d4 - d4 == 0.0) & (L43 - L43 == 0.0) & (L42 - L42 == 0.0)
                & (OK[p] != 0.0) ? 1.0 : 0.0;
        XX[0][p] = x10 * x20; XX[1][p] = x11 * x20; XX[2][p] = x12 * x20;  /* vec(x~_1 x~_2^T) */
        XX[3][p] = x10 * x21; XX[4][p] = x11 * x21; XX[5][p] = x12 * x21;
        XX[6][p] = x10 * x22; XX[7][p] = x11 * x22; XX[8][p] = x12 * x22;
        C1[0][p] = cl * x10; C1[1][p] = cl * x11; C1[2][p] = cl * x12;
        C2[0][p] = cl * x20; C2[1][p] = cl * x21; C2[2][p] = cl * x22;
        ID[0][p] = id0; ID[1][p] = id1; ID[2][p] = id2; ID[3][p] = id3; ID[4][p] = 1.0 / d4;
        LF[0][p] = L10; LF[1][p] = L20; LF[2][p] = L21; LF[3][p] = L30; LF[4][p] = L31;
        LF[5][p] = L32; LF[6][p] = L40; LF[7][p] = L41; LF[8][p] = L42; LF[9][p] = L43;
        GC[0][p] = gc0; GC[1][p] = gc1; GC[2][p] = gc2; GC[3][p] = gc3; GG[p] = g;
    }
    for (u = 0; u < U; ++u) {  /* column u of B' (rows u_1, u_2, lambda) and of Z = L^-1 B' */
        const double J0 = JT[u], J1 = JT[U + u], J2 = JT[2 * U + u], J3 = JT[3 * U + u], J4 = JT[4 * U + u];
        const double J5 = JT[5 * U + u], J6 = JT[6 * U + u], J7 = JT[7 * U + u], J8 = JT[8 * U + u];
        for (p = 0; p < P; ++p) {
            double bl = XX[0][p] * J0 + XX[3][p] * J3 + XX[6][p] * J6 + XX[1][p] * J1 + XX[4][p] * J4
                        + XX[7][p] * J7 + XX[2][p] * J2 + XX[5][p] * J5 + XX[8][p] * J8;
            double b4 = WL[p] * bl, z0, z1, z2, z3;
            z0 = C2[0][p] * J0 + C2[1][p] * J3 + C2[2][p] * J6 + GC[0][p] * b4;
            z1 = C2[0][p] * J1 + C2[1][p] * J4 + C2[2][p] * J7 + GC[1][p] * b4;
            z2 = C1[0][p] * J0 + C1[1][p] * J1 + C1[2][p] * J2 + GC[2][p] * b4;
            z3 = C1[0][p] * J3 + C1[1][p] * J4 + C1[2][p] * J5 + GC[3][p] * b4;
            z1 -= LF[0][p] * z0;
            z2 -= LF[1][p] * z0 + LF[2][p] * z1;
            z3 -= LF[3][p] * z0 + LF[4][p] * z1 + LF[5][p] * z2;
            Z[4][u][p] = b4 - (LF[6][p] * z0 + LF[7][p] * z1 + LF[8][p] * z2 + LF[9][p] * z3);
            Z[0][u][p] = z0; Z[1][u][p] = z1; Z[2][u][p] = z2; Z[3][u][p] = z3; B0[u][p] = b4;
        }
    }
    for (a = 0, e = 0; a < U; ++a)
        for (b = a; b < U; ++b, ++e)
            for (p = 0; p < P; ++p) {
                double acc = -GG[p] * B0[a][p] * B0[b][p] + Z[0][a][p] * Z[0][b][p] * ID[0][p]
                             + Z[1][a][p] * Z[1][b][p] * ID[1][p] + Z[2][a][p] * Z[2][b][p] * ID[2][p]
                             + Z[3][a][p] * Z[3][b][p] * ID[3][p] + Z[4][a][p] * Z[4][b][p] * ID[4][p];
                HL[e][p] += GD[p] != 0.0 ? acc : 0.0;
            }
    for (p = 0; p < P; ++p) {  /* s += 4 l_e = 4 lambda w vec(x~_1 x~_2^T) (x~_j = [u_j; 1]) */
        const double x10 = X1[0][p], x11 = X1[1][p], x20 = X2[0][p], x21 = X2[1][p], wl = WL[p];
        const double f = GD[p] != 0.0 ? 4.0 * LM[p] : 0.0;
        SL[0][p] += f * (wl * x10 * x20); SL[1][p] += f * (wl * x11 * x20); SL[2][p] += f * (wl * x20);
        SL[3][p] += f * (wl * x10 * x21); SL[4][p] += f * (wl * x11 * x21); SL[5][p] += f * (wl * x21);
        SL[6][p] += f * (wl * x10); SL[7][p] += f * (wl * x11); SL[8][p] += f * wl;
    }
    for (p = 0; p < P; ++p) done[p] = GD[p] != 0.0;
    if (check)
        for (p = 0; p < count; ++p) ok[p] = ok[p] && PD[p] != 0.0;
}

NEC_LANE_MATH_END

/* Hu (upper) -= 4 and s += the lanes' sums of lanes_hessian2, once per evaluation. */
static void fold_lanes2(double HL[NUT][NEC_MEASURED_LANES], double SL[9][NEC_MEASURED_LANES], double *Hu, double *s)
{
    int a, b, e, p;
    for (a = 0, e = 0; a < U; ++a)
        for (b = a; b < U; ++b, ++e) {
            double sum = 0.0;
            for (p = 0; p < NEC_MEASURED_LANES; ++p) sum += HL[e][p];
            Hu[a * U + b] -= 4.0 * sum;
        }
    for (e = 0; e < 9; ++e) {
        double sum = 0.0;
        for (p = 0; p < NEC_MEASURED_LANES; ++p) sum += SL[e][p];
        s[e] += sum;
    }
}
#endif

#endif
