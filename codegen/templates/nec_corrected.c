/*
 * nec_corrected.c: the corrected estimator in C (nec_casadi.solvers.corrected): the reduced
 * constrained objective
 *     f(R, P) = sum_i t_i(xbar_i*(R, P)) = 4 min_{x~ on (4.4)} sum_i |x~_i - x_i|^2_D,
 * its exact Riemannian gradient and Hessian.
 * Complete tracks and the trivial loss only.
 *
 * Per point (nec_corrected_points.c gives xbar = x~ and the multipliers lambda = G^-1 bt at
 * xbar), as nec_casadi.objective.corrected.constrained_kkt_4_5: the Lagrangian
 *     l(u, lambda; e) = sum_j du_j^T W_j du_j + sum_l w_l lambda_l x~_j^T E_l x~_k,
 * u the 2M image-plane coordinates of x~ (x~_j = [u_j; 1]), W_j = D_j2^-1, y = (u, lambda);
 * with A_l the columns of A = E.Xbar restricted to the image planes (4.10):
 *     K = [[Kuu, Kul], [Kul^T, diag(1 - w)]],  Kuu = blockdiag(2 W_j) + sum_l w_l lambda_l (E_l2 at (j, k)),
 *     Kul = (w_l (E_l x~_k)_2 at u_j, w_l (E_l^T x~_j)_2 at u_k),
 *     B_u = rows w_l lambda_l d(E_l x~_k)_2 / d(E^T_l x~_j)_2 times Je,  B_lambda,l = w_l d(x~_j^T E_l x~_k),
 *     l_e = w_l lambda_l vec(x~_j x~_k^T);
 * gradient Je^T (4 sum l_e) (envelope), Hessian -4 sum B^T K^-1 B + curvature_5_15(4 sum l_e)
 * (KKT sensitivity).  B^T K^-1 B by the Schur complement on the u-block (derived in
 * derivations/corrected.py, "Schur"): with C C^T = Kuu, Z = C^-1 B_u, Ma = C^-1 Kul,
 *     N = Ma^T Ma - diag(1 - w)  (= -S, positive definite when the kept constraints are independent),
 *     B^T K^-1 B = Z^T Z - Q^T Q,  Q = Cn^-1 (B_lambda - Ma^T Z),  Cn Cn^T = N,
 * over the constraints with w_l != 0 (a constraint with w_l = 0 decouples: its row of B and
 * column of Kul vanish); if Kuu or N is not positive definite (K is indefinite; an unusual
 * point far from its optimum), a pivoted LU of the whole K instead.  In natural coordinates u
 * (the kernels' Je_u, ws->JT); nec_i_finish maps to the tangent coordinates.
 *
 * Path (NEC_PATH_CHART, the default): a point whose constraints are all kept and whose triangulated
 * point passes the checks of nec_chart.c is evaluated in the chart of its 3D point (3 unknowns; no
 * passes, no KKT system) and enters the Hessian through nec_i_chart_motion; the others take the
 * path above.  NEC_PATH_KKT: every point by the path above.  NEC_START_MEASURED (or-ed into either):
 * a point whose passes from xbar = x settle at a strict local minimum (nec_i_measured_point) is a
 * KKT-path point without triangulation; the others as without the flag.
 *
 * The trust-region Newton on f (nec_corrected_newton*) is in nec_corrected_newton.c.
 *
 * References: paper eq. 4.3-4.7, 4.10-4.18, 5.10-5.15.
 */
#include "nec_internal.h"
#include "nec_dense.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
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

