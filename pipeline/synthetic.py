"""A seeded synthetic ΛCDM-like universe, written as real GADGET / HDF5 snapshot files.

For the embedded demo and the tests: a time sequence of snapshots that goes through the real
reading path (``pipeline.snapshot.open``). It simulates only what a scene needs
(``needs = {ptype: [field, ...]}``, what ``pipeline.scene.Scene.needs()`` returns).

The model, one decision per step (units are GADGET's: lengths comoving kpc/h, masses 1e10 Msun/h,
velocities km/s, see docs/conventions.md):

1. **Cosmology** (:class:`Cosmology`, defaults Planck 2015): flat or curved ΛCDM with
   E(a) = H/H0 = sqrt(Ωm a⁻³ + Ωk a⁻² + ΩΛ); linear growth D(a) = (5Ωm/2) E(a) ∫₀ᵃ da'/(a'E)³
   normalised to D(1) = 1, growth rate f = dlnD/dlna, cosmic time t(a) = ∫ da/(aH).
2. **Initial field**: a Gaussian random field δ on the n³ lattice with the Eisenstein & Hu (1998)
   no-wiggle transfer function, P(k) = A kⁿˢ T²(k), A set so that σ8 (top-hat, 8 Mpc/h, linear,
   z = 0) has the requested value. δ_k = g(k) sqrt(P(k) n⁶ / V) with g a unit complex Gaussian
   drawn per integer wave vector by hashing (seed, k) (``mode_amplitudes``), so the same seed
   gives the same large-scale structure at every n (a finer grid adds small scales only).
3. **Truncated Zel'dovich displacements** (Coles, Melott & Shandarin 1993): ψ_k = i k δ_k W / k²
   (δ = −∇·ψ, Nyquist planes zeroed) with the Gaussian truncation W = exp(−k²/2k_G²),
   k_G(a) = ``truncation`` · k_nl(a), k_nl where D² ∫₀^k_nl 4πk²P dk/(2π)³ = 1. The truncation
   keeps filaments and knots sharp where plain Zel'dovich would let the particles stream through
   them at late times (``truncation=None``: plain Zel'dovich). Positions at scale factor a are
   x = q + D(a) ψ(q, a), wrapped periodically into [0, box). q is the lattice i·box/n (gas); dark
   matter sits on the lattice shifted by half a cell (its ψ is the same field evaluated there,
   by a Fourier phase shift). δ_k is drawn once; each snapshot costs three inverse FFTs.
4. **Velocities**: peculiar v = a dx/dt = a H dx/dlna = a H D (f ψ + ∂ψ/∂lna), the second term
   from the truncation scale moving with time (ψ_k weighted by f + (dln k_G/dlna) k²/k_G²);
   written as GADGET's snapshot velocity u = v / sqrt(a) (GADGET: v_peculiar = sqrt(a) · u).
5. **Gas density**: cloud-in-cell deposit of the gas masses on an n³ mesh (numpy ``bincount``)
   interpolated back with the same weights: ρ is comoving, resolution-limited at a mesh cell.
   SmoothingLength follows GADGET's definition (4π/3) h³ ρ = N_ngb m (h = kernel support radius).
6. **Thermal state** (a function of overdensity Δ = ρ/ρ̄_b and a, monotone in Δ): photo-heated
   IGM T = T0 Δ^(γ−1) after reionisation (z ≤ z_reion; before it the gas is cold, adiabatic
   T ∝ a⁻²), plus shock heating in dense regions T_hot(a) x⁴/(1+x⁴), x = Δ/Δ_shock,
   T_hot ∝ D(a)² (halos grow), capped at 1e8 K. Hydrogen in ionisation equilibrium with a
   uniform UV background Γ (zero before z_reion) plus collisional ionisation (Cen 1992 rate),
   case-A recombination α(T): x_HI Γ + x_HI Γ_c(T) n_e = α(T) n_e (1 − x_HI), helium ionised
   along with hydrogen (n_e = n_H (1 − x_HI)(1 + 2y), y = Y/4X). So x_HI falls with T and rises
   with ρ. InternalEnergy u = kT / ((γ−1) μ m_p) with μ = 4 / (1 + 3X + 4X n_e/n_H) (the
   relation the reader inverts), X = 0.76, γ = 5/3.
7. **Star formation rate**: Kennicutt–Schmidt-like above an overdensity threshold Δ_sf:
   SFR = m / t_dep · (Δ/Δ_sf)^½ [Msun/yr] (so ρ_SFR ∝ ρ^1.5), t_dep = 2 Gyr. The threshold is an
   overdensity because the mesh density is resolution-limited (no physical 0.1 cm⁻³ is reached).
   Metallicity (mass fraction) rises with Δ and time: Z = Z☉ min(1, 10⁻³ + 0.03 D(a)² Δ^½).
8. **Stars and black holes** form in the regions that collapse first, decided in Lagrangian
   space so that a particle's fate does not depend on which snapshots are written: with
   λ1 ≥ λ2 ≥ λ3 the eigenvalues of the deformation tensor −∂ψ/∂q smoothed with a Gaussian of
   ``star_smoothing`` kpc/h (on a coarser grid: one cell, rescaled to that scale's linear rms),
   a lattice element collapses along all three axes when D(a) λ3 reaches ~1. Gas particle i
   spawns one star particle (ID 2N+1+i, mass ``star_fraction`` of the initial gas mass, taken
   from the gas) at a_form where D(a_form) λ3 = ``star_collapse``; StellarFormationTime = a_form;
   the star moves with its parent's element. Black holes seed at the local maxima of λ3 (3×3×3
   periodic neighbourhood) once D λ3 ≥ ``bh_collapse``; ID 3N+1+i, dynamical mass
   ``bh_fraction`` of the gas particle; BH_Mass grows from ``bh_seed`` by e-folds of
   ``bh_efold_gyr`` of cosmic time, capped at the dynamical mass. Gas + stars + BHs conserve
   mass; the gas masses account for the stars formed whether or not stars are asked for, so a
   scene sees the same gas either way.

Only what ``needs`` names is evaluated (``_Snapshot.get`` computes a quantity on first use;
``Universe.computed`` lists them); the file formats add Coordinates, ParticleIDs and Masses and
the blocks GADGET cannot omit (``file_needs``). IDs: gas 1…N, dark matter N+1…2N, stars
2N+1…3N, BHs 3N+1…4N (N = n³): one particle keeps its ID in every snapshot, whatever is asked.
Cost: one snapshot of 64³ gas with every field ≈ 0.15 s of one core; memory ≈ 0.4 kB per
particle per worker process.
"""
from __future__ import annotations

