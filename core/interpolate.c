/* Frames between snapshots: the Hermite step, drifts, field blending and the ID match
 * (interpolate.h). One loop body per function, instantiated for each input/output dtype. */
#include "interpolate.h"

#include <math.h>
#include <omp.h>
#include <string.h>

#include "common.h"
#include "pool.h"

static int threads(int n)
{
    return n > 0 ? n : omp_get_max_threads();
}

/* The first row whose gather index lies outside [0, nrows), or -1 (idx NULL: row k itself). */
static int64_t first_bad_index(const int64_t *idx, int64_t n, int64_t nrows, int nt)
{
    if (!idx)
        return n > nrows ? nrows : -1;
    int64_t first = INT64_MAX;
#pragma omp parallel for num_threads(nt) schedule(static) reduction(min : first) if (n > 65536)
    for (int64_t k = 0; k < n; k++)
        if ((idx[k] < 0 || idx[k] >= nrows) && k < first)
            first = k;
    return first == INT64_MAX ? -1 : first;
}

static int check_pair_idx(const int64_t *ia, int64_t na, const int64_t *ib, int64_t nb, int64_t n, int nt,
                          int64_t *first_bad)
{
    int64_t bad = first_bad_index(ia, n, na, nt);
    int64_t badb = first_bad_index(ib, n, nb, nt);
    if (bad < 0 || (badb >= 0 && badb < bad))
        bad = badb;
    if (bad >= 0 && first_bad)
        *first_bad = bad;
    return bad >= 0 ? GAEPSI_EINVAL : GAEPSI_OK;
}

static int dtype_ok(int32_t t)
{
    return t == GAEPSI_F32 || t == GAEPSI_F64;
}

/* x wrapped into [0, box): one box either side is the expected case; anything else takes
 * floor(). A value that rounds onto box becomes 0. */
static inline double wrap(double x, double box)
{
    if (x < 0.0)
        x += box;
    else if (x >= box)
        x -= box;
    if (x < 0.0 || x >= box)
        x -= box * floor(x / box);
    return x >= box ? 0.0 : x;
}

static inline double load(const void *p, int32_t t, int64_t i)
{
    return t == GAEPSI_F64 ? ((const double *)p)[i] : (double)((const float *)p)[i];
}

static inline void store(void *p, int32_t t, int64_t i, double v)
{
    if (t == GAEPSI_F64)
        ((double *)p)[i] = v;
    else
        ((float *)p)[i] = (float)v;
}

/* ---- Hermite ----------------------------------------------------------------------------- */
typedef struct {
    double h01, h10, h11, d01, d10, d11, cout, box, half;
} basis_t;

#define HERMITE_BODY(TA, TB, TO)                                                                   \
    for (int64_t k = 0; k < n; k++) {                                                              \
        const int64_t ja = ia ? ia[k] : k, jb = ib ? ib[k] : k;                                    \
        const TA *pa = (const TA *)xa + 3 * ja, *va = (const TA *)ua + 3 * ja;                     \
        const TB *pb = (const TB *)xb + 3 * jb, *vb = (const TB *)ub + 3 * jb;                     \
        TO *xo = (TO *)xout + 3 * k;                                                               \
        TO *vo = vout ? (TO *)vout + 3 * k : NULL;                                                 \
        for (int c = 0; c < 3; c++) {                                                              \
            const double a0 = pa[c], ua0 = va[c], ub0 = vb[c];                                     \
            double d = (double)pb[c] - a0;                                                         \
            if (b.box > 0.0) {                                                                     \
                if (d > b.half)                                                                    \
                    d -= b.box;                                                                    \
                else if (d < -b.half)                                                              \
                    d += b.box;                                                                    \
                if (d > b.half || d < -b.half) /* more than a box apart: nearest image */         \
                    d -= b.box * nearbyint(d / b.box);                                             \
            }                                                                                      \
            /* x = h00 xA + h01 (xA + d) + ... = xA + h01 d + ...  (h00 + h01 = 1) */             \
            const double x = a0 + b.h01 * d + b.h10 * ua0 + b.h11 * ub0;                          \
            xo[c] = (TO)(b.box > 0.0 ? wrap(x, b.box) : x);                                        \
            if (vo)                                                                                \
                vo[c] = (TO)(b.cout * (b.d01 * d + b.d10 * ua0 + b.d11 * ub0));                    \
        }                                                                                          \
    }

#define HERMITE_CASE(TA, TB, TO)                                                                   \
    {                                                                                              \
        _Pragma("omp parallel for schedule(static) num_threads(nt) if (n > 65536)")                \
        HERMITE_BODY(TA, TB, TO)                                                                   \
    }

