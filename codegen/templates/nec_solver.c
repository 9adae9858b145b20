/*
 * nec_solver.c: F_n (4.18) with its exact Riemannian gradient and Hessian, and
 * the trust-region Riemannian Newton method of nec_casadi.newton, in C99.
 *
 * Per motion the CasADi kernels (nec_kernels.c, codegen/kernels.py), called once
 * per constraint, give the essential matrices e, their Jacobian Je_u and the
 * curvature H_u in natural coordinates u = (omega_0, dp_0, omega_1, dp_1, ...).  Per point the loops
 * below compute, as nec_casadi.objective.normalized_epipolar_4_18_derivatives:
 *   A = E.X (masked), b = A^T x, G = A^T D A + diag(1 - w), alpha = G^-1 b,
 *   t = b^T alpha, r = D A alpha,
 *   dt/dE_l = 2 alpha_l w_l (2 x_j x_k^T - r_j x_k^T - x_j r_k^T),
 *   Y = (dA) alpha, W = b' - (dA)^T r - A^T D Y,
 *   H1 = 2 W^T G^-1 W - 2 Y^T D Y,
 * and then grad = T^T Je_u^T s, Hess = T^T (sum H1 + H_u(s)) T - (g_p . P) I_c
 * with s = sum_i rho'(t_i) dt_i/de and u = T delta (codegen/kernels.py).
 *
 * References: paper eq. 4.2, 4.4, 4.9-4.18, 5.5-5.15; Section 5 (Newton).
 */
#include "nec_internal.h"

#define NEC_STALL_RING 128
#include "nec_kernels.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <stdio.h>

/* constraint l of (4.4) in the order of (4.8): l = 2j -> (j, j+1), l = 2j+1 -> (j, j+2) */
#define PJ(l) ((l) / 2)
#define PK(l) ((l) / 2 + 1 + ((l) & 1))
/* The per-point code reads its pairs through these: with `full` a constant 1 (the complete-track
 * path, inlined) they are the compile-time pairs of (4.4), else the run-time list pt. */
#define P_NL (full ? L : (pt->nl < L ? pt->nl : L))
#define P_J(l) (full ? PJ(l) : pt->j[l])
#define P_K(l) (full ? PK(l) : pt->k[l])
#define P_SLOT(l) (full ? (l) : pt->slot[l])
#if defined(__GNUC__)
#define NEC_INLINE static inline __attribute__((always_inline))
#else
#define NEC_INLINE static inline
#endif

void nec_default_options(nec_options *opt)
{
    opt->max_iterations = 100;
    opt->decrement_rtol = 1e-13;
    opt->decrement_atol = 1e-24;
    opt->step_tol = 1e-12;
    opt->initial_radius = 0.3;
    opt->max_radius = 1.5;
    opt->eta = 1e-4;
    opt->degenerate_rtol = 1e-7;
    opt->grammian_threshold = 1e-9;
    opt->loss = NEC_LOSS_TRIVIAL;
    opt->loss_scale = 1.0;
    opt->stall_window = 20;
    opt->stall_rtol = 1e-2;
    opt->stall_radius = 0.1;
}

const char *nec_status_name(int status)
{
    switch (status) {
    case NEC_CONVERGED_DECREMENT: return "converged_decrement";
    case NEC_CONVERGED_STEP: return "converged_step";
    case NEC_MAX_ITERATIONS: return "max_iterations";
    case NEC_TRUST_REGION_COLLAPSED: return "trust_region_collapsed";
    case NEC_NON_FINITE: return "non_finite";
    case NEC_STALLED_ILL_CONDITIONED: return "stalled_ill_conditioned";
    case NEC_ERR_INPUT: return "input_error";
    case NEC_ERR_CALIBRATION: return "calibration_error";
    case NEC_ERR_MEMORY: return "memory_error";
    default: return "unknown";
    }
}

/* ------------------------------------------------------------------ linear algebra */

/* In-place Cholesky G = C C^T (lower, row-major); returns 0, or -1 if not positive definite. */
static int cholesky(double *G, int n)
{
    int i, j, k;
    for (j = 0; j < n; ++j) {
        double d = G[j * n + j];
        for (k = 0; k < j; ++k) d -= G[j * n + k] * G[j * n + k];
        if (!(d > 0.0)) return -1;
        d = sqrt(d);
        G[j * n + j] = d;
        for (i = j + 1; i < n; ++i) {
            double s = G[i * n + j];
            for (k = 0; k < j; ++k) s -= G[i * n + k] * G[j * n + k];
            G[i * n + j] = s / d;
        }
    }
    return 0;
}

/* Forward substitution C y = b in place (b has ncol columns, row-major n x ncol). */
static void forward(const double *C, int n, double *b, int ncol)
{
    int i, k, c;
    for (i = 0; i < n; ++i) {
        for (k = 0; k < i; ++k) {
            double f = C[i * n + k];
            if (f != 0.0)
                for (c = 0; c < ncol; ++c) b[i * ncol + c] -= f * b[k * ncol + c];
        }
        if (ncol == 1) b[i] /= C[i * n + i];
        else {  /* one division per row */
            double inv = 1.0 / C[i * n + i];
            for (c = 0; c < ncol; ++c) b[i * ncol + c] *= inv;
        }
    }
}

/* Backward substitution C^T y = b in place (one column). */
static void backward(const double *C, int n, double *b)
{
    int i, k;
    for (i = n - 1; i >= 0; --i) {
        double s = b[i];
        for (k = i + 1; k < n; ++k) s -= C[k * n + i] * b[k];
        b[i] = s / C[i * n + i];
    }
}

void nec_eigh(int n, const double *A, double *lam, double *Q)
{
    double a[DD * DD];
    int i, j, p, q, r, sweep;
    for (i = 0; i < n * n; ++i) a[i] = A[i];
    for (i = 0; i < n; ++i)
        for (j = 0; j < n; ++j) Q[i * n + j] = (i == j) ? 1.0 : 0.0;
    for (sweep = 0; sweep < 100; ++sweep) {
        int rotated = 0;
        for (p = 0; p < n - 1; ++p) {
            for (q = p + 1; q < n; ++q) {
                double apq = a[p * n + q], app = a[p * n + p], aqq = a[q * n + q];
                double theta, t, c, s;
                if (apq == 0.0) continue;
                if (fabs(apq) <= DBL_EPSILON * 0.25 * sqrt(fabs(app) * fabs(aqq))) {
                    a[p * n + q] = a[q * n + p] = 0.0;
                    continue;
                }
                rotated = 1;
                theta = 0.5 * (aqq - app) / apq;
                if (fabs(theta) > 1e150) t = 0.5 / theta;
                else {
                    t = 1.0 / (fabs(theta) + sqrt(1.0 + theta * theta));
                    if (theta < 0.0) t = -t;
                }
                c = 1.0 / sqrt(1.0 + t * t);
                s = t * c;
                a[p * n + p] = app - t * apq;
                a[q * n + q] = aqq + t * apq;
                a[p * n + q] = a[q * n + p] = 0.0;
                for (r = 0; r < n; ++r) {
                    double arp, arq;
                    if (r == p || r == q) continue;
                    arp = a[r * n + p]; arq = a[r * n + q];
                    a[r * n + p] = a[p * n + r] = c * arp - s * arq;
                    a[r * n + q] = a[q * n + r] = s * arp + c * arq;
                }
                for (r = 0; r < n; ++r) {
                    double qrp = Q[r * n + p], qrq = Q[r * n + q];
                    Q[r * n + p] = c * qrp - s * qrq;
                    Q[r * n + q] = s * qrp + c * qrq;
                }
            }
        }
        if (!rotated) break;
    }
    for (i = 0; i < n; ++i) lam[i] = a[i * n + i];
    for (i = 0; i < n - 1; ++i) { /* selection sort, ascending */
        int k = i;
        for (j = i + 1; j < n; ++j) if (lam[j] < lam[k]) k = j;
        if (k != i) {
            double tmp = lam[i]; lam[i] = lam[k]; lam[k] = tmp;
            for (r = 0; r < n; ++r) {
                tmp = Q[r * n + i]; Q[r * n + i] = Q[r * n + k]; Q[r * n + k] = tmp;
            }
        }
    }
}

