/* 2 x 2 reduction of uint8 rows for the pyramid's coarser levels. See pyramid.h. */
#include "pyramid.h"

#include <omp.h>
#include <stdlib.h>
#include <string.h>

/* The two-column blocks of an RGB row pair, the channel count a constant (so it vectorises). */
static void opaque_blocks3(const uint8_t *restrict r0, const uint8_t *restrict r1, int64_t full,
                           uint8_t *restrict dst)
{
    for (int64_t x = 0; x < full; x++)
        for (int k = 0; k < 3; k++) {
            const int64_t i0 = 6 * x + k, i1 = i0 + 3;
            dst[3 * x + k] = (uint8_t)((r0[i0] + r0[i1] + r1[i0] + r1[i1] + 2) >> 2);
        }
}

int gaepsi_downsample2(const uint8_t *in, int64_t nrows, int64_t width, int channels,
                       uint8_t *out, int threads)
{
    if (!in || !out || nrows < 0 || width < 0 || channels < 1) return GAEPSI_EINVAL;
    const int64_t m = (nrows + 1) / 2, wo = (width + 1) / 2, c = channels;
    const int nt = threads > 0 ? threads : omp_get_max_threads();
#pragma omp parallel for schedule(static) num_threads(nt) if (m * wo > 65536)
    for (int64_t y = 0; y < m; y++) {
        const uint8_t *r0 = in + 2 * y * width * c;
        const uint8_t *r1 = in + (2 * y + 1 < nrows ? 2 * y + 1 : nrows - 1) * width * c;
        uint8_t *dst = out + y * wo * c;
        if (c != 4) {
            const int64_t full = width / 2;          /* blocks with two columns */
            if (c == 3)
                opaque_blocks3(r0, r1, full, dst);
            else
                for (int64_t x = 0; x < full; x++)
                    for (int64_t k = 0; k < c; k++) {
                        const int64_t i0 = 2 * x * c + k, i1 = i0 + c;
                        dst[x * c + k] = (uint8_t)((r0[i0] + r0[i1] + r1[i0] + r1[i1] + 2) >> 2);
                    }
            if (wo > full)                            /* odd width: the last column twice */
                for (int64_t k = 0; k < c; k++) {
                    const int64_t i0 = 2 * full * c + k;
                    dst[full * c + k] = (uint8_t)((2 * r0[i0] + 2 * r1[i0] + 2) >> 2);
                }
            continue;
        }
        for (int64_t x = 0; x < wo; x++) {
            const int64_t i0 = 2 * x * 4, i1 = (2 * x + 1 < width ? 2 * x + 1 : width - 1) * 4;
            const uint8_t *p[4] = {r0 + i0, r0 + i1, r1 + i0, r1 + i1};
            uint32_t s = 0, col[3] = {0, 0, 0};
            for (int q = 0; q < 4; q++) {
                s += p[q][3];
                for (int k = 0; k < 3; k++) col[k] += (uint32_t)p[q][k] * p[q][3];
            }
            for (int k = 0; k < 3; k++) dst[4 * x + k] = s ? (uint8_t)((col[k] + s / 2) / s) : 0;
            dst[4 * x + 3] = (uint8_t)((s + 2) / 4);
        }
    }
    return GAEPSI_OK;
}

/* ---- one tile row's PNG files (see pyramid.h) ------------------------------------------- */

static void crc_table(uint32_t t[8][256])                     /* slice-by-8 tables of CRC-32 */
{
    for (uint32_t n = 0; n < 256; n++) {
        uint32_t c = n;
        for (int k = 0; k < 8; k++) c = c & 1 ? 0xedb88320u ^ (c >> 1) : c >> 1;
        t[0][n] = c;
    }
    for (uint32_t n = 0; n < 256; n++)
        for (int s = 1; s < 8; s++) t[s][n] = (t[s - 1][n] >> 8) ^ t[0][t[s - 1][n] & 0xff];
}

static uint32_t crc32_of(uint32_t t[8][256], const uint8_t *p, int64_t n)
{
    uint32_t c = 0xffffffffu;
    for (; n >= 8; n -= 8, p += 8) {
        c ^= (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
        c = t[7][c & 0xff] ^ t[6][(c >> 8) & 0xff] ^ t[5][(c >> 16) & 0xff] ^ t[4][c >> 24] ^
            t[3][p[4]] ^ t[2][p[5]] ^ t[1][p[6]] ^ t[0][p[7]];
    }
    for (; n > 0; n--, p++) c = t[0][(c ^ *p) & 0xff] ^ (c >> 8);
    return c ^ 0xffffffffu;
}

static inline void be32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v >> 24); p[1] = (uint8_t)(v >> 16); p[2] = (uint8_t)(v >> 8); p[3] = (uint8_t)v;
}

/* A chunk of type kind whose len data bytes are already at p + 8: length, type, CRC. */
static int64_t chunk_at(uint32_t t[8][256], uint8_t *p, const char *kind, int64_t len)
{
    be32(p, (uint32_t)len);
    memcpy(p + 4, kind, 4);
    be32(p + 8 + len, crc32_of(t, p + 4, len + 4));
    return len + 12;
}

