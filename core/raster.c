/* SPH rasterisation, the cffi entry (see raster.h for the schemes and the determinism contract):
 * the arguments' checks, the plane in pixel units, the coarse levels (levels.h) rendered coarsest
 * first, each one plane by the tile driver (raster_tiles.c) and prolonged into the next finer, and
 * the fields' means (step 4 of raster_tiles.c's layout). The units beside it, each using only
 * those after it: raster_tiles.c (one plane: prepass, binning into tiles, the tiles in
 * parallel), raster_render.c (one tile: each particle's weights by its scheme, deposited),
 * levels.c (prolongation), table.c (the factored tables), quadrature.c (exact fractions),
 * gauss_legendre.c, kernel.c, pool.c (reused blocks).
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
#include "raster_render.h"
#include "raster_tiles.h"
#include "table.h"

/* Step 4: means = accumulated m A w / mass (NaN where the mass is 0), over npix pixels. */
static void raster_means(const target *out, int64_t npix, int threads)
{
    if (out->nfields <= 0) return;
    #pragma omp parallel for num_threads(threads) schedule(static)
    for (int64_t p = 0; p < npix; p++)
        for (int k = 0; k < out->nfields; k++)
            out->acc[k][p] = out->mass[p] > 0.0 ? out->acc[k][p] / out->mass[p] : NAN;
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
    L.level = k;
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

/* A level's grid of rows [lo, hi) x columns [c0, c1) with its maps (one block; NULL maps when
 * out of memory). */
static level_grid grid_alloc(int64_t nx, int64_t ny, int64_t lo, int64_t hi, int64_t c0,
                             int64_t c1, int nf, double **acc)
{
    level_grid g = {NULL, acc, nf, nx, ny, lo, hi, c0, c1, 1.0, 1.0, NULL, NULL, NULL, 1.0};
    size_t npix = (size_t)(c1 - c0) * (size_t)(hi - lo);
    double *block = pool_get(sizeof(double) * npix * (size_t)(1 + nf));
    if (!block) return g;
    g.mass = block;
    for (int k = 0; k < nf; k++) acc[k] = block + npix * (size_t)(1 + k);
    return g;
}

#define NO_GRID ((level_grid){NULL, NULL, 0, 0, 0, 0, 0, 0, 0, 1.0, 1.0, NULL, NULL, NULL, 1.0})

/* Pixels o[c0 .. c1] met by particle id: none -> id, another -> OWN_MIXED. */
static inline void own_run(int32_t *o, int64_t c0, int64_t c1, int32_t id)
{
    int64_t c = c0;
#if defined(__AVX2__)
    const __m256i vid = _mm256_set1_epi32(id), none = _mm256_set1_epi32(OWN_NONE),
                  mixed = _mm256_set1_epi32(OWN_MIXED);
    for (; c + 8 <= c1 + 1; c += 8) {
        const __m256i v = _mm256_loadu_si256((const __m256i *)(o + c));
        const __m256i keep = _mm256_or_si256(_mm256_cmpeq_epi32(v, none),
                                             _mm256_cmpeq_epi32(v, vid));
        _mm256_storeu_si256((__m256i *)(o + c), _mm256_blendv_epi8(mixed, vid, keep));
    }
#endif
    for (; c <= c1; c++) o[c] = o[c] == OWN_NONE || o[c] == id ? id : OWN_MIXED;
}

/* The owners of level k's grid g (rows g->lo .. g->hi, columns g->c0 .. g->c1): each pixel's
 * parent's owner (prev: level
 * k + 1, or none) where its support meets the pixel, then combined with the supports of level k's
 * n particles of mass m (ids id0 ..; their discs in disc) that meet it: none -> the id, another
 * id -> OWN_MIXED (the result does not depend on their order). Each thread takes a block of rows
 * and every particle's rows in it. Returns the map (NULL when out of memory). */
static int32_t *level_owners(const level_grid *g, const level_grid *prev, int k, const double *disc,
                             int64_t id0, int64_t n, const double *m, int threads)
{
    const int64_t gc0 = g->c0, gc1 = g->c1, nw = gc1 - gc0, rows = g->hi - g->lo;
    int32_t *own = pool_get(sizeof(int32_t) * (size_t)(nw * rows > 0 ? nw * rows : 1));
    if (!own) return NULL;
    const double sc = ldexp(1.0, k);
    #pragma omp parallel num_threads(threads)
    {
        const int nt = omp_get_num_threads(), t = omp_get_thread_num();
        const int64_t ra = g->lo + rows * t / nt, rb = g->lo + rows * (t + 1) / nt;
        for (int64_t r = ra; r < rb; r++) {
            int32_t *o = own + levels_grid_row(g, r);
            if (!prev || !prev->own) {
                for (int64_t c = gc0; c < gc1; c++) o[c] = OWN_NONE;
                continue;
            }
            const int32_t *po = prev->own + levels_grid_row(prev, r >> 1);
            const double y0 = (double)r * sc;
            for (int64_t c = gc0; c < gc1; c++) {
                const int32_t q = po[c >> 1];
                o[c] = q >= 0 && !(levels_near_t(disc + 4 * (size_t)q, (double)c * sc,
                                                 (double)(c + 1) * sc, y0, y0 + sc) < 1.0)
                           ? OWN_NONE : q;
            }
        }
        for (int64_t i = 0; i < n; i++) {
            const double *d = disc + 4 * (size_t)(id0 + i);
            if (!(m[i] > 0.0)) continue;
            const double hx = 1.0 / d[2], hy = 1.0 / d[3];    /* disc: inverse radii */
            const double fa = floor((d[1] - hy) / sc), fb = floor((d[1] + hy) / sc);
            if (!(fb >= (double)ra && fa < (double)rb)) continue;
            const int64_t r0 = fa > (double)ra ? (int64_t)fa : ra;
            const int64_t r1 = fb < (double)(rb - 1) ? (int64_t)fb : rb - 1;
            const int32_t id = (int32_t)(id0 + i);
            for (int64_t r = r0; r <= r1; r++) {
                const double y0 = (double)r * sc, y1 = y0 + sc;
                const double cy = d[1] < y0 ? y0 : d[1] > y1 ? y1 : d[1], v = (cy - d[1]) * d[3];
                if (!(v * v < 1.0)) continue;
                const double hc = hx * sqrt(1.0 - v * v);
                const double ca = floor((d[0] - hc) / sc), cb = ceil((d[0] + hc) / sc) - 1.0;
                const int64_t c0 = ca > (double)gc0 ? (int64_t)ca : gc0;
                const int64_t c1 = cb < (double)(gc1 - 1) ? (int64_t)cb : gc1 - 1;
                if (c0 <= c1) own_run(own + (r - g->lo) * nw, c0 - gc0, c1 - gc0, id);
            }
        }
    }
    return own;
}

/* Steps 1-3 with coarse levels (levels.h): each level's particles rasterised on its rows and
 * columns (those the plane's window [j0, j1) x [i0, i1) needs), coarsest first, each level
 * prolonged into the next finer, the finest into out. */
static int raster_levels(const plane *P, const gaepsi_particles *in, int64_t j0, int64_t j1,
                         int64_t i0, int64_t i1, double S, int threads, const target *out,
                         int64_t *contributions)
{
    const int K = S > 0.0 && !P->exact ? levels_max(P->nx, P->ny) : 0;
    *contributions = 0;
    if (K == 0) return raster_plane(P, in, j0, j1, i0, i1, threads, out, NULL, contributions);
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
        return raster_plane(P, in, j0, j1, i0, i1, threads, out, NULL, contributions);
    }
    level_sets ls;
    int ok = level_sets_make(in, lev, count, top, &ls);
    pool_put(lev);
    if (!ok) return GAEPSI_ENOMEM;
    int64_t lo[LEVEL_MAX + 1], hi[LEVEL_MAX + 1], cl[LEVEL_MAX + 1], ch[LEVEL_MAX + 1];
    lo[0] = j0;
    hi[0] = j1;
    cl[0] = i0;
    ch[0] = i1;
    for (int k = 1; k <= top; k++) {
        levels_rows(level_size(P->ny, k), lo[k - 1], hi[k - 1], &lo[k], &hi[k]);
        levels_rows(level_size(P->nx, k), cl[k - 1], ch[k - 1], &cl[k], &ch[k]);
    }
    /* owners (levels.h): the coarse particles' discs in plane pixels, ids by level then order */
    int64_t base[LEVEL_MAX + 2], ncoarse = 0;
    for (int k = 1; k <= top; k++) {
        base[k] = ncoarse;
        ncoarse += count[k];
    }
    double *disc = ncoarse < INT32_MAX ? pool_get(sizeof(double) * 4 * (size_t)ncoarse) : NULL;
    for (int k = 1; disc && k <= top; k++) {
        const gaepsi_particles *q = &ls.sub[k];
        for (int64_t i = 0; i < q->n; i++) {
            double *d = disc + 4 * (size_t)(base[k] + i);
            d[0] = (q->x[i] - P->xmin) * P->idx;
            d[1] = (q->y[i] - P->ymin) * P->idy;
            d[2] = 1.0 / (q->h[i] * P->idx);     /* inverse radii (levels_near_t) */
            d[3] = 1.0 / (q->h[i] * P->idy);
        }
    }
    int code = GAEPSI_OK;
    double *acc[2][FIELDS_MAX];
    level_grid prev = NO_GRID;                 /* level k + 1, once rendered */
    for (int k = top; k >= 0 && code == GAEPSI_OK; k--) {
        const plane L = k ? level_plane(P, k) : *P;
        level_grid g = k ? grid_alloc(L.nx, L.ny, lo[k], hi[k], cl[k], ch[k], in->nfields,
                                      acc[k & 1]) :
                           (level_grid){out->mass, out->acc, out->nfields, P->nx, P->ny, j0, j1,
                                        i0, i1, 1.0, 1.0, NULL, NULL, NULL, 1.0};
        g.wx = L.xe - (double)(L.nx - 1);
        g.wy = L.ye - (double)(L.ny - 1);
        if (!g.mass) {
            pool_put(prev.mass);
            code = GAEPSI_ENOMEM;
            break;
        }
        const target t = {g.mass, g.acc, g.c1 - g.c0, g.lo, g.c0, g.nfields};
        int64_t c = 0;
        code = raster_plane(&L, &ls.sub[k], g.lo, g.hi, g.c0, g.c1, threads, &t,
                            prev.mass ? &prev : NULL, &c);
        *contributions += c;
        if (code == GAEPSI_OK && k && disc) {
            g.own = level_owners(&g, prev.mass ? &prev : NULL, k, disc, base[k], count[k],
                                 ls.sub[k].m, threads);
            if (!g.own) code = GAEPSI_ENOMEM;
            g.disc = disc;
            g.tau = P->tau;
            g.scale = ldexp(1.0, k);
        }
        pool_put(prev.mass);
        pool_put((void *)prev.own);
        prev = k ? g : NO_GRID;
        if (code != GAEPSI_OK && k) {
            pool_put(g.mass);
            pool_put((void *)g.own);
        }
    }
    pool_put(disc);
    pool_put(ls.block);
    return code;
}

