/* SPH rasterisation: the schemes and the driver (see raster.h for the schemes and the
 * determinism contract; the units beside it: quadrature.c, table.c, pool.c).
 *
 * Layout of the work (raster_plane):
 *   1. raster_prepass, tile counts (parallel over contiguous chunks of particles; four at a time
 *      where they are unclipped inside one tile): each particle's checks (GAEPSI_EINPUT), its
 *      footprint in the whole plane, scheme and normalisation -> wm[i] = m_i * scale_i (0 when
 *      it misses the window; m_i for a table particle wholly inside one tile, normalised in the
 *      render), its tile and footprint code, and the number of particles per tile;
 *   2. raster_bin (same chunks, order-preserving): copies of the particles into tiles of the
 *      window (entry: position, h, wm, index, code);
 *   3. raster_render_tile (parallel over tiles, each thread owns its tiles' pixels, starts them
 *      as zeros or as the next coarser level's prolongation (levels.h), and renders them): every
 *      pixel receives its contributions in particle order; no per-thread image copy;
 *   4. raster_means: means = accumulated m*A*w / mass (NaN where mass = 0).
 * Lengths inside the kernel code are in units of h; positions relative to the plane in pixels,
 * in double (float32 inputs near 1e6 keep their sub-pixel offsets: Python converts to double).
 * Everything kernel-specific is reached through core/kernel.h by the plane's kernel id.
 */
#include <float.h>
#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

#include "common.h"
#include "kernel.h"
#include "levels.h"
#include "pool.h"
#include "quadrature.h"
#include "raster.h"
#include "table.h"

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

/* ---------------------------------------------------------------- one particle */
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
} plane;

typedef struct { int64_t ra, rb, ca, cb; } rect;   /* pixel rows ra..rb, columns ca..cb (inclusive) */

/* Where deposits go: the window of nx-wide rows whose first row is plane row j0, its mass map and
 * nfields field accumulators (mass-weighted sums until the means are taken). */
typedef struct { double *mass; double **acc; int64_t nx, j0; int nfields; } target;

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

/* Gauss scheme: squared offsets (units of h) of the Gauss points of pixels i0..i1 of one axis
 * (over the part of each pixel before emax). */
static void gauss_offsets(int g, double c, double ih, int64_t i0, int64_t i1, double emax,
                          double *out)
{
    for (int64_t i = i0; i <= i1; i++) {
        const double w = cut_width(i, emax);
        for (int a = 0; a < g; a++) {
            double u = ((double)i + 0.5 * w + 0.5 * w * gl_x[g][a] - c) * ih;
            out[(i - i0) * g + a] = u * u;
        }
    }
}

static inline double gauss_pixel(int g, const double *tau, const double *cu, const double *cv,
                                  double area)
{
    double s = 0.0;
    for (int b = 0; b < g; b++) {
        double r = 0.0;
        for (int a = 0; a < g; a++) r += gl_w[g][a] * sigma_tau(tau, cu[a] + cv[b]);
        s += gl_w[g][b] * r;
    }
    return 0.25 * area * s;
}

/* Exact fraction of the kernel inside the plane: closed form when clipped along one axis, by
 * quadrants (quad_box_fast) when along both. */
static double fraction_clipped(int kernel, double ua, double ub, double va, double vb, int cx,
                               int cy)
{
    if (!cy) return kernel_marginal_cdf_of(kernel, ub) - kernel_marginal_cdf_of(kernel, ua);
    if (!cx) return kernel_marginal_cdf_of(kernel, vb) - kernel_marginal_cdf_of(kernel, va);
    return quad_box_fast(kernel, ua, ub, va, vb);
}

static inline double fraction_inside(int kernel, const footprint *f)
{
    double xr = (double)f->i1 + 1.0 < f->xe ? (double)f->i1 + 1.0 : f->xe;
    double yr = (double)f->k1 + 1.0 < f->ye ? (double)f->k1 + 1.0 : f->ye;
    double ua = ((double)f->i0 - f->px) * f->ihx, ub = (xr - f->px) * f->ihx;
    double va = ((double)f->k0 - f->py) * f->ihy, vb = (yr - f->py) * f->ihy;
    int cx = ua > -1.0 || ub < 1.0, cy = va > -1.0 || vb < 1.0;
    return !cx && !cy ? 1.0 : fraction_clipped(kernel, ua, ub, va, vb, cx, cy);
}

/* Scratch per thread for particles up to ncol_max columns wide: the table's column factors A
 * (RP rows), row factors B of ROW_CHUNK rows, edge values Ec, wrows rows of weights w (stride ncol
 * rounded up to 4), the Gauss points' offsets cu, cv. */
#define ROW_CHUNK 64
_Static_assert(ROW_CHUNK == 64, "entry.code keeps nrow - 1 in 6 bits");
typedef struct { double *A, *B, *Ec, *w, *cu, *cv; } scratch;

static int scratch_alloc(scratch *s, int64_t ncol_max, int rp, int gpts, int64_t wrows)
{
    size_t n = (size_t)ncol_max + 8, g = (size_t)gpts, r = (size_t)(rp > 0 ? rp : 4);
    size_t ne = n > ROW_CHUNK + 8 ? n : ROW_CHUNK + 8;
    s->A = malloc(n * r * sizeof(double));
    s->B = malloc(ROW_CHUNK * r * sizeof(double));
    s->Ec = malloc(ne * r * sizeof(double));
    size_t nw = n * (size_t)wrows > ROW_CHUNK * 16 ? n * (size_t)wrows : ROW_CHUNK * 16;
    s->w = malloc(nw * sizeof(double));   /* table_small keeps every row */
    s->cu = malloc(n * g * sizeof(double));
    s->cv = malloc(g * sizeof(double));
    return s->A && s->B && s->Ec && s->w && s->cu && s->cv;
}

static void scratch_free(scratch *s)
{
    free(s->A); free(s->B); free(s->Ec); free(s->w); free(s->cu); free(s->cv);
}

/* Add ld's wm * w (and wa[k] * w to each field accumulator) on nrow rows of ncol pixels from
 * window row j, column c of out, the weights at w (row stride ldw). padded: w is +0 from ncol to
 * its row's 4-column block end (table weights), so where ld->room allows, whole blocks are added
 * (those pixels keep their bits) instead of masking the last one. */
static inline void deposit_rows(const target *out, int64_t j, int64_t c, const load *ld,
                                const double *w, int64_t ldw, int64_t nrow, int64_t ncol,
                                int padded)
{
    int64_t off = (j - out->j0) * out->nx + c;
    const int plain = padded && ld->room >= ((ncol + 3) & ~(int64_t)3);
    deposit(out->mass + off, out->nx, w, ldw, nrow, ncol, ld->wm, plain);
    for (int k = 0; k < out->nfields; k++)
        deposit(out->acc[k] + off, out->nx, w, ldw, nrow, ncol, ld->wa[k], plain);
}

/* Table weights of a particle on pixels r (at most ROW_CHUNK rows at a time): row j's weights go
 * to s->w + (j - ra) * lda (keep) or all to s->w (not keep: only their sum is wanted). With out
 * (and keep), each chunk of rows is then deposited with ld into out. Returns the sum S of the
 * weights in the order of sep_weights_k (the particle's normalisation when r is its whole
 * footprint). */