static int64_t group_rows_of(int64_t group_bytes, int64_t rowbytes)
{
    const int64_t g = group_bytes / (rowbytes + 1);
    return g > 0 ? g : 1;
}

int64_t gaepsi_png_file_bound(int64_t height, int64_t width, int channels, int64_t group_bytes)
{
    if (height < 1 || width < 1 || channels < 1 || channels > 4 || group_bytes < 1)
        return GAEPSI_EINVAL;
    const int64_t rowbytes = width * channels, group = group_rows_of(group_bytes, rowbytes);
    const int64_t ngroups = (height + group - 1) / group;
    return 8 + 25 + 16 + 14 + ngroups * (12 + gaepsi_png_group_bound(group, rowbytes)) + 18 + 12;
}

int gaepsi_png_tile_row(const uint8_t *rows, int64_t nrows, int64_t width, int channels,
                        const int64_t *left, const int64_t *right, int64_t ntiles,
                        int64_t group_bytes, uint8_t *out, const int64_t *offsets,
                        int64_t *sizes, int threads)
{
    static const uint8_t colour[5] = {0, 0, 4, 2, 6};       /* grey, grey+alpha, RGB, RGBA */
    if (!rows || !left || !right || !out || !offsets || !sizes || nrows < 1 || width < 1 ||
        channels < 1 || channels > 4 || ntiles < 0 || group_bytes < 1)
        return GAEPSI_EINVAL;
    for (int64_t t = 0; t < ntiles; t++)
        if (left[t] < 0 || right[t] > width || right[t] <= left[t]) return GAEPSI_EINVAL;
    uint32_t (*crc)[256] = malloc(sizeof(uint32_t[8][256]));
    if (!crc) return GAEPSI_ENOMEM;
    crc_table(crc);
    const int nt = threads > 0 ? threads : omp_get_max_threads();
    int failed = 0;
#pragma omp parallel num_threads(nt) if (ntiles > 1)
    {
        uint8_t *pix = NULL, *groups = NULL;
        int64_t *gsizes = NULL;
        size_t pix_cap = 0, groups_cap = 0, gsizes_cap = 0;
#pragma omp for schedule(dynamic, 1)
        for (int64_t t = 0; t < ntiles; t++) {
            if (failed) continue;
            const int64_t w = right[t] - left[t], rowbytes = w * channels;
            const int64_t group = group_rows_of(group_bytes, rowbytes);
            const int64_t ngroups = (nrows + group - 1) / group;
            const int64_t cap = gaepsi_png_group_bound(group, rowbytes);
            const size_t need_pix = (size_t)(nrows * rowbytes), need_groups = (size_t)(ngroups * cap);
            if (need_pix > pix_cap) { free(pix); pix = malloc(need_pix); pix_cap = need_pix; }
            if (need_groups > groups_cap) {
                free(groups); groups = malloc(need_groups); groups_cap = need_groups;
            }
            if ((size_t)ngroups > gsizes_cap) {
                free(gsizes); gsizes = malloc((size_t)ngroups * sizeof *gsizes);
                gsizes_cap = (size_t)ngroups;
            }
            if (!pix || !groups || !gsizes) {
                pix_cap = groups_cap = gsizes_cap = 0;
#pragma omp atomic write
                failed = GAEPSI_ENOMEM;
                continue;
            }
            for (int64_t j = 0; j < nrows; j++)
                memcpy(pix + j * rowbytes, rows + (j * width + left[t]) * channels, (size_t)rowbytes);
            uint32_t adler = 1;
            const int code = gaepsi_png_idat(pix, nrows, rowbytes, channels, group, groups, gsizes,
                                             &adler, 1);
            if (code != GAEPSI_OK) {
#pragma omp atomic write
                failed = code;
                continue;
            }
            uint8_t *p = out + offsets[t];
            static const uint8_t sig[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
            memcpy(p, sig, 8);
            int64_t pos = 8;
            be32(p + pos + 8, (uint32_t)w);                    /* IHDR: PngStream's, 8 bits */
            be32(p + pos + 12, (uint32_t)nrows);
            p[pos + 16] = 8; p[pos + 17] = colour[channels];
            p[pos + 18] = p[pos + 19] = p[pos + 20] = 0;
            pos += chunk_at(crc, p + pos, "IHDR", 13);
            be32(p + pos + 8, (uint32_t)group);                /* gaGp: the rows of a group */
            pos += chunk_at(crc, p + pos, "gaGp", 4);
            p[pos + 8] = 0x78; p[pos + 9] = 0x01;              /* zlib header */
            pos += chunk_at(crc, p + pos, "IDAT", 2);
            for (int64_t g = 0; g < ngroups; g++) {
                memcpy(p + pos + 8, groups + g * cap, (size_t)gsizes[g]);
                pos += chunk_at(crc, p + pos, "IDAT", gsizes[g]);
            }
            p[pos + 8] = 0x03; p[pos + 9] = 0x00;              /* final empty block, Adler-32 */
            be32(p + pos + 10, adler);
            pos += chunk_at(crc, p + pos, "IDAT", 6);
            pos += chunk_at(crc, p + pos, "IEND", 0);
            sizes[t] = pos;
        }
        free(pix);
        free(groups);
        free(gsizes);
    }
    free(crc);
    return failed ? failed : GAEPSI_OK;
}
