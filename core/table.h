/* The factored summed-area table of a projected kernel (eigen-expansion), and its evaluation.
 *
 * C(a, b) = fraction of the kernel in cell (a, b) of an N x N grid over [-1, 1]^2 (units of h; by
 * quadrature, quad_box). C is symmetric, and even in each index separately (the kernel is
 * radial), so its eigenvectors are even and come from the quadrant u, v >= 0 alone. With its R
 * eigenpairs of largest |lambda|, C ~ sum_r lambda_r e_r e_r^T, the fraction of the kernel with
 * u' < u and v' < v is
 *     F_R(u, v) = sum_r lambda_r E_r(u) E_r(v),   E_r(u) = sum of e_r over the cells below u
 *                                                   (linear within a cell),
 * and the weight of the pixel [u0, u1] x [v0, v1] is its mixed difference
 *     w = sum_r lambda_r (E_r(u1) - E_r(u0)) (E_r(v1) - E_r(v0)):
 * R multiply-adds per pixel from a particle's column factors (E_r differences at its pixel columns)
 * and row factors. At full rank this is the full summed-area table; the error of each rank and
 * size is measured in docs/accuracy.md. The truncation leaves weights slightly negative near the
 * kernel's rim (docs/accuracy.md, "Renormalisation"): a pixel the support misses takes 0, one it
 * meets at least a floor (rim_floor1: a fraction of its rank-1 term, > 0), and each particle is
 * renormalised by the sum S of its weights over the plane, so its deposited mass is exact.
 *
 * Layout: E[2 k RP + r] = E_r at corner k and E[2 k RP + RP + r] = E_r(k+1) - E_r(k), the slope
 * in cell k (one fused multiply-add interpolates), for corners k = 0..N (slope 0 at N, so that a
 * coordinate clamped to 1 reads E(N) without a branch) and r < RP = R rounded up to 4 (padding 0);
 * lam[r] likewise.
 *
 * table.c builds the tables (quadrature of the cells, subspace iteration, cache); the inline
 * evaluators below (edge values, column and row factors, clamped weights) are what the raster
 * schemes run per particle. Not part of the cffi interface.
 */
#ifndef GAEPSI_TABLE_H
#define GAEPSI_TABLE_H
#include <string.h>
#include <math.h>
#if defined(__AVX2__)
#include <immintrin.h>
#endif
#include "common.h"
#include "quadrature.h"

#define RANK_MAX 16
#define RANK_PAD(R) (((R) + 3) & ~3)
typedef struct { int kernel, size, rank, rp; double *E, *lam; } sep_table;

/* The table (kernel, N, R), cached for the process (tables in use are never freed). With every
 * slot taken, *owned = 1 and the caller frees the uncached table (table_free) after the call.
 * Returns 0 when out of memory. */
GAEPSI_HIDDEN int table_get(int kernel, int N, int R, sep_table *out, int *owned);
GAEPSI_HIDDEN void table_free(sep_table *T);

/* E at the pixel edges first, first+1, ..., first+ncorner-1 of one axis, each edge taken no
 * further than emax (the plane's edge: a coarse level's last pixel may be cut by it; u = (edge -
 * p) * ih in units of h, clamped to [-1, 1], linear within its cell): Ec[c RP + r], for ncorner rounded up
 * to 4 (the extra edges are valid; callers ignore them). An edge's values depend only on the
 * edge, never on the range asked for. RP is a constant in each instance (table_range below). */
