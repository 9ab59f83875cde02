/* Quadrature of the projected kernel (see quadrature.h). */
#include <math.h>
#include <pthread.h>
#include <stdlib.h>

#include "gauss_legendre.h"
#include "kernel.h"
#include "quadrature.h"

double tau_tab[KERNEL_COUNT][2 * (TAU_CELLS + 2)];
static pthread_once_t once = PTHREAD_ONCE_INIT;

static void init_once(void)
{
    gl_init();
    for (int kernel = 0; kernel < KERNEL_COUNT; kernel++) {
        double *tab = tau_tab[kernel];
        for (int k = 0; k <= TAU_CELLS + 1; k++) {
            double t0 = (double)k / TAU_CELLS, t1 = (double)(k + 1) / TAU_CELLS;
            double f0 = t0 < 1.0 ? kernel_sigma_of(kernel, sqrt(t0)) : 0.0;
            double f1 = t1 < 1.0 ? kernel_sigma_of(kernel, sqrt(t1)) : 0.0;
            f0 = f0 > 0.0 ? f0 : 0.0;
            f1 = f1 > 0.0 ? f1 : 0.0;
            tab[2 * k] = f0;
            tab[2 * k + 1] = f1 - f0;
        }
        /* normalise the interpolant itself: its plane integral pi * int f dtau is 1 (trapezoid
         * rule, exact for the linear interpolant), so Gauss sums of large particles are 1 to
         * rounding (docs/accuracy.md) */
        double trap = 0.0;
        for (int k = 0; k < TAU_CELLS; k++) trap += tab[2 * k] + 0.5 * tab[2 * k + 1];
        double norm = 1.0 / (KERNEL_PI * trap / TAU_CELLS);
        for (int k = 0; k < 2 * (TAU_CELLS + 2); k++) tab[k] *= norm;
    }
}

void quad_init(void) { pthread_once(&once, init_once); }

/* ---------------------------------------------------------------- quadrature of Sigma */
/* Points per axis for a piece of length len (units of h); the accuracy this gives is checked by
 * tests/test_raster.py and measured in docs/accuracy.md. */
