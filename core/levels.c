/* Coarse levels: geometry and the prolongation (see levels.h). */
#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

#include "levels.h"
#include "quadrature.h"

/* STENCIL_DEN x the deviation of the right child's mass from M/2, from the seven stencil pixels'
 * masses, for the pixel at offset off in its stencil (3: centred; 0..2, 4..6 at the plane's
 * edges): the right half's integral of the sextic whose cell integrals are the seven pixels'
 * masses (exact rationals; each row sums to 0). */
#define STENCIL_DEN 2048.0
static const double STENCIL[STENCIL_W][STENCIL_W] = {
    {-595.0, 1384.0, -1619.0, 1384.0, -761.0, 240.0, -33.0},
    {-33.0, -364.0, 691.0, -464.0, 229.0, -68.0, 9.0},
    {9.0, -96.0, -175.0, 376.0, -149.0, 40.0, -5.0},
    {-5.0, 44.0, -201.0, 0.0, 201.0, -44.0, 5.0},
    {5.0, -40.0, 149.0, -376.0, 175.0, 96.0, -9.0},
    {-9.0, 68.0, -229.0, 464.0, -691.0, 364.0, 33.0},
    {33.0, -240.0, 761.0, -1384.0, 1619.0, -1384.0, 595.0},
};
#define STENCIL_MID (STENCIL_W / 2)

/* The first pixel of pixel c's stencil on an axis of n >= LEVEL_MIN pixels. */
static inline int64_t stencil_start(int64_t c, int64_t n)
{
    int64_t s = c - STENCIL_MID;
    if (s > n - STENCIL_W) s = n - STENCIL_W;
    return s > 0 ? s : 0;
}

/* The stencil sum D = sum_j k[j] p[j st] (the last pixel's mass times g), in order: the one
 * definition that stencil4 vectorises (the same operations, so the same bits). */
static inline double stencil_sum(const double *p, int64_t st, const double *k, double g)
{
    double D = k[0] * p[0] + k[1] * p[st];
    for (int j = 2; j < STENCIL_W - 1; j++) D = D + k[j] * p[j * st];
    return D + k[STENCIL_W - 1] * (p[(STENCIL_W - 1) * st] * g);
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
    *hi = stencil_start((fhi - 1) >> 1, ny_coarse) + STENCIL_W;
}

/* The right child of a pixel of mass p[off * st] from its stencil p[0], p[st], ..., p[4 st]; g:
 * 1, or 1 / the width of the stencil's last pixel where the plane's edge cuts it (its mass then
 * stands for a whole pixel's in the stencil). */
static inline double right_mass(const double *p, int64_t st, int off, double g)
{
    const double M = p[off * st], D = stencil_sum(p, st, STENCIL[off], g);
    double r = 0.5 * M + D * (1.0 / STENCIL_DEN);
    r = r > 0.0 ? r : 0.0;
    return r < M ? r : M;
}

/* A field sum's children (a: the stencil's sums, q: their means, NaN where the mass is 0) given
 * the children's masses ml, mr: split by the stencil, each held within [least, greatest mean] x
 * its mass. */
static inline void field_children(const double *a, const double *q, int64_t st, int off, double g,
                                  double ml, double mr, double *al, double *ar)
{
    const double A = a[off * st];
    double lo = INFINITY, hi = -INFINITY;
    for (int j = 0; j < STENCIL_W; j++) {
        const double v = q[j * st];         /* NaN (no mass) leaves them */
        lo = v < lo ? v : lo;
        hi = v > hi ? v : hi;
    }
    if (!(lo <= hi)) {                     /* no mass in the stencil: neither child has any */
        *al = *ar = 0.0;
        return;
    }
    const double D = stencil_sum(a, st, STENCIL[off], g);
    double r = 0.5 * A + D * (1.0 / STENCIL_DEN), l = A - r;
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
    return s + STENCIL_W - 1 == n - 1 && w < 1.0 ? 1.0 / w : 1.0;
}

/* The right child's mass of pixel c (of n, the last one w wide, g = cut_gain): right_mass, except
 * for a cut last pixel, whose left child is a whole half pixel: M g / 2 - D there. */