static inline __attribute__((always_inline)) double
table_range_k(const sep_table *T, const int R, const int RP, const footprint *f, const rect *r,
              scratch *s, int keep, const target *out, const load *ld)
{
    int64_t ncol = r->cb - r->ca + 1, lda = (ncol + 3) & ~(int64_t)3;
    double S[4] = {0.0, 0.0, 0.0, 0.0};
    sep_columns(T, RP, r->ca, ncol, f->xe, f->px, f->ihx, s->A, lda, s->Ec);
    for (int64_t jc = r->ra; jc <= r->rb; jc += ROW_CHUNK) {
        int64_t nrow = r->rb - jc + 1 < ROW_CHUNK ? r->rb - jc + 1 : ROW_CHUNK;
        double *w = keep ? s->w + (jc - r->ra) * lda : s->w;
        sep_rows(T, RP, jc, nrow, f->ye, f->py, f->ihy, s->B, s->Ec);
        sep_weights_k(s->A, lda, R, RP, s->B, nrow, w, keep ? lda : 0, S);
        if (out) deposit_rows(out, jc, r->ca, ld, w, lda, nrow, ncol, 1);
    }
    return sep_total(S);
}

/* Normalisation of a table-scheme particle: (exact fraction fe of its kernel inside the plane) /
 * (sum of its clamped weights over the plane). */
static inline double table_scale(double fe, double S) { return S > 0.0 ? fe / S : 0.0; }

#if defined(__AVX2__)
/* table_range_k on pixels [ca, ca + ncol) x [ra, ra + nrow) of a particle, for rank R <= 4, ncol
 * <= 4 NG and nrow <= ROW_CHUNK: the same operations in the same order (so the same weights and the
 * same S, to the bit), with the column factors held in registers and the column loops fixed at
 * compile time. Weights go to w (stride 4 NG); returns their sum S. */
static inline __attribute__((always_inline)) double
table_small_k(const sep_table *T, const int R, const int NG, const footprint *f, int64_t ra,
              int64_t nrow, int64_t ca, int64_t ncol, double *restrict w, double *restrict Ec)
{
    __m256d A[4][4];                               /* [group][r]: 4 columns' factor r */
    sep_corners_k(T->E, T->size, 4, ca, ncol + 1, f->xe, f->px, f->ihx, Ec);
    for (int64_t c = ncol + 1; c <= 4 * NG; c++)   /* padding columns: zero width */
        _mm256_storeu_pd(Ec + c * 4, _mm256_loadu_pd(Ec + ncol * 4));
    for (int g = 0; g < NG; g++) column_block(Ec + 16 * g, 4, A[g]);
    sep_corners_k(T->E, T->size, 4, ra, nrow + 1, f->ye, f->py, f->ihy, Ec);
    const __m256d lam = _mm256_loadu_pd(T->lam), zero = _mm256_setzero_pd();
    __m256d s4 = zero, lo = _mm256_loadu_pd(Ec);
    for (int64_t j = 0; j < nrow; j++, w += 4 * NG) {
        __m256d hi = _mm256_loadu_pd(Ec + (j + 1) * 4);
        __m256d b = _mm256_mul_pd(lam, _mm256_sub_pd(hi, lo)), bs[4], rs = zero;
        lo = hi;
        bs[0] = _mm256_permute4x64_pd(b, 0x00);
        bs[1] = _mm256_permute4x64_pd(b, 0x55);
        bs[2] = _mm256_permute4x64_pd(b, 0xAA);
        bs[3] = _mm256_permute4x64_pd(b, 0xFF);
        for (int g = 0; g < NG; g++) {
            __m256d a0 = _mm256_mul_pd(bs[0], A[g][0]);
            for (int r = 1; r < R; r++) a0 = _mm256_fmadd_pd(bs[r], A[g][r], a0);
            a0 = _mm256_max_pd(a0, zero);
            _mm256_storeu_pd(w + 4 * g, a0);
            rs = _mm256_add_pd(rs, a0);
        }
        s4 = _mm256_add_pd(s4, rs);
    }
    double S[4];
    _mm256_storeu_pd(S, s4);
    return sep_total(S);
}

/* A deposit by table_small: into out (NULL: only the sum of the weights is wanted) with ld or,
 * when norm (the range is the particle's whole footprint, inside one tile), with wm' = ld->wm fe / S
 * and wm' A_k = wm' fields[k][i]. room: the columns from the range's first on that the caller
 * owns (0 when unknown). */
typedef struct {
    const target *out;
    load ld;
    int norm;
    const double *const *fields;
    int64_t i, room;
} small_job;

/* One instance of table_small (below). */
static inline __attribute__((always_inline)) double
table_small_case(const sep_table *T, const int R, const int NG, const footprint *f, const rect *r,
                 scratch *s, const small_job *jb)
{
    const int64_t nrow = r->rb - r->ra + 1, ncol = r->cb - r->ca + 1;
    double S = table_small_k(T, R, NG, f, r->ra, nrow, r->ca, ncol, s->w, s->Ec);
    const target *out = jb->out;
    if (!out) return S;
    double wm = jb->ld.wm;
    if (jb->norm) wm *= table_scale(fraction_inside(T->kernel, f), S);
    const int plain = jb->room >= 4 * NG;
    const int64_t off = (r->ra - out->j0) * out->nx + r->ca, nx = out->nx;
    deposit_k(out->mass + off, nx, s->w, 4 * NG, nrow, ncol, wm, NG, plain && isfinite(wm));
    for (int q = 0; q < out->nfields; q++) {
        double sq = jb->norm ? wm * jb->fields[q][jb->i] : jb->ld.wa[q];
        deposit_k(out->acc[q] + off, nx, s->w, 4 * NG, nrow, ncol, sq, NG, plain && isfinite(sq));
    }
    return S;
}

/* Whether table_small takes ncol x nrow pixels of table T (prepass4 codes only such particles). */
static inline int small_fits(const sep_table *T, int64_t ncol, int64_t nrow)
{
    return ncol <= 16 && nrow <= ROW_CHUNK && T->rp == 4 && (T->rank == 4 || T->rank == 2);
}

/* Table weights on pixels r by table_small_k where small_fits (*done = 0 otherwise): returns
 * their sum S, deposited as jb says. */
static inline __attribute__((always_inline)) double
table_small(const sep_table *T, const footprint *f, const rect *r, scratch *s,
            const small_job *jb, int *done)
{
    int64_t ncol = r->cb - r->ca + 1, nrow = r->rb - r->ra + 1;
    *done = small_fits(T, ncol, nrow);
    if (!*done) return 0.0;
    int ng = (int)((ncol + 3) >> 2);
#define SMALL_CASE(k, g) \
    if (T->rank == k && ng == g) return table_small_case(T, k, g, f, r, s, jb);
    SMALL_CASE(4, 1) SMALL_CASE(4, 2) SMALL_CASE(4, 3) SMALL_CASE(4, 4)
    SMALL_CASE(2, 1) SMALL_CASE(2, 2) SMALL_CASE(2, 3) SMALL_CASE(2, 4)
#undef SMALL_CASE
    *done = 0;
    return 0.0;
}
#endif