import argparse
import math
import os
import time as _time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .constants import BOLTZMANN_ERG_K, GAMMA, KPC_CM, MSUN_G, PROTON_MASS_G, SPECIES, X_H
from .constants import SPECIES_NAME as SPECIES_NAMES
from .errors import InputError
from .snapshot.derived import N_NGB

# --- what can be asked for -------------------------------------------------------------------

FIELDS = {
    0: ("Coordinates", "Velocities", "ParticleIDs", "Masses", "InternalEnergy", "Density",
        "SmoothingLength", "ElectronAbundance", "NeutralHydrogenAbundance", "StarFormationRate",
        "Metallicity", "Temperature"),
    1: ("Coordinates", "Velocities", "ParticleIDs", "Masses"),
    4: ("Coordinates", "Velocities", "ParticleIDs", "Masses", "StellarFormationTime", "Metallicity"),
    5: ("Coordinates", "Velocities", "ParticleIDs", "Masses", "BH_Mass"),
}
# Written for every generated type: the file formats need positions, IDs and masses (the masses as
# a block, or in the header's MassTable where they are all equal).
ALWAYS = ("Coordinates", "ParticleIDs", "Masses")
# Derived names are written as the blocks the reader derives them from.
DERIVED = {"Temperature": ("InternalEnergy", "ElectronAbundance")}
# What the reader derives from neighbours for collisionless particles (GADGET stores none): asked
# for dark matter, stars or BHs, these are accepted and left to the reader.
READER_DERIVES = ("SmoothingLength", "Density")
FORMATS = ("gadget2", "gadget1", "hdf5")

# --- physical constants (cgs) and GADGET units -----------------------------------------------
K_BOLTZMANN = BOLTZMANN_ERG_K
M_PROTON = PROTON_MASS_G
MSUN = MSUN_G
KPC = KPC_CM
G_GADGET = 43007.1                  # G in (kpc/h) (km/s)^2 / (1e10 Msun/h)
H0_GADGET = 0.1                     # H0 in km/s / (kpc/h)
Y_HE = (1.0 - X_H) / (4.0 * X_H)    # helium-to-hydrogen number ratio
Z_SUN = 0.0134                      # Asplund et al. 2009


@dataclass(frozen=True)
class Cosmology:
    """ΛCDM background and linear theory (defaults: Planck 2015, TT,TE,EE+lowP+lensing+ext)."""
    Omega0: float = 0.3089
    OmegaLambda: float = 0.6911
    OmegaBaryon: float = 0.0486
    HubbleParam: float = 0.6774
    sigma8: float = 0.8159
    n_s: float = 0.9667
    T_cmb: float = 2.7255

    def E(self, a):
        """H(a)/H0."""
        a = np.asarray(a, dtype=np.float64)
        ok = 1.0 - self.Omega0 - self.OmegaLambda
        return np.sqrt(self.Omega0 / a**3 + ok / a**2 + self.OmegaLambda)

    def _growth_integral(self, a):
        """∫₀ᵃ da' / (a' E(a'))³ (Gauss–Legendre in a'; the integrand is smooth, ~ a'^{3/2})."""
        x, w = np.polynomial.legendre.leggauss(64)
        a = np.atleast_1d(np.asarray(a, dtype=np.float64))
        s = 0.5 * (x + 1.0)[None, :] * a[:, None]
        return (0.5 * a[:, None] * w[None, :] / (s * self.E(s)) ** 3).sum(axis=1)

    def growth(self, a):
        """Linear growth factor D(a), normalised to D(1) = 1."""
        a = np.atleast_1d(np.asarray(a, dtype=np.float64))
        d = self.E(a) * self._growth_integral(a)
        return d / (self.E(1.0) * self._growth_integral(1.0))

    def growth_rate(self, a):
        """f = dlnD/dlna = dlnE/dlna + 1 / (a² E³ ∫₀ᵃ da'/(a'E)³)."""
        a = np.atleast_1d(np.asarray(a, dtype=np.float64))
        e = self.E(a)
        ok = 1.0 - self.Omega0 - self.OmegaLambda
        dlne = -(1.5 * self.Omega0 / a**3 + ok / a**2) / e**2
        return dlne + 1.0 / (a**2 * e**3 * self._growth_integral(a))

    def age_gyr(self, a):
        """Cosmic time t(a) = ∫₀ᵃ da'/(a' H) in Gyr."""
        x, w = np.polynomial.legendre.leggauss(64)
        a = np.atleast_1d(np.asarray(a, dtype=np.float64))
        s = 0.5 * (x + 1.0)[None, :] * a[:, None]
        integral = (0.5 * a[:, None] * w[None, :] / (s * self.E(s))).sum(axis=1)
        hubble_time_gyr = 977.792 / (100.0 * self.HubbleParam)   # 1/H0 in Gyr
        return integral * hubble_time_gyr

    def transfer(self, k):
        """Eisenstein & Hu (1998) no-wiggle transfer function, k in h/Mpc (eqs. 26, 28–31)."""
        k = np.asarray(k, dtype=np.float64)
        h, om = self.HubbleParam, self.Omega0
        omh2, obh2, fb = om * h * h, self.OmegaBaryon * h * h, self.OmegaBaryon / om
        theta = self.T_cmb / 2.7
        s = 44.5 * np.log(9.83 / omh2) / np.sqrt(1.0 + 10.0 * obh2**0.75)          # Mpc
        alpha = 1.0 - 0.328 * np.log(431.0 * omh2) * fb + 0.38 * np.log(22.3 * omh2) * fb * fb
        gamma_eff = om * h * (alpha + (1.0 - alpha) / (1.0 + (0.43 * k * h * s) ** 4))
        q = k * theta**2 / gamma_eff
        l0 = np.log(2.0 * math.e + 1.8 * q)
        c0 = 14.2 + 731.0 / (1.0 + 62.5 * q)
        return l0 / (l0 + c0 * q * q)

    def _power_shape(self, k):
        return np.where(k > 0, np.abs(k) ** self.n_s * self.transfer(k) ** 2, 0.0)

    def _sigma2(self, radius_mpc, amplitude=1.0):
        lnk = np.linspace(np.log(1e-5), np.log(1e3), 8001)
        k = np.exp(lnk)
        x = k * radius_mpc
        window = 3.0 * (np.sin(x) - x * np.cos(x)) / x**3
        integrand = k**3 * amplitude * self._power_shape(k) * window**2 / (2.0 * np.pi**2)
        return np.trapezoid(integrand, lnk)

    def power(self, k):
        """Linear P(k) at z = 0 in (Mpc/h)³, k in h/Mpc, normalised to ``sigma8``."""
        amplitude = self.sigma8**2 / self._sigma2(8.0)
        return amplitude * self._power_shape(np.asarray(k, dtype=np.float64))

    def sigma(self, radius_mpc):
        """Linear top-hat rms σ(R) at z = 0, R in Mpc/h."""
        return math.sqrt(self._sigma2(radius_mpc, self.sigma8**2 / self._sigma2(8.0)))

    def sigma_gauss(self, radius_mpc):
        """Linear rms of δ at z = 0 smoothed with a Gaussian exp(−k²R²/2), R in Mpc/h."""
        lnk = np.linspace(np.log(1e-5), np.log(1e3), 8001)
        k = np.exp(lnk)
        integrand = k**3 * self.power(k) * np.exp(-(k * radius_mpc) ** 2) / (2.0 * np.pi**2)
        return math.sqrt(np.trapezoid(integrand, lnk))

    def nonlinear_wavenumber(self, growth):
        """(k_nl [h/Mpc], dln k_nl/dln D): the linear variance of the modes below k_nl,
        D² ∫₀^k_nl 4πk²P dk/(2π)³, is 1; differentiating, dln k_nl/dln D = −2/(D² Δ²(k_nl)) with
        Δ² = k³P/2π²."""
        lnk = np.linspace(np.log(1e-5), np.log(1e3), 8001)
        k = np.exp(lnk)
        integrand = k**3 * self.power(k) / (2.0 * np.pi**2)
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(lnk))])
        k_nl = float(np.exp(np.interp(1.0, growth**2 * cum, lnk)))
        dimless = k_nl**3 * float(self.power(k_nl)) / (2.0 * np.pi**2)
        return k_nl, -2.0 / (growth**2 * dimless)

    def rho_crit(self):
        """Critical density today in 1e10 Msun/h per (kpc/h)³."""
        return 3.0 * H0_GADGET**2 / (8.0 * math.pi * G_GADGET)


