/*
 * nec_noise_forms.c: the epipoles' uncertainty of the noise-grounded selection rule, the C mirror of
 * nec_casadi.objective.epipolar_noise: the derivatives dE/d delta_a of a pair's essential matrix (any
 * span, composed through the views between) along the tangent basis (5.6)-(5.7), and the quadratic
 * forms A = sum_ab Cov_ab dE_a^T D_j dE_b, B = sum_ab Cov_ab dE_a D_k dE_b^T of the motion's covariance
 * (nec_noise_forms; nec_i_noise_forms for nec_select_noise, nec_select_noise.c, per pair slot).
 *
 * References: paper eq. 4.2, 5.6-5.9, Comment 1.
 */
#include "nec_internal.h"

#include <stdlib.h>
#include <string.h>

/* C = A B (trans_a: A^T B; trans_b: A B^T), 3x3 row-major, added to C when acc. */
static void mul3(const double *A, const double *B, int trans_a, int trans_b, int acc, double *C)
{
    int r, c, q;
    for (r = 0; r < 3; ++r)
        for (c = 0; c < 3; ++c) {
            double s = 0.0;
            for (q = 0; q < 3; ++q) s += (trans_a ? A[3 * q + r] : A[3 * r + q]) * (trans_b ? B[3 * c + q] : B[3 * q + c]);
            C[3 * r + c] = acc ? C[3 * r + c] + s : s;
        }
}

/* R_i hat(e_c) (3x3 row-major): column s is R_i (e_c x e_s). */
static void rot_hat_unit(const double *Ri, int c, double *out)
{
    double H[9] = {0.0};
    H[3 * ((c + 1) % 3) + (c + 2) % 3] = -1.0;  /* hat(e_c)[c+1, c+2] = -1, [c+2, c+1] = 1 */
    H[3 * ((c + 2) % 3) + (c + 1) % 3] = 1.0;
    mul3(Ri, H, 0, 0, 0, out);
}

/* dE/d delta_a (9 row-major each) of the pair (j, k) along the tangent basis (5.6)-(5.7) for the
 * directions that move it (act: the rotations of views j..k-1, then the NC sphere directions;
 * the others give dE = 0): dR_i = R_i hat(omega_i), dP = V c, carried through the composition
 * (R, p) -> (R_i R, R_i p + p_i) of Motion.pair and E = R^T hat(p), dE = dR^T hat(p) + R^T hat(dp)
 * (nec_casadi.objective.epipolar_noise.essential_derivatives).  work: 12 DD doubles.  Returns the
 * number of directions.  References: paper eq. 4.2, 5.6-5.9. */
