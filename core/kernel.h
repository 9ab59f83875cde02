/* The SPH kernels, defined once (docs/conventions.md). h is the support radius (W = 0 for r >= h);
 * every kernel is the 3D one of Dehnen & Aly 2012 (MNRAS 425, 1068; Table 1), q = r/h:
 *
 * with w(q) = W(r, h) h^3:
 *   id                                                                          breaks
 *   0 KERNEL_CUBIC_SPLINE    16/pi [(1-q)^3 - 4(1/2-q)^3]  (GADGET's)            1/2
 *   1 KERNEL_QUARTIC_SPLINE  15625/(512 pi) [(1-q)^4 - 5(3/5-q)^4 + 10(1/5-q)^4]  1/5, 3/5
 *   2 KERNEL_QUINTIC_SPLINE  2187/(40 pi) [(1-q)^5 - 6(2/3-q)^5 + 15(1/3-q)^5]   1/3, 2/3
 *   3 KERNEL_WENDLAND_C2     21/(2 pi) (1-q)^4 (1 + 4q)                          -
 *   4 KERNEL_WENDLAND_C4     495/(32 pi) (1-q)^6 (1 + 6q + 35/3 q^2)             -
 *   5 KERNEL_WENDLAND_C6     1365/(64 pi) (1-q)^8 (1 + 8q + 25q^2 + 32q^3)       -
 * ((a-q)^n means (a-q)_+^n, 0 for q > a). The cubic, GADGET cubic spline:
 *     W(r, h) = 8/(pi h^3) * { 1 - 6q^2 + 6q^3   (0 <= q <= 1/2)
 *                            { 2 (1 - q)^3        (1/2 < q <= 1)
 *                            { 0                  (q > 1),          q = r/h.
 * Everything below is in units of h (q, s, u, v are lengths / h), so
 *     W(r, h)            = kernel_w(r/h) / h^3,
 *     Sigma(R, h)        = kernel_sigma(R/h) / h^2   (W integrated along the line of sight;
 *                                                     integrates to 1 over the plane),
 *     marginal along x   = kernel_marginal(u) / h    (Sigma integrated over y; 1 over the line).
 * kernel_sigma is the closed form of the line-of-sight integral (no quadrature), accurate to
 * rounding: with q = sqrt(s^2 + t^2) and t the line-of-sight coordinate,
 *     int q^0 dt = t,  int q^2 dt = s^2 t + t^3/3,  int q dt = (t q + s^2 asinh(t/s)) / 2,
 *     int q^3 dt = t (2t^2 + 5s^2) q / 8 + 3/8 s^4 asinh(t/s).
 * The other kernels are in core/kernel.c (kpoly_*: one generic piecewise polynomial, its
 * projection by the same antiderivatives to any power where the monomials are safe and by
 * Gauss-Legendre near the rim where they cancel; see there).
 * Its cffi entries (core/kernel.c): gaepsi_kernel_eval (the 3D kernel and its derivative over
 * arrays, for Python's neighbour sums, pipeline/kernel.py) and gaepsi_kernel_*_of (Sigma and
 * the marginal cdf of any kernel, for tests; the box fractions are quadrature.h's); raster.h
 * exports the cubic's gaepsi_kernel_* wrappers for tests. kernel.c takes only the Gauss-Legendre
 * rules (gauss_legendre.h); quadrature.c builds on kernel.h, never the other way.
 *
 * Adding a kernel: give it an id below (before KERNEL_COUNT), its functions in units of h, and a
 * case in each of the dispatchers at the end (kernel_breaks, kernel_sigma_of,
 * kernel_marginal_cdf_of, kernel_w_of, kernel_dwdq_of), and its name in pipeline/kernel.py.
 * Everything else (quadrature, factored tables, the raster schemes, gaepsi_kernel_eval) takes the
 * kernel id from its caller (gaepsi_raster_params.kernel, pipeline/kernel.py) and reaches the
 * kernel only through them; tests/test_kernel*.py check each against its definition. A
 * piecewise polynomial of the form above needs only a row in kernel.c's table.
 */
