/* The kernels over arrays for the Python side (gaepsi_kernel_eval: pipeline/kernel.py, the
 * neighbour sums of pipeline/snapshot/derived.py, so that the kernel is defined once), the
 * test entries gaepsi_kernel_*_of, and the kernels other than the cubic's closed forms (see
 * kernel.h): one generic piecewise polynomial in q = r/h,
 *     w(q) = norm * sum_i c_i (a_i - q)_+^n * P(q),
 * covering the splines (P = 1, terms at a_i = 1 and the breaks) and the Wendland functions (one
 * term (1 - q)^n, P of degree <= 3), normalised per Dehnen & Aly 2012, Table 1 (4 pi int w q^2 dq
 * = 1, tests/test_kernels.py). Units of h throughout.
 *
 * Projection Sigma(s) = 2 int_0^T w(sqrt(s^2 + t^2)) dt, T = sqrt(1 - s^2), in two parts:
 *   - where q < QC (s < QC only), the monomial expansion of each piece, integrated by the
 *     recurrence  int q^k dt = (t q^k + k s^2 int q^(k-2) dt) / (k + 1)  from
 *     int q^0 dt = t and int q dt = (t q + s^2 asinh(t/s)) / 2 — exact; its monomials cancel
 *     mildly there (w of order 1, q^k <= QC^k);
 *   - where q > QC, Gauss-Legendre of GL_SIGMA points per piece in t, with w in its factored
 *     form and 1 - q = (T - t)(T + t) / (1 + q) (no cancellation: near the rim the monomials of
 *     a Wendland kernel cancel by 10 orders, the factored form keeps relative accuracy). On the
 *     piece the integrand's nearest singularity (q's branch points t = +-i s) is far enough for
 *     16 points to reach rounding: relative error <= 2e-14 against 40-digit quadrature at every
 *     s (tests/test_kernels.py checks 1e-12 against scipy).
 * The cylinder tail P(R) (kernel.h) the same way, the integrand times t^2.
 * Marginal cdf: the tail beyond u, 2 pi int_u^1 w(q) q (q - u) dq, by Gauss-Legendre of 8 points
 * per piece (exact: degree <= 13), so the fraction of a thin slab at the rim keeps its sign.
 */
#include <math.h>
#include <pthread.h>

#include "common.h"
#include "kernel.h"
#include "gauss_legendre.h"

#define KP_TERMS 3      /* truncated powers per kernel */
#define KP_COEF 12      /* monomials per piece: degree n + deg P <= 11 */
#define QC 0.5          /* the monomials below, Gauss-Legendre above */
#define GL_SIGMA 16
#define GL_CDF 8

typedef struct {
    double norm;
    int n, nt;                   /* power, terms */
    double a[KP_TERMS], c[KP_TERMS];   /* a[0] = 1; a ascending after it (the breaks, descending) */
    int np;
    double P[4];                 /* P(q) = sum P[k] q^k */
} kpoly;

/* Every id but the cubic's (kernel.h's closed forms serve it; the dispatchers never send it
 * here, and its row stays empty). */
static const kpoly KP[KERNEL_COUNT] = {
    [KERNEL_QUINTIC_SPLINE] = {2187.0 / (40.0 * KERNEL_PI), 5, 3, {1.0, 2.0 / 3.0, 1.0 / 3.0},
                               {1.0, -6.0, 15.0}, 1, {1.0}},
    [KERNEL_WENDLAND_C2] = {21.0 / (2.0 * KERNEL_PI), 4, 1, {1.0}, {1.0}, 2, {1.0, 4.0}},
    [KERNEL_WENDLAND_C4] = {495.0 / (32.0 * KERNEL_PI), 6, 1, {1.0}, {1.0}, 3,
                            {1.0, 6.0, 35.0 / 3.0}},
    [KERNEL_WENDLAND_C6] = {1365.0 / (64.0 * KERNEL_PI), 8, 1, {1.0}, {1.0}, 4,
                            {1.0, 8.0, 25.0, 32.0}},
    [KERNEL_QUARTIC_SPLINE] = {15625.0 / (512.0 * KERNEL_PI), 4, 3, {1.0, 0.6, 0.2},
                               {1.0, -5.0, 10.0}, 1, {1.0}},
};

/* Monomial coefficients of piece p (q between break p - 1 and break p, breaks ascending, break
 * -1 = 0, break nb = 1), norm included: mono[kernel][p][k] for q^k. */
