/* The render of a tile (raster_render.c): each particle's weights under its raster scheme
 * (raster.h: table, Gauss, exact), deposited onto a window's maps. Here also the types every
 * raster unit shares (the plane in pixel units, a particle's footprint in it, the target maps,
 * a tile's list entry) and the inline helpers the tile driver (raster_tiles.c) runs per particle
 * (footprint, exact fraction inside the plane, deposits). Lengths inside the kernel code are in units of h; positions relative to the
 * plane in pixels, in double. Pixel (i, j) of the plane spans [xmin + i dx, xmin + (i+1) dx) x
 * [ymin + j dy, ymin + (j+1) dy). Not part of the cffi interface.
 */
#ifndef GAEPSI_RASTER_RENDER_H
#define GAEPSI_RASTER_RENDER_H
#include <math.h>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

#include "common.h"
#include "kernel.h"
#include "levels.h"
#include "quadrature.h"
#include "table.h"

#define FIELDS_MAX 64
#define TILE_ROWS 128     /* tiles of the window: a tile's mass rows (512 KB) stay in L2; rows of */
#define TILE_COLS 512     /* 4 KB are whole pages (measured fastest of 64-256 x 256-1024) */
_Static_assert(TILE_ROWS == 1 << 7 && TILE_COLS == 1 << 9, "prepass4 shifts by 7 and 9");
enum { SCHEME_NONE, SCHEME_TABLE, SCHEME_GAUSS, SCHEME_EXACT };

typedef struct {          /* a particle in pixel units of the plane */
    double px, py;        /* centre, pixels from the plane origin */
    double hx, hy;        /* support radius in pixels along x and y */
    double ihx, ihy;      /* their inverses: offset (pixels) * ihx = offset in units of h */
    int64_t i0, i1, k0, k1;   /* inclusive pixel footprint, clipped to the plane */
    double xe, ye;        /* the plane's edges, pixels (plane.xe, ye) */
    int scheme;
} footprint;

typedef struct {
    int64_t nx, ny;
    double xmin, ymin, dx, dy, idx, idy;   /* idx = 1/dx */
    sep_table T;          /* factored table (table scheme) */
    int gpts;             /* Gauss points per axis */
    double large;         /* large_support */
    int exact;
    int kernel;           /* kernel id (core/kernel.h) */
    const double *tau;    /* its tabulated Sigma(sqrt(tau)) (quadrature.h) */
    double xe, ye;        /* the plane's right and top edges in its pixels: nx, ny, except on a
                             coarse level (levels.h), whose last column / row the edge may cut */
    int level;            /* 0: the plane; k: coarse level k */
} plane;

typedef struct { int64_t ra, rb, ca, cb; } rect;   /* pixel rows ra..rb, columns ca..cb (inclusive) */

/* Where deposits go: the window of nx-wide rows whose first row is plane row j0 and first column
 * plane column i0 (pixel (i, j) at (j - j0) nx + i - i0), its mass map and nfields field
 * accumulators (mass-weighted sums until the means are taken). */
typedef struct { double *mass; double **acc; int64_t nx, j0, i0; int nfields; } target;

/* What a particle deposits per unit weight: wm (its mass times its normalisation) into the mass
 * map and wa[k] = wm * A_k into field k's accumulator; room: the columns from the range's first
 * that the caller owns (0 when unknown), so that table weights (+0 up to their row's 4-column
 * block end) may be added in whole blocks. */
typedef struct { double wm; const double *wa; int64_t room; } load;

#define IH_MAX 1e300     /* inverse support in pixels^-1 at most: 1 / h overflows for subnormal h */

/* The footprint of a particle at (px, py) pixels from the plane origin with support h and ih =
 * 1 / h (0 when it misses the plane). */
static inline int footprint_at(const plane *P, double px, double py, double h, double ih,
                               footprint *f)
{
    f->px = px;
    f->py = py;
    f->hx = h * P->idx;
    f->hy = h * P->idy;
    double a = f->px - f->hx, b = f->px + f->hx, c = f->py - f->hy, d = f->py + f->hy;
    /* a support below the rounding of the position still reaches both sides of it */
    if (!(a < px)) a = nextafter(px, -INFINITY);
    if (!(b > px)) b = nextafter(px, INFINITY);
    if (!(c < py)) c = nextafter(py, -INFINITY);
    if (!(d > py)) d = nextafter(py, INFINITY);
    if (!(b > 0.0 && a < P->xe && d > 0.0 && c < P->ye)) return 0;
    f->ihx = ih * P->dx;
    f->ihy = ih * P->dy;
    if (!(f->ihx <= IH_MAX)) f->ihx = IH_MAX;   /* (subnormal h) a point at any finer support */
    if (!(f->ihy <= IH_MAX)) f->ihy = IH_MAX;
    f->i0 = a > 0.0 ? (int64_t)a : 0;
    f->i1 = b < P->xe ? (int64_t)b : P->nx - 1;
    f->k0 = c > 0.0 ? (int64_t)c : 0;
    f->k1 = d < P->ye ? (int64_t)d : P->ny - 1;
    f->xe = P->xe;
    f->ye = P->ye;
    if (f->i1 > P->nx - 1) f->i1 = P->nx - 1;
    if (f->k1 > P->ny - 1) f->k1 = P->ny - 1;
    double hp = f->hx < f->hy ? f->hx : f->hy;
    f->scheme = P->exact ? SCHEME_EXACT : hp > P->large ? SCHEME_GAUSS : SCHEME_TABLE;
    return 1;
}

