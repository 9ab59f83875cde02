/* Colour mapping: one pass over the pixels, rows in parallel. See colormap.h for the formulae.
 *
 * Each row goes in blocks of BLOCK pixels: a vectorisable pass computes every pixel's table
 * position x = t * (ntable - 1) and its mass factor f_m (-1 marks a transparent pixel), then a
 * scalar pass looks the colours up. The logarithm is log2 from the exponent bits plus an atanh
 * series of the mantissa, so that the compiler vectorises it (AVX2: 4 doubles at a time).
 */
#include "colormap.h"

/* Selects between values that could raise a floating-point flag (no one reads the flags) do not
 * block if-conversion, so the position loops vectorise. */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("no-trapping-math")
#endif

#include <math.h>
#include <omp.h>
#include <string.h>

#define BLOCK 256

static inline double clip01(double x) { return x < 0.0 ? 0.0 : (x > 1.0 ? 1.0 : x); }

/* log10(x) for finite x > 0: x = 2^e m with m in [sqrt(1/2), sqrt(2)), ln m = 2 atanh(s),
 * s = (m - 1)/(m + 1), |s| < 0.172; the series to s^15 leaves a relative error below 1e-12.
 * Subnormal x is scaled by 2^54 first. */
static inline double fast_log10(double x)
{
    const int sub = x < 2.2250738585072014e-308;
    x = sub ? x * 18014398509481984.0 : x;
    uint64_t bits;
    memcpy(&bits, &x, sizeof bits);
    /* the biased exponent k as a double: the bits of 2^52 + k, minus 2^52 (vectorises) */
    const uint64_t kb = 0x4330000000000000ULL | ((bits >> 52) & 0x7ff);
    double k;
    memcpy(&k, &kb, sizeof k);
    const uint64_t mb = (bits & 0x000fffffffffffffULL) | 0x3ff0000000000000ULL;   /* [1, 2) */
    double m;
    memcpy(&m, &mb, sizeof m);
    const int big = m > 1.4142135623730951;
    m = big ? 0.5 * m : m;
    const double e = (k - 4503599627370496.0) - 1023.0 - (sub ? 54.0 : 0.0) + (big ? 1.0 : 0.0);
    const double s = (m - 1.0) / (m + 1.0), s2 = s * s;
    const double p = 1.0 + s2 * (1.0 / 3 + s2 * (1.0 / 5 + s2 * (1.0 / 7 + s2 * (1.0 / 9 + s2 *
                     (1.0 / 11 + s2 * (1.0 / 13 + s2 * (1.0 / 15)))))));
    return e * 0.30102999566398120 + (2.0 * s * p) * 0.43429448190325182;
}

typedef struct {
    const double *value, *mass;
    double value_scale, lvmin, vscale, lmmin, mscale, a, b, gamma, opacity, last;
    const float *table;
    int ntable, intensity;
} params;

/* Table positions x in [0, last] and mass factors f (1 in simple mode; -1: transparent) of
 * the pixels [p, p + n). */
static void positions(const params *P, int64_t p, int n, double *x, double *f)
{
    const double *value = P->value + p;
    const double *mass = P->intensity ? P->mass + p : P->value + p;
    const double huge = 1.7976931348623157e308;
#pragma omp simd
    for (int i = 0; i < n; i++) {
        const double v = value[i] * P->value_scale;
        const int ok = (v > 0.0) & (v <= huge);
        const double lv = fast_log10(ok ? v : 1.0);
        x[i] = clip01((lv - P->lvmin) * P->vscale) * P->last;
        f[i] = ok ? 1.0 : -1.0;
    }
    if (P->intensity) {
#pragma omp simd
        for (int i = 0; i < n; i++) {
            const double m = mass[i];
            const int ok = (m > 0.0) & (m <= huge) & (f[i] > 0.0);
            const double lm = fast_log10(ok ? m : 1.0);
            const double u = clip01(((lm - P->lmmin) * P->mscale - P->a) / (P->b - P->a));
            f[i] = ok ? u : -1.0;
        }
    }
    if (P->intensity && P->gamma != 1.0)
        for (int i = 0; i < n; i++)
            if (f[i] >= 0.0) f[i] = pow(f[i], P->gamma);
}

