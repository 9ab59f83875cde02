/* Shared definitions for the C core (its CDEF block, the return codes, is in the cffi interface).
 *
 * Conventions (one place, see docs/conventions.md):
 *   - image rows j, columns i; pixel (i, j) spans [x0 + i*dx, x0 + (i+1)*dx) x [y0 + j*dy, y0 + (j+1)*dy);
 *   - images are row-major, row j at offset j*nx; row 0 is the first row written to a file (top of a PNG);
 *   - h is the kernel support radius (W = 0 for r >= h);
 *   - every public function returns 0 on success or a negative GAEPSI_E* code, never aborts.
 */
#ifndef GAEPSI_COMMON_H
#define GAEPSI_COMMON_H
#include <stddef.h>
#include <stdint.h>

/* CDEF BEGIN */
/* Return codes of every public function (pipeline/_core.py reads them through cffi), and the
 * most OpenMP threads an entry accepts (EINVAL above; pipeline/_core.py refuses more than the
 * machine's CPUs first: far more make libgomp exhaust the address space). */
enum gaepsi_code {
    GAEPSI_OK = 0,
    GAEPSI_EINVAL = -1,    /* bad argument (the Python side names it) */
    GAEPSI_ENOMEM = -2,    /* allocation failed */
    GAEPSI_EINPUT = -3,    /* an input array holds a value out of range (Python names it) */
    GAEPSI_THREADS_MAX = 1024
};
/* CDEF END */

#if defined(__GNUC__)
#define GAEPSI_RESTRICT __restrict__
#define GAEPSI_HIDDEN __attribute__((visibility("hidden")))   /* shared between units only */
#else
#define GAEPSI_RESTRICT
#define GAEPSI_HIDDEN
#endif
#endif
