/* PNG image data: Sub filter, Huffman-only deflate with runs at distance 1. See png.h. */
#include "png.h"

#include <omp.h>
#include <stdlib.h>
#include <string.h>

#define MAXLIT 286                  /* literal/length alphabet: 0-255, 256 end of block, lengths */
#define NDIST 2                     /* distance codes 0 (distance 1) and 1 (unused, keeps it complete) */
#define NCL 19                      /* code-length alphabet */
#define STORED_MAX 65535

/* ---- bits, LSB first (RFC 1951, 3.1.1) ---------------------------------------------------- */

typedef struct {
    uint8_t *out;
    int64_t pos;
    uint64_t acc;
    int nbits;
} bits_t;

static inline void put(bits_t *b, uint32_t value, int n)
{
    b->acc |= (uint64_t)value << b->nbits;
    b->nbits += n;
    if (b->nbits >= 32) {
        const uint32_t w = (uint32_t)b->acc;
        memcpy(b->out + b->pos, &w, 4);        /* little-endian: the x86-64 this core targets */
        b->pos += 4;
        b->acc >>= 32;
        b->nbits -= 32;
    }
}

static void align(bits_t *b)            /* pad to a byte boundary and flush every whole byte */
{
    while (b->nbits > 0) {
        b->out[b->pos++] = (uint8_t)b->acc;
        b->acc >>= 8;
        b->nbits = b->nbits > 8 ? b->nbits - 8 : 0;
    }
    b->acc = 0;
}

/* ---- length codes (RFC 1951, 3.2.5) -------------------------------------------------------- */

static const uint16_t LEN_BASE[29] = {3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31,
                                      35, 43, 51, 59, 67, 83, 99, 115, 131, 163, 195, 227, 258};
static const uint8_t LEN_EXTRA[29] = {0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2,
                                      3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0};

static void length_codes(uint8_t lcode[259])   /* index into LEN_BASE of each length 3..258 */
{
    for (int len = 0, k = 0; len <= 258; len++) {
        while (k < 28 && LEN_BASE[k + 1] <= len) k++;
        lcode[len] = (uint8_t)k;
    }
}

/* ---- Huffman code lengths, limited to maxbits ---------------------------------------------- */

typedef struct { uint32_t freq; int sym; } leaf_t;

static int by_freq(const void *a, const void *b)
{
    const leaf_t *x = a, *y = b;
    if (x->freq != y->freq) return x->freq < y->freq ? -1 : 1;
    return x->sym - y->sym;
}

/* Code lengths len[0..n) of an optimal prefix code for freq, no longer than maxbits; at least
 * two symbols get a code (a complete code, as inflaters require), zero-frequency ones none. */
static void code_lengths(const uint32_t *freq, int n, int maxbits, uint8_t *len)
{
    if (n <= 0 || n > MAXLIT) return;          /* callers pass 19, 30 or 286 symbols */
    leaf_t leaf[MAXLIT];
    int m = 0;
    for (int s = 0; s < n; s++)
        if (freq[s]) leaf[m++] = (leaf_t){freq[s], s};
    for (int s = 0; m < 2 && s < n; s++)          /* pad to two symbols */
        if (!freq[s] && (m == 0 || leaf[0].sym != s)) leaf[m++] = (leaf_t){1, s};
    qsort(leaf, (size_t)m, sizeof leaf[0], by_freq);
    memset(len, 0, (size_t)n);
    /* two-queue Huffman: leaves 0..m-1 sorted, internal nodes m..2m-2 made in weight order */
    uint64_t weight[2 * MAXLIT];
    int parent[2 * MAXLIT] = {0};
    for (int i = 0; i < m; i++) weight[i] = leaf[i].freq;
    int li = 0, ni = m;
    for (int next = m; next < 2 * m - 1; next++) {
        int pick[2];
        for (int q = 0; q < 2; q++)
            pick[q] = (li < m && (ni >= next || weight[li] <= weight[ni])) ? li++ : ni++;
        weight[next] = weight[pick[0]] + weight[pick[1]];
        parent[pick[0]] = parent[pick[1]] = next;
    }
    int depth[2 * MAXLIT];
    depth[2 * m - 2] = 0;
    int count[64] = {0};
    for (int k = 2 * m - 3; k >= 0; k--) {
        depth[k] = depth[parent[k]] + 1;
        if (k < m) count[depth[k] < 63 ? depth[k] : 63]++;
    }
    /* limit: leaves deeper than maxbits move up to it, then each surplus unit of the Kraft sum
     * (in 2^-maxbits) is removed by taking a code at maxbits out and splitting a shorter one */
    for (int d = maxbits + 1; d < 64; d++) {
        count[maxbits] += count[d];
        count[d] = 0;
    }
    uint64_t kraft = 0;
    for (int d = 1; d <= maxbits; d++) kraft += (uint64_t)count[d] << (maxbits - d);
    while (kraft > (1ULL << maxbits)) {
        count[maxbits]--;
        for (int d = maxbits - 1; d >= 1; d--)
            if (count[d]) {
                count[d]--;
                count[d + 1] += 2;
                break;
            }
        kraft--;
    }
    /* the most frequent symbols take the shortest codes */
    int k = m - 1;
    for (int d = 1; d <= maxbits; d++)
        for (int c = 0; c < count[d]; c++) len[leaf[k--].sym] = (uint8_t)d;
}

