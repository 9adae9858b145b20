/*
 * nec_corrected_kkt.h: one point's part of the exact Hessian of the corrected objective
 * (nec_casadi.objective.corrected.constrained_kkt_4_5), the KKT sensitivity of nec_corrected.c, any M.
 *
 * Per point (nec_corrected_points.c gives xbar = x~ and the multipliers lambda = G^-1 bt at
 * xbar): the Lagrangian
 *     l(u, lambda; e) = sum_j du_j^T W_j du_j + sum_l w_l lambda_l x~_j^T E_l x~_k,
 * u the 2M image-plane coordinates of x~ (x~_j = [u_j; 1]), W_j = D_j2^-1, y = (u, lambda);
 * with A_l the columns of A = E.Xbar restricted to the image planes (4.10):
 *     K = [[Kuu, Kul], [Kul^T, diag(1 - w)]],  Kuu = blockdiag(2 W_j) + sum_l w_l lambda_l (E_l2 at (j, k)),
 *     Kul = (w_l (E_l x~_k)_2 at u_j, w_l (E_l^T x~_j)_2 at u_k),
 *     B_u = rows w_l lambda_l d(E_l x~_k)_2 / d(E^T_l x~_j)_2 times Je,  B_lambda,l = w_l d(x~_j^T E_l x~_k),
 *     l_e = w_l lambda_l vec(x~_j x~_k^T);
 * the point adds -4 B^T K^-1 B to the Hessian and 4 l_e to s (the gradient Je^T (4 sum l_e) by the
 * envelope; curvature_5_15(4 sum l_e) added once by the caller).  B^T K^-1 B by the Schur complement on
 * the u-block (derived in derivations/corrected.py, "Schur"): with C C^T = Kuu, Z = C^-1 B_u, Ma = C^-1 Kul,
 *     N = Ma^T Ma - diag(1 - w)  (= -S, positive definite when the kept constraints are independent),
 *     B^T K^-1 B = Z^T Z - Q^T Q,  Q = Cn^-1 (B_lambda - Ma^T Z),  Cn Cn^T = N,
 * over the constraints with w_l != 0 (a constraint with w_l = 0 decouples: its row of B and
 * column of Kul vanish); if Kuu or N is not positive definite (K is indefinite; an unusual
 * point far from its optimum), a pivoted LU of the whole K instead.  In natural coordinates u
 * (the kernels' Je_u, ws->JT); nec_i_finish maps to the tangent coordinates.
 * Every function is static and the header is included by nec_corrected.c alone: point_hessian runs once
 * per point inside nec_i_corrected_evaluate (the library is built without LTO, so in another translation
 * unit it would be a call).  The two-view forms are in nec_corrected_lanes2.h.
 *
 * References: paper eq. 4.3-4.7, 4.10, 5.10-5.15.
 */
#ifndef NEC_CORRECTED_KKT_H
#define NEC_CORRECTED_KKT_H

#include "nec_internal.h"
#include "nec_dense.h"

#include <string.h>

#define NU (2 * NEC_M)           /* image-plane unknowns of one point */
#define NS (2 * NEC_M + NEC_L)   /* size of one point's KKT system */
#define UP ((NEC_U + 7) & ~7)    /* row stride of B_u, B_lambda: whole 8-column tiles, padding zero */

/* Scratch of one evaluation (one malloc per evaluation, not per point). */
typedef struct {
    double Kuu[NU * NU], Kul[NU * L], Bu[NU * UP], Bl[L * UP], N[L * L], Kf[NS * NS], Bf[NS * U], Xf[NS * U];
    double gam[L], Hp[UP * UP];
    int act[L], piv[NS];
} kkt_scratch;

/* Row h . Je_l of B (columns [6j, 6k) of constraint l): out[u] += sum_e h[e] JT[9 l + e][u]. */
static void add_je(const double *JT, int l, const double *h, double *out)
{
    int e, uu, lo = 6 * PJ(l), hi = 6 * PK(l);
    for (e = 0; e < 9; ++e) {
        const double *Jr = JT + (size_t)(9 * l + e) * U;
        double he = h[e];
        if (he == 0.0) continue;
        for (uu = lo; uu < hi; ++uu) out[uu] += he * Jr[uu];
    }
}

