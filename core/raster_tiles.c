/* SPH rasterisation of one plane (or a coarse level) onto a window of its rows and columns, in tiles (see
 * raster_tiles.h; the render of one tile: raster_render.c).
 *
 * Layout of the work (raster_plane):
 *   1. raster_prepass, tile counts (parallel over contiguous chunks of particles; four at a time
 *      where they are unclipped inside one tile): each particle's checks (GAEPSI_EINPUT), its
 *      footprint in the whole plane, scheme and normalisation -> wm[i] = m_i * scale_i (0 when
 *      it misses the window; m_i for a table particle wholly inside one tile, normalised in the
 *      render), its tile and footprint code, and the number of particles per tile;
 *   2. raster_bin (same chunks, order-preserving): copies of the particles into tiles of the
 *      window (entry: position, h, wm, index, code);
 *   3. render_tile (raster_render.c; parallel over tiles, each thread owns its tiles' pixels, starts them
 *      as zeros or as the next coarser level's prolongation (levels.h), and renders them): every
 *      pixel receives its contributions in particle order; no per-thread image copy;
 *   4. (raster.c) means = accumulated m*A*w / mass (NaN where mass = 0).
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
#include "levels.h"
#include "pool.h"
#include "raster_tiles.h"

typedef struct { int64_t r0, r1, c0, c1; } tile_span;   /* inclusive tile rows/columns */

/* A window of a plane: rows [j0, j1) x columns [i0, i1). */
typedef struct { int64_t j0, j1, i0, i1; } window;

/* The tiles of window w that footprint f touches (0 when none). */
static int footprint_tiles(const footprint *f, const window *w, tile_span *t)
{
    int64_t ra = f->k0 > w->j0 ? f->k0 : w->j0, rb = f->k1 < w->j1 - 1 ? f->k1 : w->j1 - 1;
    int64_t ca = f->i0 > w->i0 ? f->i0 : w->i0, cb = f->i1 < w->i1 - 1 ? f->i1 : w->i1 - 1;
    if (rb < ra || cb < ca) return 0;
    t->r0 = (ra - w->j0) / TILE_ROWS;
    t->r1 = (rb - w->j0) / TILE_ROWS;
    t->c0 = (ca - w->i0) / TILE_COLS;
    t->c1 = (cb - w->i0) / TILE_COLS;
    return 1;
}

/* Whether footprint f (touching tiles t) lies wholly inside one tile of window w: then its table
 * weights are computed once, in the render, and normalised there. */
static inline int single_tile(const footprint *f, const tile_span *t, const window *w)
{
    return t->r0 == t->r1 && t->c0 == t->c1 && f->k0 >= w->j0 && f->k1 < w->j1 &&
           f->i0 >= w->i0 && f->i1 < w->i1;
}

/* The work of one call, shared by its steps: the plane, the particles and the window w of the
 * plane's rows and columns; ntc tile columns, ntiles tiles; fast4: prepass4 may run. The prepass
 * writes wm, tile and code (one per particle) and each chunk's counts per tile in cnt (nchunks x
 * ntiles), which become its fill offsets; the binning fills list, tile k's entries being
 * list[start[k] .. start[k+1]). */