/* Canonical codes (RFC 1951, 3.2.2), bit-reversed for the LSB-first writer. */
static void canonical(const uint8_t *len, int n, uint16_t *code)
{
    int count[16] = {0}, next[16] = {0};
    for (int s = 0; s < n; s++) count[len[s]]++;
    count[0] = 0;
    for (int d = 1, c = 0; d < 16; d++) {
        c = (c + count[d - 1]) << 1;
        next[d] = c;
    }
    for (int s = 0; s < n; s++) {
        const int l = len[s];
        if (!l) { code[s] = 0; continue; }
        uint32_t c = (uint32_t)next[l]++, r = 0;
        for (int i = 0; i < l; i++) { r = (r << 1) | (c & 1); c >>= 1; }
        code[s] = (uint16_t)r;
    }
}

/* ---- one group ------------------------------------------------------------------------------ */

/* The tokens of buf[0..n): bytes are literals, taken 16 at a time; where the next 16 bytes all
 * equal the last byte (a flat run: the Sub filter makes one of every flat area of the image),
 * the run, as far as it goes, becomes matches at distance 1 of at most 258 bytes (a remainder
 * under 3 stays literals). run_at gives the length of that run at i, or 0. */
#define CHUNK 16

static inline int64_t run_at(const uint8_t *buf, int64_t i, int64_t n, uint8_t v)
{
    if (i < 1 || i + CHUNK > n) return 0;
    const uint64_t pat = 0x0101010101010101ULL * v;
    uint64_t w0, w1;
    memcpy(&w0, buf + i, 8);
    memcpy(&w1, buf + i + 8, 8);
    if ((w0 ^ pat) | (w1 ^ pat)) return 0;
    int64_t r = CHUNK;
    while (i + r + 8 <= n) {
        memcpy(&w0, buf + i + r, 8);
        const uint64_t x = w0 ^ pat;
        if (x) return r + (__builtin_ctzll(x) >> 3);
        r += 8;
    }
    while (i + r < n && buf[i + r] == v) r++;
    return r;
}

/* The matches a run of r bytes becomes: calls match(len) for each, returns the bytes left as
 * literals (0-2). */
#define RUN_MATCHES(r, MATCH)                                              \
    do {                                                                   \
        while ((r) >= 3) {                                                 \
            int m_ = (r) > 258 ? 258 : (int)(r);                           \
            if ((r) - m_ > 0 && (r) - m_ < 3) m_ -= 3;   /* leave >= 3 */  \
            MATCH(m_);                                                     \
            (r) -= m_;                                                     \
        }                                                                  \
    } while (0)

