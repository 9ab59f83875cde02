/* The render of one tile (step 3 of raster_tiles.c; see raster_render.h and raster.h): each
 * particle's weights by its scheme, table (any rank; ranks 2 and 4 on up to 16 x 64 pixels held in
 * registers, AVX2), Gauss points of Sigma, or exact quadrature, deposited in particle order. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

#include "gauss_legendre.h"
#include "quadrature.h"
#include "levels.h"
#include "raster_render.h"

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

/* The Gauss scheme's rim (issue 28): a pixel whose points all miss the support but which meets
 * it takes rim_floor (table.h) instead of 0. g: rim_floor's geometry, in plane columns and rows. */
static inline void gauss_rim(const footprint *f, const double *tau, rim_rows *g)
{
    g->px = f->px; g->py = f->py; g->ihx = f->ihx; g->ihy = f->ihy; g->xe = f->xe; g->ye = f->ye;
    g->c0 = g->r0 = 0;
    g->tau = tau;
}

/* gauss_rim's row: plane row j. */
static inline void gauss_rim_row(rim_rows *g, int64_t j)
{
    const double y0 = (double)j, y1 = y0 + 1.0 < g->ye ? y0 + 1.0 : g->ye;
    const double cy = g->py < y0 ? y0 : g->py > y1 ? y1 : g->py, t = (cy - g->py) * g->ihy;
    g->r0 = j;
    g->v2[0] = t * t;
    g->ah[0] = (y1 - y0) * g->ihy;
}

/* The weight of pixel (plane column i) of gauss_rim_row's row, of points' value v and cut area wa
 * (1 unless the plane's edge cuts it). */
static inline double gauss_weight(const rim_rows *g, double v, double wa, int64_t i)
{
    const double w = wa == 1.0 ? v : v * wa;
    return w > 0.0 ? w : rim_floor(g, 0, i);
}

int scratch_alloc(scratch *s, int64_t ncol_max, int rp, int gpts, int64_t wrows)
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
    s->u2 = malloc(n * sizeof(double));
    return s->A && s->B && s->Ec && s->w && s->cu && s->cv && s->u2;
}

void scratch_free(scratch *s)
{
    free(s->A); free(s->B); free(s->Ec); free(s->w); free(s->cu); free(s->cv); free(s->u2);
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
    rim_offsets(s->u2, f->px, f->ihx, f->xe, r->ca, ncol);
    for (int64_t jc = r->ra; jc <= r->rb; jc += ROW_CHUNK) {
        int64_t nrow = r->rb - jc + 1 < ROW_CHUNK ? r->rb - jc + 1 : ROW_CHUNK;
        double *w = keep ? s->w + (jc - r->ra) * lda : s->w;
        rim_rows g;
        rim_rows_make(&g, f->px, f->py, f->ihx, f->ihy, f->xe, f->ye, r->ca, ncol, jc, nrow,
                      tau_tab[T->kernel], s->u2, ncol > RIM_RANGES);
        sep_rows(T, RP, jc, nrow, f->ye, f->py, f->ihy, s->B, s->Ec);
        sep_weights_k(s->A, lda, R, RP, s->B, nrow, w, keep ? lda : 0, S, &g);
        if (out) deposit_rows(out, jc, r->ca, ld, w, lda, nrow, ncol, 1);
    }
    return sep_total(S);
}

#if defined(__AVX2__)
/* table_range_k on pixels [ca, ca + ncol) x [ra, ra + nrow) of a particle, for rank R <= 4, ncol
 * <= 4 NG and nrow <= ROW_CHUNK: the same operations in the same order (so the same weights and the
 * same S, to the bit), with the column factors held in registers and the column loops fixed at
 * compile time. Weights go to w (stride 4 NG); returns their sum S. */
static inline __attribute__((always_inline)) double
table_small_k(const sep_table *T, const int R, const int NG, const footprint *f,
              int64_t ra, int64_t nrow, int64_t ca, int64_t ncol, double *restrict w,
              double *restrict Ec, const rim_rows *grow)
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
            const __m256d a1 = _mm256_mul_pd(bs[0], A[g][0]);
            __m256d a0 = a1;
            for (int r = 1; r < R; r++) a0 = _mm256_fmadd_pd(bs[r], A[g][r], a0);
            a0 = rim_apply4(a0, a1, grow, j, 4 * g);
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
    rim_rows rg;
    double u2[4 * 4];
    rim_offsets(u2, f->px, f->ihx, f->xe, r->ca, ncol);
    rim_rows_make(&rg, f->px, f->py, f->ihx, f->ihy, f->xe, f->ye, r->ca, ncol, r->ra, nrow,
                  tau_tab[T->kernel], u2, 0);
    double S = table_small_k(T, R, NG, f, r->ra, nrow, r->ca, ncol, s->w, s->Ec, &rg);
    const target *out = jb->out;
    if (!out) return S;
    double wm = jb->ld.wm;
    if (jb->norm) wm *= table_scale(fraction_inside(T->kernel, f), S);
    const int plain = jb->room >= 4 * NG;
    const int64_t off = (r->ra - out->j0) * out->nx + (r->ca - out->i0), nx = out->nx;
    deposit_k(out->mass + off, nx, s->w, 4 * NG, nrow, ncol, wm, NG, plain && isfinite(wm));
    for (int q = 0; q < out->nfields; q++) {
        double sq = jb->norm ? wm * jb->fields[q][jb->i] : jb->ld.wa[q];
        deposit_k(out->acc[q] + off, nx, s->w, 4 * NG, nrow, ncol, sq, NG, plain && isfinite(sq));
    }
    return S;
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