@dataclass(frozen=True)
class Physics:
    """Parameters of the gas, star and black-hole model (module docstring, steps 5–8)."""
    truncation: float | None = 3.0  # k_G / k_nl of the truncated Zel'dovich approximation
    n_ngb: float = N_NGB            # DesNumNgb of SmoothingLength (the reader's, one decision)
    T0: float = 1.0e4               # K, IGM temperature at mean density after reionisation
    gamma_igm: float = 1.6          # T ∝ Δ^(γ−1) in the photo-heated IGM
    z_reion: float = 6.0
    delta_shock: float = 8.0        # overdensity where shock heating sets in
    T_hot: float = 5.0e6            # K, shock-heated temperature at z = 0 (scales as D²)
    T_max: float = 1.0e8
    uvb_rate: float = 1.0e-12       # s⁻¹, hydrogen photo-ionisation rate Γ after z_reion
    delta_sf: float = 10.0          # star-formation overdensity threshold (mesh density)
    t_dep_gyr: float = 2.0          # gas depletion time at the threshold
    star_smoothing: float = 500.0   # kpc/h (at least one mesh cell), Gaussian, deformation tensor
    star_collapse: float = 0.5      # D λ3 at star formation
    star_fraction: float = 0.25     # of the initial gas particle mass
    bh_collapse: float = 0.8        # D λ3 at black-hole seeding (at a peak of λ3)
    bh_fraction: float = 0.1        # of the initial gas particle mass
    bh_seed: float = 1.0e-5         # 1e10 Msun/h
    bh_efold_gyr: float = 0.5


# --- gas physics: pure functions of density and time (tested one by one) ---------------------

def temperature(overdensity, a, physics: Physics, growth):
    """Gas temperature [K] for baryon overdensity Δ at scale factor a; ``growth`` = D(a)."""
    delta = np.maximum(np.asarray(overdensity, dtype=np.float64), 1e-6)
    z = 1.0 / a - 1.0
    if z <= physics.z_reion:
        t_igm = physics.T0 * delta ** (physics.gamma_igm - 1.0)
    else:  # before reionisation: cold, adiabatic (T ∝ ρ^(2/3) a⁻²), coupled to nothing
        t_igm = 0.0181 * (1.0 + z) ** 2 * delta ** (GAMMA - 1.0)
    x = delta / physics.delta_shock
    x4 = x**4
    t_shock = physics.T_hot * growth**2 * x4 / (1.0 + x4)
    return np.minimum(t_igm + t_shock, physics.T_max)


def hydrogen_number_density(density, a, hubble):
    """Physical n_H [cm⁻³] of comoving GADGET density [1e10 Msun/h / (kpc/h)³] at scale factor a."""
    rho_cgs = np.asarray(density, dtype=np.float64) * (1e10 * MSUN * hubble**2 / KPC**3) / a**3
    return X_H * rho_cgs / M_PROTON


