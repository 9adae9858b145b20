/*
 * nec_composed_jets.c: the jets of a composed essential matrix E_jk of any span,
 * in C99.
 *
 * E_jk = R_kj^T hat(p_kj) with R_kj = R_{k-1} ... R_j, p_kj = R_{k-1} p_{k-1,j} + p_{k-1}
 * (4.2).  Second-order jets of the factors R_i(z) = R_i (I + W + W^2/2),
 * p_i(z) = p_i + dp_i are composed by the product rule: exact e, Jacobian and
 * Hessian of s^T e in the u columns [6j, 6k).  nec_visibility.c uses them for spans
 * k - j >= 3 (spans 1, 2 have CasADi kernels); the code size does not depend on
 * the span (CasADi kernels per span grow to about 1 MB and 35 s of gcc -O3 at
 * span 9; docs/codegen.md).  nec_essential_jets is the API to them.
 *
 * References: paper eq. 4.2, 5.14, 5.15.
 */
#include "nec_internal.h"

#include <stdlib.h>
#include <string.h>

/* hat(e_c), row-major */
static void hat_basis(int c, double *G)
{
    int i;
    for (i = 0; i < 9; ++i) G[i] = 0.0;
    if (c == 0) { G[5] = -1.0; G[7] = 1.0; }
    else if (c == 1) { G[2] = 1.0; G[6] = -1.0; }
    else { G[1] = -1.0; G[3] = 1.0; }
}

/* Local jets of R_i(omega) = R_i (I + W + W^2/2) at 0: Fg[c] = R_i hat(e_c),
 * Fh[c][d] = R_i (hat(e_c) hat(e_d) + hat(e_d) hat(e_c)) / 2 (all row-major). */
static void factor_jets(const double *Ri, double Fg[3][9], double Fh[3][3][9])
{
    double G[3][9], GG[9], GH[9], S[9];
    int c, d, i;
    for (c = 0; c < 3; ++c) { hat_basis(c, G[c]); nec_i_mat3_mul(Ri, G[c], Fg[c]); }
    for (c = 0; c < 3; ++c)
        for (d = 0; d < 3; ++d) {
            nec_i_mat3_mul(G[c], G[d], GG);
            nec_i_mat3_mul(G[d], G[c], GH);
            for (i = 0; i < 9; ++i) S[i] = 0.5 * (GG[i] + GH[i]);
            nec_i_mat3_mul(Ri, S, Fh[c][d]);
        }
}

/* A jet over N coordinates: v, g[N], h[N*N] (row-major), stored contiguously. */
#define JET(base, q, N) ((base) + (size_t)(q) * (1 + (N) + (size_t)(N) * (N)))

/*
 * The composed E_jk of span = k - j >= 1 from R (row-major, per motion) and P:
 * e (9, column-major), J (9 x 6 span, J[a + 9 b]) and, with s, H = Hessian of
 * s^T e in the local coordinates z = (omega_j, dp_j, ..., omega_{k-1}, dp_{k-1})
 * (6 span x 6 span, H[a + N b]).  work: 24 jets of N = 6 span.  Returns 0.
 */
