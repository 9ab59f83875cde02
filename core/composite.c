/* Porter–Duff over and the dithered quantisation to 8 bits, pixel-parallel. See composite.h. */
#include "composite.h"

/* Selects between values that could raise a floating-point flag do not block if-conversion,
 * so the pixel loops vectorise (no one reads the flags). */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("no-trapping-math")
#endif

#include <math.h>
#include <omp.h>

int gaepsi_over(float *rgb, const float *rgba, int64_t npix, int threads)
{
    if (!rgb || !rgba || npix < 0) return GAEPSI_EINVAL;
    const int nt = threads > 0 ? threads : omp_get_max_threads();
#pragma omp parallel for schedule(static) num_threads(nt)
    for (int64_t p = 0; p < npix; p++) {
        const float *t = rgba + 4 * p;
        if (!(isfinite(t[0]) && isfinite(t[1]) && isfinite(t[2]))) continue;
        gaepsi_over_pixel(rgb + 3 * p, t, (double)t[3]);
    }
    return GAEPSI_OK;
}

int gaepsi_over_u16(float *rgb, const uint16_t *rgba, int64_t npix, int threads)
{
    if (!rgb || !rgba || npix < 0) return GAEPSI_EINVAL;
    const int nt = threads > 0 ? threads : omp_get_max_threads();
    const float unit = 1.0f / 65535.0f;
#pragma omp parallel for simd schedule(static) num_threads(nt)
    for (int64_t p = 0; p < npix; p++) {
        const uint16_t *t = rgba + 4 * p;
        float *d = rgb + 3 * p;
        const float a = (float)t[3] * unit;
        for (int k = 0; k < 3; k++) d[k] = a * ((float)t[k] * unit) + (1.0f - a) * d[k];
    }
    return GAEPSI_OK;
}

/* A 32-bit integer hash (lowbias32, C. Wellons): every input bit changes every output bit. */
static inline uint32_t mix32(uint32_t x)
{
    x ^= x >> 16;
    x *= 0x7feb352dU;
    x ^= x >> 15;
    x *= 0x846ca68bU;
    x ^= x >> 16;
    return x;
}

#define QBLOCK 256

int gaepsi_quantize8(const float *pixels, int64_t nrows, int64_t nx, int channels, int64_t row0,
                     int64_t col0, int dither, uint8_t *out, int threads)
{
    if (!pixels || !out || nrows < 0 || nx < 0 || channels < 1 || channels > 4 || row0 < 0 ||
        col0 < 0)
        return GAEPSI_EINVAL;
    const int nt = threads > 0 ? threads : omp_get_max_threads();
    const float amp = dither ? 1.0f / 65536.0f : 0.0f, off = dither ? 1.0f : 0.0f;
    const int c = channels;
#pragma omp parallel for schedule(static) num_threads(nt)
    for (int64_t j = 0; j < nrows; j++) {
        const uint32_t rowkey = mix32((uint32_t)(row0 + j) ^ 0x9e3779b9U);
        const float *src = pixels + j * nx * c;
        uint8_t *dst = out + j * nx * c;
        float noise[QBLOCK], spread[4 * QBLOCK];
        for (int64_t i0 = 0; i0 < nx; i0 += QBLOCK) {
            const int n = nx - i0 < QBLOCK ? (int)(nx - i0) : QBLOCK;
            /* one noise value per pixel, shared by its channels */
#pragma omp simd
            for (int i = 0; i < n; i++) {
                const uint32_t h = mix32((uint32_t)(col0 + i0 + i) * 0x85ebca6bU + rowkey);
                /* two 16-bit uniforms: (u1 + u2) / 65536 - 1 is triangular on (-1, 1) */
                noise[i] = ((float)(h & 0xffffU) + (float)(h >> 16) + 1.0f) * amp - off;
            }
            for (int i = 0; i < n; i++)
                for (int k = 0; k < c; k++) spread[i * c + k] = noise[i];
            const float *s = src + i0 * c;
            uint8_t *d = dst + i0 * c;
#pragma omp simd
            for (int k = 0; k < n * c; k++) {
                const float v = s[k];
                float q = floorf(v * 255.0f + 0.5f + spread[k]);
                q = q < 0.0f ? 0.0f : (q > 255.0f ? 255.0f : q);
                q = v > 0.0f ? q : 0.0f;            /* 0, negative and NaN: black */
                q = v >= 1.0f ? 255.0f : q;
                d[k] = (uint8_t)q;
            }
        }
    }
    return GAEPSI_OK;
}