/* table_range_k for the table's rank (constants inside each case, so the loops unroll; ranks
 * above 8 share one instance). out NULL: only the sum is wanted. */
static double table_range(const sep_table *T, const footprint *f, const rect *r, scratch *s,
                          int keep, const target *out, const load *ld)
{
#if defined(__AVX2__)
    int done;
    const small_job jb = {out, out ? *ld : (load){0.0, NULL, 0}, 0, NULL, 0, out ? ld->room : 0};
    double S = table_small(T, f, r, s, &jb, &done);
    if (done) return S;
#endif
    switch (T->rank) {
#define RANK_CASE(k) case k: return table_range_k(T, k, RANK_PAD(k), f, r, s, keep, out, ld);
    RANK_CASE(1) RANK_CASE(2) RANK_CASE(3) RANK_CASE(4) RANK_CASE(5) RANK_CASE(6) RANK_CASE(7)
    RANK_CASE(8)
#undef RANK_CASE
    default: return table_range_k(T, T->rank, T->rp, f, r, s, keep, out, ld);
    }
}

/* The sum S of a table particle's weights over its whole plane footprint. */
static double table_footprint(const sep_table *T, const footprint *f, scratch *s, int keep)
{
    const rect r = {f->k0, f->k1, f->i0, f->i1};
    return table_range(T, f, &r, s, keep, NULL, NULL);
}


/* Normalisation of a Gauss-scheme particle (prepass): fe / (sum of its weights over the plane),
 * always summed (the coarse levels keep Gauss footprints small), so that its mass is exact. */
static double gauss_scale_fe(const plane *P, const footprint *f, scratch *s, double fe)
{
    if (!(fe > 0.0)) return 0.0;
    double sum = 0.0;
    int g = P->gpts;
    double area = f->ihx * f->ihy;
    gauss_offsets(g, f->px, f->ihx, f->i0, f->i1, f->xe, s->cu);
    for (int64_t j = f->k0; j <= f->k1; j++) {
        gauss_offsets(g, f->py, f->ihy, j, j, f->ye, s->cv);
        const double wr = cut_width(j, f->ye);
        for (int64_t i = f->i0; i <= f->i1; i++) {
            double wc = cut_width(i, f->xe), v = gauss_pixel(g, P->tau, s->cu + (i - f->i0) * g,
                                                             s->cv, area);
            sum += wc * wr == 1.0 ? v : v * (wc * wr);
        }
    }
    return sum > 0.0 ? fe / sum : 0.0;
}


/* Deposit a particle on pixels r (inside one tile of out) with ld. Weights depend only on the
 * pixel, never on the tile. */
static void render_particle(const plane *P, const footprint *f, const load *ld, const rect *r,
                            const target *out, scratch *s)
{
    int64_t ca = r->ca, cb = r->cb, ncol = cb - ca + 1;
    double *w = s->w;
    if (f->scheme == SCHEME_TABLE) {
        table_range(&P->T, f, r, s, 1, out, ld);
    } else if (f->scheme == SCHEME_GAUSS) {
        int g = P->gpts;
        double area = f->ihx * f->ihy;
        gauss_offsets(g, f->px, f->ihx, ca, cb, f->xe, s->cu);
        for (int64_t j = r->ra; j <= r->rb; j++) {
            gauss_offsets(g, f->py, f->ihy, j, j, f->ye, s->cv);
            const double wr = cut_width(j, f->ye);
            for (int64_t c = 0; c < ncol; c++) {
                double wc = cut_width(ca + c, f->xe);
                w[c] = gauss_pixel(g, P->tau, s->cu + c * g, s->cv, area);
                if (wc * wr != 1.0) w[c] *= wc * wr;
            }
            deposit_rows(out, j, ca, ld, w, 0, 1, ncol, 0);
        }
    } else {
        for (int64_t j = r->ra; j <= r->rb; j++) {
            double v0 = ((double)j - f->py) * f->ihy;
            double v1 = ((double)j + 1.0 < f->ye ? (double)j + 1.0 : f->ye) - f->py;
            v1 *= f->ihy;
            for (int64_t c = 0; c < ncol; c++) {
                double u0 = ((double)(ca + c) - f->px) * f->ihx;
                double e1 = (double)(ca + c) + 1.0 < f->xe ? (double)(ca + c) + 1.0 : f->xe;
                double u1 = (e1 - f->px) * f->ihx;
                w[c] = quad_box(P->kernel, u0, u1, v0, v1);
            }
            deposit_rows(out, j, ca, ld, w, 0, 1, ncol, 0);
        }
    }
}

/* ---------------------------------------------------------------- driver */
#define PREFETCH 16       /* list entries ahead */

typedef struct { int64_t r0, r1, c0, c1; } tile_span;   /* inclusive tile rows/columns */
/* A particle in a tile's list. code: 0, or for a table particle of rank 2 or 4 that lies unclipped
 * inside one tile, at most 16 columns and ROW_CHUNK rows (prepass4 finds them), its footprint
 * relative to the tile: 1 | (i0 - column0) << 1 | (k0 - row0) << 10 | (ncol - 1) << 17 |
 * (nrow - 1) << 21, so that the render needs neither footprint_at nor clipping. */
typedef struct { double px, py, h, wm; uint32_t i, code; } entry;
/* entry.code of a table particle whose weights inside the plane all clamp to 0 (the plane holds
 * only its rim): it takes the Gauss scheme instead, or the exact one where that sums to 0 too */
#define CODE_GAUSS 2u
#define CODE_EXACT 4u

/* The tiles of the window [j0, j1) that footprint f touches (0 when none). */
static int footprint_tiles(const footprint *f, int64_t j0, int64_t j1, tile_span *t)
{
    int64_t ra = f->k0 > j0 ? f->k0 : j0, rb = f->k1 < j1 - 1 ? f->k1 : j1 - 1;
    if (rb < ra) return 0;
    t->r0 = (ra - j0) / TILE_ROWS;
    t->r1 = (rb - j0) / TILE_ROWS;
    t->c0 = f->i0 / TILE_COLS;
    t->c1 = f->i1 / TILE_COLS;
    return 1;
}

/* Whether footprint f (touching tiles t) lies wholly inside one tile of the window [j0, j1): then
 * its table weights are computed once, in the render, and normalised there. */
static inline int single_tile(const footprint *f, const tile_span *t, int64_t j0, int64_t j1)
{
    return t->r0 == t->r1 && t->c0 == t->c1 && f->k0 >= j0 && f->k1 < j1;
}

/* The work of one call, shared by its steps: the plane, the particles and the window [j0, j1)
 * of the plane's rows; ntc tile columns, ntiles tiles; fast4: prepass4 may run. The prepass
 * writes wm, tile and code (one per particle) and each chunk's counts per tile in cnt (nchunks x
 * ntiles), which become its fill offsets; the binning fills list, tile k's entries being
 * list[start[k] .. start[k+1]). */
