/* Frames between snapshots: particles moved along their orbits (pipeline/interpolate.py, the
 * `pipeline interpolate` stage; docs/interpolation.md).
 *
 * Positions: cubic Hermite in comoving coordinates over one parameter p (the scale factor a of a
 * cosmological run, the time t otherwise), from both ends' positions and derivatives dx/dp.
 * With s = (p - pA) / (pB - pA) in [0, 1] and Δ = pB - pA,
 *     x(s) = h00 xA + h01 xB' + h10 Δ x'A + h11 Δ x'B,
 *     h00 = 2s³ - 3s² + 1, h01 = -2s³ + 3s², h10 = s³ - 2s² + s, h11 = s³ - s²,
 * where xB' = xA + d, d = xB - xA taken to its minimum image (|d| <= box/2) in a periodic box
 * (box > 0), and the result wrapped into [0, box). The derivatives are the stored velocities
 * times one factor per snapshot (cA, cB: dx/dp per stored velocity unit, the code's velocity
 * convention and the cosmology folded in by the Python side), so the core sees
 *     x'A = cA uA, x'B = cB uB.
 * The output velocity is cout · dx/dp(s) (cout turns dx/dp into the convention written).
 *
 * Pairs are given by gather indices: output row k is interpolated between row ia[k] of A and
 * row ib[k] of B (ia/ib may be NULL: row k itself). Rows present in one snapshot only are
 * drifted by gaepsi_interp_drift. Positive fields: gaepsi_interp_field (log-linear where both
 * ends are > 0, linear otherwise, the exact value where both ends are equal).
 *
 * Every function returns 0 or GAEPSI_EINVAL (n < 0, a NULL array, an index outside its array:
 * *first_bad then holds the first offending output row). nthreads <= 0: OpenMP's default.
 */
#ifndef GAEPSI_INTERPOLATE_H
#define GAEPSI_INTERPOLATE_H
#include <stdint.h>

/* CDEF BEGIN */
typedef struct {
    double s;       /* fraction of the way from A to B, in [0, 1]                               */
    double delta;   /* pB - pA (> 0)                                                             */
    double ca, cb;  /* dx/dp per stored velocity unit at A and at B                              */
    double cout;    /* written velocity per unit dx/dp at the target                             */
    double box;     /* periodic side (> 0), or 0: not periodic                                    */
} gaepsi_hermite_t;

/* Positions (n x 3, double) and velocities (n x 3, double; vout may be NULL) of n matched
 * particles. xa, ua: A's na rows (n x 3 doubles); xb, ub: B's nb rows. */
int gaepsi_interp_hermite(const gaepsi_hermite_t *hm, int64_t n,
                          const double *xa, const double *ua, const int64_t *ia, int64_t na,
                          const double *xb, const double *ub, const int64_t *ib, int64_t nb,
                          double *xout, double *vout, int nthreads, int64_t *first_bad);

/* Particles known at one end only: x = x0 + c·u·dp (dp = p - p0, the drift from that end),
 * wrapped into [0, box) when box > 0; vout = vfac·u (NULL: not written). idx may be NULL. */
int gaepsi_interp_drift(int64_t n, const double *x0, const double *u0, const int64_t *idx,
                        int64_t n0, double c_dp, double vfac, double box,
                        double *xout, double *vout, int nthreads, int64_t *first_bad);

/* One field of `comps` doubles per row: out = exp((1 - w) ln fa + w ln fb) where both are > 0
 * and log_ok, else (1 - w) fa + w fb; fa == fb gives fa exactly. ia/ib as above. */
int gaepsi_interp_field(int64_t n, int32_t comps, const double *fa, const int64_t *ia, int64_t na,
                        const double *fb, const int64_t *ib, int64_t nb, double w, int32_t log_ok,
                        double *out, int nthreads, int64_t *first_bad);
/* CDEF END */
#endif