static inline int make_footprint(const plane *P, double x, double y, double h, footprint *f)
{
    return footprint_at(P, (x - P->xmin) * P->idx, (y - P->ymin) * P->idy, h, 1.0 / h, f);
}

/* The width of pixel i of an axis whose edge is at emax: 1, or less for a coarse level's last
 * pixel, cut by the plane's edge. */
static inline double cut_width(int64_t i, double emax)
{
    return (double)i + 1.0 <= emax ? 1.0 : emax - (double)i;
}


/* Exact fraction of the kernel in [ua, ub] x [va, vb] (units of h) clipped along x (cx) and/or y
 * (cy): closed form when along one axis, by quadrants (quad_box_fast) when along both. */
GAEPSI_HIDDEN double fraction_clipped(int kernel, double ua, double ub, double va, double vb,
                                      int cx, int cy);

static inline double fraction_inside(int kernel, const footprint *f)
{
    double xr = (double)f->i1 + 1.0 < f->xe ? (double)f->i1 + 1.0 : f->xe;
    double yr = (double)f->k1 + 1.0 < f->ye ? (double)f->k1 + 1.0 : f->ye;
    double ua = ((double)f->i0 - f->px) * f->ihx, ub = (xr - f->px) * f->ihx;
    double va = ((double)f->k0 - f->py) * f->ihy, vb = (yr - f->py) * f->ihy;
    int cx = ua > -1.0 || ub < 1.0, cy = va > -1.0 || vb < 1.0;
    return !cx && !cy ? 1.0 : fraction_clipped(kernel, ua, ub, va, vb, cx, cy);
}

/* ---------------------------------------------------------------- deposits */

/* q[j ldq + c] += s * w[j ldw + c] (one fused multiply-add) for rows j < nrow and c < n (w
 * readable up to n rounded up to 4), in blocks of 4 columns, the last one masked. NG: the blocks
 * per row when known at compile time (the loops then unroll), else 0. With plain, the last block
 * is not masked either: the caller owns q's columns up to the blocks' end, w is +0 past n and s is
 * finite, so those pixels receive exactly +-0 and keep their bits. */
static inline __attribute__((always_inline)) void
deposit_k(double *restrict q, int64_t ldq, const double *restrict w, int64_t ldw, int64_t nrow,
          int64_t n, double s, const int NG, int plain)
{
#if defined(__AVX2__)
    const __m256d vs = _mm256_set1_pd(s);
    const int64_t blocks = NG ? NG : (n + 3) >> 2;
    if (plain) {
        for (int64_t j = 0; j < nrow; j++, q += ldq, w += ldw)
            for (int64_t g = 0; g < blocks; g++)
                _mm256_storeu_pd(q + 4 * g, _mm256_fmadd_pd(vs, _mm256_loadu_pd(w + 4 * g),
                                                            _mm256_loadu_pd(q + 4 * g)));
        return;
    }
    const int64_t last = 4 * (blocks - 1);
    const __m256i mask = _mm256_cmpgt_epi64(_mm256_set1_epi64x(n - last),
                                            _mm256_set_epi64x(3, 2, 1, 0));
    for (int64_t j = 0; j < nrow; j++, q += ldq, w += ldw) {
        for (int64_t c = 0; c < last; c += 4)
            _mm256_storeu_pd(q + c, _mm256_fmadd_pd(vs, _mm256_loadu_pd(w + c),
                                                    _mm256_loadu_pd(q + c)));
        __m256d old = _mm256_maskload_pd(q + last, mask);
        _mm256_maskstore_pd(q + last, mask, _mm256_fmadd_pd(vs, _mm256_loadu_pd(w + last), old));
    }
#else
    for (int64_t j = 0; j < nrow; j++, q += ldq, w += ldw)
        for (int64_t c = 0; c < n; c++) q[c] = fma(s, w[c], q[c]);
#endif
}

