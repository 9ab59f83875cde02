/* Quadrature of the projected kernel (core/kernel.h): the fraction of a kernel inside a box by
 * nested Gauss-Legendre quadrature (core/gauss_legendre.h) split where the integrand is not
 * smooth, and the tabulated Sigma(sqrt(tau)) that the Gauss scheme samples. Call quad_init()
 * (thread-safe, once per process; it also makes the Gauss-Legendre rules) first. Its cffi
 * entries are the box fractions of any kernel, for tests. */
#ifndef GAEPSI_QUADRATURE_H
#define GAEPSI_QUADRATURE_H
#include "common.h"
#include "gauss_legendre.h"
#include "kernel.h"

/* Sigma(sqrt(tau)), tau = s^2 in [0, 1], of each kernel: value and slope per cell (linear
 * interpolant, normalised to integrate to 1 over the plane). */
#define TAU_CELLS 4096
extern GAEPSI_HIDDEN double tau_tab[KERNEL_COUNT][2 * (TAU_CELLS + 2)];

GAEPSI_HIDDEN void quad_init(void);

/* Fraction of the kernel in [u0,u1] x [v0,v1] (units of h), to ~1e-11. */
GAEPSI_HIDDEN double quad_box(int kernel, double u0, double u1, double v0, double v1);

/* The same fraction by quadrants (quadrature.c): each a 1D angular integral of the kernel's mass
 * outside a cylinder, P(R) = int_R^1 Sigma(r) r dr, itself a 1D integral of w: ~100x cheaper than
 * quad_box and as accurate (tests/test_raster.py compares them). The raster's exact fraction of
 * a particle clipped on both axes. */
GAEPSI_HIDDEN double quad_box_fast(int kernel, double u0, double u1, double v0, double v1);

static inline double sigma_tau(const double *tab, double tau)
{
    double a = tau * TAU_CELLS;
    if (!(a < TAU_CELLS)) return 0.0;
    int k = (int)a;
    return tab[2 * k] + (a - k) * tab[2 * k + 1];
}

/* CDEF BEGIN */
/* Of kernel id `kernel` (core/kernel.h), units of h: the fraction of the kernel inside the box
 * [u0,u1] x [v0,v1] by nested quadrature (quad_box, ~1e-11), and the same by quadrants
 * (quad_box_fast: the raster's). NaN for an unknown id. */
double gaepsi_kernel_box_of(int kernel, double u0, double u1, double v0, double v1);
double gaepsi_kernel_box_fast_of(int kernel, double u0, double u1, double v0, double v1);
/* CDEF END */
#endif