/* The augmented form of the KKT system (derived in derivations/corrected.py, "augmented"): for the
 * constraints with w_a = 1 (K's lambda-entry 0), Kuu' = Kuu + g_a c_a c_a^T and Bu' = Bu + g_a c_a
 * B_lambda,a (c_a the column a of Kul) give B^T K^-1 B = B'^T K'^-1 B' - sum_a g_a B_lambda,a^T B_lambda,a,
 * and make Kuu' positive definite near the point's optimum, where only the reduced Hessian on the
 * constraints' tangent space is known to be (about 15% of the points at m = 10 have an indefinite
 * Kuu).  g_a = mean diag(Kuu) / |c_a|^2 (0 for the others, k->gam). */
static void augment(kkt_scratch *k, const double *w, int na)
{
    double sc = 0.0;
    int a, r, q, c;
    for (r = 0; r < NU; ++r) sc += k->Kuu[r * NU + r];
    sc /= NU;
    for (a = 0; a < na; ++a) {
        double cc = 0.0, g;
        k->gam[a] = 0.0;
        if (w[k->act[a]] != 1.0) continue;
        for (r = 0; r < NU; ++r) cc += k->Kul[r * L + a] * k->Kul[r * L + a];
        if (!(cc > 0.0)) continue;
        g = k->gam[a] = sc / cc;
        for (r = 0; r < NU; ++r) {
            double cr = g * k->Kul[r * L + a];
            if (cr == 0.0) continue;
            for (q = 0; q < NU; ++q) k->Kuu[r * NU + q] += cr * k->Kul[q * L + a];
            for (c = 0; c < U; ++c) k->Bu[r * UP + c] += cr * k->Bl[a * UP + c];
        }
    }
}

/* b (n x UP, row-major) <- C^-1 b, C lower triangular n x n (nec_d_forward with the column count known). */
static void forward_up(const double *C, int n, double *b)
{
    int i, k, c;
    for (i = 0; i < n; ++i) {
        double inv = 1.0 / C[i * n + i], *bi = b + (size_t)i * UP;
        for (k = 0; k < i; ++k) {
            double f = C[i * n + k];
            const double *bk = b + (size_t)k * UP;
            if (f != 0.0)
                for (c = 0; c < UP; ++c) bi[c] -= f * bk[c];
        }
        for (c = 0; c < UP; ++c) bi[c] *= inv;
    }
}

/* out[u] += sum_c f[c] JT[9 l + e0 + c * es][u] (a row of B_u: three entries of vec(E_l)). */
static void add_je3(const double *JT, int l, int e0, int es, const double *f, double *out)
{
    int uu, lo = 6 * PJ(l), hi = 6 * PK(l);
    const double *J0 = JT + (size_t)(9 * l + e0) * U, *J1 = J0 + (size_t)es * U, *J2 = J1 + (size_t)es * U;
    for (uu = lo; uu < hi; ++uu) out[uu] += f[0] * J0[uu] + f[1] * J1[uu] + f[2] * J2[uu];
}

/* Kuu, Kul (active columns), Bu, Bl (active rows) and s += 4 l_e of one point; returns the active count.
 * gn: the multipliers' second-order terms dropped (Kuu = blockdiag(2 W_j), Bu = 0): the Gauss-Newton model
 * of a measured-start point (corrected_cost._kkt_part gauss_newton; the chart's model of such a point). */
