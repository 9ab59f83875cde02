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

/* log10(x) in float for finite x > 0 (float32 maps): the same scheme as fast_log10, the series
 * to s^9 (relative error below 1e-7, float's own); subnormal x is scaled by 2^24 first. */
static inline float fast_log10f(float x)
{
    const int sub = x < 1.17549435e-38f;
    x = sub ? x * 16777216.0f : x;
    uint32_t bits;
    memcpy(&bits, &x, sizeof bits);
    const int32_t k = (int32_t)((bits >> 23) & 0xff);
    const uint32_t mb = (bits & 0x007fffffU) | 0x3f800000U;                     /* [1, 2) */
    float m;
    memcpy(&m, &mb, sizeof m);
    const int big = m > 1.41421356f;
    m = big ? 0.5f * m : m;
    const float e = (float)(k - 127 - (sub ? 24 : 0) + (big ? 1 : 0));
    const float s = (m - 1.0f) / (m + 1.0f), s2 = s * s;
    const float p = 1.0f + s2 * (1.0f / 3 + s2 * (1.0f / 5 + s2 * (1.0f / 7 + s2 * (1.0f / 9))));
    return e * 0.301029996f + (2.0f * s * p) * 0.434294482f;
}

typedef struct {
    const double *value, *mass;        /* float64 maps, or */
    const float *value32, *mass32;     /* float32 maps (as the raster stage stores them) */
    double value_scale, lvscale, lvmin, vscale, lmmin, mscale, a, b, gamma, opacity, last;
    const float *table;
    int ntable, intensity, same;       /* same: value is the mass map (a density layer) */
} params;

/* Table positions x in [0, last] and mass factors f (1 in simple mode; -1: transparent) of
 * the pixels [p, p + n). A density layer takes one logarithm: log10(M s) = log10 M + log10 s. */
static void positions32(const params *P, int64_t p, int n, double *x, float *f)
{
    const float *v = P->value32 + p, *mass = P->same ? v : P->mass32 + p;
    const float huge = 3.40282347e38f, lvscale = (float)P->lvscale, lvmin = (float)P->lvmin;
    const float vscale = (float)P->vscale, last = (float)P->last;
    const float lmmin = (float)P->lmmin, mscale = (float)P->mscale;
    const float a = (float)P->a, inv_ba = (float)(1.0 / (P->b - P->a));
    float lm[BLOCK];
#pragma omp simd
    for (int i = 0; i < n; i++) {
        const int ok = (v[i] > 0.0f) & (v[i] <= huge);
        const float l = fast_log10f(ok ? v[i] : 1.0f);
        lm[i] = l;
        const float t = (l + lvscale - lvmin) * vscale;
        x[i] = (double)((t < 0.0f ? 0.0f : (t > 1.0f ? 1.0f : t)) * last);
        f[i] = ok ? 1.0f : -1.0f;
    }
    if (P->intensity) {
#pragma omp simd
        for (int i = 0; i < n; i++) {
            const float mi = mass[i];
            const int ok = (mi > 0.0f) & (mi <= huge) & (f[i] > 0.0f);
            const float l = P->same ? lm[i] : fast_log10f(ok ? mi : 1.0f);
            float u = ((l - lmmin) * mscale - a) * inv_ba;
            u = u < 0.0f ? 0.0f : (u > 1.0f ? 1.0f : u);
            f[i] = ok ? u : -1.0f;
        }
    }
    if (P->intensity && P->gamma != 1.0)
        for (int i = 0; i < n; i++)
            if (f[i] >= 0.0f) f[i] = (float)pow(f[i], P->gamma);
}

static void positions(const params *P, int64_t p, int n, double *x, float *f)
{
    if (P->value32) {
        positions32(P, p, n, x, f);
        return;
    }
    double v[BLOCK], m[BLOCK];
    if (P->value32) {
        for (int i = 0; i < n; i++) v[i] = P->value32[p + i];
        if (P->intensity && !P->same)
            for (int i = 0; i < n; i++) m[i] = P->mass32[p + i];
    } else {
        for (int i = 0; i < n; i++) v[i] = P->value[p + i];
        if (P->intensity && !P->same)
            for (int i = 0; i < n; i++) m[i] = P->mass[p + i];
    }
    const double *mass = P->same ? v : m;
    const double huge = 1.7976931348623157e308;
    double lm[BLOCK];
#pragma omp simd
    for (int i = 0; i < n; i++) {
        const double vs = v[i] * P->value_scale;
        const int ok = (vs > 0.0) & (vs <= huge);
        double lv;
        if (P->same) {
            const double l = fast_log10(ok ? v[i] : 1.0);
            lm[i] = l;
            lv = l + P->lvscale;
        } else {
            lv = fast_log10(ok ? vs : 1.0);
        }
        x[i] = clip01((lv - P->lvmin) * P->vscale) * P->last;
        f[i] = ok ? 1.0f : -1.0f;
    }
    if (P->intensity) {
#pragma omp simd
        for (int i = 0; i < n; i++) {
            const double mi = mass[i];
            const int ok = (mi > 0.0) & (mi <= huge) & (f[i] > 0.0f);
            const double l = P->same ? lm[i] : fast_log10(ok ? mi : 1.0);
            const double u = clip01(((l - P->lmmin) * P->mscale - P->a) / (P->b - P->a));
            f[i] = ok ? (float)u : -1.0f;
        }
    }
    if (P->intensity && P->gamma != 1.0)
        for (int i = 0; i < n; i++)
            if (f[i] >= 0.0f) f[i] = (float)pow(f[i], P->gamma);
}