static inline __attribute__((always_inline)) void
sep_corners_k(const double *restrict E, int N, const int RP, int64_t first, int64_t ncorner,
              double emax, double p, double ih, double *restrict Ec)
{
#if defined(__AVX2__)
    const __m256d one = _mm256_set1_pd(1.0), half = _mm256_set1_pd(0.5 * N),
                  top = _mm256_set1_pd((double)N), zero = _mm256_setzero_pd(),
                  step = _mm256_set_pd(3.0, 2.0, 1.0, 0.0), vp = _mm256_set1_pd(p),
                  vi = _mm256_set1_pd(ih), ve = _mm256_set1_pd(emax);
    for (int64_t c = 0; c < ncorner; c += 4) {
        __m256d e = _mm256_min_pd(_mm256_add_pd(_mm256_set1_pd((double)(first + c)), step), ve);
        __m256d a = _mm256_mul_pd(_mm256_add_pd(_mm256_mul_pd(_mm256_sub_pd(e, vp), vi), one),
                                  half);
        a = _mm256_min_pd(_mm256_max_pd(a, zero), top);
        __m128i k = _mm256_cvttpd_epi32(a);
        __m256d fr = _mm256_sub_pd(a, _mm256_cvtepi32_pd(k));
        int off[4];
        double fs[4];
        _mm_storeu_si128((__m128i *)off, _mm_mullo_epi32(k, _mm_set1_epi32(2 * RP)));
        _mm256_storeu_pd(fs, fr);
        for (int l = 0; l < 4; l++) {
            const double *row = E + off[l];
            const __m256d f = _mm256_broadcast_sd(fs + l);
            for (int r = 0; r < RP; r += 4)
                _mm256_storeu_pd(Ec + (c + l) * RP + r,
                                 _mm256_fmadd_pd(f, _mm256_loadu_pd(row + RP + r),
                                                 _mm256_loadu_pd(row + r)));
        }
    }
#else
    int64_t padded = (ncorner + 3) & ~(int64_t)3;
    for (int64_t c = 0; c < padded; c++) {
        double e = (double)(first + c) < emax ? (double)(first + c) : emax;
        double a = ((e - p) * ih + 1.0) * (0.5 * N);
        a = a > 0.0 ? a : 0.0;
        a = a < (double)N ? a : (double)N;
        int k = (int)a;
        double f = a - k;
        const double *e0 = E + (size_t)k * 2 * RP;
        for (int r = 0; r < RP; r++) Ec[c * RP + r] = fma(f, e0[RP + r], e0[r]);
    }
#endif
}

#if defined(__AVX2__)
/* Four columns' factors from the edge values of their five edges (e: edge 0, factor r; stride:
 * doubles from one edge to the next), transposed: out[q] = factor r + q of the four columns. */
static inline __attribute__((always_inline)) void
column_block(const double *e, const int stride, __m256d out[4])
{
#define EC(q) _mm256_loadu_pd(e + (q) * stride)
    __m256d d0 = _mm256_sub_pd(EC(1), EC(0)), d1 = _mm256_sub_pd(EC(2), EC(1));
    __m256d d2 = _mm256_sub_pd(EC(3), EC(2)), d3 = _mm256_sub_pd(EC(4), EC(3));
#undef EC
    __m256d t0 = _mm256_unpacklo_pd(d0, d1), t1 = _mm256_unpackhi_pd(d0, d1);
    __m256d t2 = _mm256_unpacklo_pd(d2, d3), t3 = _mm256_unpackhi_pd(d2, d3);
    out[0] = _mm256_permute2f128_pd(t0, t2, 0x20);
    out[1] = _mm256_permute2f128_pd(t1, t3, 0x20);
    out[2] = _mm256_permute2f128_pd(t0, t2, 0x31);
    out[3] = _mm256_permute2f128_pd(t1, t3, 0x31);
}
#endif

/* Column factors of pixel columns col0 .. col0+ncol-1, transposed for the weights:
 * At[r lda + c] = E_r(right edge of c) - E_r(left edge of c), r < RP; columns ncol..lda-1 (lda =
 * ncol rounded up to 4) are 0. Ec: scratch of (lda + 1) RP. */
static inline __attribute__((always_inline)) void
sep_columns(const sep_table *T, const int RP, int64_t col0, int64_t ncol, double emax, double px,
            double ihx, double *restrict At, int64_t lda, double *restrict Ec)
{
    sep_corners_k(T->E, T->size, RP, col0, ncol + 1, emax, px, ihx, Ec);
    for (int64_t c = ncol + 1; c <= lda; c++)       /* padding columns: zero width */
        memcpy(Ec + c * RP, Ec + ncol * RP, sizeof(double) * RP);
#if defined(__AVX2__)
    for (int64_t c = 0; c < lda; c += 4)
        for (int r = 0; r < RP; r += 4) {           /* 4 columns x 4 factors */
            __m256d blk[4];
            column_block(Ec + c * RP + r, RP, blk);
            for (int q = 0; q < 4; q++) _mm256_storeu_pd(At + (r + q) * lda + c, blk[q]);
        }
#else
    for (int64_t c = 0; c < lda; c++)
        for (int r = 0; r < RP; r++) At[r * lda + c] = Ec[(c + 1) * RP + r] - Ec[c * RP + r];
#endif
}