typedef struct {
    const plane *P;
    const gaepsi_particles *in;
    const level_grid *coarse;   /* the next coarser level (NULL: none): its prolongation is each */
    level_grid fine;            /* tile's start instead of zeros; fine: the window as a level */
    int64_t j0, j1, ntc, ntiles;
    int fast4, nchunks;
    double *wm;
    int32_t *tile;
    uint32_t *code;
    int64_t *cnt, *start;
    entry *list;
} job;

/* Locals for the prepass: the names its code reads. */
#define JOB_ALIASES(J)                                                                     \
    const plane *P = (J)->P;                                                               \
    const double *x = (J)->in->x, *y = (J)->in->y, *h = (J)->in->h, *m = (J)->in->m;       \
    const int64_t j0 = (J)->j0, j1 = (J)->j1, ntc = (J)->ntc;                              \
    double *wm = (J)->wm;                                                                  \
    int32_t *tile = (J)->tile;                                                             \
    uint32_t *code = (J)->code;                                                            \
    (void)P; (void)x; (void)y; (void)h; (void)m; (void)j0; (void)j1; (void)ntc;            \
    (void)wm; (void)tile; (void)code

/* The tiles particle i touches (0 when it misses the window or has no weight). */
static int particle_tiles(const job *J, int64_t i, footprint *f, tile_span *t)
{
    const gaepsi_particles *in = J->in;
    return J->wm[i] != 0.0 && make_footprint(J->P, in->x[i], in->y[i], in->h[i], f) &&
           footprint_tiles(f, J->j0, J->j1, t);
}

/* Prepass of particle i (layout step 1): wm[i] = m_i * scale_i (0 when it misses the window or
 * has no mass), tile[i] = the one tile it touches (-1: none, -2: several), and its tiles' counts
 * in my. A particle whose x, y, h or m is not finite, h <= 0 or m < 0 sets *bad (when unset). */
static inline void prepass_one(const job *J, int64_t i, int64_t *my, scratch *s, int64_t *bad)
{
    JOB_ALIASES(J);
    footprint f;
    tile_span ts;
    wm[i] = 0.0;
    tile[i] = -1;
    code[i] = 0;
    if (!(isfinite(x[i]) && isfinite(y[i]) && h[i] > 0.0 && isfinite(h[i]) && m[i] >= 0.0 &&
          isfinite(m[i]))) {
        if (*bad < 0) *bad = i;        /* the chunk's first: particles come in order */
        return;
    }
    if (m[i] > 0.0 && make_footprint(P, x[i], y[i], h[i], &f) && footprint_tiles(&f, j0, j1, &ts)) {
        if (f.scheme == SCHEME_EXACT) wm[i] = m[i];
        else if (f.scheme == SCHEME_GAUSS)
            wm[i] = m[i] * gauss_scale_fe(P, &f, s, fraction_inside(P->kernel, &f));
        else {                         /* one tile: normalised in the render */
            double fe = fraction_inside(P->kernel, &f);
            if (fe > 0.0) {
                const int one = single_tile(&f, &ts, j0, j1);
                const double S = one && fe == 1.0 ? 1.0 : table_footprint(&P->T, &f, s, 0);
                if (!(S > 0.0)) {      /* the plane holds only its rim, where weights clamp to 0 */
                    double g = gauss_scale_fe(P, &f, s, fe);
                    wm[i] = g > 0.0 ? m[i] * g : m[i];
                    code[i] = g > 0.0 ? CODE_GAUSS : CODE_EXACT;
                } else
                    wm[i] = one ? m[i] : m[i] * table_scale(fe, S);
            }
        }
    }
    if (wm[i] == 0.0) return;
    if (ts.r0 == ts.r1 && ts.c0 == ts.c1) {
        int64_t k = ts.r0 * ntc + ts.c0;
        my[k]++;
        tile[i] = k <= INT32_MAX ? (int32_t)k : -2;
        return;
    }
    tile[i] = -2;
    for (int64_t r = ts.r0; r <= ts.r1; r++)
        for (int64_t c = ts.c0; c <= ts.c1; c++) my[r * ntc + c]++;
}

#if defined(__AVX2__)
/* prepass_one for particles i..i+3 at once, for the common case only: a table particle with mass
 * whose footprint lies inside the plane (fraction 1, computed as fraction_inside does) and inside
 * one tile of the window (finite, h > 0, m > 0 follow). Returns the lanes done (bit l: particle
 * i + l); the caller gives the others to prepass_one. Needs !exact, nx and ny < 2^30 and at most
 * INT32_MAX tiles. */
