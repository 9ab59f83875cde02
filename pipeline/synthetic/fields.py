"""The initial fields on the n³ lattice (steps 2, 3 and 8 of ``pipeline.synthetic``).

- **Initial field**: a Gaussian random field δ with the linear P(k) of
  :class:`~pipeline.synthetic.cosmology.Cosmology`: δ_k = g(k) sqrt(P(k) n⁶ / V) with g a unit
  complex Gaussian drawn per integer wave vector by hashing (seed, k) (``mode_amplitudes``), so
  the same seed gives the same large-scale structure at every n (a finer grid adds small
  scales only).
- **Truncated Zel'dovich displacements** (Coles, Melott & Shandarin 1993): ψ_k = i k δ_k W / k²
  (δ = −∇·ψ, Nyquist planes zeroed) with the Gaussian truncation W = exp(−k²/2k_G²). A lattice
  shifted by a fraction of a cell gets its ψ by a Fourier phase shift.
- **Collapse**: λ3, the smallest eigenvalue of the smoothed deformation tensor −∂ψ_i/∂q_j,
  decides where stars and black holes form (``pipeline.synthetic.model``).

Units: lengths comoving kpc/h (box, ψ), wavenumbers h/kpc on the grid and h/Mpc where named
(k_cut, the spectrum); δ_k in the rfftn layout (axes 0, 1 full, axis 2 half).
"""
from __future__ import annotations

import numpy as np

from .cosmology import Cosmology


def wavenumbers(n, box):
    """Integer wave-vector components of an rfftn grid and the fundamental 2π/box [h/kpc]."""
    kx = np.fft.fftfreq(n, 1.0 / n)
    kz = np.fft.rfftfreq(n, 1.0 / n)
    return kx[:, None, None], kx[None, :, None], kz[None, None, :], 2.0 * np.pi / box


