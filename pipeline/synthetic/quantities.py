"""One snapshot's particle quantities, each evaluated at most once and on demand.

``QUANTITIES`` is the explicit table {(ptype, name): function of the snapshot state}: every
field of ``pipeline.synthetic.needs.FIELDS`` and the intermediate quantities they share (psi,
vpsi, overdensity, ionisation, parents). At scale factor a (steps 3–8 of ``pipeline.synthetic``):

- positions x = q + D(a) ψ(q, a), wrapped periodically into [0, box), ψ truncated at
  k_G(a) = ``truncation`` · k_nl(a) (``truncation=None``: plain Zel'dovich);
- peculiar velocities v = a dx/dt = a H D (f ψ + ∂ψ/∂lna), the second term from the truncation
  scale moving with time, written as GADGET's snapshot velocity u = v / sqrt(a);
- gas Density from the CIC mesh (``mesh``); SmoothingLength by GADGET's definition
  (4π/3) h³ ρ = N_ngb m (h = kernel support radius); the thermal state from ``physics``;
- stars: gas particle i spawns one star (ID 2N+1+i, mass ``star_fraction`` of the initial gas
  mass, taken from the gas) once a ≥ a_form; StellarFormationTime = a_form; the star moves with
  its parent's element. Black holes: ID 3N+1+i, dynamical mass ``bh_fraction`` of the gas
  particle; BH_Mass grows from ``bh_seed`` by e-folds of ``bh_efold_gyr`` of cosmic time, capped
  at the dynamical mass. Gas + stars + BHs conserve mass; the gas masses account for the stars
  formed whether or not stars are asked for, so a scene sees the same gas either way.

IDs: gas 1…N, dark matter N+1…2N, stars 2N+1…3N, BHs 3N+1…4N (N = n³): one particle keeps its
ID in every snapshot, whatever is asked. Units: kpc/h, km/s (snapshot convention), 1e10 Msun/h,
K, Msun/yr, scale factors.
"""
from __future__ import annotations

import math

import numpy as np

from ..constants import H0_GADGET, SPECIES
from .fields import displacement
from .mesh import cic_density
from .needs import blocks_of
from .physics import (hydrogen_number_density, internal_energy, ionisation, metallicity,
                      star_formation_rate, temperature)

GAS, DM, STARS, BH = SPECIES["gas"], SPECIES["dm"], SPECIES["stars"], SPECIES["bh"]


class Snapshot:
    """The state of the universe at scale factor ``a``: growth D, rate f, velocity factor, age
    [Gyr], and the quantities evaluated so far (``computed``)."""

    def __init__(self, universe, a):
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
        """Quantity ``name`` of particle type ``ptype`` (``QUANTITIES``), computed once."""
        key = (ptype, name)
        if key not in self.cache:
            self.computed.add(key)
            self.cache[key] = QUANTITIES[key](self)
        return self.cache[key]

    def particles(self, ptype, names):
        """{block: array} of the blocks that make ``names``, as written (float32, uint IDs)."""
        out = {}
        for name in blocks_of(names):
            value = self.get(ptype, name)
            if name == "ParticleIDs":
                out[name] = value.astype(self.u.id_dtype)
            elif name == "Coordinates":
                out[name] = _wrap32(value, self.u.box)
            else:
                out[name] = value.astype(np.float32)
        return out

    def displacement(self, shift, velocity=False):
        """ψ [kpc/h] (or d(Dψ)/dlna / D with ``velocity``) on the lattice shifted by ``shift``."""
        trunc, k_cut, slope = self.u.physics.truncation, None, 0.0
        if trunc is not None:
            k_nl, dlnk_dlnd = self.u.cosmology.nonlinear_wavenumber(self.growth)
            k_cut, slope = trunc * k_nl, dlnk_dlnd * self.rate
        rate = (self.rate, slope) if velocity else None
        return displacement(self.u.delta_k, self.u.n, self.u.box, shift, k_cut, rate)

    def positions(self, ptype, lattice, index=slice(None)):
        """Comoving positions [kpc/h] of lattice ``lattice`` ("q_gas", "q_dm") moved by
        D ψ of ``ptype``, periodic in [0, box)."""
        return np.mod(self.u.piece(lattice)[index] + self.growth * self.get(ptype, "psi")[index],
                      self.u.box)

    def uvb(self):
        """The UV background Γ [s⁻¹]: ``uvb_rate`` after reionisation, 0 before."""
        return self.u.physics.uvb_rate if 1.0 / self.a - 1.0 <= self.u.physics.z_reion else 0.0


def _wrap32(pos, box):
    """float32 positions in [0, box): rounding to float32 can land a position on ``box``."""
    out = pos.astype(np.float32)
    out[out >= np.float32(box)] = 0.0
    return out


# --- gas ------------------------------------------------------------------------------------

def _gas_masses(s: Snapshot):
    """Initial gas mass less the stars and black holes its element formed by a."""
    star, bh = s.u.piece("a_star") <= s.a, s.u.piece("a_bh") <= s.a
    phys = s.u.physics
    return s.u.gas_mass0 * (1.0 - phys.star_fraction * star - phys.bh_fraction * bh)