static inline int prepass4(const job *J, int64_t i, int64_t *my)
{
    JOB_ALIASES(J);
    const __m256d vh = _mm256_loadu_pd(h + i), vm = _mm256_loadu_pd(m + i);
    const __m256d vidx = _mm256_set1_pd(P->idx), vidy = _mm256_set1_pd(P->idy);
    const __m256d px = _mm256_mul_pd(_mm256_sub_pd(_mm256_loadu_pd(x + i),
                                                   _mm256_set1_pd(P->xmin)), vidx);
    const __m256d py = _mm256_mul_pd(_mm256_sub_pd(_mm256_loadu_pd(y + i),
                                                   _mm256_set1_pd(P->ymin)), vidy);
    const __m256d hx = _mm256_mul_pd(vh, vidx), hy = _mm256_mul_pd(vh, vidy);
    const __m256d ih = _mm256_div_pd(_mm256_set1_pd(1.0), vh);
    const __m256d ihx = _mm256_mul_pd(ih, _mm256_set1_pd(P->dx));
    const __m256d ihy = _mm256_mul_pd(ih, _mm256_set1_pd(P->dy));
    const __m256d A = _mm256_sub_pd(px, hx), B = _mm256_add_pd(px, hx);
    const __m256d C = _mm256_sub_pd(py, hy), D = _mm256_add_pd(py, hy);
    const __m256d zero = _mm256_setzero_pd(), one = _mm256_set1_pd(1.0),
                  mone = _mm256_set1_pd(-1.0);
    __m256d ok = _mm256_and_pd(_mm256_cmp_pd(A, zero, _CMP_GT_OQ),
                               _mm256_cmp_pd(B, _mm256_set1_pd(P->xe), _CMP_LT_OQ));
    ok = _mm256_and_pd(ok, _mm256_and_pd(_mm256_cmp_pd(C, zero, _CMP_GT_OQ),
                                         _mm256_cmp_pd(D, _mm256_set1_pd(P->ye),
                                                       _CMP_LT_OQ)));
    ok = _mm256_and_pd(ok, _mm256_and_pd(_mm256_cmp_pd(vm, zero, _CMP_GT_OQ),
                                         _mm256_cmp_pd(vh, zero, _CMP_GT_OQ)));
    ok = _mm256_and_pd(ok, _mm256_cmp_pd(vm, _mm256_set1_pd(DBL_MAX), _CMP_LE_OQ));   /* finite */
    ok = _mm256_and_pd(ok, _mm256_cmp_pd(_mm256_min_pd(hx, hy), _mm256_set1_pd(P->large),
                                         _CMP_LE_OQ));
    ok = _mm256_and_pd(ok, _mm256_and_pd(_mm256_cmp_pd(ihx, _mm256_set1_pd(IH_MAX), _CMP_LE_OQ),
                                         _mm256_cmp_pd(ihy, _mm256_set1_pd(IH_MAX), _CMP_LE_OQ)));
    if (!_mm256_movemask_pd(ok)) return 0;
    const __m128i i0 = _mm256_cvttpd_epi32(A), i1 = _mm256_cvttpd_epi32(B);
    const __m128i k0 = _mm256_cvttpd_epi32(C), k1 = _mm256_cvttpd_epi32(D);
    /* not clipped: fraction_inside's ua <= -1, ub >= 1, va <= -1, vb >= 1, the same operations */
    __m256d ua = _mm256_mul_pd(_mm256_sub_pd(_mm256_cvtepi32_pd(i0), px), ihx);
    __m256d ub = _mm256_mul_pd(_mm256_sub_pd(_mm256_add_pd(_mm256_cvtepi32_pd(i1), one), px), ihx);
    __m256d va = _mm256_mul_pd(_mm256_sub_pd(_mm256_cvtepi32_pd(k0), py), ihy);
    __m256d vb = _mm256_mul_pd(_mm256_sub_pd(_mm256_add_pd(_mm256_cvtepi32_pd(k1), one), py), ihy);
    ok = _mm256_and_pd(ok, _mm256_and_pd(_mm256_cmp_pd(ua, mone, _CMP_LE_OQ),
                                         _mm256_cmp_pd(ub, one, _CMP_GE_OQ)));
    ok = _mm256_and_pd(ok, _mm256_and_pd(_mm256_cmp_pd(va, mone, _CMP_LE_OQ),
                                         _mm256_cmp_pd(vb, one, _CMP_GE_OQ)));
    /* inside the window's rows [j0, j1) and one tile (single_tile) */
    const __m128i vj0 = _mm_set1_epi32((int)j0);
    const __m128i r0 = _mm_srai_epi32(_mm_sub_epi32(k0, vj0), 7);   /* TILE_ROWS = 128 */
    const __m128i r1 = _mm_srai_epi32(_mm_sub_epi32(k1, vj0), 7);
    const __m128i c0 = _mm_srai_epi32(i0, 9), c1 = _mm_srai_epi32(i1, 9);   /* TILE_COLS = 512 */
    __m128i iok = _mm_and_si128(_mm_cmpgt_epi32(k0, _mm_set1_epi32((int)j0 - 1)),
                                _mm_cmpgt_epi32(_mm_set1_epi32((int)j1), k1));
    iok = _mm_and_si128(iok, _mm_and_si128(_mm_cmpeq_epi32(r0, r1), _mm_cmpeq_epi32(c0, c1)));
    ok = _mm256_and_pd(ok, _mm256_castsi256_pd(_mm256_cvtepi32_epi64(iok)));
    int done = _mm256_movemask_pd(ok);
    int rr[4], cc[4], a0[4], a1[4], b0[4], b1[4];
    _mm_storeu_si128((__m128i *)rr, r0);
    _mm_storeu_si128((__m128i *)cc, c0);
    _mm_storeu_si128((__m128i *)a0, i0);
    _mm_storeu_si128((__m128i *)a1, i1);
    _mm_storeu_si128((__m128i *)b0, k0);
    _mm_storeu_si128((__m128i *)b1, k1);
    for (int l = 0; l < 4; l++)
        if (done >> l & 1) {
            int64_t k = (int64_t)rr[l] * ntc + cc[l];
            int ncol = a1[l] - a0[l] + 1, nrow = b1[l] - b0[l] + 1;
            wm[i + l] = m[i + l];
            tile[i + l] = (int32_t)k;
            code[i + l] = small_fits(&P->T, ncol, nrow) ?
                1u | (uint32_t)(a0[l] & (TILE_COLS - 1)) << 1 |
                (uint32_t)((b0[l] - (int)j0) & (TILE_ROWS - 1)) << 10 |
                (uint32_t)(ncol - 1) << 17 | (uint32_t)(nrow - 1) << 21 : 0u;
            my[k]++;
        }
    return done;
}
#endif

/* Step 1 for chunk t of the particles (of J->nchunks): prepass, tile counts in cnt. Returns 0
 * when out of memory; *bad: the chunk's first bad particle (or -1). */
static int raster_prepass(const job *J, int t, int64_t *bad)
{
    const int64_t n = J->in->n, a = n * t / J->nchunks, b = n * (t + 1) / J->nchunks;
    int64_t *my = J->cnt + (size_t)t * J->ntiles;
    scratch s;
    *bad = -1;
    if (!scratch_alloc(&s, J->P->nx, J->P->T.rp, J->P->gpts, 1)) {
        scratch_free(&s);
        return 0;
    }
    int64_t i = a;
#if defined(__AVX2__)
    if (J->fast4)                      /* four at a time; the others one by one, below */
        for (; i + 4 <= b; i += 4) {
            int done = prepass4(J, i, my);
            for (int l = 0; l < 4; l++)
                if (!(done >> l & 1)) prepass_one(J, i + l, my, &s, bad);
        }
#endif
    for (; i < b; i++) prepass_one(J, i, my, &s, bad);
    scratch_free(&s);
    return 1;
}

/* Between steps 1 and 2 (one thread): tile starts, each chunk's fill offset within each tile;
 * the total of entries. */
static int64_t raster_offsets(job *J)
{
    int64_t total = 0;
    for (int64_t k = 0; k < J->ntiles; k++) {
        J->start[k] = total;
        for (int u = 0; u < J->nchunks; u++) {
            int64_t c = J->cnt[(size_t)u * J->ntiles + k];
            J->cnt[(size_t)u * J->ntiles + k] = total;      /* now: chunk u's fill offset */
            total += c;
        }
    }
    J->start[J->ntiles] = total;
    return total;
}

/* Step 2 for chunk t: copies of its particles into the tiles they touch, in particle order. */
static void raster_bin(const job *J, int t)
{
    const plane *P = J->P;
    const gaepsi_particles *in = J->in;
    const int64_t n = in->n, a = n * t / J->nchunks, b = n * (t + 1) / J->nchunks;
    int64_t *my = J->cnt + (size_t)t * J->ntiles;
    entry *list = J->list;
    footprint f;
    tile_span ts;
    for (int64_t i = a; i < b; i++) {
        if (J->tile[i] >= 0) {             /* one tile: its position as make_footprint has it */
            entry q = {(in->x[i] - P->xmin) * P->idx, (in->y[i] - P->ymin) * P->idy, in->h[i],
                       J->wm[i], (uint32_t)i, J->code[i]};
            list[my[J->tile[i]]++] = q;
        } else if (J->tile[i] == -2 && particle_tiles(J, i, &f, &ts)) {
            entry q = {f.px, f.py, in->h[i], J->wm[i], (uint32_t)i, J->code[i]};
            for (int64_t r = ts.r0; r <= ts.r1; r++)
                for (int64_t c = ts.c0; c <= ts.c1; c++) list[my[r * J->ntc + c]++] = q;
        }
    }
}