/* raster_render.h */
double fraction_clipped(int kernel, double ua, double ub, double va, double vb, int cx, int cy)
{
    if (!cy) return kernel_marginal_cdf_of(kernel, ub) - kernel_marginal_cdf_of(kernel, ua);
    if (!cx) return kernel_marginal_cdf_of(kernel, vb) - kernel_marginal_cdf_of(kernel, va);
    return quad_box_fast(kernel, ua, ub, va, vb);
}

/* raster_render.h */
double table_footprint(const sep_table *T, const footprint *f, scratch *s, int keep)
{
    const rect r = {f->k0, f->k1, f->i0, f->i1};
    return table_range(T, f, &r, s, keep, NULL, NULL);
}

/* raster_render.h */
double gauss_scale_fe(const plane *P, const footprint *f, scratch *s, double fe)
{
    if (!(fe > 0.0)) return 0.0;
    double sum = 0.0;
    int g = P->gpts;
    double area = f->ihx * f->ihy;
    rim_rows rg;
    gauss_rim(f, P->tau, &rg);
    gauss_offsets(g, f->px, f->ihx, f->i0, f->i1, f->xe, s->cu);
    for (int64_t j = f->k0; j <= f->k1; j++) {
        gauss_offsets(g, f->py, f->ihy, j, j, f->ye, s->cv);
        gauss_rim_row(&rg, j);
        const double wr = cut_width(j, f->ye);
        for (int64_t i = f->i0; i <= f->i1; i++) {
            double wc = cut_width(i, f->xe), v = gauss_pixel(g, P->tau, s->cu + (i - f->i0) * g,
                                                             s->cv, area);
            sum += gauss_weight(&rg, v, wc * wr, i);
        }
    }
    return sum > 0.0 ? fe / sum : 0.0;
}


/* Deposit a particle on pixels r (inside one tile of out) with ld, by its scheme. Weights depend
 * only on the pixel, never on the tile. */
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
        rim_rows rg;
        gauss_rim(f, P->tau, &rg);
        gauss_offsets(g, f->px, f->ihx, ca, cb, f->xe, s->cu);
        for (int64_t j = r->ra; j <= r->rb; j++) {
            gauss_offsets(g, f->py, f->ihy, j, j, f->ye, s->cv);
            gauss_rim_row(&rg, j);
            const double wr = cut_width(j, f->ye);
            for (int64_t c = 0; c < ncol; c++) {
                double wc = cut_width(ca + c, f->xe);
                w[c] = gauss_weight(&rg, gauss_pixel(g, P->tau, s->cu + c * g, s->cv, area),
                                    wc * wr, ca + c);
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

/* Deposit a table particle of weight wm (m_i, not yet normalised) whose footprint f lies wholly
 * inside one tile of out: its weights once, normalised to fraction_inside / their sum, into the
 * mass map and wm' fields[k][i] into each field accumulator. room: the columns from f->i0 that
 * the tile owns. */
static void render_table_whole(const plane *P, const footprint *f, double wm,
                               const double *const *fields, int64_t i, int64_t room,
                               const target *out, scratch *s)
{
    const rect r = {f->k0, f->k1, f->i0, f->i1};
    const int nfields = out->nfields;
    if (f->i0 == f->i1 && f->k0 == f->k1) {      /* in one pixel: all of it there */
        double wmp = wm * fraction_inside(P->kernel, f);
        int64_t off = (r.ra - out->j0) * out->nx + (r.ca - out->i0);
        out->mass[off] += wmp;
        for (int q = 0; q < nfields; q++) out->acc[q][off] += wmp * fields[q][i];
        return;
    }
#if defined(__AVX2__)
    int done;
    const small_job jb = {out, {wm, NULL, 0}, 1, fields, i, room};
    table_small(&P->T, f, &r, s, &jb, &done);
    if (done) return;
#endif
    double wa[FIELDS_MAX];
    double S = table_footprint(&P->T, f, s, 1);
    double wmp = wm * table_scale(fraction_inside(P->kernel, f), S);
    int64_t ncol = f->i1 - f->i0 + 1, lda = (ncol + 3) & ~(int64_t)3;
    for (int q = 0; q < nfields; q++) wa[q] = wmp * fields[q][i];
    const load ld = {wmp, wa, room};
    deposit_rows(out, r.ra, r.ca, &ld, s->w, lda, r.rb - r.ra + 1, ncol, 1);
}

#define PREFETCH 16       /* list entries ahead */

/* raster_render.h */
int64_t render_tile(const plane *P, const entry *list, int64_t e0, int64_t e1,
                    const double *const *fields, int64_t lo, int64_t hi, int64_t cl, int64_t ch,
                    const level_grid *coarse, const level_grid *fine, const target *out,
                    scratch *s, prolong_scratch *ps)
{
    const int nfields = out->nfields;
    const int64_t nx = out->nx, j0 = out->j0, i0 = out->i0;
    double *mass = out->mass, **means = out->acc, wa[FIELDS_MAX];
    int64_t total = 0;
    if (coarse)                            /* started here: the rows stay in cache */
        prolong_rect(coarse, fine, lo, hi, cl, ch, ps);
    else
        for (int64_t j = lo; j < hi; j++) {
            memset(mass + (j - j0) * nx + (cl - i0), 0, sizeof(double) * (size_t)(ch - cl));
            for (int q = 0; q < nfields; q++)
                memset(means[q] + (j - j0) * nx + (cl - i0), 0, sizeof(double) * (size_t)(ch - cl));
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
            render_table_whole(P, &f, p->wm, fields, i, ch - r.ca, out, s);
            continue;
        }
        for (int q = 0; q < nfields; q++) wa[q] = p->wm * fields[q][i];
        const load ld = {p->wm, wa, ch - r.ca};
        render_particle(P, &f, &ld, &r, out, s);
    }
    return total;
}