/* Row factors of pixel rows row0 .. row0+nrow-1: B[j RP + r] = lam_r (E_r(v_{j+1}) - E_r(v_j)).
 * Ec: scratch of (nrow + 1) RP. */
static inline __attribute__((always_inline)) void
sep_rows(const sep_table *T, const int RP, int64_t row0, int64_t nrow, double emax, double py,
         double ihy, double *restrict B, double *restrict Ec)
{
    sep_corners_k(T->E, T->size, RP, row0, nrow + 1, emax, py, ihy, Ec);
#if defined(__AVX2__)
    for (int r = 0; r < RP; r += 4) {
        const __m256d lam = _mm256_loadu_pd(T->lam + r);
        __m256d lo = _mm256_loadu_pd(Ec + r);
        for (int64_t j = 0; j < nrow; j++) {
            __m256d hi = _mm256_loadu_pd(Ec + (j + 1) * RP + r);
            _mm256_storeu_pd(B + j * RP + r, _mm256_mul_pd(lam, _mm256_sub_pd(hi, lo)));
            lo = hi;
        }
    }
#else
    for (int64_t j = 0; j < nrow; j++)
        for (int r = 0; r < RP; r++)
            B[j * RP + r] = T->lam[r] * (Ec[(j + 1) * RP + r] - Ec[j * RP + r]);
#endif
}

/* Weights of nrow pixel rows: w[j ldw + c] = sum_r B[j RP + r] At[r lda + c] under g (rim_apply:
 * 0 outside the support, at least rim_floor1 inside it), c < lda (r in order, by fused
 * multiply-adds: the vector and scalar paths give the same bits); ldw = 0 overwrites one row.
 * S[4] accumulates the weights lane by lane (lane = column mod 4): each row's blocks are summed in
 * order, then added to S, rows in order; the same order wherever a particle's sum is computed. R
 * and RP are constants in each instance (table_range below). */
/* The support's footprint on a particle's pixels (issue 28: no lit pixel outside the support,
 * none empty inside it; every table particle, on the plane and on the coarse levels): pixel
 * (row j, column c) meets the open disc of the support (an ellipse in pixels where dx != dy) when
 * u2[c] + v2[j] < 1, the squared offsets (units of h) of its nearest point along each axis, from
 * absolute positions (so that a pixel's test never depends on the range asked for); the weights
 * of the others are 0, those inside at least their floor (rim_floor1). With ranges, row j's
 * columns lo[j] .. hi[j] hold every pixel it meets (a column wider each side than the disc's
 * chord: sep_weights_k skips the blocks beyond; lo > hi: none). ah: the Gauss scheme's floor
 * (rim_floor, its own rows: gauss_rim). */
#define RIM_ROWS 64
#define RIM_RANGES 32     /* columns above which the general path skips blocks by row ranges */

typedef struct {
    double px, py, ihx, ihy, xe, ye;   /* the particle's footprint (raster_render.h: footprint) */
    int64_t c0, r0;                    /* first column and row */
    const double *tau;                 /* the kernel's tabulated Sigma(sqrt(tau)) */
    const double *u2;                  /* columns c0 ..: ncol rounded up to 4 (2 beyond ncol) */
    int ranges;                        /* lo, hi set (else every block is computed) */
    double lo[RIM_ROWS], hi[RIM_ROWS];  /* whole numbers, relative to c0 */
    double v2[RIM_ROWS], ah[RIM_ROWS]; /* row j: squared offset (units of h) of its nearest point,
                                          its height in units of h (Gauss) */
} rim_rows;

/* The squared offsets (units of h) of the nearest points of n pixels of one axis from first (the
 * last one cut at the plane's edge e) to p: d2[0 .. n rounded up to 4), 2 beyond n. */