/* ------------------------------------------------------------------ manifold */

/* Orthonormal V (NP x NC, row-major) with V^T P = 0 by a Householder reflection:
 * nec_casadi.manifold.sphere_basis.  References: paper eq. 5.7. */
static void sphere_basis(const double *P, double *V)
{
    double v[NP], nv = 0.0, s;
    int i, c, col, k = 0;
    for (i = 1; i < NP; ++i) if (fabs(P[i]) > fabs(P[k])) k = i;
    s = P[k] >= 0.0 ? 1.0 : -1.0;
    for (i = 0; i < NP; ++i) v[i] = P[i] - (i == k ? s : 0.0);
    for (i = 0; i < NP; ++i) nv += v[i] * v[i];
    for (i = 0; i < NP; ++i) {
        col = 0;
        for (c = 0; c < NP; ++c) {
            double h;
            if (c == k) continue;
            h = (i == c) ? 1.0 : 0.0;
            if (!(nv < 1e-30)) h -= 2.0 * v[i] * v[c] / nv;
            V[i * NC + col] = h;
            ++col;
        }
    }
}

static void hat3(const double *w, double *W)
{
    W[0] = 0.0;   W[1] = -w[2]; W[2] = w[1];
    W[3] = w[2];  W[4] = 0.0;   W[5] = -w[0];
    W[6] = -w[1]; W[7] = w[0];  W[8] = 0.0;
}

static void mat3_mul(const double *A, const double *B, double *C)
{
    int i, j, k;
    for (i = 0; i < 3; ++i)
        for (j = 0; j < 3; ++j) {
            double s = 0.0;
            for (k = 0; k < 3; ++k) s += A[3 * i + k] * B[3 * k + j];
            C[3 * i + j] = s;
        }
}

/* Rodrigues' formula: nec_casadi.geometry.so3_exp.  References: paper eq. 5.8. */
static void so3_exp(const double *w, double *E)
{
    double W[9], W2[9], th = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]), a, b;
    int i;
    hat3(w, W);
    mat3_mul(W, W, W2);
    if (th < 1e-8) { a = 1.0; b = 0.5; }
    else { a = sin(th) / th; b = (1.0 - cos(th)) / (th * th); }
    for (i = 0; i < 9; ++i) E[i] = (i % 4 == 0 ? 1.0 : 0.0) + a * W[i] + b * W2[i];
}

static double norm(const double *v, int n)
{
    double s = 0.0;
    int i;
    for (i = 0; i < n; ++i) s += v[i] * v[i];
    return sqrt(s);
}

/* The geodesic (5.8)-(5.9) from (R, P) along delta: nec_casadi.manifold.MotionManifold.exp. */
static void manifold_exp(const double *R, const double *P, const double *delta, double *Rn, double *Pn)
{
    double V[NP * NC], X[NP], Ei[9], s, nP;
    int i, c;
    for (i = 0; i < M - 1; ++i) {
        so3_exp(delta + 3 * i, Ei);
        mat3_mul(R + 9 * i, Ei, Rn + 9 * i);
    }
    sphere_basis(P, V);
    for (i = 0; i < NP; ++i) {
        X[i] = 0.0;
        for (c = 0; c < NC; ++c) X[i] += V[i * NC + c] * delta[3 * (M - 1) + c];
    }
    s = norm(X, NP);
    if (s < 1e-15) for (i = 0; i < NP; ++i) Pn[i] = P[i];
    else for (i = 0; i < NP; ++i) Pn[i] = P[i] * cos(s) + X[i] / s * sin(s);
    nP = norm(Pn, NP);
    for (i = 0; i < NP; ++i) Pn[i] /= nP;
}

/* ------------------------------------------------------------------ kernels */

nec_ws *nec_i_ws_alloc(int nslots)
{
    size_t ne = (size_t)9 * (nslots > 0 ? nslots : 1), ns = (size_t)(nslots > 0 ? nslots : 1);
    nec_ws *ws = (nec_ws *)malloc(sizeof(nec_ws) + sizeof(double) * (2 * ne + ne * U + 2 * U * U));
    if (!ws) return NULL;
    ws->nslots = nslots;
    ws->e = (double *)(ws + 1);
    ws->s = ws->e + ne;
    ws->JT = ws->s + ne;
    ws->Hu = ws->JT + ne * U;
    ws->Hc = ws->Hu + U * U;
    ws->mkey = (int *)calloc(ns * ns, sizeof(int));  /* zero pages: touched only where used */
    ws->mom = NULL;
    ws->nmom = ws->capmom = ws->oom = 0;
    ws->D = NULL;
    ws->ntri = -1;
    if (!ws->mkey) { free(ws); return NULL; }
    return ws;
}

void nec_i_ws_free(nec_ws *ws)
{
    if (!ws) return;
    free(ws->mkey);
    free(ws->mom);
    free(ws);
}

/* The moment of slots a <= b at their shared view (a == b: two, side 0 then 1), created
 * on first use; NULL when out of memory (ws->oom is set). */
static double *moment_of(nec_ws *ws, int a, int b, int ja, int ka, int jb, int kb, int v, int sa, int sb)
{
    int *key = ws->mkey + (size_t)a * ws->nslots + b, idx, c, k;
    if (!*key) {
        int need = ws->nmom + (a == b ? 2 : 1);
        if (need > ws->capmom) {
            int cap = ws->capmom ? 2 * ws->capmom : 4 * L + 4;
            nec_moment *nm;
            while (cap < need) cap *= 2;
            nm = (nec_moment *)realloc(ws->mom, sizeof(nec_moment) * (size_t)cap);
            if (!nm) { ws->oom = 1; return NULL; }
            ws->mom = nm;
            ws->capmom = cap;
        }
        for (c = 0; c < (a == b ? 2 : 1); ++c) {
            nec_moment *mo = ws->mom + ws->nmom + c;
            mo->a = a; mo->b = b;
            mo->sa = a == b ? c : sa;
            mo->sb = a == b ? c : sb;
            mo->v = a == b ? (c ? ka : ja) : v;
            mo->lo_a = 6 * ja; mo->hi_a = 6 * ka; mo->lo_b = 6 * jb; mo->hi_b = 6 * kb;
            for (k = 0; k < 9; ++k) mo->m[k] = 0.0;
        }
        *key = ws->nmom + 1;
        ws->nmom = need;
    }
    idx = *key - 1 + (a == b ? sa : 0);
    return ws->mom[idx].m;
}

