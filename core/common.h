/* Shared definitions for the C core. Not part of the cffi interface (no CDEF block).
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

#define GAEPSI_OK        0
#define GAEPSI_EINVAL   -1   /* bad argument (the Python side names it) */
#define GAEPSI_ENOMEM   -2   /* allocation failed */
#define GAEPSI_EINPUT   -3   /* an input array holds a value out of range (Python names it) */

#if defined(__GNUC__)
#define GAEPSI_RESTRICT __restrict__
#define GAEPSI_HIDDEN __attribute__((visibility("hidden")))   /* shared between units only */
#else
#define GAEPSI_RESTRICT
#define GAEPSI_HIDDEN
#endif
#endif
