/* Coarse levels: geometry and the prolongation (see levels.h). */
#include <math.h>
#include <omp.h>
#include <stdlib.h>

#include "levels.h"

/* 256 x the deviation of the right child's mass from M/2, from the five stencil pixels' masses,
 * for the pixel at offset off in its stencil (2: centred; 0, 1, 3, 4 at the plane's edges): the
 * cell integrals of the quartic through the five pixels' masses. */
static const double STENCIL[5][5] = {
    {-65.0, 122.0, -88.0, 38.0, -7.0},
    {-7.0, -30.0, 52.0, -18.0, 3.0},
    {3.0, -22.0, 0.0, 22.0, -3.0},
    {-3.0, 18.0, -52.0, 30.0, 7.0},
    {7.0, -38.0, 88.0, -122.0, 65.0},
};

/* The first pixel of pixel c's stencil on an axis of n >= LEVEL_MIN pixels. */
static inline int64_t stencil_start(int64_t c, int64_t n)
{
    int64_t s = c - 2;
    if (s > n - 5) s = n - 5;
    return s > 0 ? s : 0;
}

int levels_max(int64_t nx, int64_t ny)
{
    int k = 0;
    while (k < LEVEL_MAX && level_size(nx, k + 1) >= LEVEL_MIN && level_size(ny, k + 1) >= LEVEL_MIN)
        k++;
    return k;
}

void levels_rows(int64_t ny_coarse, int64_t flo, int64_t fhi, int64_t *lo, int64_t *hi)
{
    *lo = stencil_start(flo >> 1, ny_coarse);
    *hi = stencil_start((fhi - 1) >> 1, ny_coarse) + 5;
}

/* The right child of a pixel of mass p[off * st] from its stencil p[0], p[st], ..., p[4 st]; g:
 * 1, or 1 / the width of the stencil's last pixel where the plane's edge cuts it (its mass then
 * stands for a whole pixel's in the stencil). */
static inline double right_mass(const double *p, int64_t st, int off, double g)
{
    const double *c = STENCIL[off], M = p[off * st];
    double D = (((c[0] * p[0] + c[1] * p[st]) + c[2] * p[2 * st]) + c[3] * p[3 * st]) +
               c[4] * (p[4 * st] * g);
    double r = 0.5 * M + D * (1.0 / 256.0);
    r = r > 0.0 ? r : 0.0;
    return r < M ? r : M;
}

/* A field sum's children (a: the stencil's sums, q: their means, NaN where the mass is 0) given
 * the children's masses ml, mr: split by the stencil, each held within [least, greatest mean] x
 * its mass. */
static inline void field_children(const double *a, const double *q, int64_t st, int off, double g,
                                  double ml, double mr, double *al, double *ar)
{
    const double *c = STENCIL[off], A = a[off * st];
    double lo = INFINITY, hi = -INFINITY;
    for (int j = 0; j < 5; j++) {
        lo = fmin(lo, q[j * st]);
        hi = fmax(hi, q[j * st]);
    }
    if (!(lo <= hi)) {                     /* no mass in the stencil: neither child has any */
        *al = *ar = 0.0;
        return;
    }
    double D = (((c[0] * a[0] + c[1] * a[st]) + c[2] * a[2 * st]) + c[3] * a[3 * st]) +
               c[4] * (a[4 * st] * g);
    double r = 0.5 * A + D * (1.0 / 256.0), l = A - r;
    r = r > lo * mr ? r : lo * mr;
    r = r < hi * mr ? r : hi * mr;
    l = l > lo * ml ? l : lo * ml;
    l = l < hi * ml ? l : hi * ml;
    *al = l;
    *ar = r;
}

static inline double mean_or_nan(double a, double m) { return m > 0.0 ? a / m : NAN; }

/* g for pixel c's stencil starting at s (of n pixels, the last one w wide): 1 / w when that
 * stencil ends on a cut last pixel, else 1. */
static inline double cut_gain(int64_t s, int64_t n, double w)
{
    return s + 4 == n - 1 && w < 1.0 ? 1.0 / w : 1.0;
}

/* The right child's mass of pixel c (of n, the last one w wide, g = cut_gain): right_mass, except
 * for a cut last pixel, whose left child is a whole half pixel: M g / 2 - D there. */
static inline double split_right(const double *p, int64_t st, int off, int64_t c, int64_t n,
                                 double w, double g)
{
    if (!(c == n - 1 && w < 1.0)) return right_mass(p, st, off, g);
    const double *k = STENCIL[off], M = p[off * st];
    double D = (((k[0] * p[0] + k[1] * p[st]) + k[2] * p[2 * st]) + k[3] * p[3 * st]) +
               k[4] * (p[4 * st] * g);
    double l = 0.5 * (M * g) - D * (1.0 / 256.0);
    l = l > 0.0 ? l : 0.0;
    l = l < M ? l : M;
    return M - l;
}

/* Row p of coarse, split along x into the 2 nx-or-fewer columns of the finer level: xm (mass),
 * xa[k] (field sums) and xq[k] (their means), each fnx wide. q: scratch of coarse->nx per field. */
