/* Memory for the raster's scratch arrays and the output maps: page-aligned mappings populated
 * in one go, and a small process-wide pool of them reused between calls (see pool.c). */
#ifndef GAEPSI_POOL_H
#define GAEPSI_POOL_H
#include "common.h"

/* CDEF BEGIN */
/* A buffer of at least bytes bytes (page aligned; NULL when out of memory) for output maps, and
 * its release: freed buffers are kept for reuse by the process, up to a few of at most 512 MiB
 * and 2 GiB in all, so that its next maps need no fresh pages (pipeline/_core.py: empty). */
void *gaepsi_buffer_get(size_t bytes);
void gaepsi_buffer_put(void *p);
/* CDEF END */

/* The same for the core's own scratch (contents undefined; never read before written). */
GAEPSI_HIDDEN void *pool_get(size_t bytes);
GAEPSI_HIDDEN void pool_put(void *p);
#endif