static inline double split_right_k(const double *p, int64_t st, int off, double g, int cut)
{
    if (!cut) return right_mass(p, st, off, g);
    const double M = p[off * st], D = stencil_sum(p, st, STENCIL[off], g);
    double l = 0.5 * (M * g) - D * (1.0 / STENCIL_DEN);
    l = l > 0.0 ? l : 0.0;
    l = l < M ? l : M;
    return M - l;
}

static inline double split_right(const double *p, int64_t st, int off, int64_t c, int64_t n,
                                 double w, double g)
{
    return split_right_k(p, st, off, g, c == n - 1 && w < 1.0);
}

/* The right (upper) child's mass of a pixel of mass M owned by o, whose stencil split gave r,
 * the children being the rectangles l and rr (x0, x1, y0, y1; plane pixels): none outside o's
 * support, all where the other child is outside it, else r unless r left a child empty; then
 * the two children's nearest points' Sigma share M. */
static inline double owned_right(const level_grid *C, int32_t o, double M, double r,
                                 const double *l, const double *rr)
{
    const double *d = C->disc + 4 * (size_t)o;
    const double tl = levels_near_t(d, l[0], l[1], l[2], l[3]), tr = levels_near_t(d, rr[0], rr[1], rr[2], rr[3]);
    if (!(tr < 1.0)) return 0.0;
    if (!(tl < 1.0)) return M;
    if (r > 0.0 && r < M) return r;
    const double vl = sigma_tau(C->tau, tl), vr = sigma_tau(C->tau, tr);
    return vl + vr > 0.0 ? M * (vr / (vl + vr)) : 0.5 * M;
}

#if defined(__AVX2__)
/* stencil_sum for four lanes: p[l], p[st + l], ..., p[6 st + l] with coefficients k and g, the
 * same operations in the same order (so the same bits). */
static inline __m256d stencil4(const double *p, int64_t st, const double *k, __m256d g)
{
    __m256d D = _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(k[0]), _mm256_loadu_pd(p)),
                              _mm256_mul_pd(_mm256_set1_pd(k[1]), _mm256_loadu_pd(p + st)));
    for (int j = 2; j < STENCIL_W - 1; j++)
        D = _mm256_add_pd(D, _mm256_mul_pd(_mm256_set1_pd(k[j]), _mm256_loadu_pd(p + j * st)));
    return _mm256_add_pd(D, _mm256_mul_pd(_mm256_set1_pd(k[STENCIL_W - 1]),
                                          _mm256_mul_pd(_mm256_loadu_pd(p + (STENCIL_W - 1) * st),
                                                        g)));
}

/* right_mass for four consecutive pixels with centred stencils and g = 1, lanes of p[0..3] (its
 * stencils p[-3..6]). */
static inline __m256d right4(const double *p, __m256d *M)
{
    *M = _mm256_loadu_pd(p);
    const __m256d D = stencil4(p - STENCIL_MID, 1, STENCIL[STENCIL_MID], _mm256_set1_pd(1.0));
    __m256d r = _mm256_add_pd(_mm256_mul_pd(_mm256_set1_pd(0.5), *M),
                              _mm256_mul_pd(D, _mm256_set1_pd(1.0 / STENCIL_DEN)));
    r = _mm256_max_pd(r, _mm256_setzero_pd());          /* r > 0 ? r : 0 */
    return _mm256_min_pd(r, *M);                        /* r < M ? r : M */
}

/* Four pixels p[0..3] split into their children out[0..7] (left, right, left, right, ...). */
static inline void split4_interleaved(const double *p, double *out)
{
    __m256d M, r = right4(p, &M), l = _mm256_sub_pd(M, r);
    __m256d lo = _mm256_unpacklo_pd(l, r), hi = _mm256_unpackhi_pd(l, r);
    _mm256_storeu_pd(out, _mm256_permute2f128_pd(lo, hi, 0x20));
    _mm256_storeu_pd(out + 4, _mm256_permute2f128_pd(lo, hi, 0x31));
}
#endif

/* Row p of coarse, split along x for its columns [c0, c1): the finer level's columns 2 c0 ..
 * min(2 c1, fnx) - 1 (fnx: its width), at index (column - 2 c0) of xm (mass), xa[k] (field sums)
 * and xq[k] (their means). q: scratch of coarse->nx (the stencil pixels' means, by column). */