#if NEC_M == 2
#define NUT (U * (U + 1) / 2)  /* entries of the upper triangle of Hu */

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
static void lanes_hessian2(const nec_ws *ws, const double *xb, const double *D, const double *w, const double *lam,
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

int nec_i_corrected_input_check(int n, const int *visible, const nec_options *opt, char *msg, size_t len)
{
    if (n < 1) { snprintf(msg, len, "corrected estimator: need at least one point (n = %d)", n); return NEC_ERR_INPUT; }
    if (visible && !nec_i_all_visible(n, visible)) {
        snprintf(msg, len, "estimator 'corrected' needs complete tracks (every point in every view)");
        return NEC_ERR_INPUT;
    }
    if (opt && opt->loss != NEC_LOSS_TRIVIAL) {
        snprintf(msg, len, "estimator 'corrected' supports loss 'trivial' only");
        return NEC_ERR_INPUT;
    }
    return 0;
}

/* One evaluation's scratch: the KKT blocks and the chart accumulators (one malloc). */
typedef struct {
    kkt_scratch k;
    nec_chart ch;
} corrected_scratch;

/* model: the Gauss-Newton model in hessian instead of the exact Hessian (chart points by nec_chart.c's
 * model, measured-start points by their Gauss-Newton KKT model (the same model), the other KKT-path points
 * exact, no curvature of the essentials or the cameras: corrected_cost.model_hessian). */
int nec_i_corrected_evaluate(int n, const double *x, const double *D, const double *mask, const double *R,
                             const double *P, int path, int model, double *value, double *gradient, double *hessian,
                             double *terms, double *points, nec_corrected_info *info, int *chart)
{
    nec_ws *ws = nec_i_ws_alloc(L, D);
    corrected_scratch *sc = NULL;
    kkt_scratch *k = NULL;
    nec_chart *ch = NULL;
    nec_frames fr;
    double start[3 * M], xb[3 * M], lam[L], X[3], F = 0.0, gu[U];
    int i, rc = 0, want = gradient != NULL || hessian != NULL, stuck = 0, maxit = 0, singular = 0, ncharted = 0;
#if NEC_M == 2
    struct { double xb[6 * NEC_MEASURED_LANES], lam[NEC_MEASURED_LANES], t[NEC_MEASURED_LANES];
             int it[NEC_MEASURED_LANES], ok[NEC_MEASURED_LANES], hd[NEC_MEASURED_LANES];
             double hl[NUT][NEC_MEASURED_LANES], sl[9][NEC_MEASURED_LANES]; } lane;
#endif
    int use_chart = NEC_PATH_BASE(path) == NEC_PATH_CHART, measured = (path & NEC_START_MEASURED) != 0, level = hessian ? (model ? 3 : 2) : want ? 1 : 0;
    if (!ws) return NEC_ERR_MEMORY;
    if ((hessian || use_chart) && !(sc = (corrected_scratch *)malloc(sizeof(corrected_scratch)))) {
        nec_i_ws_free(ws);
        return NEC_ERR_MEMORY;
    }
    if (sc && hessian) { k = &sc->k; memset(k->Hp, 0, sizeof(k->Hp)); }
    if (sc && use_chart) { ch = &sc->ch; nec_i_chart_setup(ch, R, P, D, level); }
    nec_i_motion_kernels(ws, R, P, NULL, NULL);
    memset(ws->Hu, 0, sizeof(double) * U * U);
#if NEC_M == 2
    if (measured && hessian) { memset(lane.hl, 0, sizeof(lane.hl)); memset(lane.sl, 0, sizeof(lane.sl)); }
#endif
    memset(ws->s, 0, sizeof(double) * NE);
    nec_i_camera_frames(R, P, D, &fr);
    for (i = 0; i < n; ++i) {
        const double *xi = x + (size_t)3 * M * i, *wi = mask + (size_t)L * i;
        double t;
        int it, l, settled, gn;
#if NEC_M == 2
        int lanes = 0, measured_lane = 0;
        settled = 0;
        if (measured) {  /* the two-view passes, NEC_MEASURED_LANES points at a time */
            int p = i % NEC_MEASURED_LANES;
            if (p == 0) {
                int count = n - i < NEC_MEASURED_LANES ? n - i : NEC_MEASURED_LANES;
                /* the exact Hessian makes the second-order test of the settled points with its factorization */
                int fused = hessian && !model;
                nec_i_measured_points2(ws->e, xi, D, wi, count, lane.xb, lane.lam, lane.t, lane.it, lane.ok, !fused);
                if (hessian)
                    lanes_hessian2(ws, lane.xb, D, wi, lane.lam, lane.ok, count, model, fused, lane.hl, lane.sl, lane.hd);
            }
            lanes = hessian && lane.ok[p] && lane.hd[p];
            if ((settled = measured_lane = lane.ok[p]) != 0) {
                memcpy(xb, lane.xb + 6 * p, sizeof(xb));
                lam[0] = lane.lam[p]; t = lane.t[p]; it = lane.it[p];
            }
        }
#else
        settled = measured && nec_i_measured_point(ws->e, xi, D, wi, xb, lam, &t, &it);
#endif
        gn = settled && model;
        if (!settled) {
            nec_i_triangulated_point(xi, &fr, start, X);
            if (ch && nec_i_chart_point(ch, xi, wi, X, level, &t, xb, &it)) {
                ++ncharted;
                if (chart) chart[i] = 1;
                if (terms) terms[i] = t;
                if (points) memcpy(points + (size_t)3 * M * i, xb, sizeof(xb));
                F += t;
                continue;
            }
            settled = nec_i_project_point(ws->e, xi, D, wi, start, xb, lam, &t, &it);
        }
        if (chart) chart[i] = 0;
        if (settled != 1) ++stuck;
        if (it > maxit) maxit = it;
        if (terms) terms[i] = t;
        if (points) memcpy(points + (size_t)3 * M * i, xb, sizeof(xb));
        F += t;
        if (settled == -1) {
            /* lost: G singular at the start, the term without derivative */
        } else if (hessian) {
#if NEC_M == 2
            if (lanes) {  /* its Hessian and its part of s added by lanes_hessian2 */
            } else if (measured_lane ? point_hessian2(ws, xb, D, wi[0], lam[0], ws->s, ws->Hu, gn) != 0
                                     : point_hessian(ws, xb, D, wi, lam, ws->s, ws->Hu, k, gn) != 0)
                ++singular;  /* point_hessian2 for a measured point its lane left, the general path for the others */
#else
            if (point_hessian(ws, xb, D, wi, lam, ws->s, ws->Hu, k, gn) != 0) ++singular;
#endif
        } else if (gradient) {
            for (l = 0; l < L; ++l) {
                int jj = PJ(l), kk = PK(l), a, c;
                double xj[3] = {xb[3 * jj], xb[3 * jj + 1], 1.0}, xk[3] = {xb[3 * kk], xb[3 * kk + 1], 1.0};
                for (a = 0; a < 3; ++a)
                    for (c = 0; c < 3; ++c) ws->s[9 * l + a + 3 * c] += 4.0 * wi[l] * lam[l] * xj[a] * xk[c];
            }
        }
    }
#if NEC_M == 2
    if (measured && hessian) fold_lanes2(lane.hl, lane.sl, ws->Hu, ws->s);
#endif
    if (k) {  /* the tiles of the rank updates, upper triangle */
        int a, b;
        for (a = 0; a < U; ++a)
            for (b = a; b < U; ++b) ws->Hu[a * U + b] += k->Hp[a * UP + b];
    }
    *value = singular ? NAN : F;
    if (info) { info->stuck = stuck; info->iterations = maxit; info->singular = singular; }
    if (want) {
        if (hessian) {
            memset(ws->Hc, 0, sizeof(double) * U * U);
            if (!model) nec_i_motion_kernels(ws, R, P, ws->s, ws->Hc);
        }
        if (ch && ncharted) nec_i_chart_motion(ch, R, gu, hessian ? ws->Hu : NULL, model ? NULL : ws->Hc);
        rc = nec_i_finish_with(ws, P, ch && ncharted ? gu : NULL, gradient, hessian);
    }
    free(sc);
    nec_i_ws_free(ws);
    return rc;
}

int nec_corrected_evaluate_path(int n, const double *x, const double *D, const int *visible, const double *mask,
                                const double *R, const double *P, int path, double *value, double *gradient,
                                double *hessian, double *terms, double *points, nec_corrected_info *info, int *chart)
{
    char msg[160];
    int rc = nec_i_corrected_input_check(n, visible, NULL, msg, sizeof(msg));
    if (rc) return rc;
    if (!NEC_PATH_VALID(path)) return NEC_ERR_INPUT;
    return nec_i_corrected_evaluate(n, x, D, mask, R, P, path, 0, value, gradient, hessian, terms, points, info, chart);
}

int nec_corrected_model_path(int n, const double *x, const double *D, const int *visible, const double *mask,
                             const double *R, const double *P, int path, double *hessian)
{
    char msg[160];
    double F, g[DD];
    int rc = nec_i_corrected_input_check(n, visible, NULL, msg, sizeof(msg));
    if (rc) return rc;
    if (NEC_PATH_BASE(path) != NEC_PATH_CHART || !NEC_PATH_VALID(path)) return NEC_ERR_INPUT;
    return nec_i_corrected_evaluate(n, x, D, mask, R, P, path, 1, &F, g, hessian, NULL, NULL, NULL, NULL);
}

int nec_corrected_model(int n, const double *x, const double *D, const int *visible, const double *mask,
                        const double *R, const double *P, double *hessian)
{
    return nec_corrected_model_path(n, x, D, visible, mask, R, P, NEC_PATH_CHART, hessian);
}

int nec_corrected_evaluate(int n, const double *x, const double *D, const int *visible, const double *mask,
                           const double *R, const double *P, double *value, double *gradient, double *hessian,
                           double *terms, double *points, nec_corrected_info *info)
{
    return nec_corrected_evaluate_path(n, x, D, visible, mask, R, P, NEC_PATH_CHART, value, gradient, hessian,
                                       terms, points, info, NULL);
}