def ionisation(n_h, temp, uvb_rate):
    """Hydrogen ionisation equilibrium → (neutral fraction x_HI, electron abundance n_e/n_H).

    x Γ + x Γ_c n_e = α n_e (1 − x), n_e = n_H c (1 − x), c = 1 + 2y: a quadratic in x, solved
    in its cancellation-free form. α: case-A recombination (Cen 1992), Γ_c: collisional
    ionisation (Cen 1992), Γ: the UV background [s⁻¹]."""
    t = np.maximum(np.asarray(temp, dtype=np.float64), 1.0)
    sqrt_t = np.sqrt(t)
    alpha = 8.4e-11 / sqrt_t * (t / 1e3) ** -0.2 / (1.0 + (t / 1e6) ** 0.7)
    gamma_c = 5.85e-11 * sqrt_t * np.exp(-157809.1 / t) / (1.0 + np.sqrt(t / 1e5))
    c = 1.0 + 2.0 * Y_HE
    big_a = np.asarray(n_h, dtype=np.float64) * c
    qa = big_a * (gamma_c + alpha)
    qb = uvb_rate + big_a * (gamma_c + 2.0 * alpha)
    qc = big_a * alpha
    x_hi = 2.0 * qc / (qb + np.sqrt(np.maximum(qb * qb - 4.0 * qa * qc, 0.0)))
    x_hi = np.clip(x_hi, 0.0, 1.0)
    return x_hi, c * (1.0 - x_hi)


def internal_energy(temp, electron_abundance):
    """Specific internal energy [(km/s)²] of gas at T [K] with n_e/n_H: u = kT/((γ−1) μ m_p)."""
    mu = 4.0 / (1.0 + 3.0 * X_H + 4.0 * X_H * np.asarray(electron_abundance, dtype=np.float64))
    return K_BOLTZMANN * np.asarray(temp, dtype=np.float64) / ((GAMMA - 1.0) * mu * M_PROTON) / 1e10


def star_formation_rate(mass, overdensity, physics: Physics, hubble):
    """Kennicutt–Schmidt-like SFR [Msun/yr] of gas particles of ``mass`` [1e10 Msun/h]."""
    ratio = np.asarray(overdensity, dtype=np.float64) / physics.delta_sf
    m_sun = np.asarray(mass, dtype=np.float64) * 1e10 / hubble
    return np.where(ratio >= 1.0, m_sun / (physics.t_dep_gyr * 1e9) * np.sqrt(np.maximum(ratio, 1.0)), 0.0)


def metallicity(overdensity, growth):
    """Metal mass fraction rising with overdensity and time (``growth`` = D(a))."""
    delta = np.maximum(np.asarray(overdensity, dtype=np.float64), 0.0)
    return Z_SUN * np.minimum(1.0, 1e-3 + 0.03 * growth**2 * np.sqrt(delta))


# --- the initial field ----------------------------------------------------------------------

def _wavenumbers(n, box):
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
    ix, iy, iz, _ = _wavenumbers(n, 1.0)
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
    ix, iy, iz, kf = _wavenumbers(n, box)
    kmag = np.sqrt(ix * ix + iy * iy + iz * iz) * kf * 1e3          # h/Mpc
    volume = (box / 1e3) ** 3                                        # (Mpc/h)³
    return mode_amplitudes(n, seed) * np.sqrt(cosmology.power(kmag) * float(n) ** 6 / volume)


def measure_power(delta_k, n, box):
    """Shell-averaged P(k) [(Mpc/h)³] of an rfftn field → (k [h/Mpc], P, modes per shell).

    Shells are one fundamental wide, centred on integer |k|/k_f; half-plane modes are counted
    twice (their conjugates), as the full cube would."""
    ix, iy, iz, kf = _wavenumbers(n, box)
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


def _displacement(delta_k, n, box, shift=0.0, k_cut=None, rate=None):
    """Zel'dovich ψ (N, 3) [kpc/h] at D = 1 on the lattice shifted by ``shift`` cells, Gaussian
    truncated at ``k_cut`` [h/Mpc] when given. With ``rate = (f, s)``: instead the field
    d(D ψ)/dlna / D, i.e. ψ weighted by f + s k²/k_cut² (s = dln k_cut/dln a)."""
    ix, iy, iz, kf = _wavenumbers(n, box)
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


def _collapse_eigenvalue(delta_k, n, box, smoothing_cells):
    """Smallest eigenvalue λ3 of the smoothed deformation tensor −∂ψ_i/∂q_j on the lattice."""
    ix, iy, iz, kf = _wavenumbers(n, box)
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


# --- the universe -------------------------------------------------------------------------

def _local_maxima(field3d):
    """Boolean mask of strict-or-equal maxima over the 3×3×3 periodic neighbourhood."""
    best = field3d.copy()
    for axis in range(3):
        best = np.maximum(best, np.maximum(np.roll(best, 1, axis), np.roll(best, -1, axis)))
    return field3d >= best


def _invert_growth(cosmology: Cosmology, targets):
    """Scale factors where D(a) equals ``targets`` (np.inf where never before a = 1e3)."""
    grid = np.geomspace(1e-4, 1e3, 4000)
    dgrid = cosmology.growth(grid)
    out = np.full(np.shape(targets), np.inf)
    ok = (targets > dgrid[0]) & (targets < dgrid[-1])
    out[ok] = np.exp(np.interp(np.log(targets[ok]), np.log(dgrid), np.log(grid)))
    return out


