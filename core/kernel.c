/* The 3D kernel of core/kernel.h over arrays, for the Python side (pipeline/kernel.py): the
 * neighbour sums of pipeline/snapshot/derived.py use it, so that the kernel is defined once. */
#include "common.h"
#include "kernel.h"

int gaepsi_kernel_eval(int kernel, const double *q, int64_t n, double *w, double *dwdq)
{
    if (kernel < 0 || kernel >= KERNEL_COUNT || n < 0 || (n > 0 && !q)) return GAEPSI_EINVAL;
    for (int64_t i = 0; i < n; i++) {
        if (w) w[i] = kernel_w_of(kernel, q[i]);
        if (dwdq) dwdq[i] = kernel_dwdq_of(kernel, q[i]);
    }
    return GAEPSI_OK;
}