/* Count the symbols of buf[0..n) into hist (literal/length alphabet, then the distances). */
static void count_tokens(const uint8_t *buf, int64_t n, const uint8_t *lcode, uint32_t *hist)
{
    uint32_t h[4][256];
    memset(h, 0, sizeof h);
    int64_t i = 0;
    while (i < n) {
        int64_t r = i > 0 ? run_at(buf, i, n, buf[i - 1]) : 0;
        if (r) {
            const uint8_t v = buf[i - 1];
            i += r;
#define COUNT_MATCH(m) do { hist[257 + lcode[m]]++; hist[MAXLIT]++; } while (0)
            RUN_MATCHES(r, COUNT_MATCH);
#undef COUNT_MATCH
            h[0][v] += (uint32_t)r;
            continue;
        }
        const int64_t end = i + CHUNK < n ? i + CHUNK : n;
        for (; i + 4 <= end; i += 4) {
            h[0][buf[i]]++; h[1][buf[i + 1]]++; h[2][buf[i + 2]]++; h[3][buf[i + 3]]++;
        }
        for (; i < end; i++) h[0][buf[i]]++;
    }
    for (int s = 0; s < 256; s++) hist[s] += h[0][s] + h[1][s] + h[2][s] + h[3][s];
}

/* Write the symbols of buf[0..n) with the codes (the bit writer's state in registers; 8-byte
 * stores, so out needs 8 bytes of slack). */
static void emit_tokens(const uint8_t *buf, int64_t n, const uint8_t *lcode, bits_t *b,
                        const uint16_t *code, const uint8_t *len)
{
    uint8_t *out = b->out;
    int64_t pos = b->pos;
    uint64_t acc = b->acc;
    int nbits = b->nbits;
#define ADD(value, nb) do { acc |= (uint64_t)(value) << nbits; nbits += (nb); } while (0)
#define FLUSH()                                                         \
    do {                                                                \
        memcpy(out + pos, &acc, 8);                                     \
        pos += nbits >> 3;                                              \
        acc = (nbits >> 3) == 8 ? 0 : acc >> (nbits & ~7);              \
        nbits &= 7;                                                     \
    } while (0)
#define LIT(v) ADD(code[v], len[v])
    FLUSH();
    int64_t i = 0;
    while (i < n) {
        int64_t r = i > 0 ? run_at(buf, i, n, buf[i - 1]) : 0;
        if (r) {
            const uint8_t v = buf[i - 1];
            i += r;
#define EMIT_MATCH(m)                                                   \
    do {                                                                \
        const int k_ = lcode[m];                                        \
        ADD(code[257 + k_], len[257 + k_]);                             \
        ADD((uint32_t)((m) - LEN_BASE[k_]), LEN_EXTRA[k_]);             \
        ADD(code[MAXLIT], len[MAXLIT]);      /* distance code 0: 1 */   \
        FLUSH();                                                        \
    } while (0)
            RUN_MATCHES(r, EMIT_MATCH);
#undef EMIT_MATCH
            while (r-- > 0) { LIT(v); FLUSH(); }
            continue;
        }
        const int64_t end = i + CHUNK < n ? i + CHUNK : n;
        for (; i + 3 <= end; i += 3) {      /* 3 codes of <= 15 bits after a flush: <= 52 bits */
            LIT(buf[i]); LIT(buf[i + 1]); LIT(buf[i + 2]);
            FLUSH();
        }
        for (; i < end; i++) { LIT(buf[i]); FLUSH(); }
    }
#undef LIT
#undef FLUSH
#undef ADD
    b->pos = pos;
    b->acc = acc;
    b->nbits = nbits;
}

static const uint8_t CL_ORDER[NCL] = {16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14,
                                      1, 15};

/* The code lengths of both alphabets as code-length symbols (RFC 1951, 3.2.7): sym[k] (0-18)
 * with its extra bits ext[k]; returns their count. */