/* Hu -= 2 sum_i d1 Y^T Dsym Y from the moments: per moment, Je_a^T K Je_b with
 * K[(r,c),(r',c')] = Dsym_v[d, d'] m[o, o'] ((d, o) = (r, c) on side 0, (c, r) on side 1),
 * and its transpose when a != b.  Exact: Y_v = sum_q c_q B_qv Je_q, and B_av^T Dsym_v B_bv
 * is Dsym_v on one index of E and y z^T on the other (docs/codegen.md, "Moments"). */
static int add_moments(nec_ws *ws)
{
    double *Hy, K[81], KJ[9 * U], Ds[9];
    int t, e, f, uu, q;
    if (ws->oom) return NEC_ERR_MEMORY;
    if (!ws->nmom || !ws->D) return 0;
    Hy = (double *)calloc((size_t)U * U, sizeof(double));
    if (!Hy) return NEC_ERR_MEMORY;
    for (t = 0; t < ws->nmom; ++t) {
        const nec_moment *mo = ws->mom + t;
        const double *Dv = ws->D + 9 * mo->v, *JTa = ws->JT + (size_t)9 * mo->a * U,
                     *JTb = ws->JT + (size_t)9 * mo->b * U;
        for (e = 0; e < 3; ++e)
            for (f = 0; f < 3; ++f) Ds[3 * e + f] = 0.5 * (Dv[3 * e + f] + Dv[3 * f + e]);
        for (e = 0; e < 9; ++e) {
            int d = mo->sa ? e / 3 : e % 3, o = mo->sa ? e % 3 : e / 3;
            for (f = 0; f < 9; ++f) {
                int d2 = mo->sb ? f / 3 : f % 3, o2 = mo->sb ? f % 3 : f / 3;
                K[9 * e + f] = Ds[3 * d + d2] * mo->m[3 * o + o2];
            }
        }
        for (e = 0; e < 9; ++e)
            for (uu = mo->lo_b; uu < mo->hi_b; ++uu) {
                double acc = 0.0;
                for (f = 0; f < 9; ++f) acc += K[9 * e + f] * JTb[(size_t)f * U + uu];
                KJ[e * U + uu] = acc;
            }
        for (uu = mo->lo_a; uu < mo->hi_a; ++uu)
            for (q = mo->lo_b; q < mo->hi_b; ++q) {
                double acc = 0.0;
                for (e = 0; e < 9; ++e) acc += JTa[(size_t)e * U + uu] * KJ[e * U + q];
                Hy[uu * U + q] += acc;
                if (mo->a != mo->b) Hy[q * U + uu] += acc;
            }
    }
    for (uu = 0; uu < U; ++uu)
        for (q = uu; q < U; ++q) ws->Hu[uu * U + q] -= 2.0 * Hy[uu * U + q];
    free(Hy);
    return 0;
}

/* The 2M-3 constraints of (4.4) of a complete track, slot l = constraint l. */
static void full_pattern(nec_pattern *pt)
{
    int l;
    pt->nl = L;
    for (l = 0; l < L; ++l) { pt->j[l] = PJ(l); pt->k[l] = PK(l); pt->slot[l] = l; }
}

/* R_i (row-major) as a column-major 3x3 kernel input. */
void nec_i_colmajor3(const double *R, double *Rk)
{
    int r, c;
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) Rk[r + 3 * c] = R[3 * r + c];
}

/* e, JT (Je_u transposed) and, when s is given, Hc += curvature, by the per-constraint
 * kernels: essential_jets_4_2 / _5_14 and essential_curvature_4_2 / _5_14 (codegen/kernels.py).
 * Constraint (j, k) owns the u columns [6j, 6k).  References: paper eq. 4.2, 5.14, 5.15. */
static void motion_kernels(nec_ws *ws, const double *R, const double *P, const double *s, double *Hc)
{
    const double *arg[NEC_KERNEL_SZ_ARG + 1];
    double *res[NEC_KERNEL_SZ_RES + 1];
    casadi_int iw[NEC_KERNEL_SZ_IW + 1];
    double w[NEC_KERNEL_SZ_W + 1], Rk[9 * (M - 1)], J[9 * 12], H[12 * 12];
    int i, l, a, b;
    for (i = 0; i < M - 1; ++i) nec_i_colmajor3(R + 9 * i, Rk + 9 * i);
    if (!s) memset(ws->JT, 0, sizeof(double) * NE * U);
    for (l = 0; l < L; ++l) {
        int j = PJ(l), skip = PK(l) == j + 2, nz = skip ? 12 : 6;
        arg[0] = Rk + 9 * j; arg[1] = P + 3 * j;
        arg[2] = Rk + 9 * (j + 1); arg[3] = P + 3 * (j + 1);
        if (!s) {
            res[0] = ws->e + 9 * l; res[1] = J;
            if (skip) essential_jets_5_14(arg, res, iw, w, 0);
            else essential_jets_4_2(arg, res, iw, w, 0);
            for (a = 0; a < 9; ++a)
                for (b = 0; b < nz; ++b) ws->JT[(size_t)(9 * l + a) * U + 6 * j + b] = J[a + 9 * b];
        } else {
            arg[skip ? 4 : 2] = s + 9 * l;
            res[0] = H;
            if (skip) essential_curvature_5_14(arg, res, iw, w, 0);
            else essential_curvature_4_2(arg, res, iw, w, 0);
            for (a = 0; a < nz; ++a)
                for (b = 0; b < nz; ++b) Hc[(6 * j + a) * U + 6 * j + b] += H[a + nz * b];
        }
    }
}

/* rho, rho', rho'' of nec_casadi.cost.NormalizedEpipolarCost._rho. */
static void loss_of(int loss, double c, double t, double *rho, double *d1, double *d2)
{
    if (loss == NEC_LOSS_HUBER) {
        double tt = t > 1e-300 ? t : 1e-300, st = sqrt(tt);
        if (t <= c) { *rho = t; *d1 = 1.0; *d2 = 0.0; }
        else {
            *rho = 2.0 * sqrt(c) * st - c;
            *d1 = sqrt(c) / st;
            *d2 = -0.5 * sqrt(c) / (st * tt);
        }
    } else if (loss == NEC_LOSS_CAUCHY) {
        double q = 1.0 + t / c;
        *rho = c * log1p(t / c);
        *d1 = 1.0 / q;
        *d2 = -1.0 / (c * q * q);
    } else { *rho = t; *d1 = 1.0; *d2 = 0.0; }
}

/* Per-point Grammian: columns a (block at view j: w E x_k, at view k: w E^T x_j), b, G (nl x nl).
 * References: paper eq. 4.10-4.14. */