#ifndef GAEPSI_KERNEL_H
#define GAEPSI_KERNEL_H
#include <math.h>

#include <stdint.h>

#include "common.h"

#define KERNEL_PI 3.14159265358979323846

/* Kernel ids (gaepsi_raster_params.kernel). */
enum { KERNEL_CUBIC_SPLINE = 0, KERNEL_QUARTIC_SPLINE, KERNEL_QUINTIC_SPLINE, KERNEL_WENDLAND_C2,
       KERNEL_WENDLAND_C4, KERNEL_WENDLAND_C6, KERNEL_COUNT };   /* pipeline/kernel.py NAMES */
#define KERNEL_BREAKS_MAX 4   /* radii inside the support where a kernel's derivatives jump */
#define KERNEL_NORM (8.0 / KERNEL_PI)

/* 3D kernel, units of h: W(r, h) h^3. */
static inline double kernel_w(double q)
{
    if (q < 0.5) return KERNEL_NORM * (1.0 - 6.0 * q * q + 6.0 * q * q * q);
    if (q < 1.0) { double a = 1.0 - q; return KERNEL_NORM * 2.0 * a * a * a; }
    return 0.0;
}

/* Its derivative dW/dq h^3 (units of h; continuous, 0 outside the support). */
static inline double kernel_dwdq(double q)
{
    if (q < 0.5) return KERNEL_NORM * q * (-12.0 + 18.0 * q);
    if (q < 1.0) { double a = 1.0 - q; return KERNEL_NORM * -6.0 * a * a; }
    return 0.0;
}

/* Antiderivatives in t of q^k along the line of sight at impact parameter s (q = sqrt(s^2+t^2)).
 * ash = asinh(t/s) (0 when s = 0; every use multiplies it by a power of s). */
static inline double kernel_seg_inner(double t, double s2, double q, double ash)
{   /* int (1 - 6q^2 + 6q^3) dt */
    double j2 = s2 * t + t * t * t / 3.0;
    double j3 = t * (2.0 * t * t + 5.0 * s2) * q / 8.0 + 0.375 * s2 * s2 * ash;
    return t - 6.0 * j2 + 6.0 * j3;
}
static inline double kernel_seg_outer(double t, double s2, double q, double ash)
{   /* int 2 (1 - q)^3 dt = 2 int (1 - 3q + 3q^2 - q^3) dt */
    double j1 = 0.5 * (t * q + s2 * ash);
    double j2 = s2 * t + t * t * t / 3.0;
    double j3 = t * (2.0 * t * t + 5.0 * s2) * q / 8.0 + 0.375 * s2 * s2 * ash;
    return 2.0 * (t - 3.0 * j1 + 3.0 * j2 - j3);
}

/* Projected kernel Sigma(R, h) h^2 at s = R/h (closed form). */
static inline double kernel_sigma(double s)
{
    s = fabs(s);
    if (s >= 1.0) return 0.0;
    double s2 = s * s;
    double t2 = sqrt(1.0 - s2);                       /* where q = 1 */
    double a2 = s > 0.0 ? asinh(t2 / s) : 0.0;
    double sum;
    if (s < 0.5) {
        double t1 = sqrt(0.25 - s2);                  /* where q = 1/2 */
        double a1 = s > 0.0 ? asinh(t1 / s) : 0.0;
        double q1 = 0.5;
        sum = kernel_seg_inner(t1, s2, q1, a1)
            + kernel_seg_outer(t2, s2, 1.0, a2) - kernel_seg_outer(t1, s2, q1, a1);
    } else {
        sum = kernel_seg_outer(t2, s2, 1.0, a2) - kernel_seg_outer(0.0, s2, s, 0.0);
    }
    return 2.0 * KERNEL_NORM * sum;
}

/* int_0^t q^k dt for k = 0..5 at impact parameter s (s2 = s^2, q = sqrt(s2 + t^2)), by the
 * recurrence int q^k dt = (t q^k + k s^2 int q^(k-2) dt) / (k + 1) (kernel.c's seg_powers). */