/* Step 3 for tile k: its pixels of out start as zeros or, with a coarser level, as its
 * prolongation (written, not added); then its particles are rendered in order. Returns the
 * particle-pixel pairs visited. s, ps: scratch for a tile's width. */
static int64_t raster_render_tile(const job *J, int64_t k, const target *out, scratch *s,
                                  prolong_scratch *ps)
{
    const plane *P = J->P;
    const int nfields = out->nfields;
    const double *const *fields = J->in->fields;
    const entry *list = J->list;
    const int64_t nx = P->nx, j0 = J->j0, e0 = J->start[k], e1 = J->start[k + 1];
    const int64_t tr = k / J->ntc, tc = k % J->ntc;
    const int64_t lo = j0 + tr * TILE_ROWS, hi = lo + TILE_ROWS < J->j1 ? lo + TILE_ROWS : J->j1;
    const int64_t cl = tc * TILE_COLS, ch = cl + TILE_COLS < nx ? cl + TILE_COLS : nx;
    double *mass = out->mass, **means = out->acc, wa[FIELDS_MAX];
    int64_t total = 0;
    if (J->coarse)                         /* started here: the rows stay in cache */
        prolong_rect(J->coarse, &J->fine, lo, hi, cl, ch, ps);
    else
        for (int64_t j = lo; j < hi; j++) {
            memset(mass + (j - j0) * nx + cl, 0, sizeof(double) * (size_t)(ch - cl));
            for (int q = 0; q < nfields; q++)
                memset(means[q] + (j - j0) * nx + cl, 0, sizeof(double) * (size_t)(ch - cl));
        }
    for (int64_t e = e0; e < e1; e++) {
        if (nfields && e + PREFETCH < e1)   /* fields: in input order */
            for (int q = 0; q < nfields; q++) __builtin_prefetch(fields[q] + list[e + PREFETCH].i);
        const entry *p = list + e;
        int64_t i = p->i;
        footprint f;
        rect r;
        if (p->code & 1) {             /* unclipped, in this tile, of small_fits' size */
            const uint32_t c = p->code;
            const double ih = 1.0 / p->h;
            f.px = p->px;
            f.py = p->py;
            f.ihx = ih * P->dx;
            f.ihy = ih * P->dy;
            f.i0 = r.ca = cl + (c >> 1 & (TILE_COLS - 1));
            f.k0 = r.ra = lo + (c >> 10 & (TILE_ROWS - 1));
            f.i1 = r.cb = f.i0 + (c >> 17 & 15);
            f.k1 = r.rb = f.k0 + (c >> 21 & (ROW_CHUNK - 1));
            f.xe = P->xe;
            f.ye = P->ye;
            f.scheme = SCHEME_TABLE;
        } else {
            if (!footprint_at(P, p->px, p->py, p->h, 1.0 / p->h, &f)) continue;
            if (p->code == CODE_GAUSS) f.scheme = SCHEME_GAUSS;
            if (p->code == CODE_EXACT) f.scheme = SCHEME_EXACT;
            r.ra = f.k0 > lo ? f.k0 : lo;      /* footprint_at never fails here */
            r.rb = f.k1 < hi - 1 ? f.k1 : hi - 1;
            r.ca = f.i0 > cl ? f.i0 : cl;
            r.cb = f.i1 < ch - 1 ? f.i1 : ch - 1;
        }
        total += (r.rb - r.ra + 1) * (r.cb - r.ca + 1);
        if (f.scheme == SCHEME_TABLE && f.k0 >= lo && f.k1 < hi && f.i0 >= cl && f.i1 < ch) {
            /* wholly in this tile (single_tile): weights once, normalised, deposited */
            if (f.i0 == f.i1 && f.k0 == f.k1) {      /* in one pixel: all of it there */
                double wmp = p->wm * fraction_inside(P->kernel, &f);
                int64_t off = (r.ra - j0) * nx + r.ca;
                mass[off] += wmp;
                for (int q = 0; q < nfields; q++) means[q][off] += wmp * fields[q][i];
                continue;
            }
#if defined(__AVX2__)
            int done;
            const small_job jb = {out, {p->wm, NULL, 0}, 1, fields, i, ch - r.ca};
            table_small(&P->T, &f, &r, s, &jb, &done);
            if (done) continue;
#endif
            double S = table_footprint(&P->T, &f, s, 1);
            double wmp = p->wm * table_scale(fraction_inside(P->kernel, &f), S);
            int64_t ncol = f.i1 - f.i0 + 1, lda = (ncol + 3) & ~(int64_t)3;
            for (int q = 0; q < nfields; q++) wa[q] = wmp * fields[q][i];
            const load ld = {wmp, wa, ch - r.ca};
            deposit_rows(out, r.ra, r.ca, &ld, s->w, lda, r.rb - r.ra + 1, ncol, 1);
            continue;
        }
        for (int q = 0; q < nfields; q++) wa[q] = p->wm * fields[q][i];
        const load ld = {p->wm, wa, ch - r.ca};
        render_particle(P, &f, &ld, &r, out, s);
    }
    return total;
}

/* Step 4: means = accumulated m A w / mass (NaN where the mass is 0), over npix pixels. */
static void raster_means(const target *out, int64_t npix, int threads)
{
    if (out->nfields <= 0) return;
    #pragma omp parallel for num_threads(threads) schedule(static)
    for (int64_t p = 0; p < npix; p++)
        for (int k = 0; k < out->nfields; k++)
            out->acc[k][p] = out->mass[p] > 0.0 ? out->acc[k][p] / out->mass[p] : NAN;
}

/* The window [j0, j1) of plane P as a level (levels.h) over out's maps. */
static level_grid window_grid(const plane *P, int64_t j0, int64_t j1, const target *out)
{
    return (level_grid){out->mass, out->acc, out->nfields, P->nx, P->ny, j0, j1,
                        P->xe - (double)(P->nx - 1), P->ye - (double)(P->ny - 1)};
}

/* Without particles: the window is zeros or the prolongation of coarse. */
static int raster_empty(const plane *P, int64_t j0, int64_t j1, int threads, const target *out,
                        const level_grid *coarse)
{
    const int64_t nx = P->nx, nrows = j1 - j0;
    if (!coarse) {
        #pragma omp parallel for num_threads(threads) schedule(static)
        for (int64_t j = 0; j < nrows; j++) {
            memset(out->mass + j * nx, 0, sizeof(double) * (size_t)nx);
            for (int k = 0; k < out->nfields; k++)
                memset(out->acc[k] + j * nx, 0, sizeof(double) * (size_t)nx);
        }
        return GAEPSI_OK;
    }
    const level_grid F = window_grid(P, j0, j1, out);
    int failed = 0;
    #pragma omp parallel num_threads(threads)
    {
        prolong_scratch ps;
        const int ok = prolong_scratch_alloc(&ps, coarse, nx);
        if (!ok) {
            #pragma omp atomic write
            failed = 1;
        }
        #pragma omp for schedule(static)
        for (int64_t j = j0; j < j1; j += TILE_ROWS)
            if (ok) prolong_rect(coarse, &F, j, j + TILE_ROWS < j1 ? j + TILE_ROWS : j1, 0, nx, &ps);
        prolong_scratch_free(&ps);
    }
    return failed ? GAEPSI_ENOMEM : GAEPSI_OK;
}