static int gl_order(double len)
{
    if (len > 0.5) return 20;
    if (len > 0.2) return 14;
    if (len > 0.05) return 10;
    if (len > 0.01) return 7;
    return 5;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Integrate fn over [a, b] in pieces between the sorted breakpoints cut[0..nc). */
#define PIECEWISE(a, b, cut, nc, ACC, EXPR_OF_T)                                   \
    do {                                                                           \
        qsort(cut, nc, sizeof(double), cmp_double);                                \
        double lo_ = (a);                                                          \
        for (int c_ = 0; c_ <= (nc); c_++) {                                       \
            double hi_ = c_ < (nc) ? cut[c_] : (b);                                \
            if (hi_ > (b)) hi_ = (b);                                              \
            if (hi_ <= lo_) continue;                                              \
            int n_ = gl_order(hi_ - lo_);                                          \
            double m_ = 0.5 * (lo_ + hi_), d_ = 0.5 * (hi_ - lo_), s_ = 0.0;       \
            for (int k_ = 0; k_ < n_; k_++) {                                      \
                double t = m_ + d_ * gl_x[n_][k_];                                 \
                s_ += gl_w[n_][k_] * (EXPR_OF_T);                                  \
            }                                                                      \
            ACC += d_ * s_;                                                        \
            lo_ = hi_;                                                             \
        }                                                                          \
    } while (0)


/* int_{a0}^{a1} Sigma(sqrt(a^2 + b^2)) da, split where the integrand is not smooth (the
 * kernel's break circles and a = 0). */
static double line_integral(int kernel, double b, double a0, double a1)
{
    double b2 = b * b;
    if (b2 >= 1.0) return 0.0;
    double r1 = sqrt(1.0 - b2);
    if (a0 < -r1) a0 = -r1;
    if (a1 > r1) a1 = r1;
    if (a1 <= a0) return 0.0;
    double cut[1 + 2 * KERNEL_BREAKS_MAX], br[KERNEL_BREAKS_MAX];
    int nc = 0, nb = kernel_breaks(kernel, br);
    cut[nc++] = 0.0;
    for (int k = 0; k < nb; k++)
        if (b2 < br[k] * br[k]) {
            double rh = sqrt(br[k] * br[k] - b2);
            cut[nc++] = -rh;
            cut[nc++] = rh;
        }
    double acc = 0.0;
    PIECEWISE(a0, a1, cut, nc, acc, kernel_sigma_of(kernel, sqrt(t * t + b2)));
    return acc;
}

/* Fraction of the kernel in [u0,u1] x [v0,v1] (units of h), by nested Gauss-Legendre split at
 * every line where the inner integral is not smooth. */
double quad_box(int kernel, double u0, double u1, double v0, double v1)
{
    if (u0 < -1.0) u0 = -1.0;
    if (u1 > 1.0) u1 = 1.0;
    if (v0 < -1.0) v0 = -1.0;
    if (v1 > 1.0) v1 = 1.0;
    if (u1 <= u0 || v1 <= v0) return 0.0;
    double cut[3 + 2 * KERNEL_BREAKS_MAX + 4 * (KERNEL_BREAKS_MAX + 1)], br[KERNEL_BREAKS_MAX + 1];
    int nc = 0, nb = kernel_breaks(kernel, br);
    cut[nc++] = -1.0;
    for (int k = 0; k < nb; k++) cut[nc++] = -br[k];
    cut[nc++] = 0.0;
    for (int k = 0; k < nb; k++) cut[nc++] = br[k];
    cut[nc++] = 1.0;
    br[nb] = 1.0;                                   /* and the support's circle */
    double us[2] = {u0, u1};
    for (int k = 0; k < 2; k++) {
        double u2 = us[k] * us[k];
        for (int b = 0; b <= nb; b++)
            if (u2 < br[b] * br[b]) {
                double r = sqrt(br[b] * br[b] - u2);
                cut[nc++] = -r;
                cut[nc++] = r;
            }
    }
    double acc = 0.0;
    PIECEWISE(v0, v1, cut, nc, acc, line_integral(kernel, t, u0, u1));
    return acc;
}

/* ---------------------------------------------------------------- box fraction by quadrants */
#define GL_ARC 14         /* Gauss points per angular panel of quadrant_side (~1e-13) */
#define ARC_PANELS 48     /* angular panels per side at most (R halves per panel) */

/* int P(c / sin phi) dphi (P: kernel_cyl_tail_of) over phi in [asin c, pe], c >= 0: the kernel's
 * mass beyond the line v = c seen from the centre at angles below pe. Angular panels end where
 * R = c / sin phi halves or meets a break circle, so that each panel's integrand is analytic well
 * beyond it (the corner's scale is resolved however close to the centre it lies) but for the
 * (R0 - R)^(n + 3/2) of the rim or a break circle R0 where the panel starts: phi = lo + (hi - lo)
 * x^2 makes that a power of x (tests/test_raster.py checks the sum against quad_box). */
static double quadrant_side(int kernel, double c, double pe, const double *br, int nb)
{
    if (!(c < 1.0)) return 0.0;
    if (c == 0.0) return pe * kernel_cyl_tail_of(kernel, 0.0);
    double lo = asin(c), acc = 0.0, R = 1.0;
    if (!(pe > lo)) return 0.0;
    const double re = c / sin(pe);                 /* R at pe: the panels stop there */
    for (int p = 0; p < ARC_PANELS; p++) {
        double Rn = 0.5 * R;
        for (int b = nb - 1; b >= 0; b--)
            if (br[b] < R && br[b] > Rn) Rn = br[b];
        const int last = !(Rn > re) || p == ARC_PANELS - 1;
        const double hi = last ? pe : asin(c / Rn), d = hi - lo;
        double g = 0.0;
        for (int k = 0; k < GL_ARC; k++) {
            const double x = 0.5 + 0.5 * gl_x[GL_ARC][k];
            g += gl_w[GL_ARC][k] * x * kernel_cyl_tail_of(kernel, c / sin(lo + d * (x * x)));
        }
        acc += d * g;
        if (last) break;
        lo = hi;
        R = Rn;
    }
    return acc;
}

/* The fraction of the kernel with u > a and v > b (any signs), by the symmetries down to
 * a, b >= 0, where it is int P(R(phi)) dphi, R(phi) = max(a / cos phi, b / sin phi). */
static double quadrant(int kernel, double a, double b, const double *br, int nb)
{
    if (!(a < 1.0) || !(b < 1.0)) return 0.0;
    if (a <= -1.0) return kernel_marginal_cdf_of(kernel, -b);
    if (b <= -1.0) return kernel_marginal_cdf_of(kernel, -a);
    if (a < 0.0) return kernel_marginal_cdf_of(kernel, -b) - quadrant(kernel, -a, b, br, nb);
    if (b < 0.0) return kernel_marginal_cdf_of(kernel, -a) - quadrant(kernel, a, -b, br, nb);
    if (!(a * a + b * b < 1.0)) return 0.0;
    const double p0 = atan2(b, a);
    return quadrant_side(kernel, b, p0, br, nb) +
           quadrant_side(kernel, a, 0.5 * KERNEL_PI - p0, br, nb);
}

double quad_box_fast(int kernel, double u0, double u1, double v0, double v1)
{
    if (u0 < -1.0) u0 = -1.0;
    if (u1 > 1.0) u1 = 1.0;
    if (v0 < -1.0) v0 = -1.0;
    if (v1 > 1.0) v1 = 1.0;
    if (!(u1 > u0) || !(v1 > v0)) return 0.0;
    double br[KERNEL_BREAKS_MAX + 1];
    int nb = kernel_breaks(kernel, br);
    br[nb] = 1.0;
    double f = quadrant(kernel, u0, v0, br, nb) - quadrant(kernel, u1, v0, br, nb) -
               quadrant(kernel, u0, v1, br, nb) + quadrant(kernel, u1, v1, br, nb);
    return f > 0.0 ? f : 0.0;
}

/* ---------------------------------------------------------------- the cffi entries */
#define CHECK_ID(k) do { if ((k) < 0 || (k) >= KERNEL_COUNT) return NAN; } while (0)

double gaepsi_kernel_box_of(int kernel, double u0, double u1, double v0, double v1)
{
    CHECK_ID(kernel);
    quad_init();
    return quad_box(kernel, u0, u1, v0, v1);
}

double gaepsi_kernel_box_fast_of(int kernel, double u0, double u1, double v0, double v1)
{
    CHECK_ID(kernel);
    quad_init();
    return quad_box_fast(kernel, u0, u1, v0, v1);
}