/* The colours of the pixels [p, p + n): (r, g, b, a) at table position x, in float, alpha
 * times f * opacity; (0, 0, 0, 0) where f < 0. */
static inline void lookup(const params *P, const double *x, const float *f, int n, float *c)
{
    const int top = P->ntable - 2;
    const float opacity = (float)P->opacity;
    for (int i = 0; i < n; i++) {
        int k = (int)x[i];
        k = k > top ? top : k;
        const float w = (float)(x[i] - (double)k), fm = f[i] < 0.0f ? 0.0f : f[i] * opacity;
        const float keep = f[i] < 0.0f ? 0.0f : 1.0f;
        const float *c0 = P->table + 4 * k;
        float *o = c + 4 * i;
        for (int q = 0; q < 4; q++) o[q] = ((1.0f - w) * c0[q] + w * c0[4 + q]) * keep;
        o[3] *= fm;
    }
}

static int setup(params *P, const double *value, const float *value32, double value_scale,
                 const double *mass, const float *mass32, int64_t ny, int64_t nx,
                 const float *table, int ntable, double vmin, double vmax, int intensity,
                 double mmin, double mmax, double a, double b, double gamma, double opacity,
                 const void *out)
{
    if ((!value && !value32) || !table || !out || ny < 0 || nx < 0 || ntable < 2)
        return GAEPSI_EINVAL;
    if (!(vmin > 0.0) || !(vmax > vmin) || !isfinite(vmax)) return GAEPSI_EINVAL;
    if (intensity && ((!mass && !mass32) || !(mmin > 0.0) || !(mmax > mmin) || !isfinite(mmax) ||
                      !(b > a) || !(gamma >= 0.0)))
        return GAEPSI_EINVAL;
    *P = (params){.value = value, .mass = mass, .value32 = value32, .mass32 = mass32,
                  .value_scale = value_scale, .lvmin = log10(vmin),
                  .a = intensity ? a : 0.0, .b = intensity ? b : 1.0,
                  .gamma = gamma, .opacity = opacity, .last = (double)(ntable - 1),
                  .table = table, .ntable = ntable, .intensity = intensity};
    /* one logarithm per pixel where the value is the mass map scaled (a positive finite scale) */
    P->same = value32 ? (const void *)value32 == (const void *)mass32 || !intensity
                      : (const void *)value == (const void *)mass || !intensity;
    P->same = P->same && value_scale > 0.0 && isfinite(value_scale);
    P->lvscale = P->same || value32 ? log10(value_scale) : 0.0;
    if (value32 && !(value_scale > 0.0 && isfinite(value_scale))) return GAEPSI_EINVAL;
    P->vscale = 1.0 / (log10(vmax) - P->lvmin);
    P->lmmin = intensity ? log10(mmin) : 0.0;
    P->mscale = intensity ? 1.0 / (log10(mmax) - P->lmmin) : 0.0;
    return GAEPSI_OK;
}

#define SHADE_ROWS(OUT, STORE)                                                             \
    _Pragma("omp parallel for schedule(static) num_threads(nt)")                           \
    for (int64_t j = 0; j < ny; j++) {                                                     \
        double x[BLOCK];                                                                   \
        float f[BLOCK], c[4 * BLOCK];                                                      \
        for (int64_t i0 = 0; i0 < nx; i0 += BLOCK) {                                       \
            const int n = nx - i0 < BLOCK ? (int)(nx - i0) : BLOCK;                        \
            const int64_t p0 = j * nx + i0;                                                \
            positions(P, p0, n, x, f);                                                     \
            lookup(P, x, f, n, c);                                                         \
            STORE((OUT) + 4 * p0, c, 4 * n);                                               \
        }                                                                                  \
    }

#define STORE_F32(out, c, m) memcpy((out), (c), sizeof(float) * (size_t)(m))
/* round(clip(c, 0, 1) * 65535): the table's colours and alpha lie in [0, 1] */
#define STORE_U16(out, c, m)                                                               \
    do {                                                                                   \
        _Pragma("omp simd")                                                                \
        for (int q = 0; q < (m); q++)                                                      \
            (out)[q] = (uint16_t)(clip01((double)(c)[q]) * 65535.0 + 0.5);                 \
    } while (0)