static void refine_row(const level_grid *C, int64_t p, int64_t fnx, double *xm, double **xa,
                       double **xq, double *q)
{
    const int64_t n = C->nx, nf = C->nfields;
    const double *m = C->mass + (p - C->lo) * n;
    for (int64_t c = 0; c < n; c++) {
        const int64_t s = stencil_start(c, n);
        const int off = (int)(c - s);
        if (2 * c + 1 >= fnx) {
            xm[2 * c] = m[c];
            continue;
        }
        double r = split_right(m + s, 1, off, c, n, C->wx, cut_gain(s, n, C->wx));
        xm[2 * c] = m[c] - r;
        xm[2 * c + 1] = r;
    }
    for (int k = 0; k < nf; k++) {
        const double *a = C->acc[k] + (p - C->lo) * n;
        for (int64_t c = 0; c < n; c++) q[c] = mean_or_nan(a[c], m[c]);
        for (int64_t c = 0; c < n; c++) {
            const int64_t s = stencil_start(c, n);
            if (2 * c + 1 >= fnx) {
                xa[k][2 * c] = a[c];
                continue;
            }
            field_children(a + s, q + s, 1, (int)(c - s), cut_gain(s, n, C->wx), xm[2 * c],
                           xm[2 * c + 1],
                           &xa[k][2 * c], &xa[k][2 * c + 1]);
        }
        for (int64_t i = 0; i < fnx; i++) xq[k][i] = mean_or_nan(xa[k][i], xm[i]);
    }
}

#define BLOCK_ROWS 32     /* finer rows per block of work */

int prolong_add(const level_grid *C, const level_grid *F, int threads)
{
    const int nf = C->nfields;
    const int64_t fnx = F->nx, xrows = BLOCK_ROWS / 2 + 6;
    const int64_t nblocks = (F->hi - F->lo + BLOCK_ROWS - 1) / BLOCK_ROWS;
    const size_t plane = (size_t)xrows * (size_t)fnx;
    int failed = 0;
    #pragma omp parallel num_threads(threads)
    {
        double *X = malloc(sizeof(double) * plane * (size_t)(1 + 2 * nf));
        double *q = malloc(sizeof(double) * (size_t)C->nx);
        double *xa[64], *xq[64];
        if (!X || !q) {
            #pragma omp atomic write
            failed = 1;
        }
        #pragma omp for schedule(static)
        for (int64_t b = 0; b < nblocks; b++) {
            if (!X || !q) continue;
            const int64_t r0 = F->lo + b * BLOCK_ROWS;
            const int64_t r1 = r0 + BLOCK_ROWS < F->hi ? r0 + BLOCK_ROWS : F->hi;
            const int64_t p0 = stencil_start(r0 >> 1, C->ny);
            const int64_t p1 = stencil_start((r1 - 1) >> 1, C->ny) + 5;
            for (int64_t p = p0; p < p1; p++) {
                double *pa[64], *pq[64];
                for (int k = 0; k < nf; k++) {
                    pa[k] = X + plane * (size_t)(1 + k) + (size_t)(p - p0) * fnx;
                    pq[k] = X + plane * (size_t)(1 + nf + k) + (size_t)(p - p0) * fnx;
                }
                refine_row(C, p, fnx, X + (size_t)(p - p0) * fnx, pa, pq, q);
            }
            for (int k = 0; k < nf; k++) {
                xa[k] = X + plane * (size_t)(1 + k);
                xq[k] = X + plane * (size_t)(1 + nf + k);
            }
            for (int64_t r = r0; r < r1; r++) {
                const int64_t c = r >> 1, s = stencil_start(c, C->ny);
                const int off = (int)(c - s), single = 2 * c + 1 >= F->ny, right = (int)(r & 1);
                const double *xm = X + (size_t)(s - p0) * fnx;
                const double g = cut_gain(s, C->ny, C->wy);
                double *fm = F->mass + (r - F->lo) * fnx;
                for (int64_t i = 0; i < fnx; i++) {
                    const double M = xm[off * fnx + i];
                    if (single) { fm[i] += M; continue; }
                    const double rm = split_right(xm + i, fnx, off, c, C->ny, C->wy, g);
                    fm[i] += right ? rm : M - rm;
                }
                for (int k = 0; k < nf; k++) {
                    const double *a = xa[k] + (size_t)(s - p0) * fnx;
                    const double *mq = xq[k] + (size_t)(s - p0) * fnx;
                    double *fa = F->acc[k] + (r - F->lo) * fnx;
                    for (int64_t i = 0; i < fnx; i++) {
                        const double A = a[off * fnx + i];
                        if (single) { fa[i] += A; continue; }
                        const double M = xm[off * fnx + i];
                        const double rm = split_right(xm + i, fnx, off, c, C->ny, C->wy, g);
                        double al, ar;
                        field_children(a + i, mq + i, fnx, off, g, M - rm, rm, &al, &ar);
                        fa[i] += right ? ar : al;
                    }
                }
            }
        }
        free(X);
        free(q);
    }
    return !failed;
}
