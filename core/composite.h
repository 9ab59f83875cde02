/* Porter–Duff "over" of a straight-alpha RGBA layer onto an opaque RGB frame, in place:
 *   C = alpha * T + (1 - alpha) * B   per channel (B the frame, T the layer's colour).
 * rgb is (npix, 3) float32, rgba (npix, 4) float32 (any stripe of rows, row-major). Alpha is
 * clipped to [0, 1]; a NaN alpha or colour counts as transparent. Pixels are independent, so the
 * result does not depend on threads (<= 0: OpenMP's default) or on the stripe split.
 * gaepsi_over_u16 takes the layer as uint16 RGBA (value / 65535, the colormap stage's layers).
 *
 * gaepsi_quantize8: float colour in [0, 1] -> uint8, dithered (docs/stages.md, "Dithering"):
 *   q = clip(floor(255 c + 1/2 + n), 0, 255),  c <= 0 (or NaN) -> 0,  c >= 1 -> 255,
 * n triangular noise on (-1, 1) (the sum of two uniforms), one value per pixel shared by its
 * channels, from an integer hash of the pixel's global (row0 + j, col0 + i): the same bytes for
 * any split into stripes or windows and any thread count. dither = 0 rounds instead (n = 0).
 * channels: 1 to 4.
 */
#ifndef GAEPSI_COMPOSITE_H
#define GAEPSI_COMPOSITE_H
#include "common.h"

/* CDEF BEGIN */
int gaepsi_over(float *rgb, const float *rgba, int64_t npix, int threads);
int gaepsi_over_u16(float *rgb, const uint16_t *rgba, int64_t npix, int threads);
int gaepsi_quantize8(const float *pixels, int64_t nrows, int64_t nx, int channels, int64_t row0,
                     int64_t col0, int dither, uint8_t *out, int threads);
/* CDEF END */

/* For the point drawers: composite colour c with coverage alpha onto one RGB pixel. */
static inline void gaepsi_over_pixel(float *dst, const float *c, double alpha)
{
    if (!(alpha > 0.0)) return;
    if (alpha > 1.0) alpha = 1.0;
    for (int k = 0; k < 3; k++) dst[k] = (float)(alpha * c[k] + (1.0 - alpha) * dst[k]);
}
#endif