NEC_INLINE void point_grammian(const nec_ws *ws, const nec_pattern *pt, int full, const double *x,
                               const double *D, const double *w, double *aj, double *ak, double *b,
                               double *G)
{
    const int nl = P_NL;
    int l, q, r, c;
    for (l = 0; l < nl; ++l) {
        const double *E = ws->e + 9 * P_SLOT(l), *xj = x + 3 * P_J(l), *xk = x + 3 * P_K(l);
        double bl = 0.0;
        for (r = 0; r < 3; ++r) {
            double s1 = 0.0, s2 = 0.0;
            for (c = 0; c < 3; ++c) {
                s1 += E[r + 3 * c] * xk[c];  /* (E x_k)_r */
                s2 += E[c + 3 * r] * xj[c];  /* (E^T x_j)_r */
            }
            aj[3 * l + r] = w[l] * s1;
            ak[3 * l + r] = w[l] * s2;
        }
        for (r = 0; r < 3; ++r) bl += xj[r] * aj[3 * l + r] + xk[r] * ak[3 * l + r];
        b[l] = bl;
    }
    for (l = 0; l < nl; ++l) {
        for (q = l; q < nl; ++q) {
            /* sum over views shared by constraints l and q of a_l[v]^T D_v a_q[v] */
            int vl[2], vq[2], il, iq;
            const double *al[2], *aq[2];
            double g = 0.0;
            vl[0] = P_J(l); vl[1] = P_K(l); al[0] = aj + 3 * l; al[1] = ak + 3 * l;
            vq[0] = P_J(q); vq[1] = P_K(q); aq[0] = aj + 3 * q; aq[1] = ak + 3 * q;
            for (il = 0; il < 2; ++il)
                for (iq = 0; iq < 2; ++iq) {
                    const double *Dv;
                    if (vl[il] != vq[iq]) continue;
                    Dv = D + 9 * vl[il];
                    for (r = 0; r < 3; ++r)
                        for (c = 0; c < 3; ++c) g += al[il][r] * Dv[3 * r + c] * aq[iq][c];
                }
            if (q == l) g += 1.0 - w[l];
            G[l * nl + q] = G[q * nl + l] = g;
        }
    }
}

/* h += coef (g x_k^T) (side 0: the view j of pair (j, k)) or coef (x_j g^T) (side 1), as a
 * column-major 3x3: then h . vec(dE) = coef g^T d(E x_k) (side 0) or coef g^T d(E^T x_j). */
NEC_INLINE void vec_form(const double *x, int j, int k, int side, const double *g, double coef, double *h)
{
    const double *u = side ? x + 3 * j : g, *v = side ? g : x + 3 * k;
    int r, c;
    for (c = 0; c < 3; ++c) {
        double vc = coef * v[c];
        for (r = 0; r < 3; ++r) h[r + 3 * c] += u[r] * vc;
    }
}

/* out[u] += sum_e h[e] Je_slot[e][u] over the u columns [6j, 6k) of the slot's pair (j, k). */
NEC_INLINE void add_row(const double *JT, int slot, int j, int k, const double *h, double *out)
{
    int e, uu, lo = 6 * j, hi = 6 * k;
    for (e = 0; e < 9; ++e) {
        const double *Jrow = JT + (size_t)(9 * slot + e) * U;
        double he = h[e];
        if (he == 0.0) continue;
        for (uu = lo; uu < hi; ++uu) out[uu] += he * Jrow[uu];
    }
}

/* The moment of constraint slots a, b (either order) at the view shared on sides (il, iq). */
static double *pair_moment(nec_ws *ws, int a, int b, int jl, int kl, int jq, int kq, int il, int iq)
{
    int v = il ? kl : jl;
    if (a > b) return moment_of(ws, b, a, jq, kq, jl, kl, v, iq, il);
    return moment_of(ws, a, b, jl, kl, jq, kq, v, il, iq);
}

/* Complete tracks: the list of constraint pairs (l <= q) sharing a view, with their moments. */
static void list_pairs(nec_ws *ws, const nec_pattern *pt)
{
    int l, q, il, iq;
    (void)pt;
    ws->ntri = 0;
    for (l = 0; l < L; ++l)
        for (q = l; q < L; ++q)
            for (il = 0; il < 2; ++il)
                for (iq = 0; iq < 2; ++iq) {
                    int vl = il ? PK(l) : PJ(l), vq = iq ? PK(q) : PJ(q), *tr = ws->tri[ws->ntri];
                    if (vl != vq || (q == l && il != iq)) continue;
                    if (!pair_moment(ws, l, q, PJ(l), PK(l), PJ(q), PK(q), il, iq)) { ws->ntri = 0; return; }
                    tr[0] = l; tr[1] = q; tr[2] = il; tr[3] = iq;
                    tr[4] = ws->mkey[l * ws->nslots + q] - 1 + (l == q ? il : 0);
                    ws->ntri++;
                }
}

/* Constraints l <= q of one point sharing the view on sides (il, iq): their terms of W
 * (h-vectors times Je, see point_terms) and the moment d1 c_l c_q y z^T (mo may be NULL
 * after a failed allocation: ws->oom reports it). */
NEC_INLINE void pair_terms(nec_ws *ws, const double *x, int l, int q, int jl, int kl, int jq, int kq,
                           int il, int iq, int a, int b, const double *alpha, const double *w,
                           const double *gv, double d1, double *hs, double *Wm, double *mo)
{
    const double *gl = gv + 6 * l + 3 * il, *gq = gv + 6 * q + 3 * iq, *y, *z;
    double cl = alpha[l] * w[l], cq = alpha[q] * w[q], hv[9], f;
    int c;
    if (q == l) vec_form(x, jq, kq, iq, gl, -cq, hs + 9 * l);
    else {
        for (c = 0; c < 9; ++c) hv[c] = 0.0;
        vec_form(x, jq, kq, iq, gl, -cq, hv);
        add_row(ws->JT, b, jq, kq, hv, Wm + l * U);
        for (c = 0; c < 9; ++c) hv[c] = 0.0;
        vec_form(x, jl, kl, il, gq, -cl, hv);
        add_row(ws->JT, a, jl, kl, hv, Wm + q * U);
    }
    f = d1 * cl * cq;
    if (f == 0.0 || !mo) return;
    y = x + 3 * (il ? jl : kl);  /* the other view of pair l */
    z = x + 3 * (iq ? jq : kq);
    if (a > b) { const double *tmp = y; y = z; z = tmp; }
    {
        double f0 = f * y[0], f1 = f * y[1], f2 = f * y[2];
        mo[0] += f0 * z[0]; mo[1] += f0 * z[1]; mo[2] += f0 * z[2];
        mo[3] += f1 * z[0]; mo[4] += f1 * z[1]; mo[5] += f1 * z[2];
        mo[6] += f2 * z[0]; mo[7] += f2 * z[1]; mo[8] += f2 * z[2];
    }
}

/* One point: t, and (when want_derivs) ws->s += d1 dt/de and ws->Hu += d1 H1 (+ d2 g g^T).
 * Returns t (NaN when G is not positive definite). */
