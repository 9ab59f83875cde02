/* The memory pool (see pool.h). */
#define _DEFAULT_SOURCE   /* mmap's MAP_ANONYMOUS, MAP_POPULATE */
#include <pthread.h>
#include <stdlib.h>
#include <sys/mman.h>

#include "pool.h"

/* A large array (scratch, or output maps through gaepsi_buffer_get), its pages mapped and zeroed
 * by the kernel in one go (MAP_POPULATE) rather than fault by fault as it is first written: on
 * faulting page by page costs more, in transparent huge pages most (measured: docs/accuracy.md,
 * "Memory the process keeps"). The mapping's size is kept in the page before the array. */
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

void *pool_get(size_t bytes)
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

void pool_put(void *p)
{
    if (!p) return;
    pthread_mutex_lock(&pool_lock);
    int s = 0;
    while (s < POOL_SLOTS && pool[s].p != p) s++;
    if (s < POOL_SLOTS) pool[s].busy = 0;
    pthread_mutex_unlock(&pool_lock);
    if (s == POOL_SLOTS) big_free(p);
}
void *gaepsi_buffer_get(size_t bytes) { return pool_get(bytes); }
void gaepsi_buffer_put(void *p) { pool_put(p); }
