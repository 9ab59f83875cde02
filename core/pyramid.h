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
 *
 * gaepsi_png_tile_row encodes the tiles of one tile row as whole PNG files, the bytes that
 * pipeline/formats/png.py's PngStream writes for each tile on its own (8 bits, groups of
 * max(1, group_bytes / (rowbytes + 1)) rows, core/png.c): rows is (nrows, width, channels)
 * uint8; tile t is columns [left[t], right[t]) of every row; its file goes to out + offsets[t]
 * (room: gaepsi_png_file_bound(nrows, right[t] - left[t], channels, group_bytes)), its length
 * to sizes[t]. Tiles are encoded in parallel (threads), each by one thread: the bytes do not
 * depend on the thread count.
 */
#ifndef GAEPSI_PYRAMID_H
#define GAEPSI_PYRAMID_H
#include "common.h"
#include "png.h"

/* CDEF BEGIN */
int64_t gaepsi_png_file_bound(int64_t height, int64_t width, int channels, int64_t group_bytes);
int gaepsi_png_tile_row(const uint8_t *rows, int64_t nrows, int64_t width, int channels,
                        const int64_t *left, const int64_t *right, int64_t ntiles,
                        int64_t group_bytes, uint8_t *out, const int64_t *offsets,
                        int64_t *sizes, int threads);
int gaepsi_downsample2(const uint8_t *in, int64_t nrows, int64_t width, int channels,
                       uint8_t *out, int threads);
/* CDEF END */
#endif