static double mono[KERNEL_COUNT][KP_TERMS][KP_COEF];
static pthread_once_t mono_once = PTHREAD_ONCE_INIT;

static void mono_build(void)
{
    for (int k = 0; k < KERNEL_COUNT; k++) {
        const kpoly *K = &KP[k];
        for (int p = 0; p < K->nt; p++) {
            /* piece p lies below break p, i.e. below a[nt - 1 - p]: active terms a_i > that
             * piece's lower edge are i = 0 .. nt - 1 - p */
            double *m = mono[k][p];
            for (int j = 0; j < KP_COEF; j++) m[j] = 0.0;
            for (int i = 0; i < K->nt - p; i++) {
                double e[KP_COEF] = {0.0}, binom = 1.0;   /* (a - q)^n */
                for (int j = 0; j <= K->n; j++) {
                    e[j] = binom * pow(K->a[i], K->n - j) * (j % 2 ? -1.0 : 1.0);
                    binom = binom * (K->n - j) / (j + 1);
                }
                for (int j = 0; j <= K->n; j++)
                    for (int l = 0; l < K->np; l++) m[j + l] += K->norm * K->c[i] * e[j] * K->P[l];
            }
        }
    }
}

/* Breaks ascending: a[nt-1], ..., a[1]. */
int kpoly_breaks(int kernel, double *r)
{
    const kpoly *K = &KP[kernel];
    for (int i = 1; i < K->nt; i++) r[i - 1] = K->a[K->nt - i];
    return K->nt - 1;
}

/* w at q in [0, 1) with 1 - q given as omq (accurate). */
static inline double kp_eval(const kpoly *K, double q, double omq)
{
    double sum = 0.0;
    for (int i = 0; i < K->nt; i++) {
        double d = i == 0 ? omq : K->a[i] - q;
        if (d <= 0.0) continue;
        double dn = d;
        for (int j = 1; j < K->n; j++) dn *= d;
        sum += K->c[i] * dn;
    }
    double P = K->P[K->np - 1];
    for (int l = K->np - 2; l >= 0; l--) P = P * q + K->P[l];
    return K->norm * sum * P;
}

double kpoly_w(int kernel, double q)
{
    q = fabs(q);
    return q < 1.0 ? kp_eval(&KP[kernel], q, 1.0 - q) : 0.0;
}

double kpoly_dwdq(int kernel, double q)
{
    const kpoly *K = &KP[kernel];
    double aq = fabs(q);
    if (!(aq < 1.0)) return 0.0;
    double P = 0.0, dP = 0.0;
    for (int l = K->np - 1; l >= 0; l--) { dP = dP * aq + P; P = P * aq + K->P[l]; }
    double sum = 0.0;
    for (int i = 0; i < K->nt; i++) {
        double d = i == 0 ? 1.0 - aq : K->a[i] - aq;
        if (d <= 0.0) continue;
        double dn1 = 1.0;
        for (int j = 1; j < K->n; j++) dn1 *= d;
        sum += K->c[i] * (-K->n * dn1 * P + dn1 * d * dP);
    }
    return (q < 0.0 ? -1.0 : 1.0) * K->norm * sum;
}

/* int_0^t q^k dt, k < nk, at impact parameter s (s2 = s^2). */
static void seg_powers(double t, double s, double s2, double *J, int nk)
{
    double q = sqrt(s2 + t * t);
    double s2ash = s2 > 0.0 ? s2 * asinh(t / s) : 0.0;
    J[0] = t;
    J[1] = 0.5 * (t * q + s2ash);
    double qk = q;
    for (int k = 2; k < nk; k++) {
        qk *= q;
        J[k] = (t * qk + k * s2 * J[k - 2]) / (k + 1);
    }
}

/* Index of the piece holding q (break p - 1 <= q < break p). */
static inline int kp_piece(const kpoly *K, double q)
{
    int p = 0;
    while (p < K->nt - 1 && q >= K->a[K->nt - 1 - p]) p++;
    return p;
}

/* 2 int_0^T w(sqrt(s^2 + t^2)) t^e dt, T = sqrt(1 - s^2), for e = 0 (Sigma) or 2 (the cylinder
 * tail P(s), kernel.h), as described at the top: with t^2 = q^2 - s^2 in the monomial part. */