static int rle_lengths(const uint8_t *lens, int n, uint8_t *sym, uint8_t *ext)
{
    int k = 0;
    for (int i = 0; i < n;) {
        const uint8_t v = lens[i];
        int run = 1;
        while (i + run < n && lens[i + run] == v) run++;
        i += run;
        if (v == 0) {
            while (run >= 11) {
                const int r = run < 138 ? run : 138;
                sym[k] = 18; ext[k++] = (uint8_t)(r - 11); run -= r;
            }
            if (run >= 3) { sym[k] = 17; ext[k++] = (uint8_t)(run - 3); run = 0; }
        } else {
            sym[k] = v; ext[k++] = 0; run--;
            while (run >= 3) {
                const int r = run < 6 ? run : 6;
                sym[k] = 16; ext[k++] = (uint8_t)(r - 3); run -= r;
            }
        }
        while (run-- > 0) { sym[k] = v; ext[k++] = 0; }
    }
    return k;
}

static const uint8_t CL_EXTRA[NCL] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2, 3, 7};

/* Deflate buf[0..n) at b (not final), ending on a byte boundary. */
static void deflate_group(const uint8_t *buf, int64_t n, const uint8_t *lcode, bits_t *b)
{
    uint32_t hist[MAXLIT + NDIST] = {0};
    count_tokens(buf, n, lcode, hist);
    hist[256] = 1;
    uint8_t len[MAXLIT + NDIST];
    code_lengths(hist, MAXLIT, 15, len);
    code_lengths(hist + MAXLIT, NDIST, 15, len + MAXLIT);
    int hlit = MAXLIT;
    while (hlit > 257 && !len[hlit - 1]) hlit--;
    uint8_t lens[MAXLIT + NDIST], clsym[MAXLIT + NDIST], clext[MAXLIT + NDIST];
    memcpy(lens, len, (size_t)hlit);
    memcpy(lens + hlit, len + MAXLIT, NDIST);
    const int ncl = rle_lengths(lens, hlit + NDIST, clsym, clext);
    uint32_t clhist[NCL] = {0};
    for (int k = 0; k < ncl; k++) clhist[clsym[k]]++;
    uint8_t cllen[NCL];
    uint16_t clcode[NCL];
    code_lengths(clhist, NCL, 7, cllen);
    int hclen = NCL;
    while (hclen > 4 && !cllen[CL_ORDER[hclen - 1]]) hclen--;
    /* cost in bits of the dynamic block, against stored blocks */
    uint64_t cost = 3 + 5 + 5 + 4 + 3 * (uint64_t)hclen;
    for (int k = 0; k < ncl; k++) cost += cllen[clsym[k]] + CL_EXTRA[clsym[k]];
    for (int s = 0; s < MAXLIT + NDIST; s++) cost += (uint64_t)hist[s] * len[s];
    for (int k = 0; k < 29; k++) cost += (uint64_t)hist[257 + k] * LEN_EXTRA[k];
    const uint64_t stored = 8 * ((uint64_t)n + 5 * (uint64_t)((n + STORED_MAX - 1) / STORED_MAX)) + 8;
    if (cost + 3 + 7 + 32 >= stored) {
        for (int64_t p = 0; p < n; p += STORED_MAX) {
            const uint32_t m = (uint32_t)(n - p < STORED_MAX ? n - p : STORED_MAX);
            put(b, 0, 3);                                       /* BFINAL 0, BTYPE 00 */
            align(b);
            const uint8_t head[4] = {(uint8_t)m, (uint8_t)(m >> 8), (uint8_t)~m,
                                     (uint8_t)(~m >> 8)};
            memcpy(b->out + b->pos, head, 4);
            memcpy(b->out + b->pos + 4, buf + p, m);
            b->pos += 4 + m;
        }
        return;
    }
    uint16_t code[MAXLIT + NDIST];
    canonical(len, MAXLIT, code);
    canonical(len + MAXLIT, NDIST, code + MAXLIT);
    canonical(cllen, NCL, clcode);
    put(b, 0 | (2 << 1), 3);                                  /* BFINAL 0, BTYPE 10 */
    put(b, (uint32_t)(hlit - 257), 5);
    put(b, NDIST - 1, 5);
    put(b, (uint32_t)(hclen - 4), 4);
    for (int k = 0; k < hclen; k++) put(b, cllen[CL_ORDER[k]], 3);
    for (int k = 0; k < ncl; k++) {
        put(b, clcode[clsym[k]], cllen[clsym[k]]);
        if (CL_EXTRA[clsym[k]]) put(b, clext[k], CL_EXTRA[clsym[k]]);
    }
    emit_tokens(buf, n, lcode, b, code, len);
    put(b, code[256], len[256]);
    put(b, 0, 3);                                             /* empty stored block: align */
    align(b);
    memcpy(b->out + b->pos, "\x00\x00\xff\xff", 4);
    b->pos += 4;
}