int gaepsi_rasterize(const gaepsi_particles *in, const gaepsi_plane *pl,
                     const gaepsi_raster_params *params, int threads, gaepsi_maps *out)
{
    if (!in || !pl || !params || !out || !out->mass) return GAEPSI_EINVAL;
    const int64_t n = in->n, nx = pl->nx, ny = pl->ny, j0 = pl->j0, j1 = pl->j1;
    const int64_t i0 = pl->i0, i1 = pl->i1;
    if (n < 0 || n > 4294967295LL || nx <= 0 || ny <= 0 || !(pl->dx > 0.0) || !(pl->dy > 0.0) ||
        j0 < 0 || j1 > ny || j1 <= j0 || i0 < 0 || i1 > nx || i1 <= i0 || in->nfields < 0 ||
        in->nfields > FIELDS_MAX ||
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
               params->exact != 0, params->kernel, tau_tab[params->kernel], (double)nx, (double)ny,
               0};
    int owned = 0;
    if (!P.exact && !table_get(P.kernel, params->table_size, params->rank, &P.T, &owned))
        return GAEPSI_ENOMEM;
    const target t = {out->mass, out->means, i1 - i0, j0, i0, in->nfields};
    int code = raster_levels(&P, in, j0, j1, i0, i1,
                             params->coarse_support * kernel_coarse_factor(P.kernel), threads,
                             &t, &out->contributions);
    if (owned) table_free(&P.T);
    if (code == GAEPSI_OK) raster_means(&t, (j1 - j0) * (i1 - i0), threads);   /* 4. */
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

