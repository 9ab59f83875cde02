/* Frames between snapshots: the Hermite step, drifts and field interpolation (interpolate.h). */
#include "interpolate.h"

#include <math.h>
#include <omp.h>
#include <stddef.h>

#include "common.h"

/* The first row whose gather index lies outside [0, nrows), or -1 (idx NULL: row k itself). */
static int64_t first_bad_index(const int64_t *idx, int64_t n, int64_t nrows, int nthreads)
{
    if (!idx)
        return n > nrows ? nrows : -1;
    int64_t first = INT64_MAX;
#pragma omp parallel for num_threads(nthreads) schedule(static) reduction(min : first) if (n > 65536)
    for (int64_t k = 0; k < n; k++)
        if ((idx[k] < 0 || idx[k] >= nrows) && k < first)
            first = k;
    return first == INT64_MAX ? -1 : first;
}

/* x wrapped into [0, box): one box at most either side is the expected case; anything else
 * takes floor(). A value that rounds onto box becomes 0. */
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

static int threads(int n)
{
    return n > 0 ? n : omp_get_max_threads();
}

int gaepsi_interp_hermite(const gaepsi_hermite_t *hm, int64_t n,
                          const double *xa, const double *ua, const int64_t *ia, int64_t na,
                          const double *xb, const double *ub, const int64_t *ib, int64_t nb,
                          double *xout, double *vout, int nthreads, int64_t *first_bad)
{
    if (first_bad)
        *first_bad = -1;
    if (!hm || n < 0 || (n && (!xa || !ua || !xb || !ub || !xout)) || !(hm->delta > 0.0) ||
        !(hm->s >= 0.0 && hm->s <= 1.0) || !(hm->box >= 0.0) || nthreads > GAEPSI_THREADS_MAX)
        return GAEPSI_EINVAL;
    int64_t bad = first_bad_index(ia, n, na, threads(nthreads));
    int64_t badb = first_bad_index(ib, n, nb, threads(nthreads));
    if (bad < 0 || (badb >= 0 && badb < bad))
        bad = badb;
    if (bad >= 0) {
        if (first_bad)
            *first_bad = bad;
        return GAEPSI_EINVAL;
    }
    const double s = hm->s, s2 = s * s, s3 = s2 * s, box = hm->box, half = 0.5 * box;
    const double h01 = -2 * s3 + 3 * s2;   /* h00 = 1 - h01: x = xA + h01 d + ... */
    const double h10 = (s3 - 2 * s2 + s) * hm->delta * hm->ca, h11 = (s3 - s2) * hm->delta * hm->cb;
    /* derivatives of the basis in s, over Δ: dx/dp */
    const double d01 = (6 * s - 6 * s2) / hm->delta;   /* dh01/ds / Δ; dh00 = -dh01 */
    const double d10 = (3 * s2 - 4 * s + 1) * hm->ca, d11 = (3 * s2 - 2 * s) * hm->cb;
    const double cout = hm->cout;
    int nt = threads(nthreads);
#pragma omp parallel for schedule(static) num_threads(nt) if (n > 65536)
    for (int64_t k = 0; k < n; k++) {
        const int64_t ja = ia ? ia[k] : k, jb = ib ? ib[k] : k;
        const double *pa = xa + 3 * ja, *pb = xb + 3 * jb, *va = ua + 3 * ja, *vb = ub + 3 * jb;
        for (int c = 0; c < 3; c++) {
            double d = pb[c] - pa[c];
            if (box > 0.0) {
                if (d > half)
                    d -= box;
                else if (d < -half)
                    d += box;
                if (d > half || d < -half)   /* more than one box apart: not a periodic image */
                    d -= box * nearbyint(d / box);
            }
            /* x = h00 xA + h01 (xA + d) + ... = xA + h01 d + ... (h00 + h01 = 1) */
            double x = pa[c] + h01 * d + h10 * va[c] + h11 * vb[c];
            xout[3 * k + c] = box > 0.0 ? wrap(x, box) : x;
            if (vout)
                vout[3 * k + c] = cout * (d01 * d + d10 * va[c] + d11 * vb[c]);
        }
    }
    return GAEPSI_OK;
}

int gaepsi_interp_drift(int64_t n, const double *x0, const double *u0, const int64_t *idx,
                        int64_t n0, double c_dp, double vfac, double box,
                        double *xout, double *vout, int nthreads, int64_t *first_bad)
{
    if (first_bad)
        *first_bad = -1;
    if (n < 0 || (n && (!x0 || !u0 || !xout)) || !(box >= 0.0) || !isfinite(c_dp) ||
        !isfinite(vfac) || nthreads > GAEPSI_THREADS_MAX)
        return GAEPSI_EINVAL;
    int64_t bad = first_bad_index(idx, n, n0, threads(nthreads));
    if (bad >= 0) {
        if (first_bad)
            *first_bad = bad;
        return GAEPSI_EINVAL;
    }
    int nt = threads(nthreads);
#pragma omp parallel for schedule(static) num_threads(nt) if (n > 65536)
    for (int64_t k = 0; k < n; k++) {
        const int64_t j = idx ? idx[k] : k;
        for (int c = 0; c < 3; c++) {
            double x = x0[3 * j + c] + c_dp * u0[3 * j + c];
            xout[3 * k + c] = box > 0.0 ? wrap(x, box) : x;
            if (vout)
                vout[3 * k + c] = vfac * u0[3 * j + c];
        }
    }
    return GAEPSI_OK;
}

int gaepsi_interp_field(int64_t n, int32_t comps, const double *fa, const int64_t *ia, int64_t na,
                        const double *fb, const int64_t *ib, int64_t nb, double w, int32_t log_ok,
                        double *out, int nthreads, int64_t *first_bad)
{
    if (first_bad)
        *first_bad = -1;
    if (n < 0 || comps < 1 || (n && (!fa || !fb || !out)) || !(w >= 0.0 && w <= 1.0) ||
        nthreads > GAEPSI_THREADS_MAX)
        return GAEPSI_EINVAL;
    int64_t bad = first_bad_index(ia, n, na, threads(nthreads));
    int64_t badb = first_bad_index(ib, n, nb, threads(nthreads));
    if (bad < 0 || (badb >= 0 && badb < bad))
        bad = badb;
    if (bad >= 0) {
        if (first_bad)
            *first_bad = bad;
        return GAEPSI_EINVAL;
    }
    const double v = 1.0 - w;
    int nt = threads(nthreads);
#pragma omp parallel for schedule(static) num_threads(nt) if (n > 65536)
    for (int64_t k = 0; k < n; k++) {
        const int64_t ja = ia ? ia[k] : k, jb = ib ? ib[k] : k;
        for (int32_t c = 0; c < comps; c++) {
            const double a = fa[(int64_t)comps * ja + c], b = fb[(int64_t)comps * jb + c];
            double r;
            if (a == b)
                r = a;
            else if (log_ok && a > 0.0 && b > 0.0)
                r = a * exp(w * log(b / a));
            else
                r = v * a + w * b;
            out[(int64_t)comps * k + c] = r;
        }
    }
    return GAEPSI_OK;
}