static double kpoly_project(int kernel, double s, int e)
{
    const kpoly *K = &KP[kernel];
    s = fabs(s);
    if (!(s < 1.0)) return 0.0;
    pthread_once(&mono_once, mono_build);
    double s2 = s * s, T2 = (1.0 - s) * (1.0 + s), T = sqrt(T2), acc = 0.0, lo = 0.0;
    double br[KP_TERMS + 1];
    int nb = kpoly_breaks(kernel, br);
    br[nb] = 1.0;
    if (s < QC) {                                    /* q in [s, QC]: the monomials */
        double Ja[KP_COEF + 2] = {0.0}, Jb[KP_COEF + 2];
        double qa = s;
        for (int b = 0; b <= nb && qa < QC; b++) {
            double qb = br[b] < QC ? br[b] : QC;
            if (qb <= qa) continue;
            seg_powers(sqrt((qb - s) * (qb + s)), s, s2, Jb, KP_COEF + e);
            const double *m = mono[kernel][kp_piece(K, 0.5 * (qa + qb))];
            for (int k = 0; k < KP_COEF; k++)
                acc += e ? m[k] * ((Jb[k + 2] - s2 * Jb[k]) - (Ja[k + 2] - s2 * Ja[k]))
                         : m[k] * (Jb[k] - Ja[k]);
            for (int k = 0; k < KP_COEF + e; k++) Ja[k] = Jb[k];
            qa = qb;
        }
        lo = Ja[0];                                  /* t where q = QC */
    }
    double qa = s > QC ? s : QC;                     /* q in [max(s, QC), 1]: Gauss-Legendre */
    for (int b = 0; b <= nb; b++) {
        if (br[b] <= qa) continue;
        double hi = br[b] < 1.0 ? sqrt((br[b] - s) * (br[b] + s)) : T;
        double mid = 0.5 * (lo + hi), d = 0.5 * (hi - lo), g = 0.0;
        for (int k = 0; k < GL_SIGMA; k++) {
            double t = mid + d * gl_x[GL_SIGMA][k], q = sqrt(s2 + t * t);
            g += gl_w[GL_SIGMA][k] * kp_eval(K, q, (T - t) * (T + t) / (1.0 + q)) *
                 (e ? t * t : 1.0);
        }
        acc += d * g;
        lo = hi;
        qa = br[b];
    }
    return 2.0 * acc;
}

double kpoly_sigma(int kernel, double s) { return kpoly_project(kernel, s, 0); }

double kpoly_cyl_tail(int kernel, double R)
{
    double P = kpoly_project(kernel, R, 2);
    return P > 0.0 ? P : 0.0;
}

double kpoly_marginal_cdf(int kernel, double u)
{
    const kpoly *K = &KP[kernel];
    double t = fabs(u), tail = 0.0;
    if (t < 1.0) {
        double br[KP_TERMS + 1];
        int nb = kpoly_breaks(kernel, br);
        br[nb] = 1.0;
        double lo = t;
        for (int b = 0; b <= nb; b++) {
            if (br[b] <= lo) continue;
            double mid = 0.5 * (lo + br[b]), d = 0.5 * (br[b] - lo), g = 0.0;
            for (int k = 0; k < GL_CDF; k++) {
                double q = mid + d * gl_x[GL_CDF][k];
                g += gl_w[GL_CDF][k] * kp_eval(K, q, 1.0 - q) * q * (q - t);
            }
            tail += d * g;
            lo = br[b];
        }
        tail *= 2.0 * KERNEL_PI;
    }
    return u < 0.0 ? tail : 1.0 - tail;
}

/* ---------------------------------------------------------------- the cffi entries */
int gaepsi_kernel_eval(int kernel, const double *q, int64_t n, double *w, double *dwdq)
{
    if (kernel < 0 || kernel >= KERNEL_COUNT || n < 0 || (n > 0 && !q)) return GAEPSI_EINVAL;
    for (int64_t i = 0; i < n; i++) {
        if (w) w[i] = kernel_w_of(kernel, q[i]);
        if (dwdq) dwdq[i] = kernel_dwdq_of(kernel, q[i]);
    }
    return GAEPSI_OK;
}

#define CHECK_ID(k) do { if ((k) < 0 || (k) >= KERNEL_COUNT) return NAN; } while (0)

double gaepsi_kernel_sigma_of(int kernel, double s)
{
    CHECK_ID(kernel);
    gl_init();
    return kernel_sigma_of(kernel, s);
}

double gaepsi_kernel_marginal_cdf_of(int kernel, double u)
{
    CHECK_ID(kernel);
    gl_init();
    return kernel_marginal_cdf_of(kernel, u);
}
