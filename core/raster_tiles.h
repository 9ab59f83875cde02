/* The raster's tile driver (raster_tiles.c): the particles of one plane (the image plane or one
 * of its coarse levels) rendered onto a window of its rows, in tiles of TILE_ROWS x TILE_COLS
 * pixels (raster_render.h) that threads own whole, each pixel receiving its contributions in particle order (so
 * the result is bit-identical for any thread count and window). Not part of the cffi interface.
 */
#ifndef GAEPSI_RASTER_TILES_H
#define GAEPSI_RASTER_TILES_H
#include "common.h"
#include "levels.h"
#include "raster.h"
#include "raster_render.h"


/* The particles in onto rows [j0, j1) x columns [i0, i1) of plane P, into out (the window's maps),
 * which starts as the prolongation of coarse (the next coarser level; NULL: zeros). Returns 0,
 * GAEPSI_ENOMEM, or GAEPSI_EINPUT (a particle's x, y, h or m out of range; nothing rendered);
 * *contributions: the particle-pixel pairs visited. */
GAEPSI_HIDDEN int raster_plane(const plane *P, const gaepsi_particles *in, int64_t j0, int64_t j1,
                               int64_t i0, int64_t i1, int threads, const target *out,
                               const level_grid *coarse, int64_t *contributions);
#endif