/* The colours of the pixels [p, p + n) composited over the RGB pixels rgb[p..p + n):
 * exactly lookup() then gaepsi_over_pixel() with the colour's own alpha (in double), what
 * gaepsi_over does with the float32 RGBA that gaepsi_colormap writes, but with no RGBA
 * stored and in one pass over the frame. */
static inline void over_rows(const float *c, int n, float *rgb)
{
#pragma omp simd
    for (int i = 0; i < n; i++) {
        double alpha = (double)c[4 * i + 3];
        const int keep = !(alpha > 0.0);
        alpha = alpha > 1.0 ? 1.0 : alpha;
        for (int k = 0; k < 3; k++) {
            const float d = rgb[3 * i + k];
            const float o = (float)(alpha * (double)c[4 * i + k] + (1.0 - alpha) * (double)d);
            rgb[3 * i + k] = keep ? d : o;
        }
    }
}

/* Every row of the (ny, nx) maps set up in P into rgba: uint16 (u16) or float32. */
static void shade(const params *P, int64_t ny, int64_t nx, void *rgba, int u16, int threads)
{
    const int nt = threads > 0 ? threads : omp_get_max_threads();
    if (u16) {
        uint16_t *out = rgba;
        SHADE_ROWS(out, STORE_U16)
    } else {
        float *out = rgba;
        SHADE_ROWS(out, STORE_F32)
    }
}

int gaepsi_colormap(const double *value, double value_scale, const double *mass,
                    int64_t ny, int64_t nx, const float *table, int ntable,
                    double vmin, double vmax, int intensity, double mmin, double mmax,
                    double a, double b, double gamma, double opacity,
                    float *rgba, int threads)
{
    params P;
    const int code = setup(&P, value, NULL, value_scale, mass, NULL, ny, nx, table, ntable,
                           vmin, vmax, intensity, mmin, mmax, a, b, gamma, opacity, rgba);
    if (code) return code;
    shade(&P, ny, nx, rgba, 0, threads);
    return GAEPSI_OK;
}

int gaepsi_colormap_u16(const double *value, double value_scale, const double *mass,
                        int64_t ny, int64_t nx, const float *table, int ntable,
                        double vmin, double vmax, int intensity, double mmin, double mmax,
                        double a, double b, double gamma, double opacity,
                        uint16_t *rgba, int threads)
{
    params P;
    const int code = setup(&P, value, NULL, value_scale, mass, NULL, ny, nx, table, ntable,
                           vmin, vmax, intensity, mmin, mmax, a, b, gamma, opacity, rgba);
    if (code) return code;
    shade(&P, ny, nx, rgba, 1, threads);
    return GAEPSI_OK;
}

int gaepsi_colormap_f32in(const float *value, double value_scale, const float *mass,
                          int64_t ny, int64_t nx, const float *table, int ntable,
                          double vmin, double vmax, int intensity, double mmin, double mmax,
                          double a, double b, double gamma, double opacity,
                          void *rgba, int u16, int threads)
{
    params P;
    const int code = setup(&P, NULL, value, value_scale, NULL, mass, ny, nx, table, ntable,
                           vmin, vmax, intensity, mmin, mmax, a, b, gamma, opacity, rgba);
    if (code) return code;
    shade(&P, ny, nx, rgba, u16, threads);
    return GAEPSI_OK;
}

int gaepsi_colormap_over(const double *value, double value_scale, const double *mass,
                         int64_t ny, int64_t nx, const float *table, int ntable,
                         double vmin, double vmax, int intensity, double mmin, double mmax,
                         double a, double b, double gamma, double opacity,
                         float *rgb, int threads)
{
    params P;
    const int code = setup(&P, value, NULL, value_scale, mass, NULL, ny, nx, table, ntable,
                           vmin, vmax, intensity, mmin, mmax, a, b, gamma, opacity, rgb);
    if (code) return code;
    const params *PP = &P;
    const int nt = threads > 0 ? threads : omp_get_max_threads();
#pragma omp parallel for schedule(static) num_threads(nt)
    for (int64_t j = 0; j < ny; j++) {
        double x[BLOCK];
        float f[BLOCK], c[4 * BLOCK];
        for (int64_t i0 = 0; i0 < nx; i0 += BLOCK) {
            const int n = nx - i0 < BLOCK ? (int)(nx - i0) : BLOCK;
            const int64_t p0 = j * nx + i0;
            positions(PP, p0, n, x, f);
            lookup(PP, x, f, n, c);
            over_rows(c, n, rgb + 3 * p0);
        }
    }
    return GAEPSI_OK;
}
