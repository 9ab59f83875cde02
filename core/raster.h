/* SPH rasterisation: kernel-pixel overlap integrals of many particles onto one image plane
 * (or a window of its rows and columns), with the mass-weighted means of any number of fields.
 *
 * Pixel (i, j) spans [xmin + i dx, xmin + (i+1) dx) x [ymin + j dy, ymin + (j+1) dy); the output
 * is the window of the plane's rows [j0, j1) and columns [i0, i1), row-major, i1 - i0 wide
 * (docs/conventions.md). h is the kernel
 * support radius (core/kernel.h). Each particle deposits m_i * (its kernel fraction inside the
 * pixel); every pixel sums its contributions in particle order, so the result is bit-identical
 * for any thread count and any split of the plane into windows of rows and columns.
 *
 * Schemes (chosen per particle from its support in pixels, hp = min(h/dx, h/dy)):
 *   exact = 1                 every pixel by Gauss-Legendre quadrature of the closed-form projected
 *                             kernel, split at its non-smooth circles (the test reference);
 *   hp <= large_support       factored summed-area table: F(u, v) of the projected kernel (cells
 *                             of table_size per axis over [-h, h]) as its rank-`rank` eigen-
 *                             expansion sum_r lambda_r E_r(u) E_r(v); pixel weight = mixed
 *                             difference of F at its corners = rank multiply-adds; 0 on a
 *                             pixel its support misses, floored where it meets it (table.h);
 *                             exact for sub-pixel particles on any number of pixels;
 *   hp >  large_support       large_points x large_points Gauss-Legendre points of Sigma per pixel
 *                             (1 = the paper's centre value x pixel area).
 * Table and Gauss schemes are renormalised per particle to deposit exactly its kernel fraction
 * inside the whole plane (not the window), computed in closed form (by quadrants where the plane
 * clips it on both axes: quadrature.h quad_box_fast), divided by the sum of the particle's
 * weights over the plane.
 * Coarse levels (coarse_support = S > 0, not exact; core/levels.h): a particle with hp >= 2 S is
 * deposited as above on the level where its support is S..2 S of that level's pixels, and each
 * level is prolonged to the plane, conserving mass and positivity. Each level's pixels are those
 * of the whole plane, so windows and thread counts still give the same bits.
 */
#ifndef GAEPSI_RASTER_H
#define GAEPSI_RASTER_H
#include "common.h"

/* CDEF BEGIN */
typedef struct {
    int table_size;        /* summed-area table cells per axis over [-h, h]; even, 8..8192 */
    int rank;              /* terms of its factored form, 1..16 (at most table_size / 2 used) */
    double large_support;  /* support in pixels above which the Gauss scheme is used */
    int large_points;      /* Gauss-Legendre points per axis per pixel there (1..8) */
    int exact;             /* 1: every pixel by quadrature (ignores the two above) */
    double coarse_support; /* S: a support of 2 S pixels or more goes to the coarse level where it
                              is S..2S pixels (core/levels.h); 0: no coarse levels; else 2..1e6 */
    int kernel;            /* kernel id (core/kernel.h; 0: the cubic spline) */
} gaepsi_raster_params;

/* The particles of a call: positions x, y; support radius h > 0; mass m >= 0 (all finite); nfields
 * field arrays fields[k][i]. */
typedef struct {
    int64_t n;
    const double *x, *y, *h, *m;
    int nfields;
    const double *const *fields;
} gaepsi_particles;

/* The ny x nx plane with origin (xmin, ymin) and pixel size (dx, dy), of which the window of rows
 * [j0, j1) and columns [i0, i1) is rendered. */
typedef struct {
    int64_t nx, ny;
    double xmin, ymin, dx, dy;
    int64_t j0, j1;
    int64_t i0, i1;
} gaepsi_plane;

/* The output: mass[(j - j0) * (i1 - i0) + (i - i0)] and, for each field, means[k][...] = its mass-weighted
 * mean (NaN where the mass is 0); contributions receives the particle-pixel pairs visited. */
typedef struct {
    double *mass;
    double **means;
    int64_t contributions;
} gaepsi_maps;

/* Rasterise the particles onto the plane's window (zeroed first). Returns 0, GAEPSI_EINVAL /
 * GAEPSI_ENOMEM, or GAEPSI_EINPUT when some particle's x, y, h or m is not finite, h <= 0 or
 * m < 0 (checked in the prepass, which reads them anyway; nothing is written then). Field values
 * are not checked. */
int gaepsi_rasterize(const gaepsi_particles *particles, const gaepsi_plane *plane,
                     const gaepsi_raster_params *params, int threads, gaepsi_maps *out);

/* The render's tile, rows x columns of the window (for tests that place particles across tile
 * edges; results never depend on it). */
void gaepsi_raster_tile(int64_t *rows, int64_t *cols);

/* The kernel (core/kernel.h), units of h, for tests: 3D W(q); projected Sigma(s); the fraction
 * of the kernel inside the box [u0,u1] x [v0,v1] by quadrature; the closed-form fraction with
 * x-offset below u. */
double gaepsi_kernel_w(double q);
double gaepsi_kernel_sigma(double s);
double gaepsi_kernel_box(double u0, double u1, double v0, double v1);
double gaepsi_kernel_marginal_cdf(double u);
/* CDEF END */
#endif
