/* 2 x 2 reduction of uint8 rows for the pyramid's coarser levels. See pyramid.h. */
#include "pyramid.h"

#include <omp.h>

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