static inline void kernel_seg_powers6(double t, double s, double s2, double *J)
{
    double q = sqrt(s2 + t * t), qk = q;
    J[0] = t;
    J[1] = 0.5 * (t * q + (s2 > 0.0 ? s2 * asinh(t / s) : 0.0));
    for (int k = 2; k < 6; k++) {
        qk *= q;
        J[k] = (t * qk + k * s2 * J[k - 2]) / (k + 1);
    }
}

/* The kernel's mass outside the cylinder of radius R (units of h) over 2 pi:
 * P(R) = int_R^1 Sigma(r) r dr = 2 int_0^T w(q) t^2 dt, q = sqrt(R^2 + t^2), T = sqrt(1 - R^2)
 * (P(0) = 1 / (2 pi)), in closed form: t^2 q^k = q^(k+2) - R^2 q^k. */
static inline double kernel_cyl_tail(double R)
{
    R = fabs(R);
    if (!(R < 1.0)) return 0.0;
    double R2 = R * R, J[6], inner = 0.0, outer_lo = 0.0;
#define KT(k) (J[(k) + 2] - R2 * J[k])            /* int t^2 q^k dt */
#define KOUT (2.0 * (KT(0) - 3.0 * KT(1) + 3.0 * KT(2) - KT(3)))
    if (R < 0.5) {
        kernel_seg_powers6(sqrt((0.5 - R) * (0.5 + R)), R, R2, J);
        inner = KT(0) - 6.0 * KT(2) + 6.0 * KT(3);
        outer_lo = KOUT;
    }
    kernel_seg_powers6(sqrt((1.0 - R) * (1.0 + R)), R, R2, J);
    double P = 2.0 * KERNEL_NORM * (inner + KOUT - outer_lo);
#undef KT
#undef KOUT
    return P > 0.0 ? P : 0.0;
}

/* Marginal density along one image axis (Sigma integrated over the other axis), units of h:
 * p(u) = 2 pi int_{|u|}^1 w(q) q dq, a piecewise polynomial. */
static inline double kernel_marginal(double u)
{
    double t = fabs(u);
    if (t >= 1.0) return 0.0;
    /* antiderivatives of (1-6q^2+6q^3) q and 2(1-q)^3 q */
#define KA(q) ((q) * (q) * (0.5 + (q) * (q) * (-1.5 + 1.2 * (q))))
#define KB(q) ((q) * (q) * (1.0 + (q) * (-2.0 + (q) * (1.5 - 0.4 * (q)))))
    double r = t > 0.5 ? KB(1.0) - KB(t) : KA(0.5) - KA(t) + KB(1.0) - KB(0.5);
    return 16.0 * r;
#undef KA
#undef KB
}

/* Cumulative of the marginal: the fraction of the kernel with (x - x_i)/h < u. Exact
 * (Gauss-Legendre 4 points per polynomial piece of degree <= 5). */
static inline double kernel_marginal_cdf(double u)
{
    static const double gx[4] = {-0.8611363115940526, -0.3399810435848563,
                                 0.3399810435848563, 0.8611363115940526};
    static const double gw[4] = {0.3478548451374538, 0.6521451548625461,
                                 0.6521451548625461, 0.3478548451374538};
    double t = fabs(u) < 1.0 ? fabs(u) : 1.0;
    double cuts[3] = {0.0, t < 0.5 ? t : 0.5, t};
    double acc = 0.0;
    for (int p = 0; p < 2; p++) {
        double a = cuts[p], b = cuts[p + 1], c = 0.5 * (a + b), d = 0.5 * (b - a);
        if (d <= 0.0) continue;
        for (int k = 0; k < 4; k++) acc += d * gw[k] * kernel_marginal(c + d * gx[k]);
    }
    return u < 0.0 ? 0.5 - acc : 0.5 + acc;
}
/* ---------------------------------------------------------------- the other kernels (kernel.c) */
/* Every id but the cubic's: the breaks (return value: how many), w(q), dw/dq, Sigma(s) and the
 * fraction with offset below u. Sigma and the cdf use the Gauss-Legendre rules of
 * gauss_legendre.h: call gl_init() first (every entry of the core does, quad_init included). */