/* The colour of a visible pixel: (r, g, b, a) at table position x, alpha times fm * opacity. */
static inline void lookup(const params *P, double x, double fm, double c[4])
{
    int64_t k = (int64_t)x;
    if (k > P->ntable - 2) k = P->ntable - 2;
    const double w = x - (double)k;
    const float *c0 = P->table + 4 * k, *c1 = c0 + 4;
    for (int q = 0; q < 3; q++) c[q] = (1.0 - w) * c0[q] + w * c1[q];
    c[3] = ((1.0 - w) * c0[3] + w * c1[3]) * fm * P->opacity;
}

static int setup(params *P, const double *value, double value_scale, const double *mass,
                 int64_t ny, int64_t nx, const float *table, int ntable, double vmin,
                 double vmax, int intensity, double mmin, double mmax, double a, double b,
                 double gamma, double opacity, const void *out)
{
    if (!value || !table || !out || ny < 0 || nx < 0 || ntable < 2) return GAEPSI_EINVAL;
    if (!(vmin > 0.0) || !(vmax > vmin) || !isfinite(vmax)) return GAEPSI_EINVAL;
    if (intensity && (!mass || !(mmin > 0.0) || !(mmax > mmin) || !isfinite(mmax) ||
                      !(b > a) || !(gamma >= 0.0)))
        return GAEPSI_EINVAL;
    *P = (params){.value = value, .mass = mass, .value_scale = value_scale,
                  .lvmin = log10(vmin), .a = intensity ? a : 0.0, .b = intensity ? b : 1.0,
                  .gamma = gamma, .opacity = opacity, .last = (double)(ntable - 1),
                  .table = table, .ntable = ntable, .intensity = intensity};
    P->vscale = 1.0 / (log10(vmax) - P->lvmin);
    P->lmmin = intensity ? log10(mmin) : 0.0;
    P->mscale = intensity ? 1.0 / (log10(mmax) - P->lmmin) : 0.0;
    return GAEPSI_OK;
}

#define SHADE_ROWS(STORE)                                                                  \
    _Pragma("omp parallel for schedule(static) num_threads(nt)")                           \
    for (int64_t j = 0; j < ny; j++) {                                                     \
        double x[BLOCK], f[BLOCK], c[4];                                                   \
        for (int64_t i0 = 0; i0 < nx; i0 += BLOCK) {                                       \
            const int n = nx - i0 < BLOCK ? (int)(nx - i0) : BLOCK;                        \
            const int64_t p0 = j * nx + i0;                                                \
            positions(&P, p0, n, x, f);                                                    \
            for (int i = 0; i < n; i++) {                                                  \
                if (f[i] < 0.0) c[0] = c[1] = c[2] = c[3] = 0.0;                           \
                else lookup(&P, x[i], f[i], c);                                            \
                STORE(rgba + 4 * (p0 + i), c);                                             \
            }                                                                              \
        }                                                                                  \
    }

#define STORE_F32(out, c) \
    do { for (int q = 0; q < 4; q++) (out)[q] = (float)(c)[q]; } while (0)
/* round(clip(c, 0, 1) * 65535): the table's colours and alpha lie in [0, 1] */
#define STORE_U16(out, c) \
    do { for (int q = 0; q < 4; q++) \
             (out)[q] = (uint16_t)(clip01((double)(float)(c)[q]) * 65535.0 + 0.5); } while (0)

int gaepsi_colormap(const double *value, double value_scale, const double *mass,
                    int64_t ny, int64_t nx, const float *table, int ntable,
                    double vmin, double vmax, int intensity, double mmin, double mmax,
                    double a, double b, double gamma, double opacity,
                    float *rgba, int threads)
{
    params P;
    const int code = setup(&P, value, value_scale, mass, ny, nx, table, ntable, vmin, vmax,
                           intensity, mmin, mmax, a, b, gamma, opacity, rgba);
    if (code) return code;
    const int nt = threads > 0 ? threads : omp_get_max_threads();
    SHADE_ROWS(STORE_F32)
    return GAEPSI_OK;
}

int gaepsi_colormap_u16(const double *value, double value_scale, const double *mass,
                        int64_t ny, int64_t nx, const float *table, int ntable,
                        double vmin, double vmax, int intensity, double mmin, double mmax,
                        double a, double b, double gamma, double opacity,
                        uint16_t *rgba, int threads)
{
    params P;
    const int code = setup(&P, value, value_scale, mass, ny, nx, table, ntable, vmin, vmax,
                           intensity, mmin, mmax, a, b, gamma, opacity, rgba);
    if (code) return code;
    const int nt = threads > 0 ? threads : omp_get_max_threads();
    SHADE_ROWS(STORE_U16)
    return GAEPSI_OK;
}
