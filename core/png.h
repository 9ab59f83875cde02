/* PNG image data (the zlib stream inside IDAT chunks) for the frames and pyramid tiles
 * (pipeline/formats/png.py, PngStream and png_bytes; docs/stages.md, "PNG encoding").
 *
 * Rows are filtered with PNG's Sub filter (type 1: each byte minus the byte bpp to its left) and
 * deflated (RFC 1951) as Huffman codes of the bytes, with runs of one repeated byte (5 or more)
 * coded as a literal and a match at distance 1; no other matches are searched. On smooth SPH
 * frames this is smaller than zlib level 1 and several times faster (bench/scene_bench.py).
 *
 * gaepsi_png_idat encodes nrows rows of rowbytes bytes (pixel size bpp bytes) in groups of
 * group_rows rows. Each group is one dynamic-Huffman block, or stored blocks where those are
 * smaller, not final, ending on a byte boundary (an empty stored block, as zlib's sync flush):
 * a group's bytes depend on its rows only, so the output is the same for any thread count and
 * any split of the rows into calls that keeps whole groups. Group g is written to
 * out + g * gaepsi_png_group_bound(group_rows, rowbytes), its length to sizes[g].
 * *adler (in/out) is the running Adler-32 of the filtered bytes (start: 1). The caller writes the
 * zlib header (78 01), the groups, a final empty block (03 00) and the Adler-32 (big-endian).
 * Since a group's first byte is a literal, each group also inflates on its own (the pyramid
 * stage decodes a frame group by group, pipeline/formats/image.py, iter_stripes).
 *
 * gaepsi_png_unfilter undoes PNG's row filters (any of types 0-4) of nrows filtered rows
 * (1 + rowbytes bytes each) into out; prev is the row above the first (NULL: the image's top).
 * GAEPSI_EINPUT: a row has an unknown filter type.
 */
#ifndef GAEPSI_PNG_H
#define GAEPSI_PNG_H
#include "common.h"

/* CDEF BEGIN */
int64_t gaepsi_png_group_bound(int64_t group_rows, int64_t rowbytes);
int gaepsi_png_idat(const uint8_t *pixels, int64_t nrows, int64_t rowbytes, int bpp,
                    int64_t group_rows, uint8_t *out, int64_t *sizes, uint32_t *adler,
                    int threads);
int gaepsi_png_unfilter(const uint8_t *in, int64_t nrows, int64_t rowbytes, int bpp,
                        const uint8_t *prev, uint8_t *out);
/* CDEF END */
#endif
