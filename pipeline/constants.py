"""Physical constants, gas defaults and particle species: each defined once, here.

Units are cgs unless a name says otherwise. GADGET's internal units (length kpc/h, mass
1e10 Msun/h, velocity km/s) are the defaults a snapshot's own metadata overrides.
"""
from __future__ import annotations

# --- particle species: scene names -> GADGET particle types ---------------------------------
SPECIES = {"gas": 0, "dm": 1, "stars": 4, "bh": 5}
SPECIES_NAME = {v: k for k, v in SPECIES.items()}

# --- gas -------------------------------------------------------------------------------------
GAMMA = 5.0 / 3.0                   # adiabatic index of a monatomic ideal gas
X_H = 0.76                          # primordial hydrogen mass fraction

# --- physical constants (cgs) ----------------------------------------------------------------
BOLTZMANN_ERG_K = 1.380649e-16      # k_B, erg/K
PROTON_MASS_G = 1.67262192e-24      # m_p, g
MSUN_G = 1.98841e33                 # solar mass, g
KPC_CM = 3.0856775814913673e21      # kiloparsec, cm

# --- GADGET's default internal units ---------------------------------------------------------
UNIT_VELOCITY_CM_S = 1e5            # UnitVelocity_in_cm_per_s (1 km/s)
