/* Colour mapping of raster maps into straight-alpha RGBA (docs/scenes.md, "Colour mapping").
 *
 * For pixel p with value v = value[p] * value_scale and mass M = mass[p]:
 *   t = clip((log10 v - log10 vmin) / (log10 vmax - log10 vmin), 0, 1)
 *   (R, G, B, A) = table at t * (ntable - 1), linearly interpolated between entries
 *   intensity == 0:  alpha = A * opacity
 *   intensity != 0:  u = (log10 M - log10 mmin) / (log10 mmax - log10 mmin)
 *                    f_m = clip((u - a) / (b - a), 0, 1) ^ gamma;  alpha = A * f_m * opacity
 * v <= 0 or not finite (intensity: also M <= 0 or not finite) gives (0, 0, 0, 0).
 * rgba is (ny, nx, 4) float32, row-major; rows are shaded in parallel (threads <= 0: OpenMP's
 * default), each pixel independently, so the result does not depend on threads or stripes.
 * GAEPSI_SHADE_U16 writes the same colours as uint16 (round(c * 65535)), the form the colormap
 * stage stores its layers in (docs/stages.md); GAEPSI_SHADE_OVER composites them straight over an
 * RGB float32 frame (ny, nx, 3) instead: the bytes of GAEPSI_SHADE_F32 followed by gaepsi_over,
 * in one pass with no RGBA layer in memory (pipeline.frame.colour_rows). Maps may be float64 or
 * float32 (f32, as the raster stage stores them, read with no conversion; not with OVER).
 * Colours are interpolated in float; uint16 is round(float colour * 65535).
 * log10 is evaluated by a polynomial (relative error below 1e-12, colormap.c) so that rows
 * vectorise; value == mass (a density layer) takes one logarithm per pixel, log10(M * scale) =
 * log10 M + log10 scale.
 * Requires 0 < vmin < vmax, ntable >= 2, and in intensity mode 0 < mmin < mmax, a < b, gamma >= 0.
 */
#ifndef GAEPSI_COLORMAP_H
#define GAEPSI_COLORMAP_H
#include "common.h"

/* CDEF BEGIN */
/* What gaepsi_colormap writes into out: (ny, nx, 4) float32 RGBA, the same as uint16, or the
 * colours composited over (ny, nx, 3) float32 RGB in place. */
enum gaepsi_shade_output { GAEPSI_SHADE_F32 = 0, GAEPSI_SHADE_U16 = 1, GAEPSI_SHADE_OVER = 2 };
/* One shading job: the (ny, nx) maps value and mass, float64 (f32 = 0) or float32 (f32 = 1, as
 * the raster stage stores them, read with no conversion; value may be mass itself), into out as
 * output (enum gaepsi_shade_output) says. mass is read in intensity mode only (and for
 * value == mass). */
typedef struct {
    const void *value;
    const void *mass;
    int f32;
    double value_scale;
    int64_t ny, nx;
    const float *table;    /* ntable RGBA entries in [0, 1] */
    int ntable;
    double vmin, vmax;
    int intensity;
    double mmin, mmax, a, b, gamma;
    double opacity;
    void *out;
    int output;
} gaepsi_colormap_args;
int gaepsi_colormap(const gaepsi_colormap_args *args, int threads);
/* CDEF END */
#endif