void nec_i_composed_jets(int j, int k, const double *R, const double *P, const double *s, double *e,
                         double *J, double *H, double *work)
{
    const int N = 6 * (k - j), NN = N * N;
    const int want_h = s != NULL;
    double *X = work, *Y = JET(work, 12, N), Fg[3][9], Fh[3][3][9];
    int t, q, a, b, c, u, w;
    /* X: entries 0..8 R (row-major), 9..11 p; start at motion j with coordinates [0, 6) */
    memset(X, 0, sizeof(double) * 12 * (1 + N + (size_t)NN));
    factor_jets(R + 9 * j, Fg, Fh);
    for (q = 0; q < 9; ++q) {
        double *x = JET(X, q, N);
        x[0] = R[9 * j + q];
        for (c = 0; c < 3; ++c) x[1 + c] = Fg[c][q];
        if (want_h)
            for (c = 0; c < 3; ++c)
                for (a = 0; a < 3; ++a) x[1 + N + c * N + a] = Fh[c][a][q];
    }
    for (q = 0; q < 3; ++q) {
        double *x = JET(X, 9 + q, N);
        x[0] = P[3 * j + q];
        x[1 + 3 + q] = 1.0;
    }
    /* (R, p) <- (F R, F p + q) with F = R_i(omega_i), q = p_i + dp_i on coordinates [off, off + 6) */
    for (t = 1; t < k - j; ++t) {
        const int i = j + t, off = 6 * t;
        const double *Ri = R + 9 * i;
        double *tmp;
        factor_jets(Ri, Fg, Fh);
        memset(Y, 0, sizeof(double) * 12 * (1 + N + (size_t)NN));
        for (q = 0; q < 12; ++q) {
            /* output row a, column b of R (q < 9), or entry a of p (q >= 9) */
            int isp = q >= 9, ra = isp ? q - 9 : q / 3, cb = isp ? 0 : q % 3;
            double *y = JET(Y, q, N);
            for (c = 0; c < 3; ++c) {
                const double *x = JET(X, isp ? 9 + c : 3 * c + cb, N);
                double fv = Ri[3 * ra + c], fg[3], fh[3][3];
                int d;
                for (d = 0; d < 3; ++d) fg[d] = Fg[d][3 * ra + c];
                for (d = 0; d < 3; ++d)
                    for (a = 0; a < 3; ++a) fh[d][a] = Fh[d][a][3 * ra + c];
                y[0] += fv * x[0];
                for (u = 0; u < off; ++u) y[1 + u] += fv * x[1 + u];
                for (d = 0; d < 3; ++d) y[1 + off + d] += fg[d] * x[0];
                if (!want_h) continue;
                for (u = 0; u < off; ++u) {
                    const double *xr = x + 1 + N + (size_t)u * N;
                    double *yr = y + 1 + N + (size_t)u * N;
                    for (w = 0; w < off; ++w) yr[w] += fv * xr[w];
                    for (d = 0; d < 3; ++d) {
                        double cross = fg[d] * x[1 + u];
                        yr[off + d] += cross;
                        y[1 + N + (size_t)(off + d) * N + u] += cross;
                    }
                }
                for (d = 0; d < 3; ++d)
                    for (a = 0; a < 3; ++a) y[1 + N + (size_t)(off + d) * N + off + a] += fh[d][a] * x[0];
            }
            if (isp) { y[0] += P[3 * i + ra]; y[1 + off + 3 + ra] += 1.0; }
        }
        tmp = X; X = Y; Y = tmp;
    }
    /* E_ab = sum_c R_ca hat(p)_cb, hat(p)_cb = sum_d hp[c][b][d] p_d */
    {
        static const double hp[3][3][3] = {{{0, 0, 0}, {0, 0, -1}, {0, 1, 0}},
                                           {{0, 0, 1}, {0, 0, 0}, {-1, 0, 0}},
                                           {{0, -1, 0}, {1, 0, 0}, {0, 0, 0}}};
        for (a = 0; a < 3; ++a)
            for (b = 0; b < 3; ++b) {
                double v = 0.0;
                for (u = 0; u < N; ++u) J[a + 3 * b + 9 * u] = 0.0;
                for (c = 0; c < 3; ++c) {
                    const double *rc = JET(X, 3 * c + a, N);
                    int d;
                    for (d = 0; d < 3; ++d) {
                        const double *pd = JET(X, 9 + d, N);
                        double h = hp[c][b][d];
                        if (h == 0.0) continue;
                        v += h * rc[0] * pd[0];
                        for (u = 0; u < N; ++u) J[a + 3 * b + 9 * u] += h * (rc[1 + u] * pd[0] + rc[0] * pd[1 + u]);
                    }
                }
                e[a + 3 * b] = v;
            }
        if (!want_h) return;
        /* s^T e = sum_{c,a} R_ca T_ca, T_ca = sum_{b,d} s_ab hp[c][b][d] p_d (linear in p) */
        for (u = 0; u < NN; ++u) H[u] = 0.0;
        for (c = 0; c < 3; ++c)
            for (a = 0; a < 3; ++a) {
                const double *rc = JET(X, 3 * c + a, N);
                double coef[3] = {0.0, 0.0, 0.0}, tv = 0.0;
                int d;
                for (b = 0; b < 3; ++b)
                    for (d = 0; d < 3; ++d) coef[d] += s[a + 3 * b] * hp[c][b][d];
                for (d = 0; d < 3; ++d) tv += coef[d] * JET(X, 9 + d, N)[0];
                for (u = 0; u < N; ++u) {
                    double tg_u = 0.0;
                    for (d = 0; d < 3; ++d) tg_u += coef[d] * JET(X, 9 + d, N)[1 + u];
                    for (w = 0; w < N; ++w) {
                        double th = 0.0, tg_w = 0.0;
                        for (d = 0; d < 3; ++d) {
                            const double *pd = JET(X, 9 + d, N);
                            th += coef[d] * pd[1 + N + (size_t)u * N + w];
                            tg_w += coef[d] * pd[1 + w];
                        }
                        H[u + N * w] += rc[1 + N + (size_t)u * N + w] * tv + rc[0] * th
                                      + rc[1 + u] * tg_w + tg_u * rc[1 + w];
                    }
                }
            }
    }
}

int nec_essential_jets(int j, int k, const double *R, const double *P, const double *s, double *e,
                       double *J, double *H)
{
    int N = 6 * (k - j);
    double *work;
    if (j < 0 || k <= j || k >= M) return NEC_ERR_INPUT;
    work = (double *)malloc(sizeof(double) * 24 * (1 + N + (size_t)N * N));
    if (!work) return NEC_ERR_MEMORY;
    nec_i_composed_jets(j, k, R, P, s, e, J, H, work);
    free(work);
    return 0;
}
