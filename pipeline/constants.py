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