def _gas_smoothing_length(s: Snapshot):
    """h [kpc/h] with (4π/3) h³ ρ = N_ngb m."""
    return np.cbrt(3.0 * s.u.physics.n_ngb * s.get(GAS, "Masses") / (4.0 * np.pi * s.get(GAS, "Density")))


def _gas_ionisation(s: Snapshot):
    n_h = hydrogen_number_density(s.get(GAS, "Density"), s.a, s.u.cosmology.HubbleParam)
    return ionisation(n_h, s.get(GAS, "Temperature"), s.uvb())


# --- stars and black holes: the gas particles whose element has collapsed (indices into gas) --

def _stars_metallicity(s: Snapshot):
    """The metallicity of gas at the formation threshold when the star formed."""
    a_form = s.get(STARS, "StellarFormationTime")
    return metallicity(s.u.physics.delta_sf, s.u.cosmology.growth(a_form))


def _bh_mass(s: Snapshot):
    """BH_Mass [1e10 Msun/h]: the seed grown by e-folds of cosmic time, capped at the dynamical mass."""
    phys = s.u.physics
    seeded = s.u.cosmology.age_gyr(s.u.piece("a_bh")[s.get(BH, "parents")])
    grown = phys.bh_seed * np.exp((s.age - seeded) / phys.bh_efold_gyr)
    return np.minimum(grown, s.get(BH, "Masses"))


# (ptype, name) -> how that snapshot quantity is made: an explicit table.
QUANTITIES = {
    (GAS, "psi"): lambda s: s.displacement(0.0),
    (GAS, "vpsi"): lambda s: s.displacement(0.0, velocity=True),
    (GAS, "Coordinates"): lambda s: s.positions(GAS, "q_gas"),
    (GAS, "Velocities"): lambda s: s.vel_factor * s.get(GAS, "vpsi"),
    (GAS, "ParticleIDs"): lambda s: np.arange(1, s.u.npart + 1, dtype=np.uint64),
    (GAS, "Masses"): _gas_masses,
    (GAS, "Density"): lambda s: cic_density(s.get(GAS, "Coordinates"), s.get(GAS, "Masses"),
                                            s.u.n, s.u.box),
    (GAS, "overdensity"): lambda s: s.get(GAS, "Density") / s.u.rho_gas_mean,
    (GAS, "SmoothingLength"): _gas_smoothing_length,
    (GAS, "Temperature"): lambda s: temperature(s.get(GAS, "overdensity"), s.a, s.u.physics, s.growth),
    (GAS, "ionisation"): _gas_ionisation,
    (GAS, "NeutralHydrogenAbundance"): lambda s: s.get(GAS, "ionisation")[0],
    (GAS, "ElectronAbundance"): lambda s: s.get(GAS, "ionisation")[1],
    (GAS, "InternalEnergy"): lambda s: internal_energy(s.get(GAS, "Temperature"),
                                                       s.get(GAS, "ElectronAbundance")),
    (GAS, "StarFormationRate"): lambda s: star_formation_rate(
        s.get(GAS, "Masses"), s.get(GAS, "overdensity"), s.u.physics, s.u.cosmology.HubbleParam),
    (GAS, "Metallicity"): lambda s: metallicity(s.get(GAS, "overdensity"), s.growth),

    (DM, "psi"): lambda s: s.displacement(0.5),
    (DM, "vpsi"): lambda s: s.displacement(0.5, velocity=True),
    (DM, "Coordinates"): lambda s: s.positions(DM, "q_dm"),
    (DM, "Velocities"): lambda s: s.vel_factor * s.get(DM, "vpsi"),
    (DM, "ParticleIDs"): lambda s: np.arange(s.u.npart + 1, 2 * s.u.npart + 1, dtype=np.uint64),
    (DM, "Masses"): lambda s: np.full(s.u.npart, s.u.dm_mass),

    (STARS, "parents"): lambda s: np.flatnonzero(s.u.piece("a_star") <= s.a),
    (STARS, "Coordinates"): lambda s: s.positions(GAS, "q_gas", s.get(STARS, "parents")),
    (STARS, "Velocities"): lambda s: s.vel_factor * s.get(GAS, "vpsi")[s.get(STARS, "parents")],
    (STARS, "ParticleIDs"): lambda s: 2 * s.u.npart + 1 + s.get(STARS, "parents").astype(np.uint64),
    (STARS, "Masses"): lambda s: np.full(len(s.get(STARS, "parents")),
                                         s.u.physics.star_fraction * s.u.gas_mass0),
    (STARS, "StellarFormationTime"): lambda s: s.u.piece("a_star")[s.get(STARS, "parents")],
    (STARS, "Metallicity"): _stars_metallicity,

    (BH, "parents"): lambda s: np.flatnonzero(s.u.piece("a_bh") <= s.a),
    (BH, "Coordinates"): lambda s: s.positions(GAS, "q_gas", s.get(BH, "parents")),
    (BH, "Velocities"): lambda s: s.vel_factor * s.get(GAS, "vpsi")[s.get(BH, "parents")],
    (BH, "ParticleIDs"): lambda s: 3 * s.u.npart + 1 + s.get(BH, "parents").astype(np.uint64),
    (BH, "Masses"): lambda s: np.full(len(s.get(BH, "parents")), s.u.physics.bh_fraction * s.u.gas_mass0),
    (BH, "BH_Mass"): _bh_mass,
}
