/* The pyramid stage's pixel step: one 2 x 2 reduction of uint8 rows (pipeline/pyramid.py,
 * downsample2; docs/stages.md, pyramid).
 *
 * in: (nrows, width, channels) uint8, row-major; out: (ceil(nrows/2), ceil(width/2), channels).
 * Output pixel (x, y) is the mean of input rows 2y, min(2y+1, nrows-1) and columns 2x,
 * min(2x+1, width-1) (a partial block on an odd edge averages the pixels it has, each counted
 * as often as the padding repeats it):
 *   channels != 4: (a + b + c + d + 2) >> 2 per channel (opaque);
 *   channels == 4: premultiplied: S = sum of alphas, colour = (sum(colour * alpha) + S/2) / S
 *                  (0 where S = 0), alpha = (S + 2) / 4 (integer divisions).
 */
#ifndef GAEPSI_PYRAMID_H
#define GAEPSI_PYRAMID_H
#include "common.h"

/* CDEF BEGIN */
int gaepsi_downsample2(const uint8_t *in, int64_t nrows, int64_t width, int channels,
                       uint8_t *out, int threads);
/* CDEF END */
#endif
