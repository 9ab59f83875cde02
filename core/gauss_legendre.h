/* Gauss-Legendre rules on [-1, 1]: the nodes and weights every quadrature of the core takes
 * (the projected kernels of kernel.c, the box fractions of quadrature.c, the raster's Gauss
 * scheme). Depends on nothing else of the core. Not part of the cffi interface. Call gl_init()
 * (thread-safe, once per process) before reading the tables. */
#ifndef GAEPSI_GAUSS_LEGENDRE_H
#define GAEPSI_GAUSS_LEGENDRE_H
#include "common.h"

#define GL_MAX 24
/* Gauss-Legendre rule of n points on [-1, 1], ascending: gl_x[n][k], gl_w[n][k], n <= GL_MAX. */
extern GAEPSI_HIDDEN double gl_x[GL_MAX + 1][GL_MAX], gl_w[GL_MAX + 1][GL_MAX];

GAEPSI_HIDDEN void gl_init(void);
#endif
