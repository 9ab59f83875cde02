/* Coarse levels of the raster (docs/accuracy.md, "Coarse levels").
 *
 * A particle whose support is hp >= 2 S pixels of the plane (S = gaepsi_raster_params.
 * coarse_support) is deposited, with the usual exact-fraction weights, on level k >= 1: the plane's
 * pixels merged 2^k x 2^k, ceil(nx / 2^k) x ceil(ny / 2^k) of them, the last column and row cut by
 * the plane's edge where 2^k does not divide nx or ny, with k the level where its support is S..2S
 * pixels (or the coarsest level, which keeps at least LEVEL_MIN pixels per axis). Each level is
 * then brought one level finer, down to the plane, by prolong_rect: once per level and pixel, as
 * the start of each tile of the finer level (raster_render.c), whose own particles are deposited on top.
 *
 * The prolongation splits each pixel's mass M between its two children along one axis, then the
 * other: right child = clamp(M/2 + D, 0, M), left child = M - right child, with D the deviation
 * of the sextic that has the seven nearest pixels' masses as its cell integrals (a one-sided
 * stencil at the plane's edges): seventh order for smooth maps, no mass created or lost, no pixel
 * negative. A field's mass-weighted sum is split by the same stencil, then held between the least
 * and the greatest mean of the stencil's pixels times the child's mass, so that a mean never leaves
 * the range of the means it comes from. Every value depends only on the level's pixels, not on
 * the window asked for or the threads. Not part of the cffi interface.
 */
#ifndef GAEPSI_LEVELS_H
#define GAEPSI_LEVELS_H
#include "common.h"

#define LEVEL_MAX 40      /* levels 1..LEVEL_MAX at most */
#define STENCIL_W 7       /* pixels of a prolongation stencil */
#define LEVEL_MIN STENCIL_W   /* pixels per axis of a level at least (one stencil) */

/* Rows [lo, hi) x columns [c0, c1) of an ny x nx level (row stride c1 - c0; levels_grid_row):
 * its mass and nfields accumulators; wx, wy: the widths of its last column and row inside the
 * plane (1 unless the plane's edge cuts them). */
typedef struct {
    double *mass;
    double **acc;
    int nfields;
    int64_t nx, ny, lo, hi, c0, c1;
    double wx, wy;
    /* Owners (issue 28; NULL: none): own[levels_grid_row + column] = the one coarse particle whose
     * support meets the pixel (OWN_NONE: none, OWN_MIXED: several), its disc disc[4 id ..] = its
     * centre and inverse support radii in plane pixels (px, py, 1 / hx, 1 / hy); scale: this level's pixel in
     * plane pixels (2^k). prolong_rect gives no mass to a child outside its parent's owner's
     * support, and splits by the owner's kernel where the stencil's split would leave a child
     * inside it empty. */
    const int32_t *own;
    const double *disc;
    const double *tau;
    double scale;
} level_grid;
#define OWN_NONE (-1)
#define OWN_MIXED (-2)

/* The index in a grid's maps of (row r, column 0), to which the column is added: (r - lo)
 * (c1 - c0) - c0. */
static inline int64_t levels_grid_row(const level_grid *g, int64_t r)
{
    return (r - g->lo) * (g->c1 - g->c0) - g->c0;
}

/* The squared distance, in units of the support, from disc d's centre (d: px, py, 1 / hx, 1 / hy) of the
 * nearest point of the rectangle [x0, x1] x [y0, y1] (plane pixels): < 1 where they meet. */
static inline double levels_near_t(const double *d, double x0, double x1, double y0, double y1)
{
    const double nx = d[0] < x0 ? x0 : d[0] > x1 ? x1 : d[0];
    const double ny = d[1] < y0 ? y0 : d[1] > y1 ? y1 : d[1];
    const double u = (nx - d[0]) * d[2], v = (ny - d[1]) * d[3];
    return u * u + v * v;
}

/* The coarsest level a plane of nx x ny pixels may have (0: none). */
GAEPSI_HIDDEN int levels_max(int64_t nx, int64_t ny);

/* Pixels of level k along an axis of n plane pixels: ceil(n / 2^k). */
static inline int64_t level_size(int64_t n, int k) { return ((n - 1) >> k) + 1; }

/* The rows [*lo, *hi) of a level of ny_coarse rows that prolong_rect needs to make the rows
 * [flo, fhi) of the next finer level (and, the same on the other axis, its columns). */
GAEPSI_HIDDEN void levels_rows(int64_t ny_coarse, int64_t flo, int64_t fhi, int64_t *lo,
                               int64_t *hi);

/* Scratch of one thread for prolong_rect: ranges of up to width fine columns, coarse level C. */
typedef struct { double *X, *q, *RM; int64_t width, rows; } prolong_scratch;
GAEPSI_HIDDEN int prolong_scratch_alloc(prolong_scratch *s, const level_grid *C, int64_t width);
GAEPSI_HIDDEN void prolong_scratch_free(prolong_scratch *s);

/* Rows [r0, r1) x columns [f0, f1) of fine (the next finer level, or the plane): written with
 * the prolongation of coarse, whose rows must be those levels_rows gives for fine's. Each value
 * depends only on coarse's pixels, never on the rectangle asked for. */
GAEPSI_HIDDEN void prolong_rect(const level_grid *coarse, const level_grid *fine, int64_t r0,
                                int64_t r1, int64_t f0, int64_t f1, prolong_scratch *s);
#endif