class Universe:
    """The seeded field and everything that does not depend on time; ``snapshot(a, needs)``
    makes one snapshot's particles. ``computed`` records every (ptype, quantity) evaluated, so a
    test can prove nothing outside ``needs`` is simulated."""

    def __init__(self, n=32, box=25000.0, seed=1, cosmology: Cosmology | None = None,
                 physics: Physics | None = None):
        self.n, self.box, self.seed = int(n), float(box), int(seed)
        self.cosmology = cosmology or Cosmology()
        self.physics = physics or Physics()
        self.npart = self.n**3
        self.cell = self.box / self.n
        self.delta_k = gaussian_field(self.n, self.box, self.seed, self.cosmology)
        self.computed: set[tuple[int, str]] = set()
        self._lazy: dict[str, np.ndarray] = {}
        cosmo = self.cosmology
        cell_mass = cosmo.rho_crit() * cosmo.Omega0 * self.cell**3
        self.gas_mass0 = cell_mass * cosmo.OmegaBaryon / cosmo.Omega0
        self.dm_mass = cell_mass - self.gas_mass0
        self.rho_gas_mean = cosmo.rho_crit() * cosmo.OmegaBaryon
        self.id_dtype = np.uint32 if 4 * self.npart < 2**32 else np.uint64

    # Time-independent pieces, each computed on first use only (so unasked species cost nothing).
    def _get(self, name):
        if name not in self._lazy:
            self._lazy[name] = getattr(self, "_make_" + name)()
        return self._lazy[name]

    def _lattice(self, shift):
        i = (np.arange(self.n) + shift) * self.cell
        q = np.stack(np.meshgrid(i, i, i, indexing="ij"), axis=-1)
        return q.reshape(-1, 3)

    def _make_q_gas(self):
        return self._lattice(0.0)

    def _make_q_dm(self):
        return self._lattice(0.5)

    def _make_lambda3(self):
        """λ3 at the ``star_smoothing`` scale: on a grid too coarse for it (cell > scale) the
        field is smoothed over one cell and rescaled by the linear-theory ratio
        σ_G(star_smoothing)/σ_G(cell), so that coarse runs form stars and black holes in about
        the same fraction of their mass as fine ones (they lack the small-scale power)."""
        scale = self.physics.star_smoothing
        cells = max(scale / self.cell, 1.0)
        boost = 1.0
        if scale < self.cell:
            boost = self.cosmology.sigma_gauss(scale / 1e3) / self.cosmology.sigma_gauss(self.cell / 1e3)
        return boost * _collapse_eigenvalue(self.delta_k, self.n, self.box, cells).ravel()

    def _make_a_star(self):
        lam = self._get("lambda3")
        with np.errstate(divide="ignore"):
            target = np.where(lam > 0, self.physics.star_collapse / lam, np.inf)
        return _invert_growth(self.cosmology, target)

    def _make_a_bh(self):
        lam = self._get("lambda3")
        peaks = _local_maxima(lam.reshape(self.n, self.n, self.n)).ravel() & (lam > 0)
        with np.errstate(divide="ignore"):
            target = np.where(peaks, self.physics.bh_collapse / np.where(peaks, lam, 1.0), np.inf)
        return _invert_growth(self.cosmology, target)

    # One snapshot.
    def times(self, snapshots, z_start, z_end):
        """Scale factors of the sequence: uniform in a from 1/(1+z_start) to 1/(1+z_end)."""
        if snapshots == 1:
            return np.array([1.0 / (1.0 + z_end)])
        return np.linspace(1.0 / (1.0 + z_start), 1.0 / (1.0 + z_end), snapshots)

    def header(self, a):
        return {"BoxSize": self.box, "Time": float(a), "Redshift": float(1.0 / a - 1.0),
                "HubbleParam": self.cosmology.HubbleParam, "Omega0": self.cosmology.Omega0,
                "OmegaLambda": self.cosmology.OmegaLambda}

    def snapshot(self, a, needs):
        """Particles {ptype: {name: array}} and header of the snapshot at scale factor ``a``.

        ``needs`` is validated (``normalize_needs``); arrays are float32 / uint IDs as written."""
        needs = normalize_needs(needs)
        state = _Snapshot(self, float(a))
        particles = {ptype: state.particles(ptype, names) for ptype, names in needs.items()}
        self.computed |= state.computed
        header = self.header(a)
        mass_table = [0.0] * 6
        counts = [0] * 6
        for ptype, blocks in particles.items():
            counts[ptype] = len(blocks["ParticleIDs"])
            if ptype == 1:  # equal masses: in the header, no MASS block
                mass_table[1] = self.dm_mass
                del blocks["Masses"]
        header.update(MassTable=mass_table, NumPart_ThisFile=counts,
                      Flag_Sfr=int(any(p in particles for p in (4, 5)) or
                                   "StarFormationRate" in particles.get(0, {})),
                      Flag_Cooling=int(0 in particles), Flag_Feedback=int(5 in particles),
                      Flag_StellarAge=int("StellarFormationTime" in particles.get(4, {})),
                      Flag_Metals=int(any("Metallicity" in b for b in particles.values())))
        return particles, header