def _splitmix64(x):
    """SplitMix64 finaliser (Steele et al. 2014) on uint64 arrays: a counter-based hash."""
    with np.errstate(over="ignore"):
        z = x + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def mode_amplitudes(n, seed):
    """Unit complex Gaussian g(k) (⟨|g|²⟩ = 1) of every rfftn mode of an n³ grid, Hermitian.

    g depends only on the seed and the integer wave vector k, not on n: a larger grid adds
    smaller scales to the same universe. Each mode hashes (seed, k) with SplitMix64 into two
    uniforms (Box–Muller); a mode of the kz = 0 plane outside the half space is the conjugate of
    its mirror. Nyquist modes (|k_i| = n/2) and k = 0 are zero."""
    ix, iy, iz, _ = wavenumbers(n, 1.0)
    ix, iy, iz = (np.broadcast_to(c, (n, n, n // 2 + 1)).astype(np.int64) for c in (ix, iy, iz))
    mirror = (iz == 0) & ((iy < 0) | ((iy == 0) & (ix < 0)))
    sign = np.where(mirror, -1, 1)
    bias = 1 << 20                                  # k components as 21-bit unsigned fields
    code = (((sign * ix + bias) << 42) | ((sign * iy + bias) << 21) | (sign * iz + bias)).astype(np.uint64)
    key = _splitmix64(code ^ _splitmix64(np.uint64(seed & 0xFFFFFFFFFFFFFFFF)))
    h1 = _splitmix64(key)
    h2 = _splitmix64(h1)
    scale = 2.0**-53
    u1 = ((h1 >> np.uint64(11)).astype(np.float64) + 1.0) * scale      # (0, 1]
    u2 = (h2 >> np.uint64(11)).astype(np.float64) * scale              # [0, 1)
    g = np.sqrt(-np.log(u1)) * np.exp(2j * np.pi * u2)
    g = np.where(mirror, np.conj(g), g)
    nyq = n // 2 if n % 2 == 0 else None
    g[(ix == 0) & (iy == 0) & (iz == 0)] = 0.0
    if nyq is not None:
        g[(np.abs(ix) == nyq) | (np.abs(iy) == nyq) | (iz == nyq)] = 0.0
    return g


def gaussian_field(n, box, seed, cosmology: Cosmology):
    """δ_k (rfftn layout) of the linear z = 0 field on an n³ lattice of a ``box`` kpc/h cube:
    δ_k = g(k) sqrt(P(k) n⁶ / V), so |δ_k|² V / n⁶ estimates P (``measure_power``)."""
    ix, iy, iz, kf = wavenumbers(n, box)
    kmag = np.sqrt(ix * ix + iy * iy + iz * iz) * kf * 1e3          # h/Mpc
    volume = (box / 1e3) ** 3                                        # (Mpc/h)³
    return mode_amplitudes(n, seed) * np.sqrt(cosmology.power(kmag) * float(n) ** 6 / volume)


def measure_power(delta_k, n, box):
    """Shell-averaged P(k) [(Mpc/h)³] of an rfftn field → (k [h/Mpc], P, modes per shell).

    Shells are one fundamental wide, centred on integer |k|/k_f; half-plane modes are counted
    twice (their conjugates), as the full cube would."""
    ix, iy, iz, kf = wavenumbers(n, box)
    kint = np.sqrt(ix * ix + iy * iy + iz * iz)
    weight = np.where((iz == 0) | (iz == n // 2), 1.0, 2.0) * np.ones_like(kint)
    shell = np.rint(kint).astype(int).ravel()
    power = np.abs(delta_k) ** 2 * (box / 1e3) ** 3 / float(n) ** 6
    counts = np.bincount(shell, weights=weight.ravel())
    psum = np.bincount(shell, weights=(weight * power).ravel())
    ksum = np.bincount(shell, weights=(weight * kint).ravel())
    good = counts > 0
    good[0] = False
    return ksum[good] / counts[good] * kf * 1e3, psum[good] / counts[good], counts[good]


def displacement(delta_k, n, box, shift=0.0, k_cut=None, rate=None):
    """Zel'dovich ψ (N, 3) [kpc/h] at D = 1 on the lattice shifted by ``shift`` cells, Gaussian
    truncated at ``k_cut`` [h/Mpc] when given. With ``rate = (f, s)``: instead the field
    d(D ψ)/dlna / D, i.e. ψ weighted by f + s k²/k_cut² (s = dln k_cut/dln a)."""
    ix, iy, iz, kf = wavenumbers(n, box)
    k2 = (ix * ix + iy * iy + iz * iz) * kf * kf
    k2[0, 0, 0] = 1.0
    base = delta_k / k2
    if k_cut is not None:
        q2 = k2 * (1e3 / k_cut) ** 2          # (k/k_cut)², k2 in (h/kpc)², k_cut in h/Mpc
        base = base * np.exp(-0.5 * q2)
    if rate is not None:
        base = base * (rate[0] + (rate[1] * q2 if k_cut is not None else 0.0))
    if shift:
        base = base * np.exp(1j * 2.0 * np.pi * shift / n * (ix + iy + iz))
    psi = np.empty((3, n, n, n))
    nyq = n // 2
    for axis, comp in enumerate((ix, iy, iz)):
        kcomp = np.where(np.abs(comp) == nyq, 0.0, comp) * kf if n % 2 == 0 else comp * kf
        psi[axis] = np.fft.irfftn(1j * kcomp * base, s=(n, n, n), axes=(0, 1, 2))
    return psi.reshape(3, -1).T.copy()


def collapse_eigenvalue(delta_k, n, box, smoothing_cells):
    """Smallest eigenvalue λ3 (dimensionless, at D = 1) of the deformation tensor −∂ψ_i/∂q_j
    smoothed with a Gaussian of ``smoothing_cells`` cells, on the n³ lattice."""
    ix, iy, iz, kf = wavenumbers(n, box)
    k2int = ix * ix + iy * iy + iz * iz
    k2safe = np.where(k2int == 0, 1.0, k2int)
    smooth = delta_k * np.exp(-0.5 * k2int * (2.0 * np.pi * smoothing_cells / n) ** 2) / k2safe
    comps = (ix, iy, iz)
    t = {(i, j): np.fft.irfftn(comps[i] * comps[j] * smooth, s=(n, n, n), axes=(0, 1, 2))
         for i in range(3) for j in range(i, 3)}
    return smallest_eigenvalue(t[0, 0], t[1, 1], t[2, 2], t[0, 1], t[0, 2], t[1, 2])


def smallest_eigenvalue(a11, a22, a33, a12, a13, a23):
    """Smallest eigenvalue of symmetric 3×3 matrices given by their components (arrays),
    in closed form (trigonometric solution of the characteristic cubic; Smith 1961)."""
    q = (a11 + a22 + a33) / 3.0
    b11, b22, b33 = a11 - q, a22 - q, a33 - q
    p = np.sqrt((b11 * b11 + b22 * b22 + b33 * b33 + 2.0 * (a12 * a12 + a13 * a13 + a23 * a23)) / 6.0)
    safe = np.where(p > 0, p, 1.0)
    det = (b11 * (b22 * b33 - a23 * a23) - a12 * (a12 * b33 - a23 * a13)
           + a13 * (a12 * a23 - b22 * a13)) / safe**3
    phi = np.arccos(np.clip(det / 2.0, -1.0, 1.0)) / 3.0
    return np.where(p > 0, q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0), q)


def local_maxima(field3d):
    """Boolean mask of strict-or-equal maxima over the 3×3×3 periodic neighbourhood."""
    best = field3d.copy()
    for axis in range(3):
        best = np.maximum(best, np.maximum(np.roll(best, 1, axis), np.roll(best, -1, axis)))
    return field3d >= best
