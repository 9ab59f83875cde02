/* Construction and cache of the factored tables (see table.h). */
#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>

#include "quadrature.h"
#include "table.h"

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

static int sep_build(int kernel, int N, int R, sep_table *T)
{
    int n = N / 2, RP = RANK_PAD(R);
    if (R > n) R = n;                                /* the quadrant has n eigenpairs */
    double d = 2.0 / N;
    double *M = malloc(sizeof(double) * (size_t)n * n);
    double *vec = malloc(sizeof(double) * (size_t)R * n);
    /* each corner's 2 RP values (64 bytes at rank 4) in one cache line: one line per lookup */
    const size_t ne = (size_t)(N + 1) * 2 * RP, nbytes = (ne * sizeof(double) + 63) & ~(size_t)63;
    double *E = aligned_alloc(64, nbytes);
    if (E) memset(E, 0, nbytes);
    double *lam = calloc((size_t)RP, sizeof(double));
    if (!M || !vec || !E || !lam) goto fail;
    /* quadrant cells (one octant by quadrature, the rest by symmetry) */
    #pragma omp parallel for schedule(dynamic, 4)
    for (int b = 0; b < n; b++)
        for (int a = 0; a <= b; a++)
            M[(size_t)a * n + b] = M[(size_t)b * n + a] =
                quad_box(kernel, a * d, (a + 1) * d, b * d, (b + 1) * d);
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
    T->kernel = kernel; T->size = N; T->rank = R; T->rp = RP; T->E = E; T->lam = lam;
    return 1;
fail:
    free(M); free(vec); free(E); free(lam);
    return 0;
}

int table_get(int kernel, int N, int R, sep_table *out, int *owned)
{
    int ok = 0, slot = -1;
    *owned = 0;
    quad_init();
    pthread_mutex_lock(&sep_lock);
    for (int s = 0; s < SEP_SLOTS && !ok; s++) {
        if (sep_cache[s].size == N && sep_cache[s].kernel == kernel &&
            sep_cache[s].rank == (R < N / 2 ? R : N / 2)) {
            *out = sep_cache[s];
            ok = 1;
        }
        else if (!sep_cache[s].size && slot < 0) slot = s;
    }
    if (!ok && (ok = sep_build(kernel, N, R, out))) {
        if (slot >= 0) sep_cache[slot] = *out;
        else *owned = 1;
    }
    pthread_mutex_unlock(&sep_lock);
    return ok;
}

void table_free(sep_table *T)
{
    free(T->E);
    free(T->lam);
    T->E = T->lam = NULL;
}