NEC_INLINE double point_terms(nec_ws *ws, const nec_pattern *pt, int full, const double *x,
                              const double *D, const double *w, int loss,
                              double scale, double *rho_out, int want_derivs)
{
    double aj[3 * L], ak[3 * L], b[L], G[L * L], alpha[L], r[3 * M];
    double dE[9 * L], hs[9 * L], gv[6 * L], Wm[L * U], gi[U];
    double t = 0.0, rho, d1, d2;
    const int nl = P_NL;
    double *restrict sv = ws->s, *restrict Hu = ws->Hu;  /* distinct workspace arrays */
    const double *restrict JT = ws->JT;
    int l, i, v, c, q, uu, rr;

    point_grammian(ws, pt, full, x, D, w, aj, ak, b, G);
    if (cholesky(G, nl) != 0) { *rho_out = NAN; return NAN; }
    for (l = 0; l < nl; ++l) alpha[l] = b[l];
    forward(G, nl, alpha, 1);
    backward(G, nl, alpha);
    for (l = 0; l < nl; ++l) t += b[l] * alpha[l];
    loss_of(loss, scale, t, &rho, &d1, &d2);
    *rho_out = rho;
    if (!want_derivs) return t;

    /* r = D A alpha, per view */
    {
        double Aa[3 * M];
        for (i = 0; i < 3 * M; ++i) Aa[i] = 0.0;
        for (l = 0; l < nl; ++l)
            for (i = 0; i < 3; ++i) {
                Aa[3 * P_J(l) + i] += aj[3 * l + i] * alpha[l];
                Aa[3 * P_K(l) + i] += ak[3 * l + i] * alpha[l];
            }
        for (v = 0; v < M; ++v)
            for (i = 0; i < 3; ++i) {
                double s = 0.0;
                for (c = 0; c < 3; ++c) s += D[9 * v + 3 * i + c] * Aa[3 * v + c];
                r[3 * v + i] = s;
            }
    }
    /* dt/dE_l (dE), the own 9-vector of W_l (hs) and g_{l,v} = D_v^T a_{l,v} at both views */
    for (l = 0; l < nl; ++l) {
        int j = P_J(l), k = P_K(l), sl = P_SLOT(l);
        const double *xj = x + 3 * j, *xk = x + 3 * k, *rj = r + 3 * j, *rk = r + 3 * k;
        const double *Dj = D + 9 * j, *Dk = D + 9 * k;
        double f = 2.0 * alpha[l] * w[l];
        for (rr = 0; rr < 3; ++rr)
            for (c = 0; c < 3; ++c) {
                double qv = 2.0 * xj[rr] * xk[c] - rj[rr] * xk[c] - xj[rr] * rk[c];
                dE[9 * l + rr + 3 * c] = f * qv;  /* column-major (entry r + 3c) */
                hs[9 * l + rr + 3 * c] = w[l] * qv;
            }
        for (i = 0; i < 9; ++i) sv[9 * sl + i] += d1 * dE[9 * l + i];
        for (c = 0; c < 3; ++c) {
            double gj = 0.0, gk = 0.0;
            for (i = 0; i < 3; ++i) { gj += Dj[3 * i + c] * aj[3 * l + i]; gk += Dk[3 * i + c] * ak[3 * l + i]; }
            gv[6 * l + c] = gj;
            gv[6 * l + 3 + c] = gk;
        }
    }
    /* W_l = sum_q h_lq^T Je_q (the row of constraint l of W = B' - dA^T r - A^T D Y): the own
     * term hs_l and, for each constraint q sharing a view v with l, -c_q (g_{l,v} x_k^T) when
     * v = j_q or -c_q (x_j g_{l,v}^T) when v = k_q, with c_q = alpha_q w_q.  The same pairs
     * (l, q, v) accumulate the moments of -2 Y^T D Y (add_moments). */
    for (i = 0; i < nl * U; ++i) Wm[i] = 0.0;
    ws->D = D;
    if (full && ws->ntri < 0) list_pairs(ws, pt);
    if (full) {
        for (i = 0; i < ws->ntri; ++i) {
            const int *tr = ws->tri[i];
            pair_terms(ws, x, tr[0], tr[1], PJ(tr[0]), PK(tr[0]), PJ(tr[1]), PK(tr[1]), tr[2], tr[3],
                       tr[0], tr[1], alpha, w, gv, d1, hs, Wm, ws->mom[tr[4]].m);
        }
    } else {
        for (l = 0; l < nl; ++l)
            for (q = l; q < nl; ++q) {
                int il, iq;
                for (il = 0; il < 2; ++il)
                    for (iq = 0; iq < 2; ++iq) {
                        int vl = il ? P_K(l) : P_J(l), vq = iq ? P_K(q) : P_J(q);
                        double *mo;
                        if (vl != vq || (q == l && il != iq)) continue;
                        mo = pair_moment(ws, P_SLOT(l), P_SLOT(q), P_J(l), P_K(l), P_J(q), P_K(q), il, iq);
                        pair_terms(ws, x, l, q, P_J(l), P_K(l), P_J(q), P_K(q), il, iq, P_SLOT(l), P_SLOT(q),
                                   alpha, w, gv, d1, hs, Wm, mo);
                    }
            }
    }
    for (l = 0; l < nl; ++l) add_row(JT, P_SLOT(l), P_J(l), P_K(l), hs + 9 * l, Wm + l * U);
    /* Hu += 2 d1 Z^T Z with Z = C^-1 W (G = C C^T), upper triangle, rank-one updates by rows */
    forward(G, nl, Wm, U);
    for (l = 0; l < nl; ++l) {
        const double *Zl = Wm + l * U;
        for (uu = 0; uu < U; ++uu) {
            double z = 2.0 * d1 * Zl[uu];
            double *Hr = Hu + uu * U;
            if (z == 0.0) continue;
            for (q = uu; q < U; ++q) Hr[q] += z * Zl[q];
        }
    }
    if (loss != NEC_LOSS_TRIVIAL && d2 != 0.0) {
        for (uu = 0; uu < U; ++uu) gi[uu] = 0.0;
        for (l = 0; l < nl; ++l) add_row(JT, P_SLOT(l), P_J(l), P_K(l), dE + 9 * l, gi);
        for (uu = 0; uu < U; ++uu)
            for (q = uu; q < U; ++q) Hu[uu * U + q] += d2 * gi[uu] * gi[q];
    }
    return t;
}

void nec_i_point_grammian(const nec_ws *ws, const nec_pattern *pt, const double *x, const double *D,
                          const double *w, double *aj, double *ak, double *b, double *G)
{
    point_grammian(ws, pt, 0, x, D, w, aj, ak, b, G);
}

double nec_i_point_terms(nec_ws *ws, const nec_pattern *pt, const double *x, const double *D,
                         const double *w, int loss, double scale,
                         double *rho_out, int want_derivs)
{
    return point_terms(ws, pt, 0, x, D, w, loss, scale, rho_out, want_derivs);
}