/* Adler-32 (RFC 1950) of buf[0..n) continued from adler: in chunks of 4096, where the 32-bit
 * sums cannot overflow (sum (4096 - k) * 255 < 2^32), so the inner loop vectorises. */
static uint32_t adler32(uint32_t adler, const uint8_t *buf, int64_t n)
{
    uint32_t s1 = adler & 0xffff, s2 = adler >> 16;
    while (n > 0) {
        const uint32_t m = n < 4096 ? (uint32_t)n : 4096;
        uint32_t sum = 0, weighted = 0;
        for (uint32_t k = 0; k < m; k++) {
            sum += buf[k];
            weighted += (m - k) * (uint32_t)buf[k];
        }
        s2 = (uint32_t)((s2 + (uint64_t)m * s1 + weighted) % 65521);
        s1 = (s1 + sum) % 65521;
        buf += m;
        n -= m;
    }
    return (s2 << 16) | s1;
}

/* Adler-32 of A then B from adler(A) and adler(B) with B's length (zlib's adler32_combine). */
static uint32_t adler32_combine(uint32_t a, uint32_t b, int64_t nb)
{
    const uint64_t BASE = 65521, rem = (uint64_t)(nb % (int64_t)BASE);
    const uint64_t a1 = a & 0xffff, a2 = a >> 16, b1 = b & 0xffff, b2 = b >> 16;
    const uint64_t s1 = (a1 + b1 + BASE - 1) % BASE;
    const uint64_t s2 = (a2 + b2 + rem * a1 % BASE + BASE - rem) % BASE;
    return (uint32_t)((s2 << 16) | s1);
}

int64_t gaepsi_png_group_bound(int64_t group_rows, int64_t rowbytes)
{
    if (group_rows < 1 || rowbytes < 1) return GAEPSI_EINVAL;
    const int64_t n = group_rows * (rowbytes + 1);
    return n + 5 * ((n + STORED_MAX - 1) / STORED_MAX) + 24;   /* + emit_tokens' slack */
}

int gaepsi_png_idat(const uint8_t *pixels, int64_t nrows, int64_t rowbytes, int bpp,
                    int64_t group_rows, uint8_t *out, int64_t *sizes, uint32_t *adler,
                    int threads)
{
    if (!pixels || !out || !sizes || !adler || nrows < 0 || rowbytes < 1 || bpp < 1 ||
        bpp > rowbytes || group_rows < 1)
        return GAEPSI_EINVAL;
    const int64_t ngroups = (nrows + group_rows - 1) / group_rows;
    const int64_t cap = gaepsi_png_group_bound(group_rows, rowbytes);
    const int nt = threads > 0 ? threads : omp_get_max_threads();
    uint32_t *adlers = malloc((size_t)(ngroups > 0 ? ngroups : 1) * sizeof *adlers);
    if (!adlers) return GAEPSI_ENOMEM;
    uint8_t lcode[259];
    length_codes(lcode);
    int failed = 0;
#pragma omp parallel num_threads(nt) if (ngroups > 1)
    {
        uint8_t *buf = malloc((size_t)(group_rows * (rowbytes + 1)));
        if (!buf) {
#pragma omp atomic write
            failed = 1;
        }
#pragma omp for schedule(static)
        for (int64_t g = 0; g < ngroups; g++) {
            if (!buf) continue;
            const int64_t j0 = g * group_rows;
            const int64_t rows = nrows - j0 < group_rows ? nrows - j0 : group_rows;
            for (int64_t j = 0; j < rows; j++) {               /* the Sub filter */
                const uint8_t *src = pixels + (j0 + j) * rowbytes;
                uint8_t *dst = buf + j * (rowbytes + 1);
                dst[0] = 1;
                for (int i = 0; i < bpp; i++) dst[1 + i] = src[i];
                for (int64_t i = bpp; i < rowbytes; i++) dst[1 + i] = (uint8_t)(src[i] - src[i - bpp]);
            }
            const int64_t n = rows * (rowbytes + 1);
            adlers[g] = adler32(1, buf, n);
            bits_t b = {.out = out + g * cap, .pos = 0, .acc = 0, .nbits = 0};
            deflate_group(buf, n, lcode, &b);
            sizes[g] = b.pos;
        }
        free(buf);
    }
    if (!failed)
        for (int64_t g = 0; g < ngroups; g++) {
            const int64_t rows = nrows - g * group_rows < group_rows ? nrows - g * group_rows
                                                                     : group_rows;
            *adler = adler32_combine(*adler, adlers[g], rows * (rowbytes + 1));
        }
    free(adlers);
    return failed ? GAEPSI_ENOMEM : GAEPSI_OK;
}