class _Snapshot:
    """The quantities of one snapshot, each evaluated at most once and on demand."""

    def __init__(self, universe: Universe, a):
        self.u, self.a = universe, a
        cosmo = universe.cosmology
        self.growth = float(cosmo.growth(a)[0])
        self.rate = float(cosmo.growth_rate(a)[0])
        # peculiar velocity per unit d(Dψ)/dlna / D, divided by sqrt(a) (GADGET snapshot convention)
        self.vel_factor = float(a * H0_GADGET * cosmo.E(a) * self.growth / math.sqrt(a))
        self.age = float(cosmo.age_gyr(a)[0])
        self.cache: dict[tuple[int, str], np.ndarray] = {}
        self.computed: set[tuple[int, str]] = set()

    def get(self, ptype, name):
        key = (ptype, name)
        if key not in self.cache:
            self.computed.add(key)
            self.cache[key] = getattr(self, f"_{SPECIES_NAMES[ptype]}_{name}")()
        return self.cache[key]

    def particles(self, ptype, names):
        wanted = list(ALWAYS)
        for name in names:
            for block in DERIVED.get(name, (name,)):
                if block not in wanted:
                    wanted.append(block)
        out = {}
        for name in wanted:
            value = self.get(ptype, name)
            if name == "ParticleIDs":
                out[name] = value.astype(self.u.id_dtype)
            elif name == "Coordinates":
                out[name] = _wrap32(value, self.u.box)
            else:
                out[name] = value.astype(np.float32)
        return out

    # displacements, positions and velocities of the lattice elements
    def _displacement(self, shift, velocity=False):
        trunc, k_cut, slope = self.u.physics.truncation, None, 0.0
        if trunc is not None:
            k_nl, dlnk_dlnd = self.u.cosmology.nonlinear_wavenumber(self.growth)
            k_cut, slope = trunc * k_nl, dlnk_dlnd * self.rate
        rate = (self.rate, slope) if velocity else None
        return _displacement(self.u.delta_k, self.u.n, self.u.box, shift, k_cut, rate)

    def _gas_psi(self):
        return self._displacement(0.0)

    def _gas_vpsi(self):
        return self._displacement(0.0, velocity=True)

    def _dm_psi(self):
        return self._displacement(0.5)

    def _dm_vpsi(self):
        return self._displacement(0.5, velocity=True)

    def _positions(self, ptype, which, index=slice(None)):
        return np.mod(self.u._get("q_" + which)[index] + self.growth * self.get(ptype, "psi")[index],
                      self.u.box)

    def _gas_Coordinates(self):
        return self._positions(0, "gas")

    def _gas_Velocities(self):
        return self.vel_factor * self.get(0, "vpsi")

    def _gas_ParticleIDs(self):
        return np.arange(1, self.u.npart + 1, dtype=np.uint64)

    def _gas_formed(self):
        """(star formed, BH seeded) flags of every gas particle's Lagrangian element."""
        return self.u._get("a_star") <= self.a, self.u._get("a_bh") <= self.a

    def _gas_Masses(self):
        star, bh = self._gas_formed()
        phys = self.u.physics
        return self.u.gas_mass0 * (1.0 - phys.star_fraction * star - phys.bh_fraction * bh)

    def _gas_Density(self):
        return _cic_density(self.get(0, "Coordinates"), self.get(0, "Masses"), self.u.n, self.u.box)

    def _gas_overdensity(self):
        return self.get(0, "Density") / self.u.rho_gas_mean

    def _gas_SmoothingLength(self):
        return np.cbrt(3.0 * self.u.physics.n_ngb * self.get(0, "Masses")
                       / (4.0 * np.pi * self.get(0, "Density")))

    def _gas_Temperature(self):
        return temperature(self.get(0, "overdensity"), self.a, self.u.physics, self.growth)

    def _uvb(self):
        return self.u.physics.uvb_rate if 1.0 / self.a - 1.0 <= self.u.physics.z_reion else 0.0

    def _gas_ionisation(self):
        n_h = hydrogen_number_density(self.get(0, "Density"), self.a, self.u.cosmology.HubbleParam)
        return ionisation(n_h, self.get(0, "Temperature"), self._uvb())

    def _gas_NeutralHydrogenAbundance(self):
        return self.get(0, "ionisation")[0]

    def _gas_ElectronAbundance(self):
        return self.get(0, "ionisation")[1]

    def _gas_InternalEnergy(self):
        return internal_energy(self.get(0, "Temperature"), self.get(0, "ElectronAbundance"))

    def _gas_StarFormationRate(self):
        return star_formation_rate(self.get(0, "Masses"), self.get(0, "overdensity"),
                                   self.u.physics, self.u.cosmology.HubbleParam)

    def _gas_Metallicity(self):
        return metallicity(self.get(0, "overdensity"), self.growth)

    def _dm_Coordinates(self):
        return self._positions(1, "dm")

    def _dm_Velocities(self):
        return self.vel_factor * self.get(1, "vpsi")

    def _dm_ParticleIDs(self):
        return np.arange(self.u.npart + 1, 2 * self.u.npart + 1, dtype=np.uint64)

    def _dm_Masses(self):
        return np.full(self.u.npart, self.u.dm_mass)

    # stars and black holes: the gas particles whose element has collapsed (indices into gas)
    def _stars_parents(self):
        return np.flatnonzero(self.u._get("a_star") <= self.a)

    def _stars_Coordinates(self):
        return self._positions(0, "gas", self.get(4, "parents"))

    def _stars_Velocities(self):
        return self.vel_factor * self.get(0, "vpsi")[self.get(4, "parents")]

    def _stars_ParticleIDs(self):
        return 2 * self.u.npart + 1 + self.get(4, "parents").astype(np.uint64)

    def _stars_Masses(self):
        return np.full(len(self.get(4, "parents")), self.u.physics.star_fraction * self.u.gas_mass0)

    def _stars_StellarFormationTime(self):
        return self.u._get("a_star")[self.get(4, "parents")]

    def _stars_Metallicity(self):
        """The metallicity of gas at the formation threshold when the star formed."""
        a_form = self._stars_StellarFormationTime()
        return metallicity(self.u.physics.delta_sf, self.u.cosmology.growth(a_form))

    def _bh_parents(self):
        return np.flatnonzero(self.u._get("a_bh") <= self.a)

    def _bh_Coordinates(self):
        return self._positions(0, "gas", self.get(5, "parents"))

    def _bh_Velocities(self):
        return self.vel_factor * self.get(0, "vpsi")[self.get(5, "parents")]

    def _bh_ParticleIDs(self):
        return 3 * self.u.npart + 1 + self.get(5, "parents").astype(np.uint64)

    def _bh_Masses(self):
        return np.full(len(self.get(5, "parents")), self.u.physics.bh_fraction * self.u.gas_mass0)

    def _bh_BH_Mass(self):
        phys = self.u.physics
        seeded = self.u.cosmology.age_gyr(self.u._get("a_bh")[self.get(5, "parents")])
        grown = phys.bh_seed * np.exp((self.age - seeded) / phys.bh_efold_gyr)
        return np.minimum(grown, self.get(5, "Masses"))


def _wrap32(pos, box):
    """float32 positions in [0, box): rounding to float32 can land a position on ``box``."""
    out = pos.astype(np.float32)
    out[out >= np.float32(box)] = 0.0
    return out


def _cic_corners(pos, ngrid, box):
    """Yield the 8 (flat mesh index, weight) pairs of cloud-in-cell on an ngrid³ periodic mesh
    whose nodes sit at cell centres (x = (j + ½) box/ngrid), one corner at a time (memory O(N))."""
    u = np.ascontiguousarray(pos.T) * (ngrid / box) - 0.5       # (3, N), one axis per row
    base = np.floor(u)
    frac = u - base
    lo = base.astype(np.int64) % ngrid
    hi = lo + 1
    hi[hi == ngrid] = 0
    axes = [((lo[d], 1.0 - frac[d]), (hi[d], frac[d])) for d in range(3)]
    for gx, wx in axes[0]:
        gx = gx * (ngrid * ngrid)
        for gy, wy in axes[1]:
            gxy, wxy = gx + gy * ngrid, wx * wy
            for gz, wz in axes[2]:
                yield gxy + gz, wxy * wz


def cic_mesh(pos, mass, ngrid, box):
    """Comoving density on the ngrid³ mesh (flat, mass per cell volume); mass-conserving."""
    grid = np.zeros(ngrid**3)
    for g, w in _cic_corners(pos, ngrid, box):
        grid += np.bincount(g, weights=w * mass, minlength=ngrid**3)
    return grid / (box / ngrid) ** 3


