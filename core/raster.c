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