static int assemble_kkt(const nec_ws *ws, const double *xb, const double *D, const double *w, const double *lam,
                        double *s, kkt_scratch *k, int gn)
{
    int j, l, a, b, c, na = 0;
    memset(k->Kuu, 0, sizeof(k->Kuu));
    memset(k->Bu, 0, sizeof(k->Bu));
    for (j = 0; j < M; ++j) {  /* 2 W_j = 2 D_j2^-1 (constrained_kkt_4_5's Dinv) */
        const double *Dj = D + 9 * j;
        double det = Dj[0] * Dj[4] - Dj[1] * Dj[3];
        k->Kuu[(2 * j) * NU + 2 * j] = 2.0 * Dj[4] / det;
        k->Kuu[(2 * j) * NU + 2 * j + 1] = -2.0 * Dj[1] / det;
        k->Kuu[(2 * j + 1) * NU + 2 * j] = -2.0 * Dj[3] / det;
        k->Kuu[(2 * j + 1) * NU + 2 * j + 1] = 2.0 * Dj[0] / det;
    }
    for (l = 0; l < L; ++l) {
        const double *E = ws->e + 9 * l;
        double xj[3], xk[3], wl = w[l], cl = gn ? 0.0 : w[l] * lam[l], h[9];
        int jj = PJ(l), kk = PK(l);
        if (wl == 0.0) continue;
        xj[0] = xb[3 * jj]; xj[1] = xb[3 * jj + 1]; xj[2] = 1.0;
        xk[0] = xb[3 * kk]; xk[1] = xb[3 * kk + 1]; xk[2] = 1.0;
        for (a = 0; a < 2; ++a)
            for (b = 0; b < 2; ++b) {
                k->Kuu[(2 * jj + a) * NU + 2 * kk + b] += cl * E[a + 3 * b];
                k->Kuu[(2 * kk + b) * NU + 2 * jj + a] += cl * E[a + 3 * b];
            }
        for (a = 0; a < NU; ++a) k->Kul[a * L + na] = 0.0;
        for (a = 0; a < 2; ++a) {
            double s1 = 0.0, s2 = 0.0;
            for (c = 0; c < 3; ++c) { s1 += E[a + 3 * c] * xk[c]; s2 += E[c + 3 * a] * xj[c]; }
            k->Kul[(2 * jj + a) * L + na] = wl * s1;
            k->Kul[(2 * kk + a) * L + na] = wl * s2;
        }
        for (c = 0; c < 3; ++c) { h[c] = cl * xk[c]; h[3 + c] = cl * xj[c]; }
        for (a = 0; a < 2; ++a) {  /* rows u_j, a: d(E x~_k)_a (entries a + 3c); rows u_k, a: d(E^T x~_j)_a (c + 3a) */
            add_je3(ws->JT, l, a, 3, h, k->Bu + (2 * jj + a) * UP);
            add_je3(ws->JT, l, 3 * a, 1, h + 3, k->Bu + (2 * kk + a) * UP);
        }
        for (a = 0; a < 3; ++a)
            for (c = 0; c < 3; ++c) {
                h[a + 3 * c] = wl * xj[a] * xk[c];
                s[9 * l + a + 3 * c] += 4.0 * lam[l] * h[a + 3 * c];
            }
        memset(k->Bl + na * UP, 0, sizeof(double) * UP);
        add_je(ws->JT, l, h, k->Bl + na * UP);
        k->act[na++] = l;
    }
    augment(k, w, na);
    return na;
}

/* Hp (UP x UP, tiles on and above the diagonal) += 4 (sum_r Q_r Q_r^T - sum_r Z_r Z_r^T) over the rows
 * of Z (nz) and Q (nq) (row stride UP, zero padding): 4 x 8 tiles accumulated in registers over all rows
 * (the largest per-point cost at m >= 6); k->Hp is folded into Hu once per evaluation. */
static void rank_update(double *Hp, const double *Z, int nz, const double *Q, int nq)
{
    int i0, j0, r, a, b;
    for (i0 = 0; i0 < U; i0 += 4)
        for (j0 = i0 & ~7; j0 < U; j0 += 8) {
            double acc[4][8] = {{0.0}};
            for (r = 0; r < nz; ++r) {
                const double *zr = Z + (size_t)r * UP;
                for (a = 0; a < 4; ++a) {
                    double za = zr[i0 + a];
                    for (b = 0; b < 8; ++b) acc[a][b] -= za * zr[j0 + b];
                }
            }
            for (r = 0; r < nq; ++r) {
                const double *qr = Q + (size_t)r * UP;
                for (a = 0; a < 4; ++a) {
                    double qa = qr[i0 + a];
                    for (b = 0; b < 8; ++b) acc[a][b] += qa * qr[j0 + b];
                }
            }
            for (a = 0; a < 4; ++a)
                for (b = 0; b < 8; ++b) Hp[(i0 + a) * UP + j0 + b] += 4.0 * acc[a][b];
        }
}