def _cic_density(pos, mass, ngrid, box):
    """Density at the particles: the CIC mesh interpolated back with the same weights."""
    grid = cic_mesh(pos, mass, ngrid, box)
    out = np.zeros(len(pos))
    for g, w in _cic_corners(pos, ngrid, box):
        out += w * grid[g]
    return out


# --- needs ----------------------------------------------------------------------------------

def normalize_needs(needs) -> dict[int, list[str]]:
    """{ptype or species name: [fields]} → {ptype: [fields]}, refusing what cannot be made."""
    if not isinstance(needs, dict) or not needs:
        raise InputError("needs must be a non-empty mapping {particle type: [fields]}",
                         where="needs", value=needs)
    out: dict[int, list[str]] = {}
    for key, names in needs.items():
        ptype = SPECIES.get(key, key) if isinstance(key, str) else key
        if isinstance(ptype, str) and ptype.isdigit():
            ptype = int(ptype)
        if ptype not in FIELDS:
            raise InputError(f"unknown particle type; known: {sorted(FIELDS)} or {list(SPECIES)}",
                             where=f"needs[{key!r}]", value=key)
        names = [n for n in (names or []) if not (ptype != 0 and n in READER_DERIVES)]
        for name in names:
            if name not in FIELDS[ptype]:
                raise InputError(f"the synthetic universe cannot make this field of "
                                 f"{SPECIES_NAMES[ptype]}; it makes {list(FIELDS[ptype])}",
                                 where=f"needs[{key!r}]", value=name)
        out[int(ptype)] = list(dict.fromkeys(out.get(int(ptype), []) + names))
    return out


# --- writing the sequence -------------------------------------------------------------------

def file_needs(needs, format="gadget2") -> dict[int, list[str]]:
    """``needs`` plus what the file format requires (HDF5: nothing). A GADGET block holds every
    particle type that carries it (Velocities of all types, Metallicity of gas and stars), so a
    block one type needs is written for all of them. Format 1 has no block names: its reader
    identifies blocks by their order (``pipeline.snapshot.blocks.DEFAULT_FORMAT1_ORDER``), so
    every block before the last one written must be there too."""
    needs = normalize_needs(needs)
    if format == "hdf5":
        return needs
    from .snapshot.blocks import BLOCKS, DEFAULT_FORMAT1_ORDER, lookup
    wanted = {t: {b for n in names for b in DERIVED.get(n, (n,))} | set(ALWAYS)
              for t, names in needs.items()}
    order = [lookup(tag) for tag in DEFAULT_FORMAT1_ORDER] if format == "gadget1" else list(BLOCKS)
    carriers = [[t for t in needs if (b.types is None or t in b.types) and t in FIELDS and
                 b.name in FIELDS[t] and not (b.name == "Masses" and t == 1)] for b in order]
    written = [any(b.name in wanted[t] for t in types) for b, types in zip(order, carriers)]
    if format == "gadget1":
        last = max(i for i, w in enumerate(written) if w)
        written = [i <= last for i in range(len(order))]
    out = {t: list(names) for t, names in needs.items()}
    for block, types, write in zip(order, carriers, written):
        for t in types if write else ():
            if block.name not in wanted[t]:
                out[t].append(block.name)
    return out


def snapshot_path(out_dir, index, format="gadget2", nfiles=1) -> Path:
    """The path ``pipeline.snapshot.open`` takes for snapshot ``index`` of the sequence."""
    stem = Path(out_dir) / f"snap_{index:03d}"
    return stem.with_name(stem.name + ".hdf5") if format == "hdf5" else stem


_WORKER: dict = {}


def _write_one(job):
    from . import snapshot as snapio
    index, a = job
    uni, needs, out_dir, fmt, nfiles, options = (
        _WORKER[k] for k in ("universe", "needs", "out", "format", "nfiles", "options"))
    particles, header = uni.snapshot(a, needs)
    path = snapshot_path(out_dir, index, fmt, nfiles)
    snapio.write(path, particles, header, format=fmt, nfiles=nfiles,
                 ids64=uni.id_dtype == np.uint64, **options)
    return index, path, {p: len(b["ParticleIDs"]) for p, b in particles.items()}