typedef struct {
    const plane *P;
    const gaepsi_particles *in;
    const level_grid *coarse;   /* the next coarser level (NULL: none): its prolongation is each */
    level_grid fine;            /* tile's start instead of zeros; fine: the window as a level */
    window w;
    int64_t ntc, ntiles;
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
    const int64_t j0 = (J)->w.j0, j1 = (J)->w.j1, ntc = (J)->ntc;                          \
    const int64_t wi0 = (J)->w.i0, wi1 = (J)->w.i1;                                        \
    double *wm = (J)->wm;                                                                  \
    int32_t *tile = (J)->tile;                                                             \
    uint32_t *code = (J)->code;                                                            \
    (void)P; (void)x; (void)y; (void)h; (void)m; (void)j0; (void)j1; (void)ntc;            \
    (void)wi0; (void)wi1;                                                                  \
    (void)wm; (void)tile; (void)code

/* The tiles particle i touches (0 when it misses the window or has no weight). */
static int particle_tiles(const job *J, int64_t i, footprint *f, tile_span *t)
{
    const gaepsi_particles *in = J->in;
    return J->wm[i] != 0.0 && make_footprint(J->P, in->x[i], in->y[i], in->h[i], f) &&
           footprint_tiles(f, &J->w, t);
}

/* Prepass of particle i (layout step 1): wm[i] = m_i * scale_i (0 when it misses the window or
 * has no mass), tile[i] = the one tile it touches (-1: none, -2: several), and its tiles' counts
 * in my. A particle whose x, y, h or m is not finite, h <= 0 or m < 0 sets *bad (when unset). */
static inline void prepass_one(const job *J, int64_t i, int64_t *my, scratch *s, int64_t *bad)
{
    JOB_ALIASES(J);
    footprint f;
    tile_span ts = {0, 0, 0, 0};   /* set where wm[i] != 0 */
    wm[i] = 0.0;
    tile[i] = -1;
    code[i] = 0;
    if (!(isfinite(x[i]) && isfinite(y[i]) && h[i] > 0.0 && isfinite(h[i]) && m[i] >= 0.0 &&
          isfinite(m[i]))) {
        if (*bad < 0) *bad = i;        /* the chunk's first: particles come in order */
        return;
    }
    if (m[i] > 0.0 && make_footprint(P, x[i], y[i], h[i], &f) && footprint_tiles(&f, &J->w, &ts)) {
        if (f.scheme == SCHEME_EXACT) wm[i] = m[i];
        else if (f.scheme == SCHEME_GAUSS)
            wm[i] = m[i] * gauss_scale_fe(P, &f, s, fraction_inside(P->kernel, &f));
        else {                         /* one tile: normalised in the render */
            double fe = fraction_inside(P->kernel, &f);
            if (fe > 0.0) {
                const int one = single_tile(&f, &ts, &J->w);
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
    /* inside the window's rows [j0, j1), columns [wi0, wi1) and one tile (single_tile) */
    const __m128i vj0 = _mm_set1_epi32((int)j0), vi0 = _mm_set1_epi32((int)wi0);
    const __m128i r0 = _mm_srai_epi32(_mm_sub_epi32(k0, vj0), 7);   /* TILE_ROWS = 128 */
    const __m128i r1 = _mm_srai_epi32(_mm_sub_epi32(k1, vj0), 7);
    const __m128i c0 = _mm_srai_epi32(_mm_sub_epi32(i0, vi0), 9);   /* TILE_COLS = 512 */
    const __m128i c1 = _mm_srai_epi32(_mm_sub_epi32(i1, vi0), 9);
    __m128i iok = _mm_and_si128(_mm_cmpgt_epi32(k0, _mm_set1_epi32((int)j0 - 1)),
                                _mm_cmpgt_epi32(_mm_set1_epi32((int)j1), k1));
    iok = _mm_and_si128(iok, _mm_and_si128(_mm_cmpgt_epi32(i0, _mm_set1_epi32((int)wi0 - 1)),
                                           _mm_cmpgt_epi32(_mm_set1_epi32((int)wi1), i1)));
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
                1u | (uint32_t)((a0[l] - (int)wi0) & (TILE_COLS - 1)) << 1 |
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


/* Window w of plane P as a level (levels.h) over out's maps. */
static level_grid window_grid(const plane *P, const window *w, const target *out)
{
    return (level_grid){out->mass, out->acc, out->nfields, P->nx, P->ny, w->j0, w->j1, w->i0,
                        w->i1, P->xe - (double)(P->nx - 1), P->ye - (double)(P->ny - 1), NULL,
                        NULL, NULL, 1.0};
}

/* Without particles: window w is zeros or the prolongation of coarse. */
static int raster_empty(const plane *P, const window *w, int threads, const target *out,
                        const level_grid *coarse)
{
    const int64_t j0 = w->j0, j1 = w->j1, nx = w->i1 - w->i0, nrows = j1 - j0;
    if (!coarse) {
        #pragma omp parallel for num_threads(threads) schedule(static)
        for (int64_t j = 0; j < nrows; j++) {
            memset(out->mass + j * nx, 0, sizeof(double) * (size_t)nx);
            for (int k = 0; k < out->nfields; k++)
                memset(out->acc[k] + j * nx, 0, sizeof(double) * (size_t)nx);
        }
        return GAEPSI_OK;
    }
    const level_grid F = window_grid(P, w, out);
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
            if (ok)
                prolong_rect(coarse, &F, j, j + TILE_ROWS < j1 ? j + TILE_ROWS : j1, w->i0, w->i1,
                             &ps);
        prolong_scratch_free(&ps);
    }
    return failed ? GAEPSI_ENOMEM : GAEPSI_OK;
}

/* Steps 1-3 (see the layout at the top); raster_tiles.h. */
int raster_plane(const plane *P, const gaepsi_particles *in, int64_t j0, int64_t j1, int64_t i0,
                 int64_t i1, int threads, const target *out, const level_grid *coarse,
                 int64_t *contributions)
{
    const window w = {j0, j1, i0, i1};
    const int64_t n = in->n, nx = P->nx, nrows = j1 - j0, ncols = i1 - i0;
    *contributions = 0;
    if (n == 0) return raster_empty(P, &w, threads, out, coarse);
    const int64_t ntr = (nrows + TILE_ROWS - 1) / TILE_ROWS;
    const int64_t ntc = (ncols + TILE_COLS - 1) / TILE_COLS;
    job J = {P, in, coarse, window_grid(P, &w, out), w, ntc, ntr * ntc, 0, 1,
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
            if (ok) {
                const int64_t tr = k / J.ntc, tc = k % J.ntc;
                const int64_t lo = j0 + tr * TILE_ROWS, cl = i0 + tc * TILE_COLS;
                total += render_tile(P, J.list, J.start[k], J.start[k + 1], in->fields, lo,
                                     lo + TILE_ROWS < j1 ? lo + TILE_ROWS : j1, cl,
                                     cl + TILE_COLS < i1 ? cl + TILE_COLS : i1, coarse, &J.fine,
                                     out, &s, &ps);
            }
        scratch_free(&s);
        prolong_scratch_free(&ps);
    }
    free(J.start);
    pool_put(J.list);
    if (failed) return GAEPSI_ENOMEM;
    *contributions = total;
    return GAEPSI_OK;
}