/* Undo PNG's row filters (types 0-4; PNG spec, 9.2-9.4). */
int gaepsi_png_unfilter(const uint8_t *in, int64_t nrows, int64_t rowbytes, int bpp,
                        const uint8_t *prev, uint8_t *out)
{
    if (!in || !out || nrows < 0 || rowbytes < 1 || bpp < 1 || bpp > rowbytes)
        return GAEPSI_EINVAL;
    for (int64_t j = 0; j < nrows; j++) {
        const uint8_t *src = in + j * (rowbytes + 1) + 1;
        const uint8_t *up = j ? out + (j - 1) * rowbytes : prev;     /* NULL: a row of zeros */
        uint8_t *dst = out + j * rowbytes;
        switch (src[-1]) {
        case 0:
            memcpy(dst, src, (size_t)rowbytes);
            break;
        case 1:
            if (rowbytes % bpp == 0 && (bpp == 1 || bpp == 2 || bpp == 3 || bpp == 4 ||
                                        bpp == 6 || bpp == 8)) {
                uint8_t run[8] = {0};                   /* the running pixel, in registers */
#define SUB_ROW(B)                                                                       \
    for (int64_t i = 0; i < rowbytes; i += (B))                                          \
        for (int k = 0; k < (B); k++) dst[i + k] = run[k] = (uint8_t)(run[k] + src[i + k])
                switch (bpp) {
                case 1: SUB_ROW(1); break;
                case 2: SUB_ROW(2); break;
                case 3: SUB_ROW(3); break;
                case 4: SUB_ROW(4); break;
                case 6: SUB_ROW(6); break;
                default: SUB_ROW(8); break;
                }
#undef SUB_ROW
                break;
            }
            for (int64_t i = 0; i < bpp; i++) dst[i] = src[i];
            for (int64_t i = bpp; i < rowbytes; i++) dst[i] = (uint8_t)(src[i] + dst[i - bpp]);
            break;
        case 2:
            for (int64_t i = 0; i < rowbytes; i++) dst[i] = (uint8_t)(src[i] + (up ? up[i] : 0));
            break;
        case 3:
            for (int64_t i = 0; i < rowbytes; i++) {
                const int left = i >= bpp ? dst[i - bpp] : 0, above = up ? up[i] : 0;
                dst[i] = (uint8_t)(src[i] + ((left + above) >> 1));
            }
            break;
        case 4:
            for (int64_t i = 0; i < rowbytes; i++) {
                const int a = i >= bpp ? dst[i - bpp] : 0, b = up ? up[i] : 0;
                const int c = i >= bpp && up ? up[i - bpp] : 0;
                const int p = a + b - c, pa = abs(p - a), pb = abs(p - b), pc = abs(p - c);
                const int pred = pa <= pb && pa <= pc ? a : (pb <= pc ? b : c);
                dst[i] = (uint8_t)(src[i] + pred);
            }
            break;
        default:
            return GAEPSI_EINPUT;
        }
    }
    return GAEPSI_OK;
}
