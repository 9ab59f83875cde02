/* A frame's deposits: see view.h for the rules (and pipeline/view.py, docs/remap.md). */
#include "view.h"

#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>

#define MAX_IMAGES 65536      /* images along one axis beyond which h is taken for wrong units */

/* Where one particle's deposits go: NULL outputs count only. */
typedef struct {
    int64_t at;               /* the next row written (fill), or rows so far (count)           */
    int64_t *source, *slot;
    int32_t *shift;
    double *position, *weight;
} sink_t;

/* A failing step: the row with the most images at the highest axis that fails. */
typedef struct {
    int axis;                 /* -1: none                                                      */
    int64_t images, particle;
} fail_t;

/* F(u) of the kernel's cumulative table, as pipeline.view.kernel_cdf computes it. */
static inline double cdf(const gaepsi_view_t *v, double u)
{
    const double c = u < -1.0 ? -1.0 : (u > 1.0 ? 1.0 : u);
    const double t = (c + 1.0) * (double)v->nodes;
    int64_t i = (int64_t)t;
    if (i > 2 * (int64_t)v->nodes - 1) i = 2 * (int64_t)v->nodes - 1;
    const double lo = v->cdf[i];
    return lo + (t - (double)i) * (v->cdf[i + 1] - lo);
}

/* The deposit of particle k at frame position q (shift n, slot): its weight and whether it is
 * kept; written to the sink when it has outputs. */
static inline void emit(const gaepsi_view_t *v, sink_t *out, int64_t k, int good, double h,
                        const double *q, const int64_t *n, int64_t slot)
{
    double w = 1.0;
    int keep;
    if (v->column) {
        const double *row = v->s + 3 * v->perm[2];
        /* shift_n @ S[perm[2], :], summed as numpy's int @ float matmul does */
        const double z = (double)n[0] * row[0] + (double)n[1] * row[1] + (double)n[2] * row[2];
        keep = !good || fabs(z) <= 1e-12 * v->box;
    } else {
        if (good) {
            /* d1 >= h and d0 <= -h: both arguments are clamped to +-1 (fl(d / h) is monotonic) */
            const double d1 = v->frame[5] - q[2], d0 = v->frame[4] - q[2];
            w = d1 >= h && d0 <= -h ? v->whole : cdf(v, d1 / h) - cdf(v, d0 / h);
        }
        keep = w > 0.0;
    }
    if (!keep && !v->uncut) return;
    if (good && !v->uncut && !(q[0] + h > v->frame[0] && q[0] - h < v->frame[1] && q[1] + h > v->frame[2] &&
                  q[1] - h < v->frame[3]))
        return;
    if (out->source) {
        const int64_t r = out->at;
        out->source[r] = k;
        out->slot[r] = slot;
        out->weight[r] = w;
        memcpy(out->position + 3 * r, q, 3 * sizeof(double));
        if (out->shift)
            for (int a = 0; a < 3; a++) out->shift[3 * r + a] = (int32_t)n[a];
    }
    out->at++;
}

/* Steps n_j of one axis j for a row at QR position c: [lo, hi], or a failure (0). Where the
 * steps -1 and +1 both fail the row's test (computed as the loop computes them: c_j + n s_jj,
 * kept while -h < . < Lq_j + h), every other step but 0 fails too (c_j + n s_jj is monotonic in
 * n), so [0, 0] gives the same rows without the divisions. */
static inline int steps(const gaepsi_view_t *v, int j, const double *c, double h, int64_t *lo,
                        int64_t *hi, fail_t *fail, int64_t k)
{
    const double s = v->s[4 * j];
    const double below = c[j] + -1.0 * s, above = c[j] + 1.0 * s;
    if (!(below > -h) && !(above < v->lq[j] + h) && below < above) {
        *lo = *hi = 0;
        return 1;
    }
    *lo = (int64_t)floor((-h - c[j]) / s);
    *hi = (int64_t)ceil((v->lq[j] + h - c[j]) / s);
    const int64_t count = *hi - *lo + 1;
    if (count > MAX_IMAGES) {
        if (j > fail->axis || (j == fail->axis && count > fail->images)) {
            fail->axis = j;
            fail->images = count;
            fail->particle = k;
        }
        return 0;
    }
    return 1;
}

