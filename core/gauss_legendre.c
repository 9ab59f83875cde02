/* Gauss-Legendre rules (see gauss_legendre.h). */
#include <math.h>
#include <pthread.h>

#include "gauss_legendre.h"

#define GL_PI 3.14159265358979323846

double gl_x[GL_MAX + 1][GL_MAX], gl_w[GL_MAX + 1][GL_MAX];
static pthread_once_t once = PTHREAD_ONCE_INIT;

/* The n nodes (Newton iteration on P_n from Tricomi's first guess) and weights. */
static void gl_rule(int n, double *x, double *w)
{
    for (int i = 0; i < n; i++) {
        double z = cos(GL_PI * (i + 0.75) / (n + 0.5)), dp = 1.0;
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
}

void gl_init(void) { pthread_once(&once, init_once); }