static void refine_row(const level_grid *C, int64_t p, int64_t fnx, int64_t c0, int64_t c1,
                       double *xm, double **xa, double **xq, double *q)
{
    const int64_t n = C->nx, nf = C->nfields, b = 2 * c0;
    const int64_t e = 2 * c1 < fnx ? 2 * c1 : fnx;          /* fine columns b .. e - 1 */
    const double *m = C->mass + levels_grid_row(C, p);
    xm -= b;                                                  /* indexed by fine column */
    for (int64_t c = c0; c < c1; c++) {
#if defined(__AVX2__)
        /* centred stencils of whole pixels (the last, maybe cut, pixel outside them): four at
         * a time, the same operations */
        for (; c >= STENCIL_MID && c + 3 + STENCIL_MID <= n - 2 && c + 4 <= c1; c += 4)
            split4_interleaved(m + c, xm + 2 * c);
        if (c >= c1) break;
#endif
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
    if (C->own) {                                             /* owners: levels.h */
        const int32_t *own = C->own + levels_grid_row(C, p);
        const double sc = C->scale, sf = 0.5 * sc, y0 = (double)p * sc, y1 = y0 + sc;
        for (int64_t c = c0; c < c1; c++) {
            const int32_t o = own[c];
            if (o < 0 || 2 * c + 1 >= fnx || (c == n - 1 && C->wx < 1.0)) continue;
            const double x = (double)(2 * c) * sf;
            const double l[4] = {x, x + sf, y0, y1}, rr[4] = {x + sf, x + sc, y0, y1};
            const double r = owned_right(C, o, m[c], xm[2 * c + 1], l, rr);
            xm[2 * c] = m[c] - r;
            xm[2 * c + 1] = r;
        }
    }
    if (!nf) return;
    const int64_t q0 = stencil_start(c0, n), q1 = stencil_start(c1 - 1, n) + STENCIL_W;
    for (int k = 0; k < nf; k++) {
        const double *a = C->acc[k] + levels_grid_row(C, p);
        double *fa = xa[k] - b, *fq = xq[k] - b;
        for (int64_t c = q0; c < q1; c++) q[c] = mean_or_nan(a[c], m[c]);
        for (int64_t c = c0; c < c1; c++) {
            const int64_t s = stencil_start(c, n);
            if (2 * c + 1 >= fnx) {
                fa[2 * c] = a[c];
                continue;
            }
            field_children(a + s, q + s, 1, (int)(c - s), cut_gain(s, n, C->wx), xm[2 * c],
                           xm[2 * c + 1], &fa[2 * c], &fa[2 * c + 1]);
        }
        for (int64_t i = b; i < e; i++) fq[i] = mean_or_nan(fa[i], xm[i]);
    }
}

/* The right children's masses RM[i] of the fnx pixels i of a coarse row split along y: pixel i's
 * stencil is xm[i], xm[fnx + i], ..., xm[6 fnx + i], the row at offset off in it (split_right;
 * cut: the row is the plane's cut last one). */
static void split_columns(const double *xm, int64_t fnx, int off, double g, int cut, double *RM)
{
    int64_t i = 0;
#if defined(__AVX2__)
    const __m256d vg = _mm256_set1_pd(g), half = _mm256_set1_pd(0.5),
                  iden = _mm256_set1_pd(1.0 / STENCIL_DEN), zero = _mm256_setzero_pd();
    for (; i + 4 <= fnx; i += 4) {
        const __m256d M = _mm256_loadu_pd(xm + i + off * fnx);
        const __m256d D = stencil4(xm + i, fnx, STENCIL[off], vg);
        if (!cut) {
            __m256d r = _mm256_add_pd(_mm256_mul_pd(half, M), _mm256_mul_pd(D, iden));
            r = _mm256_min_pd(_mm256_max_pd(r, zero), M);
            _mm256_storeu_pd(RM + i, r);
        } else {
            __m256d l = _mm256_sub_pd(_mm256_mul_pd(half, _mm256_mul_pd(M, vg)),
                                      _mm256_mul_pd(D, iden));
            l = _mm256_min_pd(_mm256_max_pd(l, zero), M);
            _mm256_storeu_pd(RM + i, _mm256_sub_pd(M, l));
        }
    }
#endif
    for (; i < fnx; i++) RM[i] = split_right_k(xm + i, fnx, off, g, cut);
}

/* fm[i] = the right (right = 1) or left child of M[i]: RM[i] or M[i] - RM[i]. */
static void put_child(double *fm, const double *M, const double *RM, int64_t n, int right)
{
    int64_t i = 0;
#if defined(__AVX2__)
    for (; i + 4 <= n; i += 4) {
        __m256d r = _mm256_loadu_pd(RM + i);
        if (!right) r = _mm256_sub_pd(_mm256_loadu_pd(M + i), r);
        _mm256_storeu_pd(fm + i, r);
    }
#endif
    for (; i < n; i++) fm[i] = right ? RM[i] : M[i] - RM[i];
}

/* A field's children sums (field_children) written to its fine row fa for the n
 * pixels from i0: a, mq the stencil's sums and means (row stride fnx), M the row's masses, RM
 * their right children. */
static void field_rows(const double *a, const double *mq, const double *M, const double *RM,
                       int64_t fnx, int64_t i0, int64_t n, int off, double g, int right, double *fa)
{
    int64_t i = i0;
    const int64_t end = i0 + n;
#if defined(__AVX2__)
    const __m256d vg = _mm256_set1_pd(g), half = _mm256_set1_pd(0.5),
                  iden = _mm256_set1_pd(1.0 / STENCIL_DEN);
    for (; i + 4 <= end; i += 4) {
        __m256d lo = _mm256_set1_pd(INFINITY), hi = _mm256_set1_pd(-INFINITY);
        for (int j = 0; j < STENCIL_W; j++) {
            const __m256d v = _mm256_loadu_pd(mq + j * fnx + i);
            lo = _mm256_min_pd(v, lo);          /* v < lo ? v : lo (NaN v: lo) */
            hi = _mm256_max_pd(v, hi);
        }
        const __m256d has = _mm256_cmp_pd(lo, hi, _CMP_LE_OQ);
        const __m256d A = _mm256_loadu_pd(a + i + off * fnx);
        const __m256d D = stencil4(a + i, fnx, STENCIL[off], vg);
        __m256d r = _mm256_add_pd(_mm256_mul_pd(half, A), _mm256_mul_pd(D, iden)), v;
        if (right) {
            const __m256d mr = _mm256_loadu_pd(RM + i);
            v = _mm256_min_pd(_mm256_max_pd(r, _mm256_mul_pd(lo, mr)), _mm256_mul_pd(hi, mr));
        } else {
            const __m256d ml = _mm256_sub_pd(_mm256_loadu_pd(M + i), _mm256_loadu_pd(RM + i));
            v = _mm256_sub_pd(A, r);
            v = _mm256_min_pd(_mm256_max_pd(v, _mm256_mul_pd(lo, ml)), _mm256_mul_pd(hi, ml));
        }
        v = _mm256_and_pd(v, has);              /* no mass in the stencil: 0 */
        _mm256_storeu_pd(fa + (i - i0), v);
    }
#endif
    for (; i < end; i++) {
        double al, ar;
        field_children(a + i, mq + i, fnx, off, g, M[i] - RM[i], RM[i], &al, &ar);
        fa[i - i0] = right ? ar : al;
    }
}

/* Owners (levels.h) of the y-split of coarse row c: the lw half pixels M[i] of fine columns b + i,
 * their upper children RM[i]. */
static void owned_rows(const level_grid *C, int64_t c, int64_t b, int64_t lw, const double *M,
                       double *RM)
{
    const int32_t *own = C->own + levels_grid_row(C, c);
    const double sc = C->scale, sf = 0.5 * sc, y = (double)(2 * c) * sf;
    for (int64_t i = 0; i < lw; i++) {
        const int32_t o = own[(b + i) >> 1];
        if (o < 0) continue;
        const double x = (double)(b + i) * sf;
        const double l[4] = {x, x + sf, y, y + sf}, rr[4] = {x, x + sf, y + sf, y + sc};
        RM[i] = owned_right(C, o, M[i], RM[i], l, rr);
    }
}

#define BLOCK_ROWS 32     /* finer rows per block of work */

int prolong_scratch_alloc(prolong_scratch *s, const level_grid *C, int64_t width)
{
    const int nf = C->nfields;
    s->width = width + 2;                     /* a range's coarse columns may add one each side */
    s->rows = BLOCK_ROWS / 2 + STENCIL_W + 1;
    s->X = malloc(sizeof(double) * (size_t)(s->rows * s->width) * (size_t)(1 + 2 * nf));
    s->q = malloc(sizeof(double) * (size_t)(nf ? C->nx : 1));
    s->RM = malloc(sizeof(double) * (size_t)s->width);
    return s->X && s->q && s->RM;
}

void prolong_scratch_free(prolong_scratch *s)
{
    free(s->X);
    free(s->q);
    free(s->RM);
    s->X = s->q = s->RM = NULL;
}

void prolong_rect(const level_grid *C, const level_grid *F, int64_t r0, int64_t r1, int64_t f0,
                  int64_t f1, prolong_scratch *s)
{
    const int nf = C->nfields;
    const int64_t c0 = f0 >> 1, c1 = ((f1 - 1) >> 1) + 1;
    const int64_t b = 2 * c0, lw = (2 * c1 < F->nx ? 2 * c1 : F->nx) - b;   /* local columns */
    const int64_t i0 = f0 - b, n = f1 - f0;                                 /* the rect's */
    const size_t plane = (size_t)s->rows * (size_t)lw;
    double *X = s->X, *xa[64], *xq[64];
    for (int k = 0; k < nf; k++) {
        xa[k] = X + plane * (size_t)(1 + k);
        xq[k] = X + plane * (size_t)(1 + nf + k);
    }
    for (int64_t ra = r0; ra < r1; ra += BLOCK_ROWS) {
        const int64_t rb = ra + BLOCK_ROWS < r1 ? ra + BLOCK_ROWS : r1;
        const int64_t p0 = stencil_start(ra >> 1, C->ny);
        const int64_t p1 = stencil_start((rb - 1) >> 1, C->ny) + STENCIL_W;
        for (int64_t p = p0; p < p1; p++) {
            double *pa[64], *pq[64];
            for (int k = 0; k < nf; k++) {
                pa[k] = xa[k] + (size_t)(p - p0) * lw;
                pq[k] = xq[k] + (size_t)(p - p0) * lw;
            }
            refine_row(C, p, F->nx, c0, c1, X + (size_t)(p - p0) * lw, pa, pq, s->q);
        }
        int64_t have = -1;                     /* the coarse row whose splits RM holds */
        for (int64_t r = ra; r < rb; r++) {
            const int64_t c = r >> 1, st = stencil_start(c, C->ny);
            const int off = (int)(c - st), single = 2 * c + 1 >= F->ny, right = (int)(r & 1);
            const double *xm = X + (size_t)(st - p0) * lw;
            const double g = cut_gain(st, C->ny, C->wy);
            const int cut = c == C->ny - 1 && C->wy < 1.0;
            double *fm = F->mass + levels_grid_row(F, r) + f0;
            if (single) {                      /* the plane's last row, a coarse row's only child */
                const double *src = xm + off * lw + i0;
                memcpy(fm, src, sizeof(double) * (size_t)n);
                for (int k = 0; k < nf; k++) {
                    const double *a = xa[k] + (size_t)(st - p0) * lw + off * lw + i0;
                    double *fa = F->acc[k] + levels_grid_row(F, r) + f0;
                    memcpy(fa, a, sizeof(double) * (size_t)n);
                }
                continue;
            }
            if (have != c) {                   /* both children rows of c share its splits */
                split_columns(xm, lw, off, g, cut, s->RM);
                if (C->own && !cut) owned_rows(C, c, b, lw, xm + off * lw, s->RM);
                have = c;
            }
            put_child(fm, xm + off * lw + i0, s->RM + i0, n, right);
            for (int k = 0; k < nf; k++)
                field_rows(xa[k] + (size_t)(st - p0) * lw, xq[k] + (size_t)(st - p0) * lw,
                           xm + off * lw, s->RM, lw, i0, n, off, g, right,
                           F->acc[k] + levels_grid_row(F, r) + f0);
        }
    }
}