static inline void deposit(double *restrict q, int64_t ldq, const double *restrict w, int64_t ldw,
                           int64_t nrow, int64_t n, double s, int plain)
{
    if (n > 0) deposit_k(q, ldq, w, ldw, nrow, n, s, 0, plain && isfinite(s));
}

/* Scratch per thread for particles up to ncol_max columns wide: the table's column factors A
 * (RP rows), row factors B of ROW_CHUNK rows, edge values Ec, wrows rows of weights w (stride ncol
 * rounded up to 4), the Gauss points' offsets cu, cv, the support mask's column offsets u2
 * (table.h rim_offsets) (scratch_alloc: 1 when all were allocated; scratch_free in any case). */
#define ROW_CHUNK 64
_Static_assert(ROW_CHUNK == 64, "entry.code keeps nrow - 1 in 6 bits");
typedef struct { double *A, *B, *Ec, *w, *cu, *cv, *u2; } scratch;
GAEPSI_HIDDEN int scratch_alloc(scratch *s, int64_t ncol_max, int rp, int gpts, int64_t wrows);
GAEPSI_HIDDEN void scratch_free(scratch *s);

/* Add ld's wm * w (and wa[k] * w to each field accumulator) on nrow rows of ncol pixels from
 * window row j, column c of out, the weights at w (row stride ldw). padded: w is +0 from ncol to
 * its row's 4-column block end (table weights), so where ld->room allows, whole blocks are added
 * (those pixels keep their bits) instead of masking the last one. */
static inline void deposit_rows(const target *out, int64_t j, int64_t c, const load *ld,
                                const double *w, int64_t ldw, int64_t nrow, int64_t ncol,
                                int padded)
{
    int64_t off = (j - out->j0) * out->nx + (c - out->i0);
    const int plain = padded && ld->room >= ((ncol + 3) & ~(int64_t)3);
    deposit(out->mass + off, out->nx, w, ldw, nrow, ncol, ld->wm, plain);
    for (int k = 0; k < out->nfields; k++)
        deposit(out->acc[k] + off, out->nx, w, ldw, nrow, ncol, ld->wa[k], plain);
}

/* Normalisation of a table-scheme particle: (exact fraction fe of its kernel inside the plane) /
 * (sum of its clamped weights over the plane). */
static inline double table_scale(double fe, double S) { return S > 0.0 ? fe / S : 0.0; }

/* A particle in a tile's list. code: 0, or for a table particle of rank 2 or 4 that lies unclipped
 * inside one tile, at most 16 columns and ROW_CHUNK rows (prepass4 finds them), its footprint
 * relative to the tile: 1 | (i0 - column0) << 1 | (k0 - row0) << 10 | (ncol - 1) << 17 |
 * (nrow - 1) << 21, so that the render needs neither footprint_at nor clipping. */
typedef struct { double px, py, h, wm; uint32_t i, code; } entry;
/* entry.code of a table particle whose weights inside the plane all clamp to 0 (the plane holds
 * only its rim): it takes the Gauss scheme instead, or the exact one where that sums to 0 too */
#define CODE_GAUSS 2u
#define CODE_EXACT 4u

/* Whether table_small takes ncol x nrow pixels of table T (prepass4 codes only such particles;
 * raster_tiles.c). */
static inline int small_fits(const sep_table *T, int64_t ncol, int64_t nrow)
{
#if defined(__AVX2__)
    return ncol <= 16 && nrow <= ROW_CHUNK && T->rp == 4 && (T->rank == 4 || T->rank == 2);
#else
    return 0;
#endif
}

/* The sum S of a table particle's weights over its whole plane footprint (keep: its weights stay
 * in s->w, row stride ncol rounded up to 4). */
GAEPSI_HIDDEN double table_footprint(const sep_table *T, const footprint *f, scratch *s, int keep);

/* Normalisation of a Gauss-scheme particle (prepass): fe / (sum of its weights over the plane),
 * always summed (the coarse levels keep Gauss footprints small), so that its mass is exact. */
GAEPSI_HIDDEN double gauss_scale_fe(const plane *P, const footprint *f, scratch *s, double fe);

/* Step 3 of raster_tiles.c for one tile, rows [lo, hi) x columns [cl, ch) of out: its pixels start
 * as zeros or, with coarse (the next coarser level), as its prolongation into fine (written, not
 * added); then the entries list[e0, e1) are deposited in order, each by its scheme. Returns the
 * particle-pixel pairs visited. s, ps: one thread's scratch for a tile's width. */
GAEPSI_HIDDEN int64_t render_tile(const plane *P, const entry *list, int64_t e0, int64_t e1,
                                  const double *const *fields, int64_t lo, int64_t hi,
                                  int64_t cl, int64_t ch, const level_grid *coarse,
                                  const level_grid *fine, const target *out, scratch *s,
                                  prolong_scratch *ps);
#endif