/* Steps 1-3 (see the layout at the top) of the particles in onto rows [j0, j1) of plane P, into
 * out (whose rows are those of the window), which starts as the prolongation of coarse (the next
 * coarser level; NULL: zeros). */
static int raster_plane(const plane *P, const gaepsi_particles *in, int64_t j0, int64_t j1,
                        int threads, const target *out, const level_grid *coarse,
                        int64_t *contributions)
{
    const int64_t n = in->n, nx = P->nx, nrows = j1 - j0;
    *contributions = 0;
    if (n == 0) return raster_empty(P, j0, j1, threads, out, coarse);
    const int64_t ntr = (nrows + TILE_ROWS - 1) / TILE_ROWS, ntc = (nx + TILE_COLS - 1) / TILE_COLS;
    job J = {P, in, coarse, window_grid(P, j0, j1, out), j0, j1, ntc, ntr * ntc, 0, 1,
             NULL, NULL, NULL, NULL, NULL, NULL};
    J.fast4 = !P->exact && nx < (1 << 30) && P->ny < (1 << 30) && J.ntiles <= INT32_MAX;
    J.wm = pool_get(sizeof(double) * (size_t)n);
    J.tile = pool_get(sizeof(int32_t) * (size_t)n);
    J.code = pool_get(sizeof(uint32_t) * (size_t)n);   /* entry.code, from prepass4 */
    J.cnt = calloc((size_t)threads * (size_t)J.ntiles + 1, sizeof(int64_t));
    J.start = calloc((size_t)J.ntiles + 1, sizeof(int64_t));
    int failed = !J.wm || !J.tile || !J.code || !J.cnt || !J.start;
    int64_t first_bad = -1;

    /* 1. prepass and tile counts: thread t takes the contiguous chunk t of particles; 2. tiles:
     * each holds copies of the particles touching it, in particle order (so that the render reads
     * them sequentially whatever the input order), chunk t's at its offset within each tile. */
    if (!failed) {
        #pragma omp parallel num_threads(threads)
        {
            #pragma omp single
            J.nchunks = omp_get_num_threads();
            const int t = omp_get_thread_num();
            int64_t bad;
            if (!raster_prepass(&J, t, &bad)) {
                #pragma omp atomic write
                failed = 1;
            }
            if (bad >= 0) {
                #pragma omp critical
                if (first_bad < 0 || bad < first_bad) first_bad = bad;
            }
            #pragma omp barrier
            #pragma omp single
            {
                int64_t total = raster_offsets(&J);
                if (!failed && first_bad < 0) J.list = pool_get(sizeof(entry) * (size_t)total);
                if (!J.list) failed = 1;
            }
            if (!failed) raster_bin(&J, t);
        }
    }
    free(J.cnt);
    pool_put(J.wm);
    pool_put(J.tile);
    pool_put(J.code);
    if (failed) {
        pool_put(J.list);
        free(J.start);
        return first_bad >= 0 ? GAEPSI_EINPUT : GAEPSI_ENOMEM;
    }

    /* 3. render: each tile's pixels belong to one thread; particles in order within it */
    int64_t total = 0;
    #pragma omp parallel num_threads(threads) reduction(+ : total)
    {
        scratch s;
        prolong_scratch ps = {NULL, NULL, NULL, 0, 0};
        int ok = scratch_alloc(&s, TILE_COLS, P->T.rp, P->gpts, TILE_ROWS) &&
                 (!coarse || prolong_scratch_alloc(&ps, coarse, TILE_COLS));
        if (!ok) {
            #pragma omp atomic write
            failed = 1;
        }
        #pragma omp for schedule(dynamic, 1)
        for (int64_t k = 0; k < J.ntiles; k++)
            if (ok) total += raster_render_tile(&J, k, out, &s, &ps);
        scratch_free(&s);
        prolong_scratch_free(&ps);
    }
    free(J.start);
    pool_put(J.list);
    if (failed) return GAEPSI_ENOMEM;
    *contributions = total;
    return GAEPSI_OK;
}

/* The level (levels.h) of a particle of support h on plane P for coarse support S, of at most
 * K: 0 unless its support in pixels hp is finite and >= 2 S, else floor(log2(hp / S)). */
static inline int particle_level(const plane *P, double h, double S, int K)
{
    double hx = h * P->idx, hy = h * P->idy, hp = hx < hy ? hx : hy;
    if (!(hp >= 2.0 * S) || !(hp <= DBL_MAX)) return 0;
    int e;
    frexp(hp / S, &e);
    return e - 1 < K ? e - 1 : K;
}

/* Level k of plane P: its pixels merged 2^k x 2^k, its last column and row cut by the plane's
 * edges, the table scheme up to large_support as on the plane. */
static plane level_plane(const plane *P, int k)
{
    plane L = *P;
    L.nx = level_size(P->nx, k);
    L.ny = level_size(P->ny, k);
    L.dx = ldexp(P->dx, k);
    L.dy = ldexp(P->dy, k);
    L.idx = ldexp(P->idx, -k);
    L.idy = ldexp(P->idy, -k);
    L.xe = ldexp((double)P->nx, -k);
    L.ye = ldexp((double)P->ny, -k);
    return L;
}

/* The particles of each level, in particle order: sub[k] views into one block of copies. */
typedef struct {
    gaepsi_particles sub[LEVEL_MAX + 1];
    const double *fptr[LEVEL_MAX + 1][FIELDS_MAX];
    double *block;
} level_sets;

static int level_sets_make(const gaepsi_particles *in, const uint8_t *lev, const int64_t *count,
                           int top, level_sets *ls)
{
    const int nf = in->nfields, na = 4 + nf;
    ls->block = pool_get(sizeof(double) * (size_t)na * (size_t)(in->n ? in->n : 1));
    if (!ls->block) return 0;
    int64_t base = 0, pos[LEVEL_MAX + 1];
    double *arr[LEVEL_MAX + 1][4 + FIELDS_MAX];
    for (int k = 0; k <= top; k++) {
        for (int a = 0; a < na; a++) arr[k][a] = ls->block + (size_t)(base * na + count[k] * a);
        gaepsi_particles *q = &ls->sub[k];
        q->n = count[k];
        q->x = arr[k][0]; q->y = arr[k][1]; q->h = arr[k][2]; q->m = arr[k][3];
        q->nfields = nf;
        for (int f = 0; f < nf; f++) ls->fptr[k][f] = arr[k][4 + f];
        q->fields = ls->fptr[k];
        base += count[k];
        pos[k] = 0;
    }
    for (int64_t i = 0; i < in->n; i++) {
        const int k = lev[i];
        const int64_t p = pos[k]++;
        arr[k][0][p] = in->x[i]; arr[k][1][p] = in->y[i];
        arr[k][2][p] = in->h[i]; arr[k][3][p] = in->m[i];
        for (int f = 0; f < nf; f++) arr[k][4 + f][p] = in->fields[f][i];
    }
    return 1;
}