def universe(out_dir, needs, n=32, snapshots=8, box=25000.0, seed=1, format="gadget2", nfiles=1,
             z_start=3.0, z_end=0.0, workers=None, cosmology: Cosmology | None = None,
             physics: Physics | None = None, progress=None, byteorder="<",
             hdf5_layout="gadget3") -> list[Path]:
    """Write the seeded sequence ``out_dir/snap_000 …`` and return the paths to open.

    ``needs`` = {ptype or name: [HDF5-convention fields]}; only those (plus Coordinates,
    ParticleIDs, Masses) are generated and written. Snapshots are spaced uniformly in scale
    factor from z_start to z_end. ``workers`` processes (default: 2 or the CPU count if less)
    build and write snapshots in parallel; results do not depend on it. ``progress`` is called
    with one line per snapshot written. ``byteorder`` ("<" or ">", GADGET formats) and
    ``hdf5_layout`` ("gadget3" or "gadget4") go to ``pipeline.snapshot.write``."""
    _check_args(n=n, snapshots=snapshots, box=box, format=format, nfiles=nfiles,
                z_start=z_start, z_end=z_end)
    if byteorder not in ("<", ">"):
        raise InputError("must be '<' or '>'", where="byteorder", value=byteorder)
    if hdf5_layout not in ("gadget3", "gadget4"):
        raise InputError("must be 'gadget3' or 'gadget4'", where="hdf5_layout", value=hdf5_layout)
    needs = file_needs(needs, format)
    uni = Universe(n=n, box=box, seed=seed, cosmology=cosmology, physics=physics)
    times = uni.times(snapshots, z_start, z_end)
    _prepare(uni, needs)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    options = {"hdf5_layout": hdf5_layout} if format == "hdf5" else {"byteorder": byteorder}
    _WORKER.update(universe=uni, needs=needs, out=Path(out_dir), format=format, nfiles=nfiles,
                   options=options)
    workers = workers or min(2, os.cpu_count() or 1)
    jobs = list(enumerate(times))
    paths: list[Path] = [None] * len(jobs)
    start = _time.perf_counter()
    try:
        if workers > 1 and len(jobs) > 1:
            import multiprocessing
            ctx = multiprocessing.get_context("fork")
            with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
                results = pool.map(_write_one, jobs, chunksize=max(1, len(jobs) // (4 * workers)))
                for result in results:
                    paths[result[0]] = _report(result, times, start, progress)
        else:
            for job in jobs:
                paths[job[0]] = _report(_write_one(job), times, start, progress)
    finally:
        _WORKER.clear()
    return paths


def _prepare(uni: Universe, needs):
    """Compute the shared time-independent fields once, before the worker processes fork."""
    if 0 in needs or 4 in needs or 5 in needs:
        uni._get("q_gas")
    if 0 in needs or 4 in needs:
        uni._get("a_star")
    if 0 in needs or 5 in needs:
        uni._get("a_bh")
    if 1 in needs:
        uni._get("q_dm")


def _report(result, times, start, progress):
    index, path, counts = result
    if progress:
        what = ", ".join(f"{SPECIES_NAMES[p]} {c}" for p, c in counts.items())
        progress(f"[{index + 1}/{len(times)}] {path.name}  a={times[index]:.4f} "
                 f"z={1 / times[index] - 1:.3f}  {what}  ({_time.perf_counter() - start:.1f} s)")
    return path


def _check_args(n, snapshots, box, format, nfiles, z_start, z_end):
    if not (isinstance(n, (int, np.integer)) and n >= 2):
        raise InputError("n (particles per side) must be an integer >= 2", where="n", value=n)
    if not (isinstance(snapshots, (int, np.integer)) and snapshots >= 1):
        raise InputError("must be an integer >= 1", where="snapshots", value=snapshots)
    if not (math.isfinite(box) and box > 0):
        raise InputError("must be > 0 (kpc/h)", where="box", value=box)
    if format not in FORMATS:
        raise InputError(f"unknown format; one of {FORMATS}", where="format", value=format)
    if not (isinstance(nfiles, (int, np.integer)) and 1 <= nfiles <= n**3):
        raise InputError("must be an integer in [1, n³]", where="nfiles", value=nfiles)
    if not (z_end >= 0 and z_start >= z_end and math.isfinite(z_start)):
        raise InputError("need z_start >= z_end >= 0", where="z_start/z_end", value=(z_start, z_end))
    if snapshots > 1 and z_start == z_end:
        raise InputError("several snapshots need z_start > z_end", where="z_start/z_end",
                         value=(z_start, z_end))


# --- CLI ------------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output directory (snap_000 …)")
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--scene", help="scene YAML or name (config/scenes/): simulate exactly what it needs")
    what.add_argument("--species", default=None,
                      help="comma list of gas,dm,stars,bh (default gas) when there is no scene")
    parser.add_argument("--fields", default="",
                        help="comma list of fields for every species given (besides Coordinates, "
                             "ParticleIDs, Masses); TYPE:FIELD restricts one to a species, e.g. "
                             "gas:Temperature,stars:StellarFormationTime")
    parser.add_argument("--n", type=int, default=32, help="particles per side (n³ gas) [32]")
    parser.add_argument("--snapshots", type=int, default=8, help="snapshots in the sequence [8]")
    parser.add_argument("--format", default="gadget2", choices=FORMATS)
    parser.add_argument("--files", type=int, default=1, help="files per snapshot [1]")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--box", type=float, default=25000.0, help="box side, kpc/h [25000]")
    parser.add_argument("--z-start", type=float, default=3.0)
    parser.add_argument("--z-end", type=float, default=0.0)
    parser.add_argument("--byteorder", choices=("little", "big"), default="little",
                        help="byte order of GADGET files [little]")
    parser.add_argument("--hdf5-layout", choices=("gadget3", "gadget4"), default="gadget3",
                        help="HDF5 layout [gadget3]")
    parser.add_argument("--workers", type=int, default=None, help="processes [min(2, cores)]")


def needs_from_args(args) -> dict[int, list[str]]:
    """The needs dict from ``--scene`` or ``--species/--fields``."""
    if args.scene:
        if args.fields:
            raise InputError("a scene decides the fields; give --fields with --species only",
                             where="--fields", value=args.fields)
        from . import scene
        return normalize_needs(scene.load(args.scene).needs())
    species = [s.strip() for s in (args.species or "gas").split(",") if s.strip()]
    for s in species:
        if s not in SPECIES:
            raise InputError(f"unknown species; one of {list(SPECIES)}", where="--species", value=s)
    needs = {SPECIES[s]: [] for s in species}
    for item in (f.strip() for f in args.fields.split(",") if f.strip()):
        if ":" in item:
            s, name = item.split(":", 1)
            if s not in species:
                raise InputError("species of the field is not in --species", where="--fields", value=item)
            needs[SPECIES[s]].append(name)
        else:
            matched = [p for p in needs if item in FIELDS[p]]
            if not matched:
                raise InputError("no species given makes this field", where="--fields", value=item)
            for p in matched:
                needs[p].append(item)
    return normalize_needs(needs)


def run(args: argparse.Namespace) -> int:
    needs = needs_from_args(args)
    summary = "; ".join(f"{SPECIES_NAMES[p]}: {', '.join(ALWAYS + tuple(f for f in v if f not in ALWAYS))}"
                        for p, v in needs.items())
    print(f"synth: {args.snapshots} snapshots of {args.n}^3, box {args.box:g} kpc/h, seed {args.seed}, "
          f"{args.format} x{args.files} file(s), z {args.z_start:g} -> {args.z_end:g}; {summary}",
          flush=True)
    start = _time.perf_counter()
    paths = universe(args.out, needs, n=args.n, snapshots=args.snapshots, box=args.box,
                     seed=args.seed, format=args.format, nfiles=args.files, z_start=args.z_start,
                     z_end=args.z_end, workers=args.workers,
                     byteorder="<" if args.byteorder == "little" else ">", hdf5_layout=args.hdf5_layout,
                     progress=lambda line: print(line, flush=True))
    print(f"synth: wrote {len(paths)} snapshots to {args.out} in {_time.perf_counter() - start:.1f} s")
    return 0
