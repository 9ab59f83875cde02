/* SPH rasterisation (see raster.h for the schemes and the determinism contract).
 *
 * Layout of the work:
 *   1. prepass and tile counts (parallel over contiguous chunks of particles; four at a time
 *      where they are unclipped inside one tile): each particle's checks (GAEPSI_EINPUT), its
 *      footprint in the whole plane, scheme and normalisation -> wm[i] = m_i * scale_i (0 when
 *      it misses the window; m_i for a table particle wholly inside one tile, normalised in the
 *      render), its tile and footprint code, and the number of particles per tile;
 *   2. binning (same chunks, order-preserving): copies of the particles into tiles of the window
 *      (entry: position, h, wm, index, code);
 *   3. render (parallel over tiles, each thread owns its tiles' pixels, zeroes them and renders
 *      them): every pixel receives its contributions in particle order; no per-thread image copy;
 *   4. means = accumulated m*A*w / mass (NaN where mass = 0).
 * Lengths inside the kernel code are in units of h; positions relative to the plane in pixels,
 * in double (float32 inputs near 1e6 keep their sub-pixel offsets: Python converts to double).
 */
#define _DEFAULT_SOURCE   /* mmap's MAP_ANONYMOUS, MAP_POPULATE */
#include <float.h>
#include <math.h>
#include <omp.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

#include "common.h"
#include "kernel.h"
#include "raster.h"

/* ---------------------------------------------------------------- Gauss-Legendre rules */
#define GL_MAX 24
static double gl_x[GL_MAX + 1][GL_MAX], gl_w[GL_MAX + 1][GL_MAX];   /* on [-1, 1] */

/* Tabulated Sigma(sqrt(tau)), tau = s^2 in [0, 1], for the Gauss scheme: value and slope. */
#define TAU_CELLS 4096
static double tau_tab[2 * (TAU_CELLS + 2)];

static pthread_once_t once = PTHREAD_ONCE_INIT;

static void gl_rule(int n, double *x, double *w)
{
    for (int i = 0; i < n; i++) {
        double z = cos(KERNEL_PI * (i + 0.75) / (n + 0.5)), dp = 1.0;
        for (int it = 0; it < 100; it++) {
            double p0 = 1.0, p1 = z;
            for (int k = 2; k <= n; k++) {
                double p2 = ((2.0 * k - 1.0) * z * p1 - (k - 1.0) * p0) / k;
                p0 = p1; p1 = p2;
            }
            if (n == 1) { p1 = z; p0 = 1.0; }
            dp = n * (z * p1 - p0) / (z * z - 1.0);
            double dz = p1 / dp;
            z -= dz;
            if (fabs(dz) < 1e-16) break;
        }
        x[n - 1 - i] = z;                      /* ascending */
        w[n - 1 - i] = 2.0 / ((1.0 - z * z) * dp * dp);
    }
}

static void init_once(void)
{
    for (int n = 1; n <= GL_MAX; n++) gl_rule(n, gl_x[n], gl_w[n]);
    for (int k = 0; k <= TAU_CELLS + 1; k++) {
        double t0 = (double)k / TAU_CELLS, t1 = (double)(k + 1) / TAU_CELLS;
        double f0 = t0 < 1.0 ? kernel_sigma(sqrt(t0)) : 0.0;
        double f1 = t1 < 1.0 ? kernel_sigma(sqrt(t1)) : 0.0;
        f0 = f0 > 0.0 ? f0 : 0.0;
        f1 = f1 > 0.0 ? f1 : 0.0;
        tau_tab[2 * k] = f0;
        tau_tab[2 * k + 1] = f1 - f0;
    }
    /* normalise the interpolant itself: its plane integral pi * int f dtau is 1 (trapezoid
     * rule, exact for the linear interpolant), so Gauss sums of large particles are 1 to ~1e-9 */
    double trap = 0.0;
    for (int k = 0; k < TAU_CELLS; k++) trap += tau_tab[2 * k] + 0.5 * tau_tab[2 * k + 1];
    double norm = 1.0 / (KERNEL_PI * trap / TAU_CELLS);
    for (int k = 0; k < 2 * (TAU_CELLS + 2); k++) tau_tab[k] *= norm;
}

static inline double sigma_tau(double tau)
{
    double a = tau * TAU_CELLS;
    if (!(a < TAU_CELLS)) return 0.0;
    int k = (int)a;
    return tau_tab[2 * k] + (a - k) * tau_tab[2 * k + 1];
}

/* ---------------------------------------------------------------- quadrature of Sigma */
/* Points per axis for a piece of length len (units of h): the whole kernel integrates to 1 within
 * 1.3e-11, single pixels agree with scipy dblquad to 1e-9 (tests/test_raster.py). */
