"""The gas, star and black-hole model: its parameters and the pure functions of density and
time (steps 5–8 of ``pipeline.synthetic``; tested one by one).

- **Thermal state** (a function of overdensity Δ = ρ/ρ̄_b and a, monotone in Δ): photo-heated
  IGM T = T0 Δ^(γ−1) after reionisation (z ≤ z_reion; before it the gas is cold, adiabatic
  T ∝ a⁻²), plus shock heating in dense regions T_hot(a) x⁴/(1+x⁴), x = Δ/Δ_shock,
  T_hot ∝ D(a)² (halos grow), capped at T_max.
- **Ionisation**: hydrogen in equilibrium with a uniform UV background Γ (zero before z_reion)
  plus collisional ionisation (Cen 1992 rate), case-A recombination α(T):
  x_HI Γ + x_HI Γ_c(T) n_e = α(T) n_e (1 − x_HI), helium ionised along with hydrogen
  (n_e = n_H (1 − x_HI)(1 + 2y), y = Y/4X). So x_HI falls with T and rises with ρ.
- **InternalEnergy** u = kT / ((γ−1) μ m_p) with μ = 4 / (1 + 3X + 4X n_e/n_H), the relation the
  reader inverts (``pipeline.snapshot.derived.mean_molecular_weight``, one definition).
- **Star formation rate**: Kennicutt–Schmidt-like above an overdensity threshold Δ_sf:
  SFR = m / t_dep · (Δ/Δ_sf)^½ [Msun/yr] (so ρ_SFR ∝ ρ^1.5). The threshold is an overdensity
  because the mesh density is resolution-limited (no physical 0.1 cm⁻³ is reached).
- **Metallicity** (mass fraction) rises with Δ and time: Z = Z☉ min(1, 10⁻³ + 0.03 D(a)² Δ^½).

Units: temperatures K, densities GADGET's comoving 1e10 Msun/h per (kpc/h)³ unless named
physical (n_H in cm⁻³), masses 1e10 Msun/h, u in (km/s)², rates s⁻¹.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constants import (BOLTZMANN_ERG_K, GAMMA, KPC_CM, MSUN_G, PROTON_MASS_G, UNIT_MASS_MSUN_H,
                         UNIT_VELOCITY_CM_S, X_H, Y_HE, Z_SUN)
from ..snapshot.derived import N_NGB, mean_molecular_weight


@dataclass(frozen=True)
class Physics:
    """Parameters of the gas, star and black-hole model (units beside each)."""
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


def temperature(overdensity, a, physics: Physics, growth):
    """Gas temperature [K] for baryon overdensity Δ at scale factor a; ``growth`` = D(a)."""
    delta = np.maximum(np.asarray(overdensity, dtype=np.float64), 1e-6)
    z = 1.0 / a - 1.0
    if z <= physics.z_reion:
        t_igm = physics.T0 * delta ** (physics.gamma_igm - 1.0)
    else:  # before reionisation: cold, adiabatic (T ∝ ρ^(2/3) a⁻², 0.0181 K (1+z)² at Δ = 1)
        t_igm = 0.0181 * (1.0 + z) ** 2 * delta ** (GAMMA - 1.0)
    x = delta / physics.delta_shock
    x4 = x**4
    t_shock = physics.T_hot * growth**2 * x4 / (1.0 + x4)
    return np.minimum(t_igm + t_shock, physics.T_max)


def hydrogen_number_density(density, a, hubble):
    """Physical n_H [cm⁻³] of comoving GADGET density [1e10 Msun/h / (kpc/h)³] at scale factor a."""
    unit = UNIT_MASS_MSUN_H * MSUN_G * hubble**2 / KPC_CM**3        # g cm⁻³ per internal unit
    rho_cgs = np.asarray(density, dtype=np.float64) * unit / a**3
    return X_H * rho_cgs / PROTON_MASS_G


def ionisation(n_h, temp, uvb_rate):
    """Hydrogen ionisation equilibrium → (neutral fraction x_HI, electron abundance n_e/n_H).

    n_h [cm⁻³], temp [K], uvb_rate Γ [s⁻¹]. x Γ + x Γ_c n_e = α n_e (1 − x),
    n_e = n_H c (1 − x), c = 1 + 2y: a quadratic in x, solved in its cancellation-free form.
    α: case-A recombination (Cen 1992), Γ_c: collisional ionisation (Cen 1992)."""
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
    mu = mean_molecular_weight(electron_abundance)
    u_cgs = BOLTZMANN_ERG_K * np.asarray(temp, dtype=np.float64) / ((GAMMA - 1.0) * mu * PROTON_MASS_G)
    return u_cgs / UNIT_VELOCITY_CM_S**2


def star_formation_rate(mass, overdensity, physics: Physics, hubble):
    """Kennicutt–Schmidt-like SFR [Msun/yr] of gas particles of ``mass`` [1e10 Msun/h]."""
    ratio = np.asarray(overdensity, dtype=np.float64) / physics.delta_sf
    m_sun = np.asarray(mass, dtype=np.float64) * UNIT_MASS_MSUN_H / hubble
    return np.where(ratio >= 1.0, m_sun / (physics.t_dep_gyr * 1e9) * np.sqrt(np.maximum(ratio, 1.0)), 0.0)


def metallicity(overdensity, growth):
    """Metal mass fraction rising with overdensity and time (``growth`` = D(a))."""
    delta = np.maximum(np.asarray(overdensity, dtype=np.float64), 0.0)
    return Z_SUN * np.minimum(1.0, 1e-3 + 0.03 * growth**2 * np.sqrt(delta))