int nec_i_finish(const nec_ws *ws, const double *P, double *gradient, double *hessian)
{
    double V[NP * NC], gu[U], gp = 0.0;
    const int ne = 9 * ws->nslots;
    int i, a, b;
    /* u-gradient, then T^T: omega parts copy, c part = sum_i V_i^T g_{p_i} */
    for (a = 0; a < U; ++a) {
        double s = 0.0;
        for (i = 0; i < ne; ++i) s += ws->JT[(size_t)i * U + a] * ws->s[i];
        gu[a] = s;
    }
    sphere_basis(P, V);
    for (i = 0; i < M - 1; ++i)
        for (a = 0; a < 3; ++a) gp += gu[6 * i + 3 + a] * P[3 * i + a];
    if (gradient) {
        for (i = 0; i < M - 1; ++i)
            for (a = 0; a < 3; ++a) gradient[3 * i + a] = gu[6 * i + a];
        for (b = 0; b < NC; ++b) {
            double s = 0.0;
            for (i = 0; i < M - 1; ++i)
                for (a = 0; a < 3; ++a) s += V[(3 * i + a) * NC + b] * gu[6 * i + 3 + a];
            gradient[3 * (M - 1) + b] = s;
        }
    }
    if (hessian) {
        double *T, *HT;
        int rc = add_moments((nec_ws *)ws);
        if (rc) return rc;
        T = (double *)calloc((size_t)U * DD, sizeof(double));
        HT = (double *)malloc(sizeof(double) * (size_t)U * DD);
        if (!T || !HT) { free(T); free(HT); return NEC_ERR_MEMORY; }
        for (a = 0; a < U; ++a)  /* full symmetric Hu = points (upper) + curvature */
            for (b = a; b < U; ++b) {
                double h = ws->Hu[a * U + b] + 0.5 * (ws->Hc[a * U + b] + ws->Hc[b * U + a]);
                ws->Hu[a * U + b] = ws->Hu[b * U + a] = h;
            }
        for (i = 0; i < M - 1; ++i)
            for (a = 0; a < 3; ++a) {
                T[(6 * i + a) * DD + 3 * i + a] = 1.0;
                for (b = 0; b < NC; ++b) T[(6 * i + 3 + a) * DD + 3 * (M - 1) + b] = V[(3 * i + a) * NC + b];
            }
        for (a = 0; a < U; ++a)
            for (b = 0; b < DD; ++b) {
                double s = 0.0;
                int k;
                for (k = 0; k < U; ++k) s += ws->Hu[a * U + k] * T[k * DD + b];
                HT[a * DD + b] = s;
            }
        for (a = 0; a < DD; ++a)
            for (b = a; b < DD; ++b) {
                double s = 0.0;
                int k;
                for (k = 0; k < U; ++k) s += T[k * DD + a] * HT[k * DD + b];
                if (a == b && a >= 3 * (M - 1)) s -= gp;
                hessian[a * DD + b] = s;
            }
        for (a = 0; a < DD; ++a)
            for (b = 0; b < a; ++b) hessian[a * DD + b] = hessian[b * DD + a];
        free(T);
        free(HT);
    }
    return 0;
}

int nec_evaluate(int n, const double *x, const double *D, const double *mask, int loss,
                 double loss_scale, const double *R, const double *P, double *value,
                 double *gradient, double *hessian, double *terms)
{
    nec_ws *ws = nec_i_ws_alloc(L);
    nec_pattern pt;
    double F = 0.0;
    int i, rc, want = (gradient != NULL || hessian != NULL);
    if (!ws) return NEC_ERR_MEMORY;
    full_pattern(&pt);
    motion_kernels(ws, R, P, NULL, NULL);
    memset(ws->Hu, 0, sizeof(double) * U * U);
    memset(ws->s, 0, sizeof(double) * NE);
    for (i = 0; i < n; ++i) {
        double rho, t = point_terms(ws, &pt, 1, x + (size_t)3 * M * i, D, mask + (size_t)L * i,
                                    loss, loss_scale, &rho, want);
        if (terms) terms[i] = t;
        F += rho;
    }
    *value = F;
    if (!want) { nec_i_ws_free(ws); return 0; }
    if (hessian) {
        memset(ws->Hc, 0, sizeof(double) * U * U);
        motion_kernels(ws, R, P, ws->s, ws->Hc);
    }
    rc = nec_i_finish(ws, P, gradient, hessian);
    nec_i_ws_free(ws);
    return rc;
}

/* ------------------------------------------------------------------ Newton */

/* Exact minimizer of g^T p + p^T H p / 2 over |p| <= radius, given H = Q diag(lam) Q^T:
 * nec_casadi.newton.trust_region_step (More-Sorensen by eigendecomposition). */
static void trust_region_step(const double *g, const double *lam, const double *Q, double radius,
                              double *p)
{
    double a[DD], y[DD], lmin = lam[0], scale = fabs(lam[DD - 1]), lo, hi, nrm;
    int i, k, it;
    if (scale < 1e-300) scale = 1e-300;
    for (k = 0; k < DD; ++k) {
        a[k] = 0.0;
        for (i = 0; i < DD; ++i) a[k] += Q[i * DD + k] * g[i];
    }
#define NORM_AT(mu, out) do { double s_ = 0.0; int q_; \
        for (q_ = 0; q_ < DD; ++q_) { double z_ = a[q_] / (lam[q_] + (mu)); s_ += z_ * z_; } \
        (out) = sqrt(s_); } while (0)
    if (lmin > 1e-14 * scale) {
        for (k = 0; k < DD; ++k) y[k] = -a[k] / lam[k];
        if (norm(y, DD) <= radius) goto back;
    }
    lo = (lmin < 0.0 ? -lmin : 0.0) + 1e-14 * scale;
    NORM_AT(lo, nrm);
    if (nrm <= radius) { /* hard case: to the boundary along the lowest eigenvector */
        double pp = 0.0, tau;
        for (k = 0; k < DD; ++k) { y[k] = -a[k] / (lam[k] + lo); pp += y[k] * y[k]; }
        tau = radius * radius - pp;
        tau = sqrt(tau > 0.0 ? tau : 0.0);
        for (i = 0; i < DD; ++i) {
            double s = 0.0;
            for (k = 0; k < DD; ++k) s += Q[i * DD + k] * y[k];
            p[i] = s + tau * Q[i * DD];
        }
        return;
    }
    hi = lo + norm(g, DD) / radius + scale;
    for (it = 0; it < 200; ++it) {
        double mid = 0.5 * (lo + hi);
        NORM_AT(mid, nrm);
        if (nrm > radius) lo = mid; else hi = mid;
        if (hi - lo <= 1e-13 * hi) break;
    }
    for (k = 0; k < DD; ++k) y[k] = -a[k] / (lam[k] + hi);
#undef NORM_AT
back:
    for (i = 0; i < DD; ++i) {
        double s = 0.0;
        for (k = 0; k < DD; ++k) s += Q[i * DD + k] * y[k];
        p[i] = s;
    }
}

static int all_finite(const double *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) if (!isfinite(v[i])) return 0;
    return 1;
}

typedef struct {
    double R[9 * (M - 1)], P[NP], F, g[DD], H[DD * DD];
} nec_point;

typedef struct {
    int n;
    const double *x, *D, *mask;
} full_problem;

static int evaluate_full(void *ctx, const nec_options *o, const double *R, const double *P, double *F,
                         double *g, double *H)
{
    const full_problem *pb = (const full_problem *)ctx;
    return nec_evaluate(pb->n, pb->x, pb->D, pb->mask, o->loss, o->loss_scale, R, P, F, g, H, NULL);
}

int nec_newton(int n, const double *x, const double *D, const double *mask, const double *R0,
               const double *p0, const nec_options *opt, nec_result *out, double *history)
{
    full_problem pb;
    pb.n = n; pb.x = x; pb.D = D; pb.mask = mask;
    return nec_i_newton(evaluate_full, &pb, R0, p0, opt, out, history);
}