static inline void rim_offsets(double *restrict d2, double p, double ih, double e, int64_t first,
                               int64_t n)
{
    int64_t c = 0;
#if defined(__AVX2__)
    const __m256d vp = _mm256_set1_pd(p), vi = _mm256_set1_pd(ih), ve = _mm256_set1_pd(e),
                  one = _mm256_set1_pd(1.0), step = _mm256_set_pd(3.0, 2.0, 1.0, 0.0);
    for (; c + 4 <= n; c += 4) {         /* the same operations lane by lane */
        const __m256d x0 = _mm256_add_pd(_mm256_set1_pd((double)(first + c)), step);
        __m256d x1 = _mm256_add_pd(x0, one);
        x1 = _mm256_blendv_pd(ve, x1, _mm256_cmp_pd(x1, ve, _CMP_LT_OQ));
        __m256d nx = _mm256_blendv_pd(vp, x0, _mm256_cmp_pd(vp, x0, _CMP_LT_OQ));
        nx = _mm256_blendv_pd(nx, x1, _mm256_cmp_pd(vp, x1, _CMP_GT_OQ));
        const __m256d u = _mm256_mul_pd(_mm256_sub_pd(nx, vp), vi);
        _mm256_storeu_pd(d2 + c, _mm256_mul_pd(u, u));
    }
#endif
    for (; c < n; c++) {
        const double x0 = (double)(first + c), x1 = x0 + 1.0 < e ? x0 + 1.0 : e;
        const double nx = p < x0 ? x0 : p > x1 ? x1 : p, u = (nx - p) * ih;
        d2[c] = u * u;
    }
    for (c = n; c < ((n + 3) & ~(int64_t)3); c++) d2[c] = 2.0;
}

/* rim_rows of the columns u2 (rim_offsets from c0, ncol of them) and nrow <= RIM_ROWS rows from
 * r0; ranges: their lo, hi too. */
static inline void rim_rows_make(rim_rows *g, double px, double py, double ihx, double ihy,
                                 double xe, double ye, int64_t c0, int64_t ncol, int64_t r0,
                                 int64_t nrow, const double *tau, const double *u2, int ranges)
{
    g->px = px; g->py = py; g->ihx = ihx; g->ihy = ihy; g->xe = xe; g->ye = ye;
    g->c0 = c0; g->r0 = r0; g->tau = tau; g->u2 = u2; g->ranges = ranges;
    rim_offsets(g->v2, py, ihy, ye, r0, nrow);
    if (!ranges) return;
    const double hxp = 1.0 / ihx, nc = (double)ncol, fc0 = (double)c0;
    for (int64_t j = 0; j < nrow; j++) {
        const double t2 = g->v2[j];
        g->lo[j] = nc;
        g->hi[j] = -1.0;
        if (!(t2 < 1.0)) continue;
        const double hc = sqrt(1.0 - t2) * hxp;
        /* columns c with c < px + hc and c + 1 > px - hc, one more each side (rounding) */
        double a = px - hc, b = px + hc;
        if (!(a < px)) a = nextafter(px, -INFINITY);   /* a support below the position's */
        if (!(b > px)) b = nextafter(px, INFINITY);    /* rounding reaches both sides of it */
        a = floor(a) - 1.0 - fc0;
        b = ceil(b) - fc0;
        g->lo[j] = a > 0.0 ? a : 0.0;                  /* whole numbers, compared with columns */
        g->hi[j] = b < nc - 1.0 ? b : nc - 1.0;
    }
}

/* The floor of a table weight inside the support (issue 28): a pixel that meets the support keeps
 * at least RIM_FLOOR times its rank-1 term a1 = lambda_1 (E_1(u1) - E_1(u0)) (E_1(v1) - E_1(v0)),
 * which is > 0 on every pixel that meets the support (E_1, the Perron vector of the cell matrix,
 * rises on every cell of [-1, 1]) and ~ the product of the kernel's marginals: where the
 * truncated sum falls to or below it, near the rim, the pixel is neither empty nor far below its
 * neighbours on a log scale. One multiply and a max per pixel (bench/log_accuracy_bench.py). */
#define RIM_FLOOR (1.0 / 64.0)

static inline double rim_floor1(double a, double a1)
{
    const double f = RIM_FLOOR * a1;
    return a > f ? a : f;
}

#if defined(__AVX2__)
/* rim_floor1 lane by lane (the same bits). */
static inline __attribute__((always_inline)) __m256d rim_floor1_4(__m256d a, __m256d a1)
{
    return _mm256_max_pd(a, _mm256_mul_pd(_mm256_set1_pd(RIM_FLOOR), a1));   /* a > f ? a : f */
}
#endif

/* The floor of pixel (row j, column c), relative to the first of g (rim_rows_make's rows; the
 * Gauss scheme's own, gauss_rim, sets v2 and ah for its row first). */
