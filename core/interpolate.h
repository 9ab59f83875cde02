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
 * times one factor per snapshot (ca, cb: dx/dp per stored velocity unit, the code's velocity
 * convention and the cosmology folded in by the Python side), so x'A = ca uA, x'B = cb uB.
 * The output velocity is cout · dx/dp(s) (cout turns dx/dp into the convention written).
 *
 * Arrays are float32 or float64 (a GAEPSI_F32/GAEPSI_F64 code each; the arithmetic is double).
 * Pairs are given by gather indices: output row k is interpolated between row ia[k] of A and
 * row ib[k] of B (NULL: row k itself). Particles present in one snapshot only are drifted by
 * gaepsi_interp_drift; fields blended by gaepsi_interp_field (log-linear where both ends are
 * > 0, linear otherwise, the exact value where both ends are equal).
 *
 * Every function returns 0, GAEPSI_EINVAL (n < 0, a NULL array, a bad dtype code, an index
 * outside its array: *first_bad then holds the first offending row) or GAEPSI_ENOMEM.
 * nthreads <= 0: OpenMP's default.
 */
#ifndef GAEPSI_INTERPOLATE_H
#define GAEPSI_INTERPOLATE_H
#include <stdint.h>

/* CDEF BEGIN */
enum gaepsi_dtype { GAEPSI_F32 = 0, GAEPSI_F64 = 1 };

typedef struct {
    double s;       /* fraction of the way from A to B, in [0, 1]                               */
    double delta;   /* pB - pA (> 0)                                                             */
    double ca, cb;  /* dx/dp per stored velocity unit at A and at B                              */
    double cout;    /* written velocity per unit dx/dp at the target                             */
    double box;     /* periodic side (> 0), or 0: not periodic                                    */
} gaepsi_hermite_t;

/* Positions and velocities (n x 3 each, dtype xo_t; vout may be NULL) of n matched particles.
 * xa, ua: A's na rows (n x 3, dtype a_t); xb, ub: B's nb rows (dtype b_t). */
int gaepsi_interp_hermite(const gaepsi_hermite_t *hm, int64_t n,
                          const void *xa, const void *ua, int32_t a_t, const int64_t *ia, int64_t na,
                          const void *xb, const void *ub, int32_t b_t, const int64_t *ib, int64_t nb,
                          void *xout, void *vout, int32_t out_t, int nthreads, int64_t *first_bad);

/* Particles known at one end only: x = x0 + c_dp·u (c_dp: dx per stored velocity over the drift),
 * wrapped into [0, box) when box > 0; vout = vfac·u (NULL: not written). idx may be NULL. */
int gaepsi_interp_drift(int64_t n, const void *x0, const void *u0, int32_t in_t, const int64_t *idx,
                        int64_t n0, double c_dp, double vfac, double box,
                        void *xout, void *vout, int32_t out_t, int nthreads, int64_t *first_bad);

/* One field of `comps` values per row: out = fa·(fb/fa)^w where both are > 0 and log_ok, else
 * (1 - w) fa + w fb; fa == fb gives fa exactly. ia/ib as above. */
int gaepsi_interp_field(int64_t n, int32_t comps, const void *fa, int32_t a_t, const int64_t *ia, int64_t na,
                        const void *fb, int32_t b_t, const int64_t *ib, int64_t nb, double w, int32_t log_ok,
                        void *out, int32_t out_t, int nthreads, int64_t *first_bad);

/* Pair particles by ID when the IDs lie in [lo, lo + span) (nearly dense: span a few times
 * na + nb). pb_of_a[i] = the row of B with ID ids_a[i], or -1; *only_b = how many rows of B have
 * no partner in A. Returns GAEPSI_EINPUT if an ID repeats within A or within B or lies outside
 * the span (*first_bad: that row, of A if *first_bad_side == 0, else of B). */
int gaepsi_interp_match_dense(int64_t na, const uint64_t *ids_a, int64_t nb, const uint64_t *ids_b,
                              uint64_t lo, int64_t span, int64_t *pb_of_a, uint8_t *b_paired,
                              int64_t *first_bad, int32_t *first_bad_side);
/* CDEF END */
#endif