int nec_i_newton(nec_i_evaluator evaluate, void *ctx, const double *R0, const double *p0,
                 const nec_options *opt, nec_result *out, double *history)
{
    nec_options o;
    nec_point *cur = (nec_point *)malloc(sizeof(nec_point));
    nec_point *nxt = (nec_point *)malloc(sizeof(nec_point));
    double lam[DD], Q[DD * DD], a[DD], p[DD], radius, nP, tol = 0.0;
    double Fh[NEC_STALL_RING], Rh[NEC_STALL_RING]; /* last F and radius: the stall rule (newton._stalled) */
    int i, k, it = 0, status = NEC_MAX_ITERATIONS, rc, hl = 0;
    if (opt) o = *opt; else nec_default_options(&o);
    if (!cur || !nxt) { free(cur); free(nxt); out->status = NEC_ERR_MEMORY; return NEC_ERR_MEMORY; }
    nP = norm(p0, NP);
    if (!(nP > 0.0) || !isfinite(nP)) {
        free(cur); free(nxt);
        out->status = NEC_ERR_INPUT;
        snprintf(out->message, sizeof(out->message), "initial motion has zero translation");
        return NEC_ERR_INPUT;
    }
    memcpy(cur->R, R0, sizeof(cur->R));
    for (i = 0; i < NP; ++i) cur->P[i] = p0[i] / nP;
    rc = evaluate(ctx, &o, cur->R, cur->P, &cur->F, cur->g, cur->H);
    if (rc) { free(cur); free(nxt); out->status = rc; return rc; }
    radius = o.initial_radius;
    for (it = 1; it <= o.max_iterations; ++it) {
        double top, dec = 0.0, gflat = 0.0, meanl = 0.0, gn, pred, actual, rho, pn, gp = 0.0, pHp = 0.0;
        gn = norm(cur->g, DD);
        if (history) { history[3 * hl] = cur->F; history[3 * hl + 1] = gn; history[3 * hl + 2] = radius; }
        Fh[hl % NEC_STALL_RING] = cur->F;
        Rh[hl % NEC_STALL_RING] = radius;
        ++hl;
        if (!(isfinite(cur->F) && all_finite(cur->g, DD) && all_finite(cur->H, DD * DD))) {
            status = NEC_NON_FINITE;
            break;
        }
        nec_eigh(DD, cur->H, lam, Q);
        top = fabs(lam[DD - 1]);
        if (top < 1e-300) top = 1e-300;
        for (k = 0; k < DD; ++k) {
            a[k] = 0.0;
            for (i = 0; i < DD; ++i) a[k] += Q[i * DD + k] * cur->g[i];
            if (lam[k] > o.degenerate_rtol * top) dec += a[k] * a[k] / lam[k];
            else gflat += a[k] * a[k];
            meanl += fabs(lam[k]);
        }
        meanl /= DD;
        tol = o.decrement_rtol * fabs(cur->F);
        if (o.decrement_atol * meanl > tol) tol = o.decrement_atol * meanl;
        if (gn == 0.0 || (0.5 * dec <= tol && gflat <= tol * top)) {
            status = NEC_CONVERGED_DECREMENT;
            it -= 1;
            break;
        }
        trust_region_step(cur->g, lam, Q, radius, p);
        for (i = 0; i < DD; ++i) {
            double hp = 0.0;
            for (k = 0; k < DD; ++k) hp += cur->H[i * DD + k] * p[k];
            gp += cur->g[i] * p[i];
            pHp += p[i] * hp;
        }
        pred = -(gp + 0.5 * pHp);
        manifold_exp(cur->R, cur->P, p, nxt->R, nxt->P);
        rc = evaluate(ctx, &o, nxt->R, nxt->P, &nxt->F, nxt->g, nxt->H);
        if (rc) { free(cur); free(nxt); out->status = rc; return rc; }
        actual = cur->F - nxt->F;
        rho = pred > 0.0 ? actual / pred : (actual >= 0.0 ? 1.0 : -1.0);
        pn = norm(p, DD);
        if (rho < 0.25) radius = 0.25 * pn;
        else if (rho > 0.75 && pn >= 0.99 * radius) {
            radius = 2.0 * radius;
            if (radius > o.max_radius) radius = o.max_radius;
        }
        if (rho > o.eta && isfinite(nxt->F)) {
            nec_point *tmp = cur; cur = nxt; nxt = tmp;
            if (pn <= o.step_tol) { status = NEC_CONVERGED_STEP; break; }
        }
        if (o.stall_window > 0 && o.stall_window < NEC_STALL_RING && hl > o.stall_window) {
            double F_old = Fh[(hl - 1 - o.stall_window) % NEC_STALL_RING], F_new = Fh[(hl - 1) % NEC_STALL_RING];
            double rmax = 0.0;
            for (k = hl - o.stall_window; k < hl; ++k) if (Rh[k % NEC_STALL_RING] > rmax) rmax = Rh[k % NEC_STALL_RING];
            if (rmax < o.stall_radius && F_old - F_new <= o.stall_rtol * fabs(F_new)) {
                status = NEC_STALLED_ILL_CONDITIONED;
                break;
            }
        }
        if (radius < o.step_tol) {
            double lim = tol > 1e-300 ? tol : 1e-300;
            status = pred <= lim * 1e3 ? NEC_CONVERGED_STEP : NEC_TRUST_REGION_COLLAPSED;
            break;
        }
    }
    if (it > o.max_iterations) it = o.max_iterations;
    if (o.max_iterations < 1) it = 0;
    for (i = 0; i < M - 1; ++i) {
        memcpy(out->R[i], cur->R + 9 * i, 9 * sizeof(double));
        memcpy(out->p[i], cur->P + 3 * i, 3 * sizeof(double));
    }
    out->value = cur->F;
    memcpy(out->gradient, cur->g, sizeof(out->gradient));
    memcpy(out->hessian, cur->H, sizeof(out->hessian));
    out->iterations = it;
    out->status = status;
    out->history_length = hl;
    out->message[0] = '\0';
    free(cur);
    free(nxt);
    return status;
}

/* ------------------------------------------------------------------ constraint selection */

/* Reference size of each diagonal entry of G (nec_casadi.constraints.column_scales):
 * |E_l|^2 |x_j|^2 |x_k|^2 (tr D_j + tr D_k) / 2; an entry below 1e-14 of it is a vanished
 * column (a point at an epipole). */
static void column_scales(const nec_ws *ws, const double *x, const double *D, double *ref)
{
    int l, r;
    for (l = 0; l < L; ++l) {
        const double *E = ws->e + 9 * l, *xj = x + 3 * PJ(l), *xk = x + 3 * PK(l);
        const double *Dj = D + 9 * PJ(l), *Dk = D + 9 * PK(l);
        double e2 = 0.0, nj = 0.0, nk = 0.0;
        for (r = 0; r < 9; ++r) e2 += E[r] * E[r];
        for (r = 0; r < 3; ++r) { nj += xj[r] * xj[r]; nk += xk[r] * xk[r]; }
        ref[l] = e2 * nj * nk * 0.5 * (Dj[0] + Dj[4] + Dj[8] + Dk[0] + Dk[4] + Dk[8]);
    }
}