static inline double rim_floor(const rim_rows *g, int64_t j, int64_t c)
{
    const double x0 = (double)(g->c0 + c), x1 = x0 + 1.0 < g->xe ? x0 + 1.0 : g->xe;
    const double nx = g->px < x0 ? x0 : g->px > x1 ? x1 : g->px, u = (nx - g->px) * g->ihx;
    const double t = u * u + g->v2[j], s = sigma_tau(g->tau, t);
    return 0.25 * s * (((x1 - x0) * g->ihx) * g->ah[j]);
}

#if defined(__AVX2__)
/* a (the truncated weights of columns c .. c + 3 of row j; a1: their rank-1 terms) under g:
 * max(a, RIM_FLOOR a1) where the pixel meets the support, else +0. */
static inline __attribute__((always_inline)) __m256d
rim_apply4(__m256d a, __m256d a1, const rim_rows *g, int64_t j, int64_t c)
{
    const __m256d t = _mm256_add_pd(_mm256_loadu_pd(g->u2 + c), _mm256_broadcast_sd(g->v2 + j));
    return _mm256_and_pd(rim_floor1_4(a, a1), _mm256_cmp_pd(t, _mm256_set1_pd(1.0), _CMP_LT_OQ));
}
#endif

static inline double rim_apply(double a, double a1, const rim_rows *g, int64_t j, int64_t c)
{
    return g->u2[c] + g->v2[j] < 1.0 ? rim_floor1(a, a1) : 0.0;
}

static inline __attribute__((always_inline)) void
sep_weights_k(const double *restrict At, int64_t lda, const int R, const int RP,
              const double *restrict B, int64_t nrow, double *restrict w, int64_t ldw,
              double *restrict S, const rim_rows *g)
{
#if defined(__AVX2__)
    const __m256d zero = _mm256_setzero_pd();
    __m256d s4 = _mm256_loadu_pd(S);
    for (int64_t j = 0; j < nrow; j++) {
        const double *b = B + j * RP;
        double *wr = w + j * ldw;
        __m256d rs = zero, bs[RANK_MAX];
        for (int r = 0; r < R; r++) bs[r] = _mm256_broadcast_sd(b + r);
        /* blocks wholly outside the row's range are +0 (adding them to the sum changes no
         * bit, and rim_apply4 would give +0 there too) */
        const int in = !g->ranges || g->lo[j] <= g->hi[j];
        const int64_t ga = !g->ranges ? 0 : in ? ((int64_t)g->lo[j] & ~(int64_t)3) : lda;
        const int64_t gb = !g->ranges ? lda : in ? ((int64_t)g->hi[j] & ~(int64_t)3) + 4 : lda;
        for (int64_t c = 0; c < ga; c += 4) _mm256_storeu_pd(wr + c, zero);
        for (int64_t c = gb; c < lda; c += 4) _mm256_storeu_pd(wr + c, zero);
        for (int64_t c = ga; c < gb; c += 4) {
            const __m256d a1 = _mm256_mul_pd(bs[0], _mm256_loadu_pd(At + c));
            __m256d a0 = a1;
            for (int r = 1; r < R; r++)
                a0 = _mm256_fmadd_pd(bs[r], _mm256_loadu_pd(At + r * lda + c), a0);
            a0 = rim_apply4(a0, a1, g, j, c);
            _mm256_storeu_pd(wr + c, a0);
            rs = _mm256_add_pd(rs, a0);
        }
        s4 = _mm256_add_pd(s4, rs);
    }
    _mm256_storeu_pd(S, s4);
#else
    for (int64_t j = 0; j < nrow; j++) {
        const double *b = B + j * RP;
        double *wr = w + j * ldw, rs[4] = {0.0, 0.0, 0.0, 0.0};
        for (int64_t c = 0; c < lda; c++) {
            const double a1 = b[0] * At[c];
            double acc = a1;
            for (int r = 1; r < R; r++) acc = fma(b[r], At[r * lda + c], acc);
            wr[c] = rim_apply(acc, a1, g, j, c);
            rs[c & 3] += wr[c];
        }
        for (int l = 0; l < 4; l++) S[l] += rs[l];
    }
#endif
}

static inline double sep_total(const double *S) { return (S[0] + S[1]) + (S[2] + S[3]); }
#endif