GAEPSI_HIDDEN int kpoly_breaks(int kernel, double *r);
GAEPSI_HIDDEN double kpoly_w(int kernel, double q);
GAEPSI_HIDDEN double kpoly_dwdq(int kernel, double q);
GAEPSI_HIDDEN double kpoly_sigma(int kernel, double s);
GAEPSI_HIDDEN double kpoly_marginal_cdf(int kernel, double u);
GAEPSI_HIDDEN double kpoly_cyl_tail(int kernel, double R);

/* ---------------------------------------------------------------- dispatch by kernel id */
/* How much wider than the raster's coarse support S (core/levels.h) this kernel's coarse
 * levels start: its core is narrower than the cubic's in units of h, so the prolongation needs
 * more of a level's pixels for the same error (measured: tests/test_kernel.py,
 * tests/test_raster_levels.py). */
static inline double kernel_coarse_factor(int kernel)
{
    return kernel == KERNEL_CUBIC_SPLINE ? 1.0 : 1.5;
}

/* The radii r (units of h, 0 < r < 1, ascending) where the kernel is not smooth (the quadrature
 * splits its pieces at those circles): r[0..return value). */
static inline int kernel_breaks(int kernel, double *r)
{
    switch (kernel) {
    case KERNEL_CUBIC_SPLINE: r[0] = 0.5; return 1;
    default: return kpoly_breaks(kernel, r);
    }
}

/* 3D kernel W h^3 at q = r/h. */
static inline double kernel_w_of(int kernel, double q)
{
    switch (kernel) {
    case KERNEL_CUBIC_SPLINE: return kernel_w(q);
    default: return kpoly_w(kernel, q);
    }
}

/* Its derivative dW/dq h^3. */
static inline double kernel_dwdq_of(int kernel, double q)
{
    switch (kernel) {
    case KERNEL_CUBIC_SPLINE: return kernel_dwdq(q);
    default: return kpoly_dwdq(kernel, q);
    }
}

/* Projected kernel Sigma h^2 at s = R/h. */
static inline double kernel_sigma_of(int kernel, double s)
{
    switch (kernel) {
    case KERNEL_CUBIC_SPLINE: return kernel_sigma(s);
    default: return kpoly_sigma(kernel, s);
    }
}

/* Fraction of the kernel with (x - x_i)/h < u. */
static inline double kernel_marginal_cdf_of(int kernel, double u)
{
    switch (kernel) {
    case KERNEL_CUBIC_SPLINE: return kernel_marginal_cdf(u);
    default: return kpoly_marginal_cdf(kernel, u);
    }
}

/* The mass outside the cylinder of radius R over 2 pi (kernel_cyl_tail). */
static inline double kernel_cyl_tail_of(int kernel, double R)
{
    switch (kernel) {
    case KERNEL_CUBIC_SPLINE: return kernel_cyl_tail(R);
    default: return kpoly_cyl_tail(kernel, R);
    }
}

/* CDEF BEGIN */
/* W h^3 and dW/dq h^3 of kernel id `kernel` (kernel_w_of, kernel_dwdq_of) at q[0..n) (units of
 * h, q >= 0; NaN gives 0); w or dwdq may be NULL. Returns 0, or GAEPSI_EINVAL (core/common.h)
 * for an id outside [0, KERNEL_COUNT) or n < 0. */
int gaepsi_kernel_eval(int kernel, const double *q, int64_t n, double *w, double *dwdq);
/* Of kernel id `kernel`, units of h: the projected Sigma(s) = Sigma h^2; the fraction with
 * x-offset below u. NaN for an unknown id. (Box fractions of any kernel: core/quadrature.h.) */
double gaepsi_kernel_sigma_of(int kernel, double s);
double gaepsi_kernel_marginal_cdf_of(int kernel, double u);
/* CDEF END */
#endif
