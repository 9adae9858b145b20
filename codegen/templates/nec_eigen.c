/*
 * nec_eigen.c: the symmetric eigensolver nec_eigh (trust-region step of every Newton iteration,
 * constraint selection): Householder reduction to tridiagonal form, then the implicit QL method
 * with Wilkinson-like shifts (tred2 / tql2 of EISPACK, in the arrangement of JAMA), eigenvalues
 * ascending, eigenvectors in the columns of Q.  About 4/3 n^3 + 3 n^3 flops against the many
 * sweeps of cyclic Jacobi (the previous solver): at n = 29 (m = 6) 0.26 ms -> about 0.03 ms, at
 * n = 53 (m = 10) 1.5 ms -> about 0.1 ms per call, a fixed cost of every Newton iteration.  The
 * matrix is kept transposed (the eigenvectors in rows until the end), so that the O(n^3) loops run
 * along contiguous rows (the rotations vectorized) and independent sums run two at a time: the same
 * operations in the same order as JAMA's, the same eigenpairs bit for bit, 44 -> 31 us at n = 29 and
 * 200 -> 120 us at n = 53 (the QL's sqrt/division chain of each rotation is most of what is left).
 * nec_i_extreme_eigenvalues: lambda_min and lambda_max only (the reciprocal condition of the
 * constraint selection, nec_select.c), by tridiagonalization and Laguerre's iteration at both ends.
 *
 * References: paper Section 5 (the Newton step needs the Hessian's spectrum).
 */
#include "nec_internal.h"

#include <float.h>
#include <math.h>

/* Householder tridiagonalization (tred2 of EISPACK, JAMA's arrangement) of the symmetric n x n matrix in
 * W, kept transposed: W[b * n + a] is JAMA's V[a][b], so that the O(n^3) loops, which run down V's
 * columns, run along W's rows (contiguous, the element-wise ones vectorized); the same operations in the
 * same order as on V, the same results.  On exit W holds the transpose of the orthogonal transformation,
 * d the diagonal and e the sub-diagonal (e[0] = 0). */
static void tridiagonalize(int n, double *W, double *d, double *e)
{
    int i, j, k;
    for (j = 0; j < n; ++j) d[j] = W[j * n + n - 1];
    for (i = n - 1; i > 0; --i) {
        double scale = 0.0, h = 0.0;
        for (k = 0; k < i; ++k) scale += fabs(d[k]);
        if (scale == 0.0) {
            e[i] = d[i - 1];
            for (j = 0; j < i; ++j) { d[j] = W[j * n + i - 1]; W[j * n + i] = 0.0; W[i * n + j] = 0.0; }
        } else {
            double f, g, hh;
            for (k = 0; k < i; ++k) { d[k] /= scale; h += d[k] * d[k]; }
            f = d[i - 1];
            g = sqrt(h);
            if (f > 0) g = -g;
            e[i] = scale * g;
            h -= f * g;
            d[i - 1] = f - g;
            for (j = 0; j < i; ++j) e[j] = 0.0;
            for (j = 0; j + 1 < i; j += 2) {  /* columns j, j + 1 together: two independent sums, each e[k]
                                                * still gets column j's term before column j + 1's */
                const double *wj = W + j * n, *wj1 = wj + n, f1 = d[j + 1];
                double g1;
                f = d[j];
                W[i * n + j] = f;
                W[i * n + j + 1] = f1;
                g = e[j] + wj[j] * f;
                g += wj[j + 1] * d[j + 1];
                e[j + 1] += wj[j + 1] * f;
                g1 = e[j + 1] + wj1[j + 1] * f1;
                for (k = j + 2; k <= i - 1; ++k) {
                    g += wj[k] * d[k];
                    e[k] += wj[k] * f;
                    g1 += wj1[k] * d[k];
                    e[k] += wj1[k] * f1;
                }
                e[j] = g;
                e[j + 1] = g1;
            }
            for (; j < i; ++j) {
                const double *wj = W + j * n;
                f = d[j];
                W[i * n + j] = f;
                g = e[j] + wj[j] * f;
                for (k = j + 1; k <= i - 1; ++k) { g += wj[k] * d[k]; e[k] += wj[k] * f; }
                e[j] = g;
            }
            f = 0.0;
            for (j = 0; j < i; ++j) { e[j] /= h; f += e[j] * d[j]; }
            hh = f / (h + h);
            for (j = 0; j < i; ++j) e[j] -= hh * d[j];
            for (j = 0; j < i; ++j) {
                double *wj = W + j * n;
                f = d[j];
                g = e[j];
                for (k = j; k <= i - 1; ++k) wj[k] -= (f * e[k] + g * d[k]);
                d[j] = W[j * n + i - 1];
                W[j * n + i] = 0.0;
            }
        }
        d[i] = h;
    }
    for (i = 0; i < n - 1; ++i) {  /* accumulate the transformations */
        double h, *wi1 = W + (i + 1) * n;
        W[i * n + n - 1] = W[i * n + i];
        W[i * n + i] = 1.0;
        h = d[i + 1];
        if (h != 0.0) {
            for (k = 0; k <= i; ++k) d[k] = wi1[k] / h;
            for (j = 0; j + 1 <= i; j += 2) {  /* rows j, j + 1 together: two independent sums */
                double g = 0.0, g1 = 0.0, *wj = W + j * n, *wj1 = wj + n;
                for (k = 0; k <= i; ++k) { g += wi1[k] * wj[k]; g1 += wi1[k] * wj1[k]; }
                for (k = 0; k <= i; ++k) { wj[k] -= g * d[k]; wj1[k] -= g1 * d[k]; }
            }
            for (; j <= i; ++j) {
                double g = 0.0, *wj = W + j * n;
                for (k = 0; k <= i; ++k) g += wi1[k] * wj[k];
                for (k = 0; k <= i; ++k) wj[k] -= g * d[k];
            }
        }
        for (k = 0; k <= i; ++k) wi1[k] = 0.0;
    }
    for (j = 0; j < n; ++j) { d[j] = W[j * n + n - 1]; W[j * n + n - 1] = 0.0; }
    W[(n - 1) * n + n - 1] = 1.0;
    e[0] = 0.0;
}