int gaepsi_interp_hermite(const gaepsi_hermite_t *hm, int64_t n,
                          const void *xa, const void *ua, int32_t a_t, const int64_t *ia, int64_t na,
                          const void *xb, const void *ub, int32_t b_t, const int64_t *ib, int64_t nb,
                          void *xout, void *vout, int32_t out_t, int nthreads, int64_t *first_bad)
{
    if (first_bad)
        *first_bad = -1;
    if (!hm || n < 0 || (n && (!xa || !ua || !xb || !ub || !xout)) || !(hm->delta > 0.0) ||
        !(hm->s >= 0.0 && hm->s <= 1.0) || !(hm->box >= 0.0) || nthreads > GAEPSI_THREADS_MAX ||
        !dtype_ok(a_t) || !dtype_ok(b_t) || !dtype_ok(out_t))
        return GAEPSI_EINVAL;
    const int nt = threads(nthreads);
    if (check_pair_idx(ia, na, ib, nb, n, nt, first_bad))
        return GAEPSI_EINVAL;
    const double s = hm->s, s2 = s * s, s3 = s2 * s;
    const basis_t b = {
        .h01 = -2 * s3 + 3 * s2,
        .h10 = (s3 - 2 * s2 + s) * hm->delta * hm->ca,
        .h11 = (s3 - s2) * hm->delta * hm->cb,
        .d01 = (6 * s - 6 * s2) / hm->delta, /* dh01/ds / Δ; dh00 = -dh01 */
        .d10 = (3 * s2 - 4 * s + 1) * hm->ca,
        .d11 = (3 * s2 - 2 * s) * hm->cb,
        .cout = hm->cout,
        .box = hm->box,
        .half = 0.5 * hm->box,
    };
    const int key = a_t * 4 + b_t * 2 + out_t;
    switch (key) {
    case 0: HERMITE_CASE(float, float, float) break;
    case 1: HERMITE_CASE(float, float, double) break;
    case 2: HERMITE_CASE(float, double, float) break;
    case 3: HERMITE_CASE(float, double, double) break;
    case 4: HERMITE_CASE(double, float, float) break;
    case 5: HERMITE_CASE(double, float, double) break;
    case 6: HERMITE_CASE(double, double, float) break;
    default: HERMITE_CASE(double, double, double) break;
    }
    return GAEPSI_OK;
}

/* ---- drift ---------------------------------------------------------------------------------- */
int gaepsi_interp_drift(int64_t n, const void *x0, const void *u0, int32_t in_t, const int64_t *idx,
                        int64_t n0, double c_dp, double vfac, double box,
                        void *xout, void *vout, int32_t out_t, int nthreads, int64_t *first_bad)
{
    if (first_bad)
        *first_bad = -1;
    if (n < 0 || (n && (!x0 || !u0 || !xout)) || !(box >= 0.0) || !isfinite(c_dp) || !isfinite(vfac) ||
        nthreads > GAEPSI_THREADS_MAX || !dtype_ok(in_t) || !dtype_ok(out_t))
        return GAEPSI_EINVAL;
    const int nt = threads(nthreads);
    int64_t bad = first_bad_index(idx, n, n0, nt);
    if (bad >= 0) {
        if (first_bad)
            *first_bad = bad;
        return GAEPSI_EINVAL;
    }
#pragma omp parallel for schedule(static) num_threads(nt) if (n > 65536)
    for (int64_t k = 0; k < n; k++) {
        const int64_t j = idx ? idx[k] : k;
        for (int c = 0; c < 3; c++) {
            const double u = load(u0, in_t, 3 * j + c);
            const double x = load(x0, in_t, 3 * j + c) + c_dp * u;
            store(xout, out_t, 3 * k + c, box > 0.0 ? wrap(x, box) : x);
            if (vout)
                store(vout, out_t, 3 * k + c, vfac * u);
        }
    }
    return GAEPSI_OK;
}

/* ---- fields --------------------------------------------------------------------------------- */
#define FIELD_CASE(TA, TB, TO)                                                                     \
    {                                                                                              \
        _Pragma("omp parallel for schedule(static) num_threads(nt) if (n > 65536)")                \
        for (int64_t k = 0; k < n; k++) {                                                          \
            const int64_t ja = ia ? ia[k] : k, jb = ib ? ib[k] : k;                                \
            const TA *pa = (const TA *)fa + (int64_t)comps * ja;                                   \
            const TB *pb = (const TB *)fb + (int64_t)comps * jb;                                   \
            TO *po = (TO *)out + (int64_t)comps * k;                                               \
            for (int32_t c = 0; c < comps; c++) {                                                  \
                const TO a = (TO)pa[c], bb = (TO)pb[c];                                            \
                TO r;                                                                              \
                if (a == bb)                                                                       \
                    r = a;                                                                         \
                else if (log_ok && a > 0 && bb > 0)                                                \
                    r = a * EXP((TO)w * LOG(bb / a));                                              \
                else                                                                               \
                    r = (TO)v * a + (TO)w * bb;                                                    \
                po[c] = r;                                                                         \
            }                                                                                      \
        }                                                                                          \
    }

