"""A seeded synthetic ΛCDM-like universe, written as real GADGET / HDF5 snapshot files.

For the embedded demo and the tests: a time sequence of snapshots that goes through the real
reading path (``pipeline.snapshot.open``). It simulates only what a scene needs
(``needs = {ptype: [field, ...]}``, what ``pipeline.scene.Scene.needs()`` returns).

The model, one decision per step and one module per concern (units are GADGET's: lengths
comoving kpc/h, masses 1e10 Msun/h, velocities km/s, see docs/conventions.md; each module's
docstring gives its step in full):

1. **Cosmology** (``cosmology``: :class:`Cosmology`, defaults Planck 2015): E(a), growth D(a),
   growth rate f, cosmic time, the Eisenstein & Hu (1998) no-wiggle P(k) normalised to σ8.
2. **Initial field** (``fields``): a Gaussian random field δ on the n³ lattice, its modes hashed
   from (seed, k) so the same seed gives the same large-scale structure at every n.
3. **Truncated Zel'dovich displacements** (``fields``, ``quantities``): x = q + D(a) ψ(q, a),
   ψ Gaussian-truncated at k_G(a) = ``truncation`` · k_nl(a); gas on the lattice q = i·box/n,
   dark matter on the lattice shifted by half a cell. δ_k is drawn once; each snapshot costs
   three inverse FFTs.
4. **Velocities** (``quantities``): peculiar v = a H D (f ψ + ∂ψ/∂lna), written as GADGET's
   snapshot velocity v / sqrt(a).
5. **Gas density** (``mesh``): cloud-in-cell on an n³ mesh and back; SmoothingLength by GADGET's
   definition (4π/3) h³ ρ = N_ngb m (h = kernel support radius).
6. **Thermal state** (``physics``): photo-heated IGM plus shock heating, hydrogen ionisation
   equilibrium, InternalEnergy with the μ the reader inverts (X = 0.76, γ = 5/3).
7. **Star formation rate and metallicity** (``physics``).
8. **Stars and black holes** (``model``, ``quantities``): where the smoothed deformation
   tensor's smallest eigenvalue λ3 collapses first, decided in Lagrangian space.

What can be asked for is ``needs.FIELDS``; each quantity's function is in the explicit table
``quantities.QUANTITIES`` (``Universe.computed`` lists those evaluated); the file formats add
Coordinates, ParticleIDs and Masses and the blocks GADGET cannot omit (``file_needs``). The
sequence is written by ``writers.universe``; ``pipeline synth`` is pipeline/stages/synth.py.
Cost: one snapshot of 64³ gas with every field ≈ 0.15 s of one core (bench/synthetic_bench.py).

The public names below are this package's API (tests, benches, the demo, the workflow).
"""
from __future__ import annotations

from ..constants import H0_GADGET, Y_HE
from .cosmology import Cosmology
from .fields import displacement, gaussian_field, measure_power, mode_amplitudes, smallest_eigenvalue, wavenumbers
from .mesh import cic_mesh
from .model import Universe
from .needs import ALWAYS, DERIVED, FIELDS, FORMATS, READER_DERIVES, file_needs, normalize_needs
from .physics import (Physics, hydrogen_number_density, internal_energy, ionisation, metallicity,
                      star_formation_rate, temperature)
from .writers import snapshot_path, universe

__all__ = [
    "ALWAYS", "DERIVED", "FIELDS", "FORMATS", "H0_GADGET", "READER_DERIVES", "Y_HE", "Cosmology",
    "Physics", "Universe", "cic_mesh", "displacement", "file_needs",
    "gaussian_field", "hydrogen_number_density", "internal_energy", "ionisation", "measure_power",
    "metallicity", "mode_amplitudes", "normalize_needs",
    "smallest_eigenvalue", "snapshot_path", "star_formation_rate", "temperature", "universe",
    "wavenumbers",
]