/* sqrt(a^2 + b^2) without libm's hypot (a call of about 40 cycles, most of nec_eigh's rotations)
 * where the squares neither overflow nor underflow, hypot beyond. */
static inline double hypot_fast(double a, double b)
{
    const double aa = fabs(a), bb = fabs(b), big = aa > bb ? aa : bb;
    if (big > 1e150 || (big < 1e-150 && big > 0.0)) return hypot(a, b);
    return sqrt(a * a + b * b);
}

/* (wi, wi1) <- (c wi - s wi1, s wi + c wi1), element-wise: one Givens rotation of two rows of W. */
static inline void rotate_rows(int n, double *restrict wi, double *restrict wi1, double c, double s)
{
    int k;
    for (k = 0; k < n; ++k) {
        const double h = wi1[k], w = wi[k];
        wi1[k] = s * w + c * h;
        wi[k] = c * w - s * h;
    }
}

/* Implicit QL on the tridiagonal (d, e), rotations accumulated into the rows of W (the transposed V of
 * JAMA: each rotation combines two contiguous rows, vectorized). */
static void tridiagonal_ql(int n, double *W, double *d, double *e)
{
    const double eps = 2.220446049250313e-16;
    double f = 0.0, tst1 = 0.0;
    int i, l, m, iter;
    for (i = 1; i < n; ++i) e[i - 1] = e[i];
    e[n - 1] = 0.0;
    for (l = 0; l < n; ++l) {
        double t = fabs(d[l]) + fabs(e[l]);
        if (t > tst1) tst1 = t;
        m = l;
        while (m < n - 1 && !(fabs(e[m]) <= eps * tst1)) ++m;
        if (m > l) {
            iter = 0;
            do {
                double g = d[l], p = (d[l + 1] - g) / (2.0 * e[l]), r = hypot_fast(p, 1.0), dl1, h, c, c2, c3, el1, s, s2;
                if (p < 0) r = -r;
                d[l] = e[l] / (p + r);
                d[l + 1] = e[l] * (p + r);
                dl1 = d[l + 1];
                h = g - d[l];
                for (i = l + 2; i < n; ++i) d[i] -= h;
                f += h;
                p = d[m];
                c = 1.0; c2 = c; c3 = c; el1 = e[l + 1]; s = 0.0; s2 = 0.0;
                for (i = m - 1; i >= l; --i) {
                    c3 = c2; c2 = c; s2 = s;
                    g = c * e[i];
                    h = c * p;
                    r = hypot_fast(p, e[i]);
                    e[i + 1] = s * r;
                    s = e[i] / r;
                    c = p / r;
                    p = c * d[i] - s * g;
                    d[i + 1] = h + s * (c * g + s * d[i]);
                    rotate_rows(n, W + i * n, W + (i + 1) * n, c, s);
                }
                p = -s * s2 * c3 * el1 * e[l] / dl1;
                e[l] = s * p;
                d[l] = c * p;
            } while (fabs(e[l]) > eps * tst1 && ++iter < 100);
        }
        d[l] += f;
        e[l] = 0.0;
    }
}