static int gl_order(double len)
{
    if (len > 0.5) return 20;
    if (len > 0.2) return 14;
    if (len > 0.05) return 10;
    if (len > 0.01) return 7;
    return 5;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Integrate fn over [a, b] in pieces between the sorted breakpoints cut[0..nc). */
#define PIECEWISE(a, b, cut, nc, ACC, EXPR_OF_T)                                   \
    do {                                                                           \
        qsort(cut, nc, sizeof(double), cmp_double);                                \
        double lo_ = (a);                                                          \
        for (int c_ = 0; c_ <= (nc); c_++) {                                       \
            double hi_ = c_ < (nc) ? cut[c_] : (b);                                \
            if (hi_ > (b)) hi_ = (b);                                              \
            if (hi_ <= lo_) continue;                                              \
            int n_ = gl_order(hi_ - lo_);                                          \
            double m_ = 0.5 * (lo_ + hi_), d_ = 0.5 * (hi_ - lo_), s_ = 0.0;       \
            for (int k_ = 0; k_ < n_; k_++) {                                      \
                double t = m_ + d_ * gl_x[n_][k_];                                 \
                s_ += gl_w[n_][k_] * (EXPR_OF_T);                                  \
            }                                                                      \
            ACC += d_ * s_;                                                        \
            lo_ = hi_;                                                             \
        }                                                                          \
    } while (0)

/* int_{a0}^{a1} Sigma(sqrt(a^2 + b^2)) da, split where the integrand is not smooth. */
static double line_integral(double b, double a0, double a1)
{
    double b2 = b * b;
    if (b2 >= 1.0) return 0.0;
    double r1 = sqrt(1.0 - b2);
    if (a0 < -r1) a0 = -r1;
    if (a1 > r1) a1 = r1;
    if (a1 <= a0) return 0.0;
    double cut[3];
    int nc = 0;
    cut[nc++] = 0.0;
    if (b2 < 0.25) { double rh = sqrt(0.25 - b2); cut[nc++] = -rh; cut[nc++] = rh; }
    double acc = 0.0;
    PIECEWISE(a0, a1, cut, nc, acc, kernel_sigma(sqrt(t * t + b2)));
    return acc;
}

/* Fraction of the kernel in [u0,u1] x [v0,v1] (units of h), by nested Gauss-Legendre split at
 * every line where the inner integral is not smooth. */
static double box_integral(double u0, double u1, double v0, double v1)
{
    if (u0 < -1.0) u0 = -1.0;
    if (u1 > 1.0) u1 = 1.0;
    if (v0 < -1.0) v0 = -1.0;
    if (v1 > 1.0) v1 = 1.0;
    if (u1 <= u0 || v1 <= v0) return 0.0;
    double cut[13];
    int nc = 0;
    static const double fixed[5] = {-1.0, -0.5, 0.0, 0.5, 1.0};
    for (int k = 0; k < 5; k++) cut[nc++] = fixed[k];
    double us[2] = {u0, u1};
    for (int k = 0; k < 2; k++) {
        double u2 = us[k] * us[k];
        if (u2 < 0.25) { double r = sqrt(0.25 - u2); cut[nc++] = -r; cut[nc++] = r; }
        if (u2 < 1.0) { double r = sqrt(1.0 - u2); cut[nc++] = -r; cut[nc++] = r; }
    }
    double acc = 0.0;
    PIECEWISE(v0, v1, cut, nc, acc, line_integral(t, u0, u1));
    return acc;
}

/* ---------------------------------------------------------------- the factored table */
/* The summed-area table of the projected kernel, in factored form.
 *
 * C(a, b) = fraction of the kernel in cell (a, b) of an N x N grid over [-1, 1]^2 (units of h; by
 * quadrature, box_integral). C is symmetric, and even in each index separately (the kernel is
 * radial), so its eigenvectors are even and come from the quadrant u, v >= 0 alone. With its R
 * eigenpairs of largest |lambda|, C ~ sum_r lambda_r e_r e_r^T, the fraction of the kernel with
 * u' < u and v' < v is
 *     F_R(u, v) = sum_r lambda_r E_r(u) E_r(v),   E_r(u) = sum of e_r over the cells below u
 *                                                   (linear within a cell),
 * and the weight of the pixel [u0, u1] x [v0, v1] is its mixed difference
 *     w = sum_r lambda_r (E_r(u1) - E_r(u0)) (E_r(v1) - E_r(v0)):
 * R multiply-adds per pixel from a particle's column factors (E_r differences at its pixel columns)
 * and row factors. At full rank this is the full summed-area table; of N = 512, rank 4 is within
 * 5e-4 (L1) of exact at every support up to 16 px and rank 6 within 7e-5 (docs/accuracy.md). The
 * truncation leaves weights slightly negative near the kernel's rim (up to 2e-5 of the particle's
 * mass at rank 4, 7e-6 at rank 6): they are clamped to 0, and each particle is renormalised by the
 * sum S of its weights over the plane, so its deposited mass is exact.
 *
 * Layout: E[2 k RP + r] = E_r at corner k and E[2 k RP + RP + r] = E_r(k+1) - E_r(k), the slope
 * in cell k (one fused multiply-add interpolates), for corners k = 0..N (slope 0 at N, so that a
 * coordinate clamped to 1 reads E(N) without a branch) and r < RP = R rounded up to 4 (padding 0);
 * lam[r] likewise. */
#define RANK_MAX 16
#define RANK_PAD(R) (((R) + 3) & ~3)
typedef struct { int size, rank, rp; double *E, *lam; } sep_table;
#define SEP_SLOTS 32      /* tables kept per process (a few tens of KB each) */
static sep_table sep_cache[SEP_SLOTS];
static pthread_mutex_t sep_lock = PTHREAD_MUTEX_INITIALIZER;

/* Eigen-decomposition of the symmetric p x p matrix A (destroyed; its diagonal ends as the
 * eigenvalues) by cyclic Jacobi rotations; V receives the eigenvectors as columns. */
static void jacobi_eigen(int p, double *A, double *V)
{
    for (int i = 0; i < p; i++)
        for (int j = 0; j < p; j++) V[i * p + j] = i == j;
    for (int sweep = 0; sweep < 100; sweep++) {
        double off = 0.0, diag = 0.0;
        for (int i = 0; i < p; i++) {
            diag += A[i * p + i] * A[i * p + i];
            for (int j = i + 1; j < p; j++) off += A[i * p + j] * A[i * p + j];
        }
        if (!(off > 1e-32 * diag)) break;
        for (int i = 0; i < p - 1; i++)
            for (int j = i + 1; j < p; j++) {
                double aij = A[i * p + j];
                if (aij == 0.0) continue;
                double theta = (A[j * p + j] - A[i * p + i]) / (2.0 * aij);
                double t = (theta >= 0.0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
                for (int k = 0; k < p; k++) {          /* A J */
                    double aki = A[k * p + i], akj = A[k * p + j];
                    A[k * p + i] = c * aki - s * akj;
                    A[k * p + j] = s * aki + c * akj;
                }
                for (int k = 0; k < p; k++) {          /* J^T (A J) */
                    double aik = A[i * p + k], ajk = A[j * p + k];
                    A[i * p + k] = c * aik - s * ajk;
                    A[j * p + k] = s * aik + c * ajk;
                }
                for (int k = 0; k < p; k++) {          /* V J */
                    double vki = V[k * p + i], vkj = V[k * p + j];
                    V[k * p + i] = c * vki - s * vkj;
                    V[k * p + j] = s * vki + c * vkj;
                }
            }
    }
}

/* Orthonormalise the p columns of the n x p row-major Z (modified Gram-Schmidt, twice). */
static void orthonormalise(int n, int p, double *Z)
{
    for (int pass = 0; pass < 2; pass++)
        for (int j = 0; j < p; j++) {
            for (int l = 0; l < j; l++) {
                double dot = 0.0;
                for (int i = 0; i < n; i++) dot += Z[i * p + l] * Z[i * p + j];
                for (int i = 0; i < n; i++) Z[i * p + j] -= dot * Z[i * p + l];
            }
            double nrm = 0.0;
            for (int i = 0; i < n; i++) nrm += Z[i * p + j] * Z[i * p + j];
            nrm = sqrt(nrm);
            if (nrm > 1e-300)
                for (int i = 0; i < n; i++) Z[i * p + j] /= nrm;
            else
                for (int i = 0; i < n; i++) Z[i * p + j] = i == j;
        }
}

/* Z = M Q for the n x n M and the n x p row-major Q (each Z[i][j] summed over k in order; the
 * inner loop runs over j, contiguous, so it vectorises without changing a sum). */
static void times(int n, int p, const double *M, const double *Q, double *Z)
{
    for (int i = 0; i < n; i++) {
        double *restrict z = Z + (size_t)i * p;
        for (int j = 0; j < p; j++) z[j] = 0.0;
        for (int k = 0; k < n; k++) {
            const double a = M[(size_t)i * n + k], *restrict q = Q + (size_t)k * p;
            for (int j = 0; j < p; j++) z[j] += a * q[j];
        }
    }
}

/* The R eigenpairs of largest |lambda| of the symmetric n x n matrix M: subspace iteration on
 * p = 2R + 8 vectors (the ratio |lambda_{p+1} / lambda_R| is ~1e-2 for the kernel), then a
 * Rayleigh-Ritz step. Deterministic (fixed start, serial). lam[r], vec[r n + i]. */
static int top_eigen(int n, const double *M, int R, double *lam, double *vec)
{
    int p = 2 * R + 8 < n ? 2 * R + 8 : n;
    double *Q = malloc(sizeof(double) * (size_t)n * p), *Z = malloc(sizeof(double) * (size_t)n * p);
    double *H = malloc(sizeof(double) * (size_t)p * p), *V = malloc(sizeof(double) * (size_t)p * p);
    if (!Q || !Z || !H || !V) { free(Q); free(Z); free(H); free(V); return 0; }
    uint64_t seed = 0x9E3779B97F4A7C15ULL;
    for (int k = 0; k < n * p; k++) {               /* xorshift: a fixed pseudo-random start */
        seed ^= seed << 13; seed ^= seed >> 7; seed ^= seed << 17;
        Q[k] = (double)(seed >> 11) / 9007199254740992.0 - 0.5;
    }
    orthonormalise(n, p, Q);
    for (int it = 0; it < 40; it++) {
        times(n, p, M, Q, Z);
        orthonormalise(n, p, Z);
        double *t = Q; Q = Z; Z = t;
    }
    times(n, p, M, Q, Z);                           /* Z = M Q, H = Q^T M Q */
    for (int a = 0; a < p; a++)
        for (int b = 0; b < p; b++) {
            double acc = 0.0;
            for (int i = 0; i < n; i++) acc += Q[i * p + a] * Z[i * p + b];
            H[a * p + b] = acc;
        }
    for (int a = 0; a < p; a++)                      /* symmetrise against rounding */
        for (int b = a + 1; b < p; b++)
            H[a * p + b] = H[b * p + a] = 0.5 * (H[a * p + b] + H[b * p + a]);
    jacobi_eigen(p, H, V);
    int used[2 * RANK_MAX + 8] = {0};
    for (int r = 0; r < R; r++) {                    /* largest |lambda| first */
        int best = -1;
        for (int a = 0; a < p; a++)
            if (!used[a] && (best < 0 || fabs(H[a * p + a]) > fabs(H[best * p + best]))) best = a;
        used[best] = 1;
        lam[r] = H[best * p + best];
        for (int i = 0; i < n; i++) {
            double acc = 0.0;
            for (int a = 0; a < p; a++) acc += Q[i * p + a] * V[a * p + best];
            vec[(size_t)r * n + i] = acc;
        }
    }
    free(Q); free(Z); free(H); free(V);
    return 1;
}

static int sep_build(int N, int R, sep_table *T)
{
    int n = N / 2, RP = RANK_PAD(R);
    if (R > n) R = n;                                /* the quadrant has n eigenpairs */
    double d = 2.0 / N;
    double *M = malloc(sizeof(double) * (size_t)n * n);
    double *vec = malloc(sizeof(double) * (size_t)R * n);
    double *E = calloc((size_t)(N + 1) * 2 * RP, sizeof(double));
    double *lam = calloc((size_t)RP, sizeof(double));
    if (!M || !vec || !E || !lam) goto fail;
    /* quadrant cells (one octant by quadrature, the rest by symmetry) */
    #pragma omp parallel for schedule(dynamic, 4)
    for (int b = 0; b < n; b++)
        for (int a = 0; a <= b; a++)
            M[(size_t)a * n + b] = M[(size_t)b * n + a] =
                box_integral(a * d, (a + 1) * d, b * d, (b + 1) * d);
    double total = 0.0;
    for (size_t k = 0; k < (size_t)n * n; k++) total += M[k];
    /* the even eigenproblem: cells normalised to a whole kernel of 1 (4 quadrants), and an even
     * vector y of the quadrant (unit length) extended to the full grid as y / sqrt(2) */
    for (size_t k = 0; k < (size_t)n * n; k++) M[k] *= 2.0 / (4.0 * total);
    if (!top_eigen(n, M, R, lam, vec)) goto fail;
    for (int r = 0; r < R; r++) {
        double acc = 0.0;
        for (int k = 0; k < N; k++) {
            int a = k < n ? n - 1 - k : k - n;
            double next = acc + vec[(size_t)r * n + a] * 0.7071067811865476;
            E[(size_t)k * 2 * RP + r] = acc;
            E[(size_t)k * 2 * RP + RP + r] = next - acc;
            acc = next;
        }
        E[(size_t)N * 2 * RP + r] = acc;             /* slope 0: u clamped to 1 reads E(N) */
    }
    free(M); free(vec);
    T->size = N; T->rank = R; T->rp = RP; T->E = E; T->lam = lam;
    return 1;
fail:
    free(M); free(vec); free(E); free(lam);
    return 0;
}

/* The table (N, R), cached for the process (tables in use are never freed). With every slot
 * taken, *owned = 1 and the caller frees the uncached table after the call. */
static int sep_get(int N, int R, sep_table *out, int *owned)
{
    int ok = 0, slot = -1;
    *owned = 0;
    pthread_mutex_lock(&sep_lock);
    for (int s = 0; s < SEP_SLOTS && !ok; s++) {
        if (sep_cache[s].size == N && sep_cache[s].rank == (R < N / 2 ? R : N / 2)) {
            *out = sep_cache[s];
            ok = 1;
        }
        else if (!sep_cache[s].size && slot < 0) slot = s;
    }
    if (!ok && (ok = sep_build(N, R, out))) {
        if (slot >= 0) sep_cache[slot] = *out;
        else *owned = 1;
    }
    pthread_mutex_unlock(&sep_lock);
    return ok;
}

/* E at the pixel edges first, first+1, ..., first+ncorner-1 of one axis (u = (edge - p) * ih in
 * units of h, clamped to [-1, 1], linear within its cell): Ec[c RP + r], for ncorner rounded up
 * to 4 (the extra edges are valid; callers ignore them). An edge's values depend only on the
 * edge, never on the range asked for. RP is a constant in each instance (table_range below). */
static inline __attribute__((always_inline)) void
sep_corners_k(const double *restrict E, int N, const int RP, int64_t first, int64_t ncorner,
              double p, double ih, double *restrict Ec)
{
#if defined(__AVX2__)
    const __m256d one = _mm256_set1_pd(1.0), half = _mm256_set1_pd(0.5 * N),
                  top = _mm256_set1_pd((double)N), zero = _mm256_setzero_pd(),
                  step = _mm256_set_pd(3.0, 2.0, 1.0, 0.0), vp = _mm256_set1_pd(p),
                  vi = _mm256_set1_pd(ih);
    for (int64_t c = 0; c < ncorner; c += 4) {
        __m256d e = _mm256_add_pd(_mm256_set1_pd((double)(first + c)), step);
        __m256d a = _mm256_mul_pd(_mm256_add_pd(_mm256_mul_pd(_mm256_sub_pd(e, vp), vi), one),
                                  half);
        a = _mm256_min_pd(_mm256_max_pd(a, zero), top);
        __m128i k = _mm256_cvttpd_epi32(a);
        __m256d fr = _mm256_sub_pd(a, _mm256_cvtepi32_pd(k));
        int off[4];
        double fs[4];
        _mm_storeu_si128((__m128i *)off, _mm_mullo_epi32(k, _mm_set1_epi32(2 * RP)));
        _mm256_storeu_pd(fs, fr);
        for (int l = 0; l < 4; l++) {
            const double *row = E + off[l];
            const __m256d f = _mm256_broadcast_sd(fs + l);
            for (int r = 0; r < RP; r += 4)
                _mm256_storeu_pd(Ec + (c + l) * RP + r,
                                 _mm256_fmadd_pd(f, _mm256_loadu_pd(row + RP + r),
                                                 _mm256_loadu_pd(row + r)));
        }
    }
#else
    int64_t padded = (ncorner + 3) & ~(int64_t)3;
    for (int64_t c = 0; c < padded; c++) {
        double a = (((double)(first + c) - p) * ih + 1.0) * (0.5 * N);
        a = a > 0.0 ? a : 0.0;
        a = a < (double)N ? a : (double)N;
        int k = (int)a;
        double f = a - k;
        const double *e0 = E + (size_t)k * 2 * RP;
        for (int r = 0; r < RP; r++) Ec[c * RP + r] = fma(f, e0[RP + r], e0[r]);
    }
#endif
}

#if defined(__AVX2__)
/* Four columns' factors from the edge values of their five edges (e: edge 0, factor r; stride:
 * doubles from one edge to the next), transposed: out[q] = factor r + q of the four columns. */
static inline __attribute__((always_inline)) void
column_block(const double *e, const int stride, __m256d out[4])
{
#define EC(q) _mm256_loadu_pd(e + (q) * stride)
    __m256d d0 = _mm256_sub_pd(EC(1), EC(0)), d1 = _mm256_sub_pd(EC(2), EC(1));
    __m256d d2 = _mm256_sub_pd(EC(3), EC(2)), d3 = _mm256_sub_pd(EC(4), EC(3));
#undef EC
    __m256d t0 = _mm256_unpacklo_pd(d0, d1), t1 = _mm256_unpackhi_pd(d0, d1);
    __m256d t2 = _mm256_unpacklo_pd(d2, d3), t3 = _mm256_unpackhi_pd(d2, d3);
    out[0] = _mm256_permute2f128_pd(t0, t2, 0x20);
    out[1] = _mm256_permute2f128_pd(t1, t3, 0x20);
    out[2] = _mm256_permute2f128_pd(t0, t2, 0x31);
    out[3] = _mm256_permute2f128_pd(t1, t3, 0x31);
}
#endif

/* Column factors of pixel columns col0 .. col0+ncol-1, transposed for the weights:
 * At[r lda + c] = E_r(right edge of c) - E_r(left edge of c), r < RP; columns ncol..lda-1 (lda =
 * ncol rounded up to 4) are 0. Ec: scratch of (lda + 1) RP. */
static inline __attribute__((always_inline)) void
sep_columns(const sep_table *T, const int RP, int64_t col0, int64_t ncol, double px, double ihx,
            double *restrict At, int64_t lda, double *restrict Ec)
{
    sep_corners_k(T->E, T->size, RP, col0, ncol + 1, px, ihx, Ec);
    for (int64_t c = ncol + 1; c <= lda; c++)       /* padding columns: zero width */
        memcpy(Ec + c * RP, Ec + ncol * RP, sizeof(double) * RP);
#if defined(__AVX2__)
    for (int64_t c = 0; c < lda; c += 4)
        for (int r = 0; r < RP; r += 4) {           /* 4 columns x 4 factors */
            __m256d blk[4];
            column_block(Ec + c * RP + r, RP, blk);
            for (int q = 0; q < 4; q++) _mm256_storeu_pd(At + (r + q) * lda + c, blk[q]);
        }
#else
    for (int64_t c = 0; c < lda; c++)
        for (int r = 0; r < RP; r++) At[r * lda + c] = Ec[(c + 1) * RP + r] - Ec[c * RP + r];
#endif
}

/* Row factors of pixel rows row0 .. row0+nrow-1: B[j RP + r] = lam_r (E_r(v_{j+1}) - E_r(v_j)).
 * Ec: scratch of (nrow + 1) RP. */
static inline __attribute__((always_inline)) void
sep_rows(const sep_table *T, const int RP, int64_t row0, int64_t nrow, double py, double ihy,
         double *restrict B, double *restrict Ec)
{
    sep_corners_k(T->E, T->size, RP, row0, nrow + 1, py, ihy, Ec);
#if defined(__AVX2__)
    for (int r = 0; r < RP; r += 4) {
        const __m256d lam = _mm256_loadu_pd(T->lam + r);
        __m256d lo = _mm256_loadu_pd(Ec + r);
        for (int64_t j = 0; j < nrow; j++) {
            __m256d hi = _mm256_loadu_pd(Ec + (j + 1) * RP + r);
            _mm256_storeu_pd(B + j * RP + r, _mm256_mul_pd(lam, _mm256_sub_pd(hi, lo)));
            lo = hi;
        }
    }
#else
    for (int64_t j = 0; j < nrow; j++)
        for (int r = 0; r < RP; r++)
            B[j * RP + r] = T->lam[r] * (Ec[(j + 1) * RP + r] - Ec[j * RP + r]);
#endif
}

/* Weights of nrow pixel rows: w[j ldw + c] = max(sum_r B[j RP + r] At[r lda + c], 0), c < lda
 * (r in order, by fused multiply-adds: the vector and scalar paths give the same bits); ldw = 0
 * overwrites one row. S[4] accumulates the weights lane by lane (lane = column mod 4): each row's
 * blocks are summed in order, then added to S, rows in order; the same order wherever a
 * particle's sum is computed. R and RP are constants in each instance (table_range below). */
static inline __attribute__((always_inline)) void
sep_weights_k(const double *restrict At, int64_t lda, const int R, const int RP,
              const double *restrict B, int64_t nrow, double *restrict w, int64_t ldw,
              double *restrict S)
{
#if defined(__AVX2__)
    const __m256d zero = _mm256_setzero_pd();
    __m256d s4 = _mm256_loadu_pd(S);
    for (int64_t j = 0; j < nrow; j++) {
        const double *b = B + j * RP;
        double *wr = w + j * ldw;
        __m256d rs = zero, bs[RANK_MAX];
        for (int r = 0; r < R; r++) bs[r] = _mm256_broadcast_sd(b + r);
        for (int64_t c = 0; c < lda; c += 4) {
            __m256d a0 = _mm256_mul_pd(bs[0], _mm256_loadu_pd(At + c));
            for (int r = 1; r < R; r++)
                a0 = _mm256_fmadd_pd(bs[r], _mm256_loadu_pd(At + r * lda + c), a0);
            a0 = _mm256_max_pd(a0, zero);
            _mm256_storeu_pd(wr + c, a0);
            rs = _mm256_add_pd(rs, a0);
        }
        s4 = _mm256_add_pd(s4, rs);
    }
    _mm256_storeu_pd(S, s4);
#else
    for (int64_t j = 0; j < nrow; j++) {
        const double *b = B + j * RP;
        double *wr = w + j * ldw, rs[4] = {0.0, 0.0, 0.0, 0.0};
        for (int64_t c = 0; c < lda; c++) {
            double acc = b[0] * At[c];
            for (int r = 1; r < R; r++) acc = fma(b[r], At[r * lda + c], acc);
            wr[c] = acc > 0.0 ? acc : 0.0;
            rs[c & 3] += wr[c];
        }
        for (int l = 0; l < 4; l++) S[l] += rs[l];
    }
#endif
}

static inline double sep_total(const double *S) { return (S[0] + S[1]) + (S[2] + S[3]); }


/* q[j ldq + c] += s * w[j ldw + c] (one fused multiply-add) for rows j < nrow and c < n (w
 * readable up to n rounded up to 4), in blocks of 4 columns, the last one masked. NG: the blocks
 * per row when known at compile time (the loops then unroll), else 0. With plain, the last block
 * is not masked either: the caller owns q's columns up to the blocks' end, w is +0 past n and s is
 * finite, so those pixels receive exactly +-0 and keep their bits. */
static inline __attribute__((always_inline)) void
deposit_k(double *restrict q, int64_t ldq, const double *restrict w, int64_t ldw, int64_t nrow,
          int64_t n, double s, const int NG, int plain)
{
#if defined(__AVX2__)
    const __m256d vs = _mm256_set1_pd(s);
    const int64_t blocks = NG ? NG : (n + 3) >> 2;
    if (plain) {
        for (int64_t j = 0; j < nrow; j++, q += ldq, w += ldw)
            for (int64_t g = 0; g < blocks; g++)
                _mm256_storeu_pd(q + 4 * g, _mm256_fmadd_pd(vs, _mm256_loadu_pd(w + 4 * g),
                                                            _mm256_loadu_pd(q + 4 * g)));
        return;
    }
    const int64_t last = 4 * (blocks - 1);
    const __m256i mask = _mm256_cmpgt_epi64(_mm256_set1_epi64x(n - last),
                                            _mm256_set_epi64x(3, 2, 1, 0));
    for (int64_t j = 0; j < nrow; j++, q += ldq, w += ldw) {
        for (int64_t c = 0; c < last; c += 4)
            _mm256_storeu_pd(q + c, _mm256_fmadd_pd(vs, _mm256_loadu_pd(w + c),
                                                    _mm256_loadu_pd(q + c)));
        __m256d old = _mm256_maskload_pd(q + last, mask);
        _mm256_maskstore_pd(q + last, mask, _mm256_fmadd_pd(vs, _mm256_loadu_pd(w + last), old));
    }
#else
    for (int64_t j = 0; j < nrow; j++, q += ldq, w += ldw)
        for (int64_t c = 0; c < n; c++) q[c] = fma(s, w[c], q[c]);
#endif
}

static inline void deposit(double *restrict q, int64_t ldq, const double *restrict w, int64_t ldw,
                           int64_t nrow, int64_t n, double s)
{
    if (n > 0) deposit_k(q, ldq, w, ldw, nrow, n, s, 0, 0);
}

/* ---------------------------------------------------------------- one particle */
#define FIELDS_MAX 64
#define TILE_ROWS 128     /* tiles of the window: a tile's mass rows (512 KB) stay in L2; rows of */
#define TILE_COLS 512     /* 4 KB are whole pages (measured fastest of 64-256 x 256-1024) */
_Static_assert(TILE_ROWS == 1 << 7 && TILE_COLS == 1 << 9, "prepass4 shifts by 7 and 9");
enum { SCHEME_NONE, SCHEME_TABLE, SCHEME_GAUSS, SCHEME_EXACT };

typedef struct {          /* a particle in pixel units of the plane */
    double px, py;        /* centre, pixels from the plane origin */
    double hx, hy;        /* support radius in pixels along x and y */
    double ihx, ihy;      /* their inverses: offset (pixels) * ihx = offset in units of h */
    int64_t i0, i1, k0, k1;   /* inclusive pixel footprint, clipped to the plane */
    int scheme;
} footprint;

typedef struct {
    int64_t nx, ny;
    double xmin, ymin, dx, dy, idx, idy;   /* idx = 1/dx */
    sep_table T;          /* factored table (table scheme) */
    int gpts;             /* Gauss points per axis */
    double large;         /* large_support */
    int exact;
} plane;

/* The footprint of a particle at (px, py) pixels from the plane origin with support h and ih =
 * 1 / h (0 when it misses the plane). */
static inline int footprint_at(const plane *P, double px, double py, double h, double ih,
                               footprint *f)
{
    f->px = px;
    f->py = py;
    f->hx = h * P->idx;
    f->hy = h * P->idy;
    double a = f->px - f->hx, b = f->px + f->hx, c = f->py - f->hy, d = f->py + f->hy;
    if (!(b > 0.0 && a < (double)P->nx && d > 0.0 && c < (double)P->ny)) return 0;
    f->ihx = ih * P->dx;
    f->ihy = ih * P->dy;
    f->i0 = a > 0.0 ? (int64_t)a : 0;
    f->i1 = b < (double)P->nx ? (int64_t)b : P->nx - 1;
    f->k0 = c > 0.0 ? (int64_t)c : 0;
    f->k1 = d < (double)P->ny ? (int64_t)d : P->ny - 1;
    if (f->i1 > P->nx - 1) f->i1 = P->nx - 1;
    if (f->k1 > P->ny - 1) f->k1 = P->ny - 1;
    double hp = f->hx < f->hy ? f->hx : f->hy;
    f->scheme = P->exact ? SCHEME_EXACT : hp > P->large ? SCHEME_GAUSS : SCHEME_TABLE;
    return 1;
}

static inline int make_footprint(const plane *P, double x, double y, double h, footprint *f)
{
    return footprint_at(P, (x - P->xmin) * P->idx, (y - P->ymin) * P->idy, h, 1.0 / h, f);
}

/* Gauss scheme: squared offsets (units of h) of the Gauss points of pixels i0..i1 of one axis. */
static void gauss_offsets(int g, double c, double ih, int64_t i0, int64_t i1, double *out)
{
    for (int64_t i = i0; i <= i1; i++)
        for (int a = 0; a < g; a++) {
            double u = ((double)i + 0.5 + 0.5 * gl_x[g][a] - c) * ih;
            out[(i - i0) * g + a] = u * u;
        }
}

static inline double gauss_pixel(int g, const double *cu, const double *cv, double area)
{
    double s = 0.0;
    for (int b = 0; b < g; b++) {
        double r = 0.0;
        for (int a = 0; a < g; a++) r += gl_w[g][a] * sigma_tau(cu[a] + cv[b]);
        s += gl_w[g][b] * r;
    }
    return 0.25 * area * s;
}

/* Exact fraction of the kernel inside the plane: closed form when clipped along one axis. */
static double fraction_clipped(double ua, double ub, double va, double vb, int cx, int cy)
{
    if (!cy) return kernel_marginal_cdf(ub) - kernel_marginal_cdf(ua);
    if (!cx) return kernel_marginal_cdf(vb) - kernel_marginal_cdf(va);
    return box_integral(ua, ub, va, vb);
}

static inline double fraction_inside(const footprint *f)
{
    double ua = ((double)f->i0 - f->px) * f->ihx, ub = ((double)f->i1 + 1.0 - f->px) * f->ihx;
    double va = ((double)f->k0 - f->py) * f->ihy, vb = ((double)f->k1 + 1.0 - f->py) * f->ihy;
    int cx = ua > -1.0 || ub < 1.0, cy = va > -1.0 || vb < 1.0;
    return !cx && !cy ? 1.0 : fraction_clipped(ua, ub, va, vb, cx, cy);
}

/* Scratch per thread for particles up to ncol_max columns wide: the table's column factors A
 * (RP rows), row factors B of ROW_CHUNK rows, edge values Ec, wrows rows of weights w (stride ncol
 * rounded up to 4), the Gauss points' offsets cu, cv. */
#define ROW_CHUNK 64
_Static_assert(ROW_CHUNK == 64, "entry.code keeps nrow - 1 in 6 bits");
typedef struct { double *A, *B, *Ec, *w, *cu, *cv; } scratch;

static int scratch_alloc(scratch *s, int64_t ncol_max, int rp, int gpts, int64_t wrows)
{
    size_t n = (size_t)ncol_max + 8, g = (size_t)gpts, r = (size_t)(rp > 0 ? rp : 4);
    size_t ne = n > ROW_CHUNK + 8 ? n : ROW_CHUNK + 8;
    s->A = malloc(n * r * sizeof(double));
    s->B = malloc(ROW_CHUNK * r * sizeof(double));
    s->Ec = malloc(ne * r * sizeof(double));
    size_t nw = n * (size_t)wrows > ROW_CHUNK * 16 ? n * (size_t)wrows : ROW_CHUNK * 16;
    s->w = malloc(nw * sizeof(double));   /* table_small keeps every row */
    s->cu = malloc(n * g * sizeof(double));
    s->cv = malloc(g * sizeof(double));
    return s->A && s->B && s->Ec && s->w && s->cu && s->cv;
}

static void scratch_free(scratch *s)
{
    free(s->A); free(s->B); free(s->Ec); free(s->w); free(s->cu); free(s->cv);
}

/* The Gauss sums of a whole kernel are 1 to < 3e-8 from these supports on (measured: the
 * midpoint/Gauss rule of a smooth compact function converges fast; the tau table is normalised),
 * so unclipped particles there need no prepass over their footprint. */
static inline int gauss_sum_is_one(int g, double hp)
{
    return (g >= 2 && hp >= 16.0) || (g == 1 && hp >= 24.0);
}

/* Add wm * w (and wa[k] * w to each field accumulator) on nrow rows of ncol pixels from offset
 * off of the window (row stride nx), the weights at w (row stride ldw). */
static inline void deposit_rows(double *mass, double **acc, int64_t off, int64_t nx, int nfields,
                                double wm, const double *wa, const double *w, int64_t ldw,
                                int64_t nrow, int64_t ncol)
{
    deposit(mass + off, nx, w, ldw, nrow, ncol, wm);
    for (int k = 0; k < nfields; k++) deposit(acc[k] + off, nx, w, ldw, nrow, ncol, wa[k]);
}

/* Table weights of a particle on pixels [ca, cb] x [ra, rb] (at most ROW_CHUNK rows at a time):
 * row j's weights go to s->w + (j - ra) * lda (keep) or all to s->w (not keep: only their sum is
 * wanted). With mass (and keep), each chunk of rows is then deposited with wm, wa into the window
 * whose first row is plane row j0. Returns the sum S of the weights in the order of sep_weights_k
 * (the particle's normalisation when the range is its whole footprint). */
static inline __attribute__((always_inline)) double
table_range_k(const sep_table *T, const int R, const int RP, const footprint *f, int64_t ra,
              int64_t rb, int64_t ca, int64_t cb, scratch *s, int keep, int64_t nx, int64_t j0,
              double *mass, double **acc, int nfields, double wm, const double *wa)
{
    int64_t ncol = cb - ca + 1, lda = (ncol + 3) & ~(int64_t)3;
    double S[4] = {0.0, 0.0, 0.0, 0.0};
    sep_columns(T, RP, ca, ncol, f->px, f->ihx, s->A, lda, s->Ec);
    for (int64_t jc = ra; jc <= rb; jc += ROW_CHUNK) {
        int64_t nrow = rb - jc + 1 < ROW_CHUNK ? rb - jc + 1 : ROW_CHUNK;
        double *w = keep ? s->w + (jc - ra) * lda : s->w;
        sep_rows(T, RP, jc, nrow, f->py, f->ihy, s->B, s->Ec);
        sep_weights_k(s->A, lda, R, RP, s->B, nrow, w, keep ? lda : 0, S);
        if (mass)
            deposit_rows(mass, acc, (jc - j0) * nx + ca, nx, nfields, wm, wa, w, lda, nrow, ncol);
    }
    return sep_total(S);
}

/* Normalisation of a table-scheme particle: (exact fraction fe of its kernel inside the plane) /
 * (sum of its clamped weights over the plane). */
static inline double table_scale(double fe, double S) { return S > 0.0 ? fe / S : 0.0; }

#if defined(__AVX2__)
/* table_range_k on pixels [ca, ca + ncol) x [ra, ra + nrow) of a particle, for rank R <= 4, ncol
 * <= 4 NG and nrow <= ROW_CHUNK: the same operations in the same order (so the same weights and the
 * same S, to the bit), with the column factors held in registers and the column loops fixed at
 * compile time. Weights go to w (stride 4 NG); returns their sum S. */
static inline __attribute__((always_inline)) double
table_small_k(const sep_table *T, const int R, const int NG, const footprint *f, int64_t ra,
              int64_t nrow, int64_t ca, int64_t ncol, double *restrict w, double *restrict Ec)
{
    __m256d A[4][4];                               /* [group][r]: 4 columns' factor r */
    sep_corners_k(T->E, T->size, 4, ca, ncol + 1, f->px, f->ihx, Ec);
    for (int64_t c = ncol + 1; c <= 4 * NG; c++)   /* padding columns: zero width */
        _mm256_storeu_pd(Ec + c * 4, _mm256_loadu_pd(Ec + ncol * 4));
    for (int g = 0; g < NG; g++) column_block(Ec + 16 * g, 4, A[g]);
    sep_corners_k(T->E, T->size, 4, ra, nrow + 1, f->py, f->ihy, Ec);
    const __m256d lam = _mm256_loadu_pd(T->lam), zero = _mm256_setzero_pd();
    __m256d s4 = zero, lo = _mm256_loadu_pd(Ec);
    for (int64_t j = 0; j < nrow; j++, w += 4 * NG) {
        __m256d hi = _mm256_loadu_pd(Ec + (j + 1) * 4);
        __m256d b = _mm256_mul_pd(lam, _mm256_sub_pd(hi, lo)), bs[4], rs = zero;
        lo = hi;
        bs[0] = _mm256_permute4x64_pd(b, 0x00);
        bs[1] = _mm256_permute4x64_pd(b, 0x55);
        bs[2] = _mm256_permute4x64_pd(b, 0xAA);
        bs[3] = _mm256_permute4x64_pd(b, 0xFF);
        for (int g = 0; g < NG; g++) {
            __m256d a0 = _mm256_mul_pd(bs[0], A[g][0]);
            for (int r = 1; r < R; r++) a0 = _mm256_fmadd_pd(bs[r], A[g][r], a0);
            a0 = _mm256_max_pd(a0, zero);
            _mm256_storeu_pd(w + 4 * g, a0);
            rs = _mm256_add_pd(rs, a0);
        }
        s4 = _mm256_add_pd(s4, rs);
    }
    double S[4];
    _mm256_storeu_pd(S, s4);
    return sep_total(S);
}

/* One instance of table_small (below). */
static inline __attribute__((always_inline)) double
table_small_case(const sep_table *T, const int R, const int NG, const footprint *f, int64_t ra,
                 int64_t nrow, int64_t ca, int64_t ncol, scratch *s, int norm, double wm,
                 double *mass, double **acc, int64_t off, int64_t nx, int nfields,
                 const double *wa, const double *const *fields, int64_t i, int64_t room)
{
    double S = table_small_k(T, R, NG, f, ra, nrow, ca, ncol, s->w, s->Ec);
    if (!mass) return S;
    if (norm) wm *= table_scale(fraction_inside(f), S);
    const int plain = room >= 4 * NG;
    deposit_k(mass + off, nx, s->w, 4 * NG, nrow, ncol, wm, NG, plain && isfinite(wm));
    for (int q = 0; q < nfields; q++) {
        double sq = norm ? wm * fields[q][i] : wa[q];
        deposit_k(acc[q] + off, nx, s->w, 4 * NG, nrow, ncol, sq, NG, plain && isfinite(sq));
    }
    return S;
}

/* Whether table_small takes ncol x nrow pixels of table T (prepass4 codes only such particles). */
static inline int small_fits(const sep_table *T, int64_t ncol, int64_t nrow)
{
    return ncol <= 16 && nrow <= ROW_CHUNK && T->rp == 4 && (T->rank == 4 || T->rank == 2);
}

/* Table weights on pixels [ca, cb] x [ra, rb] by table_small_k where small_fits (*done = 0
 * otherwise): returns their sum S; with mass, deposits them at offset off of
 * the window, with wm and wa[k] or, when norm (the range is the particle's whole footprint, inside
 * one tile), with wm' = wm fe / S and wm' A_k = wm' fields[k][i]. room: the columns from ca on
 * that the caller owns (0 when unknown). */
static inline __attribute__((always_inline)) double
table_small(const sep_table *T, const footprint *f, int64_t ra, int64_t rb, int64_t ca, int64_t cb,
            scratch *s, int norm, double wm, double *mass, double **acc, int64_t off, int64_t nx,
            int nfields, const double *wa, const double *const *fields, int64_t i, int64_t room,
            int *done)
{
    int64_t ncol = cb - ca + 1, nrow = rb - ra + 1;
    *done = small_fits(T, ncol, nrow);
    if (!*done) return 0.0;
    int ng = (int)((ncol + 3) >> 2);
#define SMALL_CASE(r, g) \
    if (T->rank == r && ng == g) \
        return table_small_case(T, r, g, f, ra, nrow, ca, ncol, s, norm, wm, mass, acc, off, nx, \
                                nfields, wa, fields, i, room);
    SMALL_CASE(4, 1) SMALL_CASE(4, 2) SMALL_CASE(4, 3) SMALL_CASE(4, 4)
    SMALL_CASE(2, 1) SMALL_CASE(2, 2) SMALL_CASE(2, 3) SMALL_CASE(2, 4)
#undef SMALL_CASE
    *done = 0;
    return 0.0;
}
#endif

/* table_range_k for the table's rank (constants inside each case, so the loops unroll; ranks
 * above 8 share one instance). */
static double table_range(const sep_table *T, const footprint *f, int64_t ra, int64_t rb,
                          int64_t ca, int64_t cb, scratch *s, int keep, int64_t nx, int64_t j0,
                          double *mass, double **acc, int nfields, double wm, const double *wa)
{
#if defined(__AVX2__)
    int done;
    double S = table_small(T, f, ra, rb, ca, cb, s, 0, wm, mass, acc, (ra - j0) * nx + ca, nx,
                           nfields, wa, NULL, 0, 0, &done);
    if (done) return S;
#endif
    switch (T->rank) {
#define RANK_CASE(k) case k: return table_range_k(T, k, RANK_PAD(k), f, ra, rb, ca, cb, s, keep, \
                                                  nx, j0, mass, acc, nfields, wm, wa);
    RANK_CASE(1) RANK_CASE(2) RANK_CASE(3) RANK_CASE(4) RANK_CASE(5) RANK_CASE(6) RANK_CASE(7)
    RANK_CASE(8)
#undef RANK_CASE
    default: return table_range_k(T, T->rank, T->rp, f, ra, rb, ca, cb, s, keep, nx, j0, mass,
                                  acc, nfields, wm, wa);
    }
}

/* The sum S of a table particle's weights over its whole plane footprint. */
static double table_footprint(const sep_table *T, const footprint *f, scratch *s, int keep)
{
    return table_range(T, f, f->k0, f->k1, f->i0, f->i1, s, keep, 0, 0, NULL, NULL, 0, 0.0, NULL);
}


/* Normalisation of a Gauss-scheme particle (prepass): fe / (sum of its weights over the plane). */
static double gauss_scale(const plane *P, const footprint *f, scratch *s)
{
    double fe = fraction_inside(f);
    if (fe == 1.0 && gauss_sum_is_one(P->gpts, f->hx < f->hy ? f->hx : f->hy)) return 1.0;
    if (!(fe > 0.0)) return 0.0;
    double sum = 0.0;
    int g = P->gpts;
    double area = f->ihx * f->ihy;
    gauss_offsets(g, f->px, f->ihx, f->i0, f->i1, s->cu);
    for (int64_t j = f->k0; j <= f->k1; j++) {
        gauss_offsets(g, f->py, f->ihy, j, j, s->cv);
        for (int64_t i = f->i0; i <= f->i1; i++)
            sum += gauss_pixel(g, s->cu + (i - f->i0) * g, s->cv, area);
    }
    return sum > 0.0 ? fe / sum : 0.0;
}


/* Deposit a particle on pixels [ca, cb] x [ra, rb] (inclusive; inside one tile of the window
 * whose first row is j0) with weight factor wm (its mass times its normalisation) and wa[k] =
 * wm * A_k. Weights depend only on the pixel, never on the tile. */
static void render_particle(const plane *P, const footprint *f, double wm, const double *wa,
                            int nfields, int64_t ra, int64_t rb, int64_t ca, int64_t cb,
                            int64_t j0, double *mass, double **acc, scratch *s)
{
    int64_t nx = P->nx, ncol = cb - ca + 1;
    double *w = s->w;
    if (f->scheme == SCHEME_TABLE) {
        table_range(&P->T, f, ra, rb, ca, cb, s, 1, nx, j0, mass, acc, nfields, wm, wa);
    } else if (f->scheme == SCHEME_GAUSS) {
        int g = P->gpts;
        double area = f->ihx * f->ihy;
        gauss_offsets(g, f->px, f->ihx, ca, cb, s->cu);
        for (int64_t j = ra; j <= rb; j++) {
            gauss_offsets(g, f->py, f->ihy, j, j, s->cv);
            for (int64_t c = 0; c < ncol; c++) w[c] = gauss_pixel(g, s->cu + c * g, s->cv, area);
            int64_t off = (j - j0) * nx + ca;
            deposit_rows(mass, acc, off, nx, nfields, wm, wa, w, 0, 1, ncol);
        }
    } else {
        for (int64_t j = ra; j <= rb; j++) {
            double v0 = ((double)j - f->py) * f->ihy, v1 = ((double)j + 1.0 - f->py) * f->ihy;
            for (int64_t c = 0; c < ncol; c++) {
                double u0 = ((double)(ca + c) - f->px) * f->ihx;
                double u1 = ((double)(ca + c) + 1.0 - f->px) * f->ihx;
                w[c] = box_integral(u0, u1, v0, v1);
            }
            int64_t off = (j - j0) * nx + ca;
            deposit_rows(mass, acc, off, nx, nfields, wm, wa, w, 0, 1, ncol);
        }
    }
}

/* ---------------------------------------------------------------- driver */
#define PREFETCH 16       /* list entries ahead */

typedef struct { int64_t r0, r1, c0, c1; } tile_span;   /* inclusive tile rows/columns */
/* A particle in a tile's list. code: 0, or for a table particle of rank 2 or 4 that lies unclipped
 * inside one tile, at most 16 columns and ROW_CHUNK rows (prepass4 finds them), its footprint
 * relative to the tile: 1 | (i0 - column0) << 1 | (k0 - row0) << 10 | (ncol - 1) << 17 |
 * (nrow - 1) << 21, so that the render needs neither footprint_at nor clipping. */
typedef struct { double px, py, h, wm; uint32_t i, code; } entry;

/* The tiles of the window [j0, j1) that footprint f touches (0 when none). */
static int footprint_tiles(const footprint *f, int64_t j0, int64_t j1, tile_span *t)
{
    int64_t ra = f->k0 > j0 ? f->k0 : j0, rb = f->k1 < j1 - 1 ? f->k1 : j1 - 1;
    if (rb < ra) return 0;
    t->r0 = (ra - j0) / TILE_ROWS;
    t->r1 = (rb - j0) / TILE_ROWS;
    t->c0 = f->i0 / TILE_COLS;
    t->c1 = f->i1 / TILE_COLS;
    return 1;
}

/* Whether footprint f (touching tiles t) lies wholly inside one tile of the window [j0, j1): then
 * its table weights are computed once, in the render, and normalised there. */
static inline int single_tile(const footprint *f, const tile_span *t, int64_t j0, int64_t j1)
{
    return t->r0 == t->r1 && t->c0 == t->c1 && f->k0 >= j0 && f->k1 < j1;
}

/* The tiles particle i touches (0 when it misses the window or has no weight). */
static int particle_tiles(const plane *P, const double *x, const double *y, const double *h,
                          const double *wm, int64_t i, int64_t j0, int64_t j1, footprint *f,
                          tile_span *t)
{
    return wm[i] != 0.0 && make_footprint(P, x[i], y[i], h[i], f) && footprint_tiles(f, j0, j1, t);
}

static int raster_plane(const plane *pl, int64_t n, const double *x, const double *y,
                        const double *h, const double *m, int nfields, const double *const *fields,
                        int64_t j0, int64_t j1, int threads, double *mass, double **means,
                        int64_t *contributions);

int gaepsi_rasterize(int64_t n, const double *x, const double *y, const double *h,
                     const double *m, int nfields, const double *const *fields,
                     int64_t nx, int64_t ny, double xmin, double ymin, double dx, double dy,
                     int64_t j0, int64_t j1, const gaepsi_raster_params *params, int threads,
                     double *mass, double **means, int64_t *contributions)
{
    if (n < 0 || n > 4294967295LL || nx <= 0 || ny <= 0 || !(dx > 0.0) || !(dy > 0.0) ||
        j0 < 0 || j1 > ny || j1 <= j0 || nfields < 0 || nfields > FIELDS_MAX || !params ||
        params->table_size < 8 || params->table_size > 8192 || params->table_size % 2 ||
        params->rank < 1 || params->rank > RANK_MAX || params->large_points < 1 ||
        params->large_points > 8 || !(params->large_support >= 0.0))
        return GAEPSI_EINVAL;
    if (threads < 1) threads = 1;
    pthread_once(&once, init_once);

    plane P = {nx, ny, xmin, ymin, dx, dy, 1.0 / dx, 1.0 / dy, {0, 0, 0, NULL, NULL},
               params->large_points, params->large_support, params->exact != 0};
    int owned = 0;
    if (!P.exact && !sep_get(params->table_size, params->rank, &P.T, &owned)) return GAEPSI_ENOMEM;
    int code = raster_plane(&P, n, x, y, h, m, nfields, fields, j0, j1, threads, mass, means,
                            contributions);
    if (owned) { free(P.T.E); free(P.T.lam); }
    return code;
}

/* A large array (scratch, or output maps through gaepsi_buffer_get), its pages mapped and zeroed
 * by the kernel in one go (MAP_POPULATE) rather than fault by fault as it is first written: on
 * this project's VM, faulting 128 MB in costs 0.08 s in 4 KiB pages and 0.43 s in transparent
 * huge pages, populating it 0.06 s. The mapping's size is kept in the page before the array. */
#define BIG_HEAD ((size_t)4096)
#ifndef MAP_POPULATE
#define MAP_POPULATE 0
#endif
static void *big_alloc(size_t bytes)
{
    size_t size = ((bytes ? bytes : 1) + BIG_HEAD + 4095) / 4096 * 4096;
    char *p = mmap(NULL, size, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS | MAP_POPULATE,
                   -1, 0);
    if (p == MAP_FAILED) return NULL;
    *(size_t *)p = size;
    return p + BIG_HEAD;
}

static void big_free(void *q)
{
    if (!q) return;
    char *p = (char *)q - BIG_HEAD;
    munmap(p, *(size_t *)p);
}

/* Scratch arrays kept for the process between calls: fresh pages cost the kernel's zeroing of
 * them (half the binning time of a fresh 4096² frame in a profile), reused ones do not. A few
 * slots of at most POOL_KEEP bytes each, POOL_TOTAL in all; a bigger request, or one with every
 * slot busy, is allocated and freed as usual. Contents are never read before being written. The
 * output maps of pipeline/raster.py come from the same pool (gaepsi_buffer_get): a process that
 * renders frame after frame reuses the pages of the maps it has dropped. */
#define POOL_SLOTS 8
#define POOL_KEEP ((size_t)1 << 29)
#define POOL_TOTAL ((size_t)1 << 31)
static struct { void *p; size_t size; int busy; } pool[POOL_SLOTS];
static pthread_mutex_t pool_lock = PTHREAD_MUTEX_INITIALIZER;

static void *pool_get(size_t bytes)
{
    void *out = NULL;
    bytes = bytes ? bytes : 1;             /* an empty slot (size 0) never fits */
    pthread_mutex_lock(&pool_lock);
    int pick = -1;
    size_t pooled = 0;
    for (int s = 0; s < POOL_SLOTS; s++) pooled += pool[s].size;
    for (int s = 0; s < POOL_SLOTS; s++)      /* the smallest free slot that fits, else any free */
        if (!pool[s].busy && (pick < 0 ||
            (pool[s].size >= bytes && (pool[pick].size < bytes || pool[s].size < pool[pick].size))))
            pick = s;
    if (pick >= 0 && pool[pick].size >= bytes) {
        out = pool[pick].p;
        pool[pick].busy = 1;
    } else if (pick >= 0 && bytes <= POOL_KEEP && pooled - pool[pick].size + bytes <= POOL_TOTAL) {
        big_free(pool[pick].p);
        pool[pick].p = out = big_alloc(bytes);
        pool[pick].size = out ? bytes : 0;
        pool[pick].busy = out != NULL;
    }
    pthread_mutex_unlock(&pool_lock);
    return out ? out : big_alloc(bytes);
}

static void pool_put(void *p)
{
    if (!p) return;
    pthread_mutex_lock(&pool_lock);
    int s = 0;
    while (s < POOL_SLOTS && pool[s].p != p) s++;
    if (s < POOL_SLOTS) pool[s].busy = 0;
    pthread_mutex_unlock(&pool_lock);
    if (s == POOL_SLOTS) big_free(p);
}

/* Prepass of particle i (layout step 1): wm[i] = m_i * scale_i (0 when it misses the window or
 * has no mass), tile[i] = the one tile it touches (-1: none, -2: several), and its tiles' counts
 * in my. A particle whose x, y, h or m is not finite, h <= 0 or m < 0 sets *bad (when unset). */
static inline void prepass_one(const plane *P, const double *x, const double *y, const double *h,
                               const double *m, int64_t i, int64_t j0, int64_t j1, int64_t ntc,
                               double *wm, int32_t *tile, uint32_t *code, int64_t *my, scratch *s,
                               int64_t *bad)
{
    footprint f;
    tile_span ts;
    wm[i] = 0.0;
    tile[i] = -1;
    code[i] = 0;
    if (!(isfinite(x[i]) && isfinite(y[i]) && h[i] > 0.0 && isfinite(h[i]) && m[i] >= 0.0 &&
          isfinite(m[i]))) {
        if (*bad < 0) *bad = i;        /* the chunk's first: particles come in order */
        return;
    }
    if (m[i] > 0.0 && make_footprint(P, x[i], y[i], h[i], &f) && footprint_tiles(&f, j0, j1, &ts)) {
        if (f.scheme == SCHEME_EXACT) wm[i] = m[i];
        else if (f.scheme == SCHEME_GAUSS) wm[i] = m[i] * gauss_scale(P, &f, s);
        else {                         /* one tile: normalised in the render */
            double fe = fraction_inside(&f);
            if (fe > 0.0)
                wm[i] = single_tile(&f, &ts, j0, j1) ? m[i] :
                        m[i] * table_scale(fe, table_footprint(&P->T, &f, s, 0));
        }
    }
    if (wm[i] == 0.0) return;
    if (ts.r0 == ts.r1 && ts.c0 == ts.c1) {
        int64_t k = ts.r0 * ntc + ts.c0;
        my[k]++;
        tile[i] = k <= INT32_MAX ? (int32_t)k : -2;
        return;
    }
    tile[i] = -2;
    for (int64_t r = ts.r0; r <= ts.r1; r++)
        for (int64_t c = ts.c0; c <= ts.c1; c++) my[r * ntc + c]++;
}

#if defined(__AVX2__)
/* prepass_one for particles i..i+3 at once, for the common case only: a table particle with mass
 * whose footprint lies inside the plane (fraction 1, computed as fraction_inside does) and inside
 * one tile of the window (finite, h > 0, m > 0 follow). Returns the lanes done (bit l: particle
 * i + l); the caller gives the others to prepass_one. Needs !exact, nx and ny < 2^30 and at most
 * INT32_MAX tiles. */
static inline int prepass4(const plane *P, const double *x, const double *y, const double *h,
                           const double *m, int64_t i, int64_t j0, int64_t j1, int64_t ntc,
                           double *wm, int32_t *tile, uint32_t *code, int64_t *my)
{
    const __m256d vh = _mm256_loadu_pd(h + i), vm = _mm256_loadu_pd(m + i);
    const __m256d vidx = _mm256_set1_pd(P->idx), vidy = _mm256_set1_pd(P->idy);
    const __m256d px = _mm256_mul_pd(_mm256_sub_pd(_mm256_loadu_pd(x + i),
                                                   _mm256_set1_pd(P->xmin)), vidx);
    const __m256d py = _mm256_mul_pd(_mm256_sub_pd(_mm256_loadu_pd(y + i),
                                                   _mm256_set1_pd(P->ymin)), vidy);
    const __m256d hx = _mm256_mul_pd(vh, vidx), hy = _mm256_mul_pd(vh, vidy);
    const __m256d ih = _mm256_div_pd(_mm256_set1_pd(1.0), vh);
    const __m256d ihx = _mm256_mul_pd(ih, _mm256_set1_pd(P->dx));
    const __m256d ihy = _mm256_mul_pd(ih, _mm256_set1_pd(P->dy));
    const __m256d A = _mm256_sub_pd(px, hx), B = _mm256_add_pd(px, hx);
    const __m256d C = _mm256_sub_pd(py, hy), D = _mm256_add_pd(py, hy);
    const __m256d zero = _mm256_setzero_pd(), one = _mm256_set1_pd(1.0),
                  mone = _mm256_set1_pd(-1.0);
    __m256d ok = _mm256_and_pd(_mm256_cmp_pd(A, zero, _CMP_GT_OQ),
                               _mm256_cmp_pd(B, _mm256_set1_pd((double)P->nx), _CMP_LT_OQ));
    ok = _mm256_and_pd(ok, _mm256_and_pd(_mm256_cmp_pd(C, zero, _CMP_GT_OQ),
                                         _mm256_cmp_pd(D, _mm256_set1_pd((double)P->ny),
                                                       _CMP_LT_OQ)));
    ok = _mm256_and_pd(ok, _mm256_and_pd(_mm256_cmp_pd(vm, zero, _CMP_GT_OQ),
                                         _mm256_cmp_pd(vh, zero, _CMP_GT_OQ)));
    ok = _mm256_and_pd(ok, _mm256_cmp_pd(vm, _mm256_set1_pd(DBL_MAX), _CMP_LE_OQ));   /* finite */
    ok = _mm256_and_pd(ok, _mm256_cmp_pd(_mm256_min_pd(hx, hy), _mm256_set1_pd(P->large),
                                         _CMP_LE_OQ));
    if (!_mm256_movemask_pd(ok)) return 0;
    const __m128i i0 = _mm256_cvttpd_epi32(A), i1 = _mm256_cvttpd_epi32(B);
    const __m128i k0 = _mm256_cvttpd_epi32(C), k1 = _mm256_cvttpd_epi32(D);
    /* not clipped: fraction_inside's ua <= -1, ub >= 1, va <= -1, vb >= 1, the same operations */
    __m256d ua = _mm256_mul_pd(_mm256_sub_pd(_mm256_cvtepi32_pd(i0), px), ihx);
    __m256d ub = _mm256_mul_pd(_mm256_sub_pd(_mm256_add_pd(_mm256_cvtepi32_pd(i1), one), px), ihx);
    __m256d va = _mm256_mul_pd(_mm256_sub_pd(_mm256_cvtepi32_pd(k0), py), ihy);
    __m256d vb = _mm256_mul_pd(_mm256_sub_pd(_mm256_add_pd(_mm256_cvtepi32_pd(k1), one), py), ihy);
    ok = _mm256_and_pd(ok, _mm256_and_pd(_mm256_cmp_pd(ua, mone, _CMP_LE_OQ),
                                         _mm256_cmp_pd(ub, one, _CMP_GE_OQ)));
    ok = _mm256_and_pd(ok, _mm256_and_pd(_mm256_cmp_pd(va, mone, _CMP_LE_OQ),
                                         _mm256_cmp_pd(vb, one, _CMP_GE_OQ)));
    /* inside the window's rows [j0, j1) and one tile (single_tile) */
    const __m128i vj0 = _mm_set1_epi32((int)j0);
    const __m128i r0 = _mm_srai_epi32(_mm_sub_epi32(k0, vj0), 7);   /* TILE_ROWS = 128 */
    const __m128i r1 = _mm_srai_epi32(_mm_sub_epi32(k1, vj0), 7);
    const __m128i c0 = _mm_srai_epi32(i0, 9), c1 = _mm_srai_epi32(i1, 9);   /* TILE_COLS = 512 */
    __m128i iok = _mm_and_si128(_mm_cmpgt_epi32(k0, _mm_set1_epi32((int)j0 - 1)),
                                _mm_cmpgt_epi32(_mm_set1_epi32((int)j1), k1));
    iok = _mm_and_si128(iok, _mm_and_si128(_mm_cmpeq_epi32(r0, r1), _mm_cmpeq_epi32(c0, c1)));
    ok = _mm256_and_pd(ok, _mm256_castsi256_pd(_mm256_cvtepi32_epi64(iok)));
    int done = _mm256_movemask_pd(ok);
    int rr[4], cc[4], a0[4], a1[4], b0[4], b1[4];
    _mm_storeu_si128((__m128i *)rr, r0);
    _mm_storeu_si128((__m128i *)cc, c0);
    _mm_storeu_si128((__m128i *)a0, i0);
    _mm_storeu_si128((__m128i *)a1, i1);
    _mm_storeu_si128((__m128i *)b0, k0);
    _mm_storeu_si128((__m128i *)b1, k1);
    for (int l = 0; l < 4; l++)
        if (done >> l & 1) {
            int64_t k = (int64_t)rr[l] * ntc + cc[l];
            int ncol = a1[l] - a0[l] + 1, nrow = b1[l] - b0[l] + 1;
            wm[i + l] = m[i + l];
            tile[i + l] = (int32_t)k;
            code[i + l] = small_fits(&P->T, ncol, nrow) ?
                1u | (uint32_t)(a0[l] & (TILE_COLS - 1)) << 1 |
                (uint32_t)((b0[l] - (int)j0) & (TILE_ROWS - 1)) << 10 |
                (uint32_t)(ncol - 1) << 17 | (uint32_t)(nrow - 1) << 21 : 0u;
            my[k]++;
        }
    return done;
}
#endif

void *gaepsi_buffer_get(size_t bytes) { return pool_get(bytes); }
void gaepsi_buffer_put(void *p) { pool_put(p); }

/* The body of gaepsi_rasterize once the plane (and its table) is set up. */
static int raster_plane(const plane *pl, int64_t n, const double *x, const double *y,
                        const double *h, const double *m, int nfields, const double *const *fields,
                        int64_t j0, int64_t j1, int threads, double *mass, double **means,
                        int64_t *contributions)
{
    const plane P = *pl;
    const int64_t nx = P.nx;

    const int64_t nrows = j1 - j0, npix = nrows * nx;
    if (contributions) *contributions = 0;
    if (n == 0) {                  /* else each tile zeroes its own pixels just before its render */
        #pragma omp parallel for num_threads(threads) schedule(static)
        for (int64_t j = 0; j < nrows; j++) {
            memset(mass + j * nx, 0, sizeof(double) * (size_t)nx);
            for (int k = 0; k < nfields; k++)
                memset(means[k] + j * nx, 0, sizeof(double) * (size_t)nx);
        }
        goto finish;
    }

    const int64_t ntr = (nrows + TILE_ROWS - 1) / TILE_ROWS, ntc = (nx + TILE_COLS - 1) / TILE_COLS;
    const int64_t ntiles = ntr * ntc;
    double *wm = pool_get(sizeof(double) * (size_t)n);
    int32_t *tile = pool_get(sizeof(int32_t) * (size_t)n);
    uint32_t *code = pool_get(sizeof(uint32_t) * (size_t)n);   /* entry.code, from prepass4 */
    int64_t *cnt = calloc((size_t)threads * (size_t)ntiles + 1, sizeof(int64_t));
    int64_t *start = calloc((size_t)ntiles + 1, sizeof(int64_t));
    if (!wm || !tile || !code || !cnt || !start) {
        pool_put(wm); pool_put(tile); pool_put(code); free(cnt); free(start);
        return GAEPSI_ENOMEM;
    }

    /* 1. prepass and tile counts: thread t takes the contiguous chunk t of particles, sets
     * wm[i] = m_i * scale_i (0 for particles that miss the window), tile[i] (the one tile
     * particle i touches; -1: none; -2: several) and counts the particles of each tile; 2. tiles:
     * each holds copies of the particles touching it, in particle order (so that the render reads
     * them sequentially whatever the input order), chunk t's at its offset within each tile. */
    int failed = 0;
    int64_t first_bad = -1;
    entry *list = NULL;
    int nchunks = 1;
    const int fast4 = !P.exact && nx < (1 << 30) && P.ny < (1 << 30) && ntiles <= INT32_MAX;
    #pragma omp parallel num_threads(threads)
    {
        #pragma omp single
        nchunks = omp_get_num_threads();
        int t = omp_get_thread_num();
        int64_t a = n * t / nchunks, b = n * (t + 1) / nchunks, *my = cnt + (size_t)t * ntiles;
        footprint f;
        tile_span ts;
        scratch s;
        int64_t bad = -1;
        if (!scratch_alloc(&s, nx, P.T.rp, P.gpts, 1)) {
            #pragma omp atomic write
            failed = 1;
        } else {
            int64_t i = a;
#if defined(__AVX2__)
            if (fast4)                 /* four at a time; the others one by one, below */
                for (; i + 4 <= b; i += 4) {
                    int done = prepass4(&P, x, y, h, m, i, j0, j1, ntc, wm, tile, code, my);
                    for (int l = 0; l < 4; l++)
                        if (!(done >> l & 1))
                            prepass_one(&P, x, y, h, m, i + l, j0, j1, ntc, wm, tile, code, my,
                                        &s, &bad);
                }
#endif
            for (; i < b; i++)
                prepass_one(&P, x, y, h, m, i, j0, j1, ntc, wm, tile, code, my, &s, &bad);
        }
        if (bad >= 0) {
            #pragma omp critical
            if (first_bad < 0 || bad < first_bad) first_bad = bad;
        }
        scratch_free(&s);
        #pragma omp barrier
        #pragma omp single
        {
            int64_t total = 0;
            for (int64_t k = 0; k < ntiles; k++) {
                start[k] = total;
                for (int u = 0; u < nchunks; u++) {
                    int64_t c = cnt[(size_t)u * ntiles + k];
                    cnt[(size_t)u * ntiles + k] = total;    /* now: chunk u's fill offset */
                    total += c;
                }
            }
            start[ntiles] = total;
            if (!failed && first_bad < 0) list = pool_get(sizeof(entry) * (size_t)total);
            if (!list) failed = 1;
        }
        if (!failed)
            for (int64_t i = a; i < b; i++) {
                if (tile[i] >= 0) {        /* one tile: its position as make_footprint has it */
                    entry q = {(x[i] - P.xmin) * P.idx, (y[i] - P.ymin) * P.idy, h[i], wm[i],
                               (uint32_t)i, fast4 ? code[i] : 0u};
                    list[my[tile[i]]++] = q;
                } else if (tile[i] == -2 && particle_tiles(&P, x, y, h, wm, i, j0, j1, &f, &ts)) {
                    entry q = {f.px, f.py, h[i], wm[i], (uint32_t)i, 0u};
                    for (int64_t r = ts.r0; r <= ts.r1; r++)
                        for (int64_t c = ts.c0; c <= ts.c1; c++) list[my[r * ntc + c]++] = q;
                }
            }
    }
    free(cnt);
    pool_put(wm);
    pool_put(tile);
    pool_put(code);
    if (failed) {
        pool_put(list);
        free(start);
        return first_bad >= 0 ? GAEPSI_EINPUT : GAEPSI_ENOMEM;
    }

    /* 3. render: each tile's pixels belong to one thread; particles in order within it */
    int64_t total = 0;
    #pragma omp parallel num_threads(threads) reduction(+ : total)
    {
        scratch s;
        int ok = scratch_alloc(&s, TILE_COLS, P.T.rp, P.gpts, TILE_ROWS);
        if (!ok) {
            #pragma omp atomic write
            failed = 1;
        }
        double wa[FIELDS_MAX];
        #pragma omp for schedule(dynamic, 1)
        for (int64_t k = 0; k < ntiles; k++) {
            if (!ok) continue;
            int64_t tr = k / ntc, tc = k % ntc;
            int64_t lo = j0 + tr * TILE_ROWS, hi = lo + TILE_ROWS < j1 ? lo + TILE_ROWS : j1;
            int64_t cl = tc * TILE_COLS, ch = cl + TILE_COLS < nx ? cl + TILE_COLS : nx;
            for (int64_t j = lo; j < hi; j++) {    /* zeroed here: the rows stay in cache */
                memset(mass + (j - j0) * nx + cl, 0, sizeof(double) * (size_t)(ch - cl));
                for (int q = 0; q < nfields; q++)
                    memset(means[q] + (j - j0) * nx + cl, 0, sizeof(double) * (size_t)(ch - cl));
            }
            for (int64_t e = start[k]; e < start[k + 1]; e++) {
                if (nfields && e + PREFETCH < start[k + 1])   /* fields: in input order */
                    for (int q = 0; q < nfields; q++)
                        __builtin_prefetch(fields[q] + list[e + PREFETCH].i);
                const entry *p = list + e;
                int64_t i = p->i;
                footprint f;
                int64_t ra, rb, ca, cb;
                if (p->code) {             /* unclipped, in this tile, of small_fits' size */
                    const uint32_t c = p->code;
                    const double ih = 1.0 / p->h;
                    f.px = p->px;
                    f.py = p->py;
                    f.ihx = ih * P.dx;
                    f.ihy = ih * P.dy;
                    f.i0 = ca = cl + (c >> 1 & (TILE_COLS - 1));
                    f.k0 = ra = lo + (c >> 10 & (TILE_ROWS - 1));
                    f.i1 = cb = f.i0 + (c >> 17 & 15);
                    f.k1 = rb = f.k0 + (c >> 21 & (ROW_CHUNK - 1));
                    f.scheme = SCHEME_TABLE;
                } else {
                    if (!footprint_at(&P, p->px, p->py, p->h, 1.0 / p->h, &f)) continue;
                    ra = f.k0 > lo ? f.k0 : lo;    /* footprint_at never fails here */
                    rb = f.k1 < hi - 1 ? f.k1 : hi - 1;
                    ca = f.i0 > cl ? f.i0 : cl;
                    cb = f.i1 < ch - 1 ? f.i1 : ch - 1;
                }
                total += (rb - ra + 1) * (cb - ca + 1);
                if (f.scheme == SCHEME_TABLE && f.k0 >= lo && f.k1 < hi && f.i0 >= cl &&
                    f.i1 < ch) {
                    /* wholly in this tile (single_tile): weights once, normalised, deposited */
                    if (f.i0 == f.i1 && f.k0 == f.k1) {      /* in one pixel: all of it there */
                        double wmp = p->wm * fraction_inside(&f);
                        int64_t off = (ra - j0) * nx + ca;
                        mass[off] += wmp;
                        for (int q = 0; q < nfields; q++) means[q][off] += wmp * fields[q][i];
                        continue;
                    }
#if defined(__AVX2__)
                    int done;
                    table_small(&P.T, &f, ra, rb, ca, cb, &s, 1, p->wm, mass, means,
                                (ra - j0) * nx + ca, nx, nfields, NULL, fields, i, ch - ca, &done);
                    if (done) continue;
#endif
                    double S = table_footprint(&P.T, &f, &s, 1);
                    double wmp = p->wm * table_scale(fraction_inside(&f), S);
                    int64_t ncol = f.i1 - f.i0 + 1, lda = (ncol + 3) & ~(int64_t)3;
                    for (int q = 0; q < nfields; q++) wa[q] = wmp * fields[q][i];
                    deposit_rows(mass, means, (ra - j0) * nx + ca, nx, nfields, wmp, wa, s.w, lda,
                                 rb - ra + 1, ncol);
                    continue;
                }
                for (int q = 0; q < nfields; q++) wa[q] = p->wm * fields[q][i];
                render_particle(&P, &f, p->wm, wa, nfields, ra, rb, ca, cb, j0, mass, means, &s);
            }
        }
        scratch_free(&s);
    }
    free(start); pool_put(list);
    if (failed) return GAEPSI_ENOMEM;
    if (contributions) *contributions = total;

finish:
    /* 4. mass-weighted means */
    if (nfields > 0) {
        #pragma omp parallel for num_threads(threads) schedule(static)
        for (int64_t p = 0; p < npix; p++)
            for (int k = 0; k < nfields; k++)
                means[k][p] = mass[p] > 0.0 ? means[k][p] / mass[p] : NAN;
    }
    return GAEPSI_OK;
}

void gaepsi_raster_tile(int64_t *rows, int64_t *cols) { *rows = TILE_ROWS; *cols = TILE_COLS; }

double gaepsi_kernel_w(double q) { return kernel_w(q); }
double gaepsi_kernel_sigma(double s) { return kernel_sigma(s); }
double gaepsi_kernel_marginal_cdf(double u) { return kernel_marginal_cdf(u); }
double gaepsi_kernel_box(double u0, double u1, double v0, double v1)
{
    pthread_once(&once, init_once);
    return box_integral(u0, u1, v0, v1);
}