/* A level's grid of rows [lo, hi) with its maps (one block; NULL maps when out of memory). */
static level_grid grid_alloc(int64_t nx, int64_t ny, int64_t lo, int64_t hi, int nf,
                             double **acc)
{
    level_grid g = {NULL, acc, nf, nx, ny, lo, hi, 1.0, 1.0};
    size_t npix = (size_t)nx * (size_t)(hi - lo);
    double *block = pool_get(sizeof(double) * npix * (size_t)(1 + nf));
    if (!block) return g;
    g.mass = block;
    for (int k = 0; k < nf; k++) acc[k] = block + npix * (size_t)(1 + k);
    return g;
}

/* Steps 1-3 with coarse levels (levels.h): each level's particles rasterised on its rows (those
 * the plane's window [j0, j1) needs), coarsest first, each level prolonged into the next finer,
 * the finest into out. */
static int raster_levels(const plane *P, const gaepsi_particles *in, int64_t j0, int64_t j1,
                         double S, int threads, const target *out, int64_t *contributions)
{
    const int K = S > 0.0 && !P->exact ? levels_max(P->nx, P->ny) : 0;
    *contributions = 0;
    if (K == 0) return raster_plane(P, in, j0, j1, threads, out, NULL, contributions);
    const int64_t n = in->n;
    uint8_t *lev = pool_get((size_t)(n ? n : 1));
    if (!lev) return GAEPSI_ENOMEM;
    int64_t count[LEVEL_MAX + 1] = {0};
    #pragma omp parallel num_threads(threads)
    {
        int64_t my[LEVEL_MAX + 1] = {0};
        #pragma omp for schedule(static)
        for (int64_t i = 0; i < n; i++) my[lev[i] = (uint8_t)particle_level(P, in->h[i], S, K)]++;
        #pragma omp critical
        for (int k = 0; k <= K; k++) count[k] += my[k];
    }
    int top = K;
    while (top > 0 && count[top] == 0) top--;
    if (top == 0) {
        pool_put(lev);
        return raster_plane(P, in, j0, j1, threads, out, NULL, contributions);
    }
    level_sets ls;
    int ok = level_sets_make(in, lev, count, top, &ls);
    pool_put(lev);
    if (!ok) return GAEPSI_ENOMEM;
    int64_t lo[LEVEL_MAX + 1], hi[LEVEL_MAX + 1];
    lo[0] = j0;
    hi[0] = j1;
    for (int k = 1; k <= top; k++)
        levels_rows(level_size(P->ny, k), lo[k - 1], hi[k - 1], &lo[k], &hi[k]);
    int code = GAEPSI_OK;
    double *acc[2][FIELDS_MAX];
    level_grid prev = {NULL, NULL, 0, 0, 0, 0, 0, 1.0, 1.0};   /* level k + 1, once rendered */
    for (int k = top; k >= 0 && code == GAEPSI_OK; k--) {
        const plane L = k ? level_plane(P, k) : *P;
        level_grid g = k ? grid_alloc(L.nx, L.ny, lo[k], hi[k], in->nfields, acc[k & 1]) :
                           (level_grid){out->mass, out->acc, out->nfields, P->nx, P->ny, j0, j1,
                                        1.0, 1.0};
        g.wx = L.xe - (double)(L.nx - 1);
        g.wy = L.ye - (double)(L.ny - 1);
        if (!g.mass) {
            pool_put(prev.mass);
            code = GAEPSI_ENOMEM;
            break;
        }
        const target t = {g.mass, g.acc, g.nx, g.lo, g.nfields};
        int64_t c = 0;
        code = raster_plane(&L, &ls.sub[k], g.lo, g.hi, threads, &t, prev.mass ? &prev : NULL,
                            &c);
        *contributions += c;
        pool_put(prev.mass);
        prev = k ? g : (level_grid){NULL, NULL, 0, 0, 0, 0, 0, 1.0, 1.0};
        if (code != GAEPSI_OK && k) pool_put(g.mass);
    }
    pool_put(ls.block);
    return code;
}

int gaepsi_rasterize(const gaepsi_particles *in, const gaepsi_plane *pl,
                     const gaepsi_raster_params *params, int threads, gaepsi_maps *out)
{
    if (!in || !pl || !params || !out || !out->mass) return GAEPSI_EINVAL;
    const int64_t n = in->n, nx = pl->nx, ny = pl->ny, j0 = pl->j0, j1 = pl->j1;
    if (n < 0 || n > 4294967295LL || nx <= 0 || ny <= 0 || !(pl->dx > 0.0) || !(pl->dy > 0.0) ||
        j0 < 0 || j1 > ny || j1 <= j0 || in->nfields < 0 || in->nfields > FIELDS_MAX ||
        (in->nfields > 0 && (!in->fields || !out->means)) ||
        (n > 0 && (!in->x || !in->y || !in->h || !in->m)) ||
        params->table_size < 8 || params->table_size > 8192 || params->table_size % 2 ||
        params->rank < 1 || params->rank > RANK_MAX || params->large_points < 1 ||
        params->large_points > 8 || !(params->large_support >= 0.0) ||
        !(params->coarse_support == 0.0 ||
          (params->coarse_support >= 2.0 && params->coarse_support <= 1e6)) ||
        params->kernel < 0 || params->kernel >= KERNEL_COUNT || threads > GAEPSI_THREADS_MAX)
        return GAEPSI_EINVAL;
    if (threads < 1) threads = 1;
    quad_init();

    plane P = {nx, ny, pl->xmin, pl->ymin, pl->dx, pl->dy, 1.0 / pl->dx, 1.0 / pl->dy,
               {0, 0, 0, 0, NULL, NULL}, params->large_points, params->large_support,
               params->exact != 0, params->kernel, tau_tab[params->kernel], (double)nx, (double)ny};
    int owned = 0;
    if (!P.exact && !table_get(P.kernel, params->table_size, params->rank, &P.T, &owned))
        return GAEPSI_ENOMEM;
    const target t = {out->mass, out->means, nx, j0, in->nfields};
    int code = raster_levels(&P, in, j0, j1,
                             params->coarse_support * kernel_coarse_factor(P.kernel), threads,
                             &t, &out->contributions);
    if (owned) table_free(&P.T);
    if (code == GAEPSI_OK) raster_means(&t, (j1 - j0) * nx, threads);   /* 4. */
    return code;
}

void gaepsi_raster_tile(int64_t *rows, int64_t *cols) { *rows = TILE_ROWS; *cols = TILE_COLS; }

double gaepsi_kernel_w(double q) { return kernel_w(q); }
double gaepsi_kernel_sigma(double s) { return kernel_sigma(s); }
double gaepsi_kernel_marginal_cdf(double u) { return kernel_marginal_cdf(u); }
double gaepsi_kernel_box(double u0, double u1, double v0, double v1)
{
    quad_init();
    return quad_box(KERNEL_CUBIC_SPLINE, u0, u1, v0, v1);
}