static int pair_derivatives(int j, int k, const double *R, const double *P, const double *V, int *act,
                            double *dE, double *work)
{
    double *dRc = work, *dpc = work + 9 * DD, Rc[9], pc[3], T[9];
    int na = 0, a, i, r;
    for (a = 3 * j; a < 3 * k; ++a) act[na++] = a;
    for (a = 0; a < NC; ++a) act[na++] = 3 * (M - 1) + a;
    memcpy(Rc, R + 9 * j, sizeof Rc);
    memcpy(pc, P + 3 * j, sizeof pc);
    for (a = 0; a < na; ++a) {  /* view j itself */
        int rot = act[a] < 3 * (M - 1);
        if (rot && act[a] / 3 == j) rot_hat_unit(R + 9 * j, act[a] % 3, dRc + 9 * a);
        else memset(dRc + 9 * a, 0, sizeof(double) * 9);
        for (r = 0; r < 3; ++r) dpc[3 * a + r] = rot ? 0.0 : V[(3 * j + r) * NC + act[a] - 3 * (M - 1)];
    }
    for (i = j + 1; i < k; ++i) {  /* composed with views j+1, ..., k-1 */
        const double *Ri = R + 9 * i, *pi = P + 3 * i;
        double Rn[9];
        for (a = 0; a < na; ++a) {
            int rot = act[a] < 3 * (M - 1);
            double *dr = dRc + 9 * a, *dp = dpc + 3 * a, np3[3];
            mul3(Ri, dr, 0, 0, 0, T);  /* dRc = dR_i Rc + R_i dRc */
            for (r = 0; r < 3; ++r)    /* dpc = dR_i pc + R_i dpc + dp_i */
                np3[r] = Ri[3 * r] * dp[0] + Ri[3 * r + 1] * dp[1] + Ri[3 * r + 2] * dp[2]
                         + (rot ? 0.0 : V[(3 * i + r) * NC + act[a] - 3 * (M - 1)]);
            if (rot && act[a] / 3 == i) {
                double dRi[9];
                rot_hat_unit(Ri, act[a] % 3, dRi);
                mul3(dRi, Rc, 0, 0, 1, T);
                for (r = 0; r < 3; ++r) np3[r] += dRi[3 * r] * pc[0] + dRi[3 * r + 1] * pc[1] + dRi[3 * r + 2] * pc[2];
            }
            memcpy(dr, T, sizeof T);
            memcpy(dp, np3, sizeof np3);
        }
        mul3(Ri, Rc, 0, 0, 0, Rn);
        for (r = 0; r < 3; ++r) T[r] = Ri[3 * r] * pc[0] + Ri[3 * r + 1] * pc[1] + Ri[3 * r + 2] * pc[2] + pi[r];
        memcpy(Rc, Rn, sizeof Rn);
        memcpy(pc, T, sizeof pc);
    }
    for (a = 0; a < na; ++a) {  /* row r of X hat(v) is X_r x v: dE_r = (dRc^T)_r x p + (R^T)_r x dp */
        const double *dr = dRc + 9 * a, *dp = dpc + 3 * a;
        double *e = dE + 9 * a;
        for (r = 0; r < 3; ++r) {
            double u0 = dr[r], u1 = dr[3 + r], u2 = dr[6 + r], w0 = Rc[r], w1 = Rc[3 + r], w2 = Rc[6 + r];
            e[3 * r] = u1 * pc[2] - u2 * pc[1] + w1 * dp[2] - w2 * dp[1];
            e[3 * r + 1] = u2 * pc[0] - u0 * pc[2] + w2 * dp[0] - w0 * dp[2];
            e[3 * r + 2] = u0 * pc[1] - u1 * pc[0] + w0 * dp[1] - w1 * dp[0];
        }
    }
    return na;
}

/* The forms (A, B) (18: 3x3 row-major each) of the pairs (j[s], k[s]): with S = dE^T Cov dE,
 * A = sum_ab Cov_ab dE_a^T D_j dE_b and B = sum_ab Cov_ab dE_a D_k dE_b^T
 * (nec_casadi.objective.epipolar_noise.noise_forms): W_b = sum_a Cov_ab dE_a, then
 * A = sum_b W_b^T (D_j dE_b), B = sum_b (W_b D_k) dE_b^T over the directions that move the pair. */
int nec_i_noise_forms(int np, const int *js, const int *ks, const double *R, const double *P, const double *D,
                      const double *cov, double *forms)
{
    double *buf = (double *)malloc(sizeof(double) * (size_t)(30 * DD + NP * NC));
    double *dE = buf, *Wb = buf + 9 * DD, *work = buf + 18 * DD, *V = buf + 30 * DD, T[9];
    int act[DD], s, a, b, r, na;
    if (!buf) return NEC_ERR_MEMORY;
    nec_i_sphere_basis(P, V);
    for (s = 0; s < np; ++s) {
        const double *Dj = D + 9 * js[s], *Dk = D + 9 * ks[s];
        double *A = forms + 18 * s, *B = A + 9;
        na = pair_derivatives(js[s], ks[s], R, P, V, act, dE, work);
        memset(A, 0, sizeof(double) * 18);
        for (b = 0; b < na; ++b) {
            const double *cb = cov + act[b];
            for (r = 0; r < 9; ++r) Wb[r] = 0.0;
            for (a = 0; a < na; ++a) {
                double c = cb[(size_t)DD * act[a]];
                const double *ea = dE + 9 * a;
                for (r = 0; r < 9; ++r) Wb[r] += c * ea[r];
            }
            mul3(Dj, dE + 9 * b, 0, 0, 0, T);
            mul3(Wb, T, 1, 0, 1, A);
            mul3(Wb, Dk, 0, 0, 0, T);
            mul3(T, dE + 9 * b, 0, 1, 1, B);
        }
    }
    free(buf);
    return 0;
}

int nec_noise_forms(int np, const int *j, const int *k, const double *R, const double *P, const double *D,
                    const double *cov, double *forms)
{
    int s;
    for (s = 0; s < np; ++s)
        if (j[s] < 0 || j[s] >= k[s] || k[s] >= M) return NEC_ERR_INPUT;
    return nec_i_noise_forms(np, j, k, R, P, D, cov, forms);
}
