"""Physical constants, gas defaults and particle species: each defined once, here.

Units are cgs unless a name says otherwise. GADGET's internal units (length kpc/h, mass
1e10 Msun/h, velocity km/s) are the defaults a snapshot's own metadata overrides.
"""
from __future__ import annotations

# --- particle species: scene names -> GADGET particle types ---------------------------------
SPECIES = {"gas": 0, "dm": 1, "stars": 4, "bh": 5}
SPECIES_NAME = {v: k for k, v in SPECIES.items()}
# Every name a scene's ``species`` may give (any case): the four above, the GADGET-2 user guide's
# type names (0 gas, 1 halo, 2 disk, 3 bulge, 4 stars, 5 bndry) and SWIFT's (src/part_type.c:
# Gas, DM, DMBackground, Sink, Stars, BH, Neutrino); or ``{type: N}`` for any type N.
TYPE_NAMES = {**SPECIES, "halo": 1, "disk": 2, "bulge": 3, "bndry": 5, "boundary": 5,
              "dmbackground": 2, "sink": 3, "neutrino": 6}
MAX_TYPE = 63                       # highest particle type (pipeline.snapshot.hdf5.MAX_TYPES - 1)


def species_name(ptype: int) -> str:
    """A particle type as messages name it: gas, dm, stars, bh, else ``type N``."""
    return SPECIES_NAME.get(ptype, f"type {ptype}")

# --- gas -------------------------------------------------------------------------------------
GAMMA = 5.0 / 3.0                   # adiabatic index of a monatomic ideal gas
X_H = 0.76                          # primordial hydrogen mass fraction
Y_HE = (1.0 - X_H) / (4.0 * X_H)    # helium-to-hydrogen number ratio of primordial gas
Z_SUN = 0.0134                      # solar metal mass fraction (Asplund et al. 2009)

# --- physical constants (cgs) ----------------------------------------------------------------
BOLTZMANN_ERG_K = 1.380649e-16      # k_B, erg/K
PROTON_MASS_G = 1.67262192e-24      # m_p, g
MSUN_G = 1.98841e33                 # solar mass, g
KPC_CM = 3.0856775814913673e21      # kiloparsec, cm
MPC_CM = 3.085677581e24             # megaparsec, cm
GYR_S = 3.15576e16                  # one Gyr in s (Julian years)
MPC_KM_S_GYR = 977.792              # 1 Mpc / (1 km/s) in Gyr: the Hubble time is this / (100 h)

# --- GADGET's default internal units ---------------------------------------------------------
UNIT_VELOCITY_CM_S = 1e5            # UnitVelocity_in_cm_per_s (1 km/s)
UNIT_MASS_MSUN_H = 1e10             # UnitMass (1e10 Msun/h)
G_GADGET = 43007.1                  # G in (kpc/h) (km/s)² / (1e10 Msun/h)
H0_GADGET = 0.1                     # H0 = 100 h km/s/Mpc in km/s / (kpc/h)
