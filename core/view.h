/* A frame's deposits (pipeline/view.py, View.deposits; docs/remap.md): what each particle of a
 * periodic snapshot draws once its position is in the frame's coordinates — itself and every
 * periodic image p + lattice · n whose kernel's bounding box meets the cuboid C, each weighted by
 * the fraction of its kernel between the frame's depth planes, those that cannot reach the image
 * plane's extent left out.
 *
 * Per particle k (frame coordinates pos[3k..3k+2], support radius h[k] > 0 finite, else "bad"):
 *   C's coordinates in QR order: c[perm[a]] = pos[a]; a particle is "near" if its kernel's box
 *   leaves C (pos[a] - h < 0 or pos[a] + h > L[a] for some frame axis a; L[perm[a]] = Lq[..]).
 *   A bad or not-near particle deposits only itself. A near one: axis 2, then 1, then 0 (the
 *   lattice s (QR order, row-major, upper triangular) moves axis j only with columns >= j),
 *   for every step n_j from floor((-h - c_j) / s_jj) to ceil((Lq_j + h - c_j) / s_jj):
 *   c += n_j · s[:, j], kept while -h < c_j < Lq_j + h. Its rows come in (n3, n2, n1) order,
 *   the zero shift being the particle itself at its exact input position; slot 0 for itself,
 *   1, 2, ... for its images in that order (before any is left out).
 *   weight: 1 for a bad particle or in column mode (where only images along the line of sight,
 *   |n · s[perm[2], :]| <= 1e-12 · box, are kept), else F((z1 - z)/h) - F((z0 - z)/h) with F
 *   the kernel's cumulative table (cdf[0..2·nodes], nodes uniform on [-1, 1], linear between:
 *   pipeline.view.kernel_cdf); kept where weight > 0 and (bad or the kernel's box meets the
 *   extent: x + h > x0, x - h < x1, y + h > y0, y - h < y1).
 *   key = slot · total + index[k].
 * The arithmetic is that of the numpy it replaces, operation for operation (no FMA contraction
 * under -std=c11), so the deposits are bit for bit what pipeline.view computed before.
 *
 * total: the snapshot's particle count (for the keys); the deposits fill counts' sum of rows.
 * gaepsi_deposits_count: each particle's number of deposits (counts[k]) and their total
 * (*total); GAEPSI_EINPUT where a particle's images along one axis would exceed 65536 (the axis
 * of numpy's first failing step, its row with the most: *bad the particle, *bad_axis the QR
 * axis, *bad_images how many). gaepsi_deposits_fill then writes them from those counts: in
 * particle order (slot_major = 0), or slot by slot, each in particle order (slot_major = 1: the
 * key order when index is strictly increasing). shift (K x 3 int32) may be NULL. Particles go in
 * parallel over threads (<= 0: OpenMP's default); the output does not depend on them.
 */
#ifndef GAEPSI_VIEW_H
#define GAEPSI_VIEW_H
#include "common.h"

/* CDEF BEGIN */
typedef struct {
    int periodic;          /* 0: every particle deposits itself, weight from the depth planes   */
    int column;            /* column mode (only line-of-sight images, weight 1)                 */
    int uncut;             /* 1: every image meeting C, none left out (weights still computed)  */
    int32_t perm[3];       /* frame axis a is QR axis perm[a]                                   */
    double s[9];           /* box · R (QR order, row-major, upper triangular)                   */
    double lq[3];          /* the cuboid's sides in QR order                                    */
    double sides[3];       /* the cuboid's sides in frame order                                 */
    double box;            /* the periodic box side                                             */
    double frame[6];       /* x0, x1, y0, y1, z0, z1: the frame box                             */
    const double *cdf;     /* 2 * nodes + 1 values of F on the uniform nodes of [-1, 1]         */
    int nodes;
    double whole;          /* set by the core: F(1) - F(-1), a kernel whole between the planes  */
} gaepsi_view_t;

int gaepsi_deposits_count(const gaepsi_view_t *view, int64_t n, const double *pos,
                          const double *h, int64_t *counts, int64_t *total, int64_t *bad,
                          int *bad_axis, int64_t *bad_images, int threads);
int gaepsi_deposits_fill(const gaepsi_view_t *view, int64_t n, const double *pos,
                         const double *h, const int64_t *counts, const int64_t *index,
                         int64_t total, int slot_major,
                         int64_t *source, int32_t *shift, double *position, double *weight,
                         int64_t *slot, int64_t *key, int threads);
/* CDEF END */
#endif