/* lambda_min / lambda_max of the diagonally scaled G restricted to the constraints in w:
 * nec_casadi.constraints._masked_rcond / reciprocal_condition. */
double nec_i_masked_rcond(const double *G, int nl, const double *w, const double *ref)
{
    int idx[L], nk = 0, a, b;
    double C[DD * DD], lam[DD], Qw[DD * DD], d[L], rc;
    for (a = 0; a < nl; ++a) if (w[a] != 0.0) idx[nk++] = a;
    if (nk == 0) return 0.0;
    for (a = 0; a < nk; ++a) {
        double g = G[idx[a] * nl + idx[a]];
        d[a] = sqrt(g > 0.0 ? g : 0.0);
        if (d[a] <= 1e-300 || (ref && g <= 1e-14 * ref[idx[a]])) return 0.0;
    }
    for (a = 0; a < nk; ++a)
        for (b = 0; b < nk; ++b) C[a * nk + b] = G[idx[a] * nl + idx[b]] / d[a] / d[b];
    nec_eigh(nk, C, lam, Qw);
    rc = (lam[0] > 0.0 ? lam[0] : 0.0) / (lam[nk - 1] > 1e-300 ? lam[nk - 1] : 1e-300);
    return rc;
}

int nec_select_constraints(int n, const double *x, const double *D, const double *R,
                           const double *P, double threshold, double *mask, nec_result *out)
{
    nec_ws *ws = nec_i_ws_alloc(L);
    unsigned char *singular = (unsigned char *)malloc(n > 0 ? (size_t)n : 1);
    double aj[3 * L], ak[3 * L], b[L], G[L * L], ones[L], ref[L];
    int i, l, nsing = 0, order[L], no = 0, degenerate;
    nec_pattern pt;
    if (!ws || !singular) { nec_i_ws_free(ws); free(singular); return NEC_ERR_MEMORY; }
    full_pattern(&pt);
    motion_kernels(ws, R, P, NULL, NULL);
    for (l = 0; l < L; ++l) ones[l] = 1.0;
    for (l = 0; l < L; ++l) if (PK(l) == PJ(l) + 1) order[no++] = l;
    for (l = 0; l < L; ++l) if (PK(l) == PJ(l) + 2) order[no++] = l;
    for (i = 0; i < n; ++i) {
        nec_i_point_grammian(ws, &pt, x + (size_t)3 * M * i, D, ones, aj, ak, b, G);
        column_scales(ws, x + (size_t)3 * M * i, D, ref);
        singular[i] = nec_i_masked_rcond(G, L, ones, ref) < threshold;
        nsing += singular[i];
        for (l = 0; l < L; ++l) mask[(size_t)L * i + l] = 1.0;
    }
    degenerate = n > 0 && 2 * nsing >= n;
    out->points_left_out = out->points_reduced = 0;
    out->degenerate_configuration = degenerate;
    for (i = 0; i < n; ++i) {
        double keep[L], trial[L];
        int q, kept = 0;
        if (!singular[i]) continue;
        if (!degenerate) {
            for (l = 0; l < L; ++l) mask[(size_t)L * i + l] = 0.0;
            out->points_left_out++;
            continue;
        }
        nec_i_point_grammian(ws, &pt, x + (size_t)3 * M * i, D, ones, aj, ak, b, G);
        column_scales(ws, x + (size_t)3 * M * i, D, ref);
        for (l = 0; l < L; ++l) keep[l] = 0.0;
        for (q = 0; q < no; ++q) {
            memcpy(trial, keep, sizeof(keep));
            trial[order[q]] = 1.0;
            if (nec_i_masked_rcond(G, L, trial, ref) >= threshold) { memcpy(keep, trial, sizeof(keep)); ++kept; }
        }
        if (kept == 0) out->points_left_out++; else out->points_reduced++;
        for (l = 0; l < L; ++l) mask[(size_t)L * i + l] = keep[l];
    }
    out->points_used = n - out->points_left_out;
    nec_i_ws_free(ws);
    free(singular);
    return 0;
}

/* ------------------------------------------------------------------ from pixels */

int nec_i_fail(nec_result *out, int code, const char *msg, int view)
{
    out->status = code;
    if (view >= 0) snprintf(out->message, sizeof(out->message), "%s (view %d)", msg, view + 1);
    else snprintf(out->message, sizeof(out->message), "%s", msg);
    return code;
}

/* K validated as nec_casadi.tracks.check_K; x = K^-1 [u v 1]; D_j = diag(K2^-1 K2^-T, 0). */
int nec_i_from_pixels(int n, const double *K, const double *uv, const int *visible, const double *R0,
                      const double *p0, nec_result *out, double *x, double *D, double *Pn)
{
    double Kn[9 * M], nP = 0.0;
    int i, j, a, b;
    if (n < 1) return nec_i_fail(out, NEC_ERR_INPUT, "no points", -1);
    for (j = 0; j < M; ++j) {
        const double *Kj = K + 9 * j;
        double det, k22 = Kj[8];
        if (!all_finite(Kj, 9)) return nec_i_fail(out, NEC_ERR_CALIBRATION, "K has NaN or infinite entries", j);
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
        if (!all_finite(Ri, 9) || !all_finite(p0 + 3 * i, 3))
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
    if (!(nP > 0.0)) return nec_i_fail(out, NEC_ERR_INPUT, "initial motion has zero translation", -1);
    for (i = 0; i < n; ++i)
        for (j = 0; j < M; ++j)
            if ((!visible || visible[(size_t)M * i + j]) && !all_finite(uv + (size_t)2 * M * i + 2 * j, 2))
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
                xi[0] = y0;
                xi[1] = y1;
                xi[2] = 1.0;
            }
        }
    }
    for (i = 0; i < NP; ++i) Pn[i] = p0[i] / sqrt(nP);
    return 0;
}

int nec_solve(int n, const double *K, const double *uv, const double *R0, const double *p0,
              const nec_options *opt, nec_result *out)
{
    nec_options o;
    double D[9 * M], *x, *mask, P[NP];
    int rc;
    memset(out, 0, sizeof(*out));
    if (opt) o = *opt; else nec_default_options(&o);
    if (n < 1) return nec_i_fail(out, NEC_ERR_INPUT, "no points", -1);
    x = (double *)malloc(sizeof(double) * (size_t)3 * M * n);
    mask = (double *)malloc(sizeof(double) * (size_t)L * n);
    if (!x || !mask) { free(x); free(mask); return nec_i_fail(out, NEC_ERR_MEMORY, "out of memory", -1); }
    rc = nec_i_from_pixels(n, K, uv, NULL, R0, p0, out, x, D, P);
    if (rc == 0) {
        rc = nec_select_constraints(n, x, D, R0, P, o.grammian_threshold, mask, out);
        if (rc == 0) {
            nec_result sel = *out;
            rc = nec_newton(n, x, D, mask, R0, p0, &o, out, NULL);
            out->points_used = sel.points_used;
            out->points_left_out = sel.points_left_out;
            out->points_reduced = sel.points_reduced;
            out->degenerate_configuration = sel.degenerate_configuration;
        } else nec_i_fail(out, rc, "out of memory", -1);
    }
    free(x);
    free(mask);
    return rc;
}