int gaepsi_interp_field(int64_t n, int32_t comps, const void *fa, int32_t a_t, const int64_t *ia, int64_t na,
                        const void *fb, int32_t b_t, const int64_t *ib, int64_t nb, double w, int32_t log_ok,
                        void *out, int32_t out_t, int nthreads, int64_t *first_bad)
{
    if (first_bad)
        *first_bad = -1;
    if (n < 0 || comps < 1 || (n && (!fa || !fb || !out)) || !(w >= 0.0 && w <= 1.0) ||
        nthreads > GAEPSI_THREADS_MAX || !dtype_ok(a_t) || !dtype_ok(b_t) || !dtype_ok(out_t))
        return GAEPSI_EINVAL;
    const int nt = threads(nthreads);
    if (check_pair_idx(ia, na, ib, nb, n, nt, first_bad))
        return GAEPSI_EINVAL;
    const double v = 1.0 - w;
    const int key = a_t * 4 + b_t * 2 + out_t;
    /* float outputs are computed in float (the stored precision; expf/logf ~2x faster), double
     * outputs in double */
    switch (key) {
#define EXP expf
#define LOG logf
    case 0: FIELD_CASE(float, float, float) break;
    case 2: FIELD_CASE(float, double, float) break;
    case 4: FIELD_CASE(double, float, float) break;
    case 6: FIELD_CASE(double, double, float) break;
#undef EXP
#undef LOG
#define EXP exp
#define LOG log
    case 1: FIELD_CASE(float, float, double) break;
    case 3: FIELD_CASE(float, double, double) break;
    case 5: FIELD_CASE(double, float, double) break;
    default: FIELD_CASE(double, double, double) break;
#undef EXP
#undef LOG
    }
    return GAEPSI_OK;
}

/* ---- matching ------------------------------------------------------------------------------- */
int gaepsi_interp_match_dense(int64_t na, const uint64_t *ids_a, int64_t nb, const uint64_t *ids_b,
                              uint64_t lo, int64_t span, int64_t *pb_of_a, uint8_t *b_paired,
                              int64_t *first_bad, int32_t *first_bad_side)
{
    if (first_bad)
        *first_bad = -1;
    if (first_bad_side)
        *first_bad_side = 0;
    if (na < 0 || nb < 0 || span < 1 || (na && (!ids_a || !pb_of_a)) || (nb && (!ids_b || !b_paired)))
        return GAEPSI_EINVAL;
    /* table[id - lo] = B's row, valid only where seen[] has bit 1 (B) set; bit 2: seen in A.
     * The table needs no initialisation, only the byte map. */
    int64_t *table = pool_get((size_t)span * sizeof *table);
    uint8_t *seen = pool_get((size_t)span);
    if (!table || !seen) {
        pool_put(table);
        pool_put(seen);
        return GAEPSI_ENOMEM;
    }
    memset(seen, 0, (size_t)span);
    int code = GAEPSI_OK;
    for (int64_t j = 0; j < nb; j++) {
        const uint64_t key = ids_b[j] - lo;
        if (ids_b[j] < lo || key >= (uint64_t)span || (seen[key] & 1)) {
            code = GAEPSI_EINPUT;
            if (first_bad)
                *first_bad = j;
            if (first_bad_side)
                *first_bad_side = 1;
            goto done;
        }
        seen[key] = 1;
        table[key] = j;
    }
    for (int64_t i = 0; i < na; i++) {
        const uint64_t key = ids_a[i] - lo;
        if (ids_a[i] < lo || key >= (uint64_t)span || (seen[key] & 2)) {
            code = GAEPSI_EINPUT;
            if (first_bad)
                *first_bad = i;
            goto done;
        }
        const uint8_t m = seen[key];
        seen[key] = m | 2;
        pb_of_a[i] = (m & 1) ? table[key] : -1;
    }
    for (int64_t j = 0; j < nb; j++)
        b_paired[j] = seen[ids_b[j] - lo] >> 1;
done:
    pool_put(table);
    pool_put(seen);
    return code;
}
