"""The seeded universe: the initial field and everything that does not depend on time.

Lattices (step 3 of ``pipeline.synthetic``): gas sits on q = i·box/n, dark matter on the lattice
shifted by half a cell. Stars and black holes form where the Lagrangian element collapses first
(step 8), decided in Lagrangian space so that a particle's fate does not depend on which
snapshots are written: with λ1 ≥ λ2 ≥ λ3 the eigenvalues of the deformation tensor −∂ψ/∂q
smoothed with a Gaussian of ``star_smoothing`` kpc/h (on a coarser grid: one cell, rescaled to
that scale's linear rms), an element collapses along all three axes when D(a) λ3 reaches ~1.
Gas particle i spawns a star at a_form where D(a_form) λ3 = ``star_collapse``; black holes seed
at the local maxima of λ3 (3×3×3 periodic neighbourhood) once D λ3 ≥ ``bh_collapse``.

The time-independent pieces (``PIECES``: lattices, λ3, formation scale factors) are computed on
first use only, so unasked species cost nothing. Units: kpc/h, 1e10 Msun/h, scale factors.
"""
from __future__ import annotations

import numpy as np

from .cosmology import Cosmology, invert_growth
from .fields import collapse_eigenvalue, gaussian_field, local_maxima
from .needs import normalize_needs
from .physics import Physics
from .quantities import Snapshot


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
        self.gas_mass0 = cell_mass * cosmo.OmegaBaryon / cosmo.Omega0   # 1e10 Msun/h
        self.dm_mass = cell_mass - self.gas_mass0
        self.rho_gas_mean = cosmo.rho_crit() * cosmo.OmegaBaryon         # 1e10 Msun/h / (kpc/h)³
        self.id_dtype = np.uint32 if 4 * self.npart < 2**32 else np.uint64

    def piece(self, name):
        """The time-independent piece ``name`` of ``PIECES``, computed on first use."""
        if name not in self._lazy:
            self._lazy[name] = PIECES[name](self)
        return self._lazy[name]

    def lattice(self, shift):
        """(n³, 3) lattice positions (i + shift)·cell [kpc/h], x slowest."""
        i = (np.arange(self.n) + shift) * self.cell
        q = np.stack(np.meshgrid(i, i, i, indexing="ij"), axis=-1)
        return q.reshape(-1, 3)

    def times(self, snapshots, z_start, z_end):
        """Scale factors of the sequence: uniform in a from 1/(1+z_start) to 1/(1+z_end)."""
        if snapshots == 1:
            return np.array([1.0 / (1.0 + z_end)])
        return np.linspace(1.0 / (1.0 + z_start), 1.0 / (1.0 + z_end), snapshots)

    def header(self, a):
        """The header fields that depend on the universe and a (BoxSize in kpc/h)."""
        return {"BoxSize": self.box, "Time": float(a), "Redshift": float(1.0 / a - 1.0),
                "HubbleParam": self.cosmology.HubbleParam, "Omega0": self.cosmology.Omega0,
                "OmegaLambda": self.cosmology.OmegaLambda}

    def snapshot(self, a, needs):
        """Particles {ptype: {name: array}} and header of the snapshot at scale factor ``a``.

        ``needs`` is validated (``normalize_needs``); arrays are float32 / uint IDs as written."""
        needs = normalize_needs(needs)
        state = Snapshot(self, float(a))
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


def _lambda3(u: Universe):
    """λ3 at the ``star_smoothing`` scale: on a grid too coarse for it (cell > scale) the field
    is smoothed over one cell and rescaled by the linear-theory ratio σ_G(star_smoothing)/σ_G(cell),
    so that coarse runs form stars and black holes in about the same fraction of their mass as
    fine ones (they lack the small-scale power)."""
    scale = u.physics.star_smoothing
    cells = max(scale / u.cell, 1.0)
    boost = 1.0
    if scale < u.cell:
        boost = u.cosmology.sigma_gauss(scale / 1e3) / u.cosmology.sigma_gauss(u.cell / 1e3)
    return boost * collapse_eigenvalue(u.delta_k, u.n, u.box, cells).ravel()


def _a_star(u: Universe):
    """Scale factor at which each gas element forms its star (inf: never)."""
    lam = u.piece("lambda3")
    with np.errstate(divide="ignore"):
        target = np.where(lam > 0, u.physics.star_collapse / lam, np.inf)
    return invert_growth(u.cosmology, target)


def _a_bh(u: Universe):
    """Scale factor at which each gas element seeds a black hole (inf: never; peaks of λ3 only)."""
    lam = u.piece("lambda3")
    peaks = local_maxima(lam.reshape(u.n, u.n, u.n)).ravel() & (lam > 0)
    with np.errstate(divide="ignore"):
        target = np.where(peaks, u.physics.bh_collapse / np.where(peaks, lam, 1.0), np.inf)
    return invert_growth(u.cosmology, target)


# The time-independent pieces, by name: an explicit table (no lookup by attribute name).
PIECES = {
    "q_gas": lambda u: u.lattice(0.0),
    "q_dm": lambda u: u.lattice(0.5),
    "lambda3": _lambda3,
    "a_star": _a_star,
    "a_bh": _a_bh,
}