/* Hu -= 4 B^T K^-1 B by a pivoted LU of the whole K (every constraint); -1 when K is singular. */
static int kkt_lu(const nec_ws *ws, const double *w, double *Hu, kkt_scratch *k, int na)
{
    int a, b, r, q;
    memset(k->Kf, 0, sizeof(k->Kf));
    memset(k->Bf, 0, sizeof(k->Bf));
    for (a = 0; a < NU; ++a) {
        for (b = 0; b < NU; ++b) k->Kf[a * NS + b] = k->Kuu[a * NU + b];
        for (q = 0; q < na; ++q) k->Kf[a * NS + NU + k->act[q]] = k->Kf[(NU + k->act[q]) * NS + a] = k->Kul[a * L + q];
        memcpy(k->Bf + a * U, k->Bu + a * UP, sizeof(double) * U);
    }
    for (q = 0; q < L; ++q) k->Kf[(NU + q) * NS + NU + q] = 1.0 - w[q];
    for (q = 0; q < na; ++q) memcpy(k->Bf + (NU + k->act[q]) * U, k->Bl + q * UP, sizeof(double) * U);
    memcpy(k->Xf, k->Bf, sizeof(k->Bf));
    if (nec_i_lu(k->Kf, NS, k->piv) != 0) return -1;
    nec_i_lu_solve(k->Kf, NS, k->piv, k->Xf, U);
    (void)ws;
    for (r = 0; r < NS; ++r)
        for (a = 0; a < U; ++a) {
            double f = -4.0 * k->Bf[r * U + a];
            if (f == 0.0) continue;
            for (b = a; b < U; ++b) Hu[a * U + b] += f * k->Xf[r * U + b];
        }
    return 0;
}

/* Hu (upper) += 4 sum_a g_a B_lambda,a B_lambda,a^T: the augmentation's correction (a row of B_lambda
 * lives in the columns [6j, 6k) of its constraint). */
static void augment_correction(double *Hu, const kkt_scratch *k, int na)
{
    int a, b, c;
    for (a = 0; a < na; ++a) {
        const double *Ba = k->Bl + a * UP;
        int lo = 6 * PJ(k->act[a]), hi = 6 * PK(k->act[a]);
        if (k->gam[a] == 0.0) continue;
        for (b = lo; b < hi; ++b) {
            double f = 4.0 * k->gam[a] * Ba[b];
            for (c = b; c < hi; ++c) Hu[b * U + c] += f * Ba[c];
        }
    }
}

/* One point's part of the exact Hessian: Hu += -4 B^T K^-1 B; s += 4 l_e.  0, or -1 (K singular). */
static int point_hessian(const nec_ws *ws, const double *xb, const double *D, const double *w, const double *lam,
                         double *s, double *Hu, kkt_scratch *k, int gn)
{
    int na = assemble_kkt(ws, xb, D, w, lam, s, k, gn), a, b, q;
    augment_correction(Hu, k, na);
    if (nec_d_chol(k->Kuu, NU) != 0) goto lu;
    forward_up(k->Kuu, NU, k->Bu);                /* Z = C^-1 B_u */
    nec_d_forward(k->Kuu, NU, k->Kul, na, L);     /* Ma = C^-1 Kul */
    for (a = 0; a < na * na; ++a) k->N[a] = 0.0;
    for (q = 0; q < NU; ++q) {                     /* N = Ma^T Ma - diag(1 - w), by rows of Ma */
        const double *Mq = k->Kul + q * L;
        for (a = 0; a < na; ++a) {
            double f = Mq[a];
            if (f != 0.0) for (b = a; b < na; ++b) k->N[a * na + b] += f * Mq[b];
        }
    }
    for (a = 0; a < na; ++a) {
        k->N[a * na + a] -= 1.0 - w[k->act[a]];
        for (b = a + 1; b < na; ++b) k->N[b * na + a] = k->N[a * na + b];
    }
    if (nec_d_chol(k->N, na) != 0) goto lu;
    for (a = 0; a < na; ++a) {                     /* Y = B_lambda - Ma^T Z (in Bl) */
        double *Ya = k->Bl + a * UP;
        for (q = 0; q < NU; ++q) {
            double f = k->Kul[q * L + a];
            const double *Zq = k->Bu + q * UP;
            if (f != 0.0) for (b = 0; b < UP; ++b) Ya[b] -= f * Zq[b];
        }
    }
    forward_up(k->N, na, k->Bl);                   /* Q = Cn^-1 Y */
    rank_update(k->Hp, k->Bu, NU, k->Bl, na);
    return 0;
lu:
    /* the factorizations above overwrote Kuu / Kul / Bu: assemble again (s only once) */
    {
        double s_dummy[9 * L];
        memset(s_dummy, 0, sizeof(s_dummy));
        na = assemble_kkt(ws, xb, D, w, lam, s_dummy, k, gn);
    }
    return kkt_lu(ws, w, Hu, k, na);
}

#endif