/* Every deposit of particle k, in (n3, n2, n1) order. */
static void particle(const gaepsi_view_t *v, sink_t *out, fail_t *fail, int64_t k,
                     const double *p, double h)
{
    const int good = isfinite(h) && h > 0.0;
    const double hh = good ? h : 0.0;
    int near = 0;
    if (v->periodic && good)
        for (int a = 0; a < 3; a++)
            near |= (p[a] - hh < 0.0) | (p[a] + hh > v->sides[a]);
    static const int64_t zero[3] = {0, 0, 0};
    if (!near) {
        emit(v, out, k, good, good ? h : 1.0, p, zero, 0);
        return;
    }
    double c[3];
    for (int a = 0; a < 3; a++) c[v->perm[a]] = p[a];
    const double *s = v->s;
    int64_t slot = 0, lo2, hi2, lo1, hi1, lo0, hi0;
    if (!steps(v, 2, c, hh, &lo2, &hi2, fail, k)) return;
    for (int64_t n2 = lo2; n2 <= hi2; n2++) {
        double c2[3];
        for (int q = 0; q < 3; q++) c2[q] = c[q] + (double)n2 * s[3 * q + 2];
        if (!(c2[2] > -hh && c2[2] < v->lq[2] + hh)) continue;
        if (!steps(v, 1, c2, hh, &lo1, &hi1, fail, k)) continue;
        for (int64_t n1 = lo1; n1 <= hi1; n1++) {
            double c1[3];
            for (int q = 0; q < 3; q++) c1[q] = c2[q] + (double)n1 * s[3 * q + 1];
            if (!(c1[1] > -hh && c1[1] < v->lq[1] + hh)) continue;
            if (!steps(v, 0, c1, hh, &lo0, &hi0, fail, k)) continue;
            for (int64_t n0 = lo0; n0 <= hi0; n0++) {
                double c0[3];
                for (int q = 0; q < 3; q++) c0[q] = c1[q] + (double)n0 * s[3 * q];
                if (!(c0[0] > -hh && c0[0] < v->lq[0] + hh)) continue;
                const int64_t n[3] = {n0, n1, n2};
                const int own = n0 == 0 && n1 == 0 && n2 == 0;
                double q[3];
                for (int a = 0; a < 3; a++) q[a] = own ? p[a] : c0[v->perm[a]];
                emit(v, out, k, good, h, q, n, own ? 0 : ++slot);
            }
        }
    }
}

static int check(const gaepsi_view_t *v, int64_t n, const double *pos, const double *h)
{
    if (!v || n < 0 || (n && (!pos || !h)) || !v->cdf || v->nodes < 1) return GAEPSI_EINVAL;
    for (int a = 0; a < 3; a++)
        if (v->perm[a] < 0 || v->perm[a] > 2) return GAEPSI_EINVAL;
    if (v->periodic)
        for (int j = 0; j < 3; j++)
            if (!(v->s[4 * j] > 0.0)) return GAEPSI_EINVAL;
    return GAEPSI_OK;
}

/* The view with its whole-kernel weight (what cdf gives at +-1, so the same bits). */
static gaepsi_view_t prepared(const gaepsi_view_t *view)
{
    gaepsi_view_t v = *view;
    v.whole = cdf(&v, 1.0) - cdf(&v, -1.0);
    return v;
}

