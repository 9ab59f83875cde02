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
 * gaepsi_colormap_u16 writes the same colours as uint16 (round(c * 65535)), the form the
 * colormap stage stores its layers in (docs/stages.md). gaepsi_colormap_f32in takes float32 maps
 * (as the raster stage stores them, read with no conversion) and writes float32 (u16 = 0) or
 * uint16 (u16 != 0). gaepsi_colormap_over composites the colours straight over an RGB float32
 * frame (ny, nx, 3) instead: the bytes of gaepsi_colormap followed by gaepsi_over, in one pass
 * with no RGBA layer in memory (pipeline.frame.colour_rows). Colours are interpolated in float; uint16 is round(float colour * 65535).
 * log10 is evaluated by a polynomial (relative error below 1e-12, colormap.c) so that rows
 * vectorise; value == mass (a density layer) takes one logarithm per pixel, log10(M * scale) =
 * log10 M + log10 scale.
 * Requires 0 < vmin < vmax, ntable >= 2, and in intensity mode 0 < mmin < mmax, a < b, gamma >= 0.
 */
#ifndef GAEPSI_COLORMAP_H
#define GAEPSI_COLORMAP_H
#include "common.h"

/* CDEF BEGIN */
int gaepsi_colormap(const double *value, double value_scale, const double *mass,
                    int64_t ny, int64_t nx, const float *table, int ntable,
                    double vmin, double vmax, int intensity, double mmin, double mmax,
                    double a, double b, double gamma, double opacity,
                    float *rgba, int threads);
int gaepsi_colormap_u16(const double *value, double value_scale, const double *mass,
                        int64_t ny, int64_t nx, const float *table, int ntable,
                        double vmin, double vmax, int intensity, double mmin, double mmax,
                        double a, double b, double gamma, double opacity,
                        uint16_t *rgba, int threads);
int gaepsi_colormap_f32in(const float *value, double value_scale, const float *mass,
                          int64_t ny, int64_t nx, const float *table, int ntable,
                          double vmin, double vmax, int intensity, double mmin, double mmax,
                          double a, double b, double gamma, double opacity,
                          void *rgba, int u16, int threads);
int gaepsi_colormap_over(const double *value, double value_scale, const double *mass,
                         int64_t ny, int64_t nx, const float *table, int ntable,
                         double vmin, double vmax, int intensity, double mmin, double mmax,
                         double a, double b, double gamma, double opacity,
                         float *rgb, int threads);
/* CDEF END */
#endif