/* Symmetric eigen-decomposition (API: nec_solver.h): ascending lam, Q row-major with the
 * eigenvectors as columns; A is n x n row-major, n <= NEC_D (its symmetric part is used). */
void nec_eigh(int n, const double *A, double *lam, double *Q)
{
    double e[DD];
    int i, j, r;
    for (i = 0; i < n; ++i)
        for (j = 0; j <= i; ++j) Q[i * n + j] = Q[j * n + i] = 0.5 * (A[i * n + j] + A[j * n + i]);
    tridiagonalize(n, Q, lam, e);  /* Q holds the transposed eigenvectors (rows) until the end */
    tridiagonal_ql(n, Q, lam, e);
    for (i = 0; i < n - 1; ++i) {  /* selection sort, ascending: swaps of rows */
        int k = i;
        for (j = i + 1; j < n; ++j) if (lam[j] < lam[k]) k = j;
        if (k != i) {
            double tmp = lam[i]; lam[i] = lam[k]; lam[k] = tmp;
            for (r = 0; r < n; ++r) { tmp = Q[i * n + r]; Q[i * n + r] = Q[k * n + r]; Q[k * n + r] = tmp; }
        }
    }
    for (i = 0; i < n; ++i)  /* the eigenvectors as columns */
        for (j = 0; j < i; ++j) { double tmp = Q[i * n + j]; Q[i * n + j] = Q[j * n + i]; Q[j * n + i] = tmp; }
}

/* ------------------------------------------------------------------ extreme eigenvalues only */

/* Householder tridiagonalization of the symmetric n x n a (row-major, full storage, overwritten;
 * n <= NEC_L): d the diagonal, e the sub-diagonal e[0..n-2].  The rank-2 update acts on the whole
 * trailing block, both triangles (contiguous rows: about 2 n^3 flops that vectorize, faster at
 * these sizes than the 4/3 n^3 of one triangle with strided columns).  A reflector is 0 beyond the
 * last nonzero t of its column: the update is then a cross (rows and columns < t), the first steps
 * of a band matrix such as the scaled G (bandwidth 4 in the order of (4.8)). */
static void tridiagonal_of(int n, double *a, double *d, double *e)
{
    double v[L], w[L];
    int k, i, j;
    for (k = 0; k < n - 2; ++k) {
        const double *row = a + k * n + k + 1;
        const int s = n - k - 1;
        double xn = 0.0, alpha, beta, K = 0.0;
        int t = s;
        d[k] = a[k * n + k];
        while (t > 1 && row[t - 1] == 0.0) --t;
        for (i = 1; i < t; ++i) xn += row[i] * row[i];
        if (xn == 0.0) { e[k] = row[0]; continue; }  /* already tridiagonal in this column */
        xn += row[0] * row[0];
        alpha = row[0] > 0.0 ? -sqrt(xn) : sqrt(xn);
        e[k] = alpha;
        for (i = 0; i < t; ++i) v[i] = row[i];
        v[0] -= alpha;
        beta = 1.0 / (xn - alpha * row[0]);  /* 2 / (v . v) */
        for (i = 0; i < s; ++i) {  /* w = beta A22 v, then w -= (beta / 2) (w . v) v */
            const double *ai = a + (k + 1 + i) * n + k + 1;
            double u = 0.0;
            for (j = 0; j < t; ++j) u += ai[j] * v[j];
            w[i] = beta * u;
        }
        for (i = 0; i < t; ++i) K += w[i] * v[i];
        K *= 0.5 * beta;
        for (i = 0; i < t; ++i) w[i] -= K * v[i];
        for (i = 0; i < t; ++i) {  /* A22 -= v w^T + w v^T */
            double *ai = a + (k + 1 + i) * n + k + 1, vi = v[i], wi = w[i];
            for (j = 0; j < t; ++j) ai[j] -= vi * w[j] + wi * v[j];
            for (; j < s; ++j) ai[j] -= vi * w[j];
        }
        for (; i < s; ++i) {
            double *ai = a + (k + 1 + i) * n + k + 1, wi = w[i];
            for (j = 0; j < t; ++j) ai[j] -= wi * v[j];
        }
    }
    if (n >= 2) { d[n - 2] = a[(n - 2) * n + n - 2]; e[n - 2] = a[(n - 2) * n + n - 1]; }
    d[n - 1] = a[(n - 1) * n + n - 1];
}