int gaepsi_deposits_count(const gaepsi_view_t *view_in, int64_t n, const double *pos,
                          const double *h, int64_t *counts, int64_t *total, int64_t *bad,
                          int *bad_axis, int64_t *bad_images, int threads)
{
    int code = check(view_in, n, pos, h);
    if (code) return code;
    const gaepsi_view_t vv = prepared(view_in), *view = &vv;
    if (!counts || !total || !bad || !bad_axis || !bad_images) return GAEPSI_EINVAL;
    const int nt = threads > 0 ? threads : omp_get_max_threads();
    fail_t fail = {-1, 0, -1};
    int64_t sum = 0;
#pragma omp parallel num_threads(nt)
    {
        fail_t mine = {-1, 0, -1};
#pragma omp for schedule(static) reduction(+ : sum)
        for (int64_t k = 0; k < n; k++) {
            sink_t out = {0, NULL, NULL, NULL, NULL, NULL};
            particle(view, &out, &mine, k, pos + 3 * k, h[k]);
            counts[k] = out.at;
            sum += out.at;
        }
#pragma omp critical
        if (mine.axis > fail.axis || (mine.axis == fail.axis && mine.axis >= 0 &&
            (mine.images > fail.images ||
             (mine.images == fail.images && mine.particle < fail.particle))))
            fail = mine;
    }
    *total = sum;
    *bad = fail.particle;
    *bad_axis = fail.axis;
    *bad_images = fail.images;
    return fail.axis >= 0 ? GAEPSI_EINPUT : GAEPSI_OK;
}

int gaepsi_deposits_fill(const gaepsi_view_t *view_in, int64_t n, const double *pos,
                         const double *h, const int64_t *counts, const int64_t *index,
                         int64_t total, int slot_major,
                         int64_t *source, int32_t *shift, double *position, double *weight,
                         int64_t *slot, int64_t *key, int threads)
{
    int code = check(view_in, n, pos, h);
    if (code) return code;
    const gaepsi_view_t vv = prepared(view_in), *view = &vv;
    if (!counts || !index || total < 0 || !source || !position || !weight || !slot || !key)
        return GAEPSI_EINVAL;
    int64_t *start = malloc(((size_t)n + 1) * sizeof *start);
    if (!start) return GAEPSI_ENOMEM;
    start[0] = 0;
    for (int64_t k = 0; k < n; k++) start[k + 1] = start[k] + counts[k];
    const int64_t deposits = start[n];
    const int nt = threads > 0 ? threads : omp_get_max_threads();
    /* slot-major: particle order into scratch first, then a stable counting sort by slot */
    int64_t *src = source, *sl = slot;
    int32_t *sh = shift;
    double *ps = position, *wt = weight;
    void *scratch = NULL;
    if (slot_major) {
        const size_t K = (size_t)deposits;
        scratch = malloc(K * (2 * sizeof(int64_t) + 4 * sizeof(double) + 3 * sizeof(int32_t)) + 1);
        if (!scratch) {
            free(start);
            return GAEPSI_ENOMEM;
        }
        src = scratch;
        sl = src + K;
        ps = (double *)(sl + K);
        wt = ps + 3 * K;
        sh = shift ? (int32_t *)(wt + K) : NULL;
    }
#pragma omp parallel for schedule(static) num_threads(nt)
    for (int64_t k = 0; k < n; k++) {
        fail_t ignore = {-1, 0, -1};
        sink_t out = {start[k], src, sl, sh, ps, wt};
        particle(view, &out, &ignore, k, pos + 3 * k, h[k]);
    }
    free(start);
    if (slot_major) {
        int64_t top = 0;
        for (int64_t r = 0; r < deposits; r++) top = sl[r] > top ? sl[r] : top;
        int64_t *at = calloc((size_t)top + 2, sizeof *at);
        if (!at) {
            free(scratch);
            return GAEPSI_ENOMEM;
        }
        for (int64_t r = 0; r < deposits; r++) at[sl[r] + 1]++;
        for (int64_t s = 0; s <= top; s++) at[s + 1] += at[s];
        for (int64_t r = 0; r < deposits; r++) {
            const int64_t d = at[sl[r]]++;
            source[d] = src[r];
            slot[d] = sl[r];
            weight[d] = wt[r];
            memcpy(position + 3 * d, ps + 3 * r, 3 * sizeof(double));
            if (shift) memcpy(shift + 3 * d, sh + 3 * r, 3 * sizeof(int32_t));
        }
        free(at);
        free(scratch);
    }
#pragma omp parallel for schedule(static) num_threads(nt)
    for (int64_t r = 0; r < deposits; r++) key[r] = slot[r] * total + index[source[r]];
    return GAEPSI_OK;
}