/* At the shifts s[0], s[1]: g = p'/p and h = g^2 - p''/p of p(s) = det(T - s I), T the tridiagonal
 * (d, e2 = e^2), from the LDL^T pivots q_i of T - s I and their derivatives in s (g = sum q_i'/q_i,
 * h = sum (q_i'/q_i)^2 - q_i''/q_i), and neg = the pivots <= 0 (Sylvester: eigenvalues below s).
 * Both shifts in one loop so that their division chains overlap. */
static void laguerre_sums(int n, const double *d, const double *e2, const double *s, double *g, double *h,
                          int *neg)
{
    double q[2], q1[2] = {-1.0, -1.0}, q2[2] = {0.0, 0.0};
    int i, c;
    q[0] = d[0] - s[0];
    q[1] = d[0] - s[1];
    g[0] = g[1] = h[0] = h[1] = 0.0;
    neg[0] = neg[1] = 0;
    for (i = 1; i <= n; ++i)
        for (c = 0; c < 2; ++c) {
            double qq = q[c] != 0.0 ? q[c] : -1e-300, r = 1.0 / qq, a = q1[c] * r, t;
            g[c] += a;
            h[c] += a * a - q2[c] * r;
            neg[c] += qq <= 0.0;
            if (i == n) continue;
            t = e2[i - 1] * r;
            q[c] = d[i] - s[c] - t;
            q2[c] = t * r * (q2[c] - 2.0 * a * q1[c]);
            q1[c] = -1.0 + t * a;
        }
}

/* lambda_min (s[0]) and lambda_max (s[1]) of the tridiagonal (d, e), n >= 2, by Laguerre's iteration
 * from outside the spectrum (monotone and cubically convergent: p has real roots): the lower end
 * from 0 when T is positive definite there (T comes from a positive semi-definite G: lambda_min is
 * near), else from the Gershgorin bound, the upper end from the Gershgorin bound.  Each iterate stays
 * on its side, checked by the pivots' signs; rounding that crosses the root ends it there.
 * Returns 0, or -1 when an end does not settle in 100 iterations. */
static int laguerre_extremes(int n, const double *d, const double *e, double *s)
{
    double e2[L], lo = d[0], hi = d[0], g[2], h[2], span;
    int i, c, it, neg[2], done[2] = {0, 0}, from0;
    for (i = 0; i < n; ++i) {
        double r = (i > 0 ? fabs(e[i - 1]) : 0.0) + (i < n - 1 ? fabs(e[i]) : 0.0);
        if (d[i] - r < lo) lo = d[i] - r;
        if (d[i] + r > hi) hi = d[i] + r;
        if (i < n - 1) e2[i] = e[i] * e[i];
    }
    span = fabs(lo) + fabs(hi) + 1e-300;
    from0 = lo < 0.0;
    s[0] = from0 ? 0.0 : lo - 4.0 * DBL_EPSILON * span;
    s[1] = hi + 4.0 * DBL_EPSILON * span;
    for (it = 0; it < 100 && !(done[0] && done[1]); ++it) {
        laguerre_sums(n, d, e2, s, g, h, neg);
        if (from0 && neg[0] != 0) { s[0] = lo - 4.0 * DBL_EPSILON * span; from0 = 0; continue; }
        from0 = 0;
        for (c = 0; c < 2; ++c) {
            double disc, step;
            if (done[c]) continue;
            if (neg[c] != (c ? n : 0)) { done[c] = 1; continue; }  /* crossed by rounding: s is the root */
            disc = (n - 1) * (n * h[c] - g[c] * g[c]);
            disc = sqrt(disc > 0.0 ? disc : 0.0);
            step = -n / (c ? g[c] + disc : g[c] - disc);
            if (!(c ? step < 0.0 : step > 0.0) || !isfinite(step)) { done[c] = 1; continue; }
            if (fabs(step) <= 16.0 * DBL_EPSILON * fabs(s[c]) + DBL_EPSILON * DBL_EPSILON * span) done[c] = 1;
            s[c] += step;
        }
    }
    return done[0] && done[1] ? 0 : -1;
}

/* Eigenvalues (ascending) of the tridiagonal (d, e) by the implicit QL iteration with Wilkinson shifts,
 * no eigenvectors (tqli; the path of LAPACK's dsterf): the fallback of nec_i_extreme_eigenvalues. */
static void tridiagonal_eigenvalues(int n, double *d, double *e)
{
    int i, j, l, m, iter;
    e[n - 1] = 0.0;
    for (l = 0; l < n; ++l) {
        iter = 0;
        do {
            for (m = l; m < n - 1; ++m) {
                double dd = fabs(d[m]) + fabs(d[m + 1]);
                if (fabs(e[m]) <= DBL_EPSILON * dd) break;
            }
            if (m != l) {
                double g, r, s, c, p, f, b;
                if (iter++ == 60) break;
                g = (d[l + 1] - d[l]) / (2.0 * e[l]);
                r = hypot(g, 1.0);
                g = d[m] - d[l] + e[l] / (g + (g >= 0.0 ? fabs(r) : -fabs(r)));
                s = c = 1.0;
                p = 0.0;
                for (i = m - 1; i >= l; --i) {
                    f = s * e[i];
                    b = c * e[i];
                    e[i + 1] = (r = hypot(f, g));
                    if (r == 0.0) { d[i + 1] -= p; e[m] = 0.0; break; }
                    s = f / r;
                    c = g / r;
                    g = d[i + 1] - p;
                    r = (d[i] - g) * s + 2.0 * c * b;
                    d[i + 1] = g + (p = s * r);
                    g = c * r - b;
                }
                if (r == 0.0 && i >= l) continue;
                d[l] -= p;
                e[l] = g;
                e[m] = 0.0;
            }
        } while (m != l);
    }
    for (i = 1; i < n; ++i) {  /* insertion sort, ascending */
        double v = d[i];
        for (j = i - 1; j >= 0 && d[j] > v; --j) d[j + 1] = d[j];
        d[j + 1] = v;
    }
}

/* lambda_min and lambda_max of the symmetric n x n a (row-major, overwritten), 1 <= n <= NEC_L: the
 * reciprocal condition of the constraint selection needs these only.  Tridiagonalization, then
 * Laguerre at both ends (O(n) per iteration, about 5 iterations) instead of all n eigenvalues by QL
 * (about 4x the time at n = 17); QL when Laguerre does not settle.  Both are backward stable for T:
 * they differ by a few eps * max |lambda| in lambda_min, as LAPACK's eigvalsh does from either.
 * psd != 0: the caller knows a is positive semi-definite (up to rounding), so its largest entry is
 * on the diagonal, the only part read for the range check; far from 1 (2^+-400) a is scaled by a
 * power of 2 first (exact).  NaN when an entry is not finite. */
void nec_i_extreme_eigenvalues(int n, double *a, int psd, double *lmin, double *lmax)
{
    double d[L + 1], e[L + 1], s[2], big = 0.0, sum = 0.0, f = 1.0;  /* + 1: gcc -Warray-bounds at L = 1 */
    int i, ex = 0;
    for (i = 0; i < n * n; i += psd ? n + 1 : 1) {  /* positive semi-definite: |a_ij| <= max a_ii */
        double t = fabs(a[i]);
        big = t > big ? t : big;
    }
    if (!isfinite(big)) { *lmin = *lmax = NAN; return; }
    if (big == 0.0) { *lmin = *lmax = 0.0; return; }
    if (big < 0x1p-400 || big > 0x1p400) {  /* a / 2^ex, exact: no underflow or overflow in the squares below */
        frexp(big, &ex);
        f = ldexp(1.0, -ex);
        for (i = 0; i < n * n; ++i) a[i] *= f;
    }
    tridiagonal_of(n, a, d, e);
    for (i = 0; i < n; ++i) sum += fabs(d[i]) + (i < n - 1 ? fabs(e[i]) : 0.0);
    if (!isfinite(sum)) { *lmin = *lmax = NAN; return; }  /* a NaN entry */
    if (n == 1) s[0] = s[1] = d[0];
    else if (laguerre_extremes(n, d, e, s) != 0) {
        tridiagonal_eigenvalues(n, d, e);
        s[0] = d[0];
        s[1] = d[n - 1];
    }
    *lmin = ldexp(s[0], ex);
    *lmax = ldexp(s[1], ex);
}
