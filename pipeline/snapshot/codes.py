"""Which code wrote an HDF5 snapshot, and what its conventions mean here (docs/formats.md).

The HDF5 layouts of GADGET-2/3, GADGET-4, SWIFT, AREPO (and IllustrisTNG) and GIZMO share
``/Header`` + ``/PartType<N>/<Name>``; they differ in field names, units metadata, the meaning
of ``SmoothingLength`` and the kernel. This module holds those differences as data, one place:

- ``detect``: the code, from the file's own marks (SWIFT's ``/Code`` group, AREPO's
  ``/Config``/``/Parameters`` keys or cell fields, GIZMO's ``GIZMO_version`` or its
  11/17-column ``Metallicity``), else GADGET.
- ``ALIASES``: stored name -> the one field vocabulary of the stages (blocks.BLOCKS names).
- ``KERNELS`` / ``SWIFT_KERNELS``: kernel names and SWIFT's γ = H/h (support over smoothing
  length), Dehnen & Aly (2012) Table 1 as compiled into SWIFT's ``src/kernel_hydro.h``.
- ``cell_smoothing_length``: AREPO cells have no h; TNG's own visualisations use a cubic
  spline with h = 2.5 × the cell's volume-equivalent sphere radius (D. Nelson, TNG forum,
  "Visualization algorithm", 29 Nov 2023:
  https://www.tng-project.org/data/forum/topic/751/visualization-algorithm/).
"""
from __future__ import annotations

import numpy as np

from ..kernel import NAMES as KERNELS  # noqa: F401 - the stages' kernel names, defined once

CODES = ("gadget", "swift", "arepo", "gizmo")

# Stored name -> pipeline name, for every code (a name already in the vocabulary maps to itself).
ALIASES = {
    # SWIFT snapshots use plurals (its ICs use the GADGET singulars)
    "SmoothingLengths": "SmoothingLength", "Densities": "Density",
    "InternalEnergies": "InternalEnergy", "StarFormationRates": "StarFormationRate",
    "MetalMassFractions": "Metallicity", "Temperatures": "Temperature", "Potentials": "Potential",
    "ElectronNumberDensities": "ElectronNumberDensity", "Pressures": "Pressure",
    "Entropies": "Entropy", "BirthScaleFactors": "StellarFormationTime",
    "BirthTimes": "StellarFormationTime", "BirthTime": "StellarFormationTime",
    "SubgridMasses": "BH_Mass", "Accelerations": "Acceleration", "TimeSteps": "TimeStep",
    # AREPO / IllustrisTNG galaxy-formation model fields
    "GFM_Metallicity": "Metallicity", "GFM_StellarFormationTime": "StellarFormationTime",
}

# Pipeline kernel names: KERNELS = pipeline.kernel.NAMES (the C core's kernel table); SWIFT's names.
SWIFT_KERNELS = {   # "Kernel function" attribute of /HydroScheme -> (name, γ = H/h in 3D)
    "cubic spline (m4)": ("cubic", 1.825742),
    "quartic spline (m5)": ("quartic", 2.018932),
    "quintic spline (m6)": ("quintic", 2.195775),
    "wendland c2": ("wendland2", 1.936492),
    "wendland c4": ("wendland4", 2.207940),
    "wendland c6": ("wendland6", 2.449490),
}
SWIFT_DEFAULT_KERNEL = "cubic spline (m4)"   # SWIFT's configure default (--with-kernel)
# GADGET-4 compile options naming the kernel (/Config keys); the default is the cubic spline.
GADGET4_KERNELS = {"CUBIC_SPLINE_KERNEL": "cubic", "WENDLAND_C2_KERNEL": "wendland2",
                   "WENDLAND_C4_KERNEL": "wendland4", "WENDLAND_C6_KERNEL": "wendland6"}
# GADGET-2's default unit system (kpc/h, 1e10 Msun/h, km/s), assumed where a file records none.
GADGET_UNITS = {"length_cm": 3.085678e21, "mass_g": 1.989e43, "velocity_cm_s": 1e5}
CELL_H_FACTOR = 2.5     # TNG visualisation: h = 2.5 × (3V/4π)^(1/3), V = m/ρ (see module doc)

# Keys that only AREPO writes into /Config or /Parameters.
_AREPO_CONFIG = ("VORONOI", "REGULARIZE_MESH_CM_DRIFT", "REGULARIZE_MESH_FACE_ANGLE", "TREE_BASED_TIMESTEPS",
                 "GFM", "VORONOI_DYNAMIC_UPDATE", "REFINEMENT_SPLIT_CELLS", "REFINEMENT_MERGE_CELLS")
_AREPO_PARAMS = ("CellShapingSpeed", "CellMaxAngleFactor", "CellShapingFactor", "MaxVolume", "MinVolume",
                 "ReferenceGasPartMass", "TargetGasMassFactor", "MaxVolumeDiff")
# AREPO's cell fields (any one marks a moving-mesh file).
_AREPO_FIELDS = ("Volume", "CenterOfMass", "NumberOfFaces", "GFM_Metallicity", "GFM_StellarFormationTime",
                 "GFM_Metals", "GFM_CoolingRate", "MagneticField")


# Comoving and little-h scaling of the fields a stage reads: physical = stored × a^a × h^h (in
# the file's unit system). GADGET-2 io.c fill_write_buffer (velocities × sqrt(a3inv), u from the
# physical density, the rest as integrated), GADGET-4 src/io/snap_io.cc init_field and AREPO
# src/io/io_fields.c init_units (both write the same exponents as a_scaling/h_scaling attributes
# of each dataset, 0 in non-comoving runs), GIZMO scripts/gizmo_documentation.md section 9
# ("Units"): the same table for the three. SWIFT states its own per dataset ("a-scale exponent",
# "h-scale exponent"); this table's SWIFT column is its snapshot convention (src/hydro/*/hydro_io.h),
# used for files without those attributes. docs/formats.md lists every entry with its source line.
_GADGET_SCALING = {
    "Coordinates": (1.0, -1.0), "Velocities": (0.5, 0.0), "Masses": (0.0, -1.0),
    "InternalEnergy": (0.0, 0.0), "Density": (-3.0, 2.0), "SmoothingLength": (1.0, -1.0),
    "ElectronAbundance": (0.0, 0.0), "NeutralHydrogenAbundance": (0.0, 0.0),
    "StarFormationRate": (0.0, 0.0), "Metallicity": (0.0, 0.0), "StellarFormationTime": (0.0, 0.0),
    "BH_Mass": (0.0, -1.0), "Potential": (-1.0, 0.0), "Volume": (3.0, -3.0), "ParticleIDs": (0.0, 0.0),
    "Temperature": (0.0, 0.0),
}
SCALING = {
    "gadget": _GADGET_SCALING, "arepo": _GADGET_SCALING, "gizmo": _GADGET_SCALING,
    "swift": {"Coordinates": (1.0, 0.0), "Velocities": (0.0, 0.0), "Masses": (0.0, 0.0),
              "InternalEnergy": (-2.0, 0.0), "Density": (-3.0, 0.0), "SmoothingLength": (1.0, 0.0),
              "ParticleIDs": (0.0, 0.0), "Temperature": (0.0, 0.0), "ElectronAbundance": (0.0, 0.0)},
}
# What a code's Velocities are (docs/formats.md, "Time, cosmology and physical units"): GADGET-2/3/4,
# AREPO and GIZMO write u = sqrt(a) dx/dt = v_pec / sqrt(a) (the a-exponent 0.5 above); SWIFT the
# peculiar velocity a dx/dt (its Velocities description says so).
VELOCITY_CONVENTION = {"gadget": "sqrt(a) dx/dt = v_pec / sqrt(a)", "arepo": "sqrt(a) dx/dt = v_pec / sqrt(a)",
                       "gizmo": "sqrt(a) dx/dt = v_pec / sqrt(a)", "swift": "peculiar: v_pec = a dx/dt"}


def little_h(code: str, cosmological: bool) -> bool:
    """Whether the unit system carries 1/h (kpc/h, 1e10 Msun/h): GADGET and AREPO in comoving
    runs only (GADGET-4 and AREPO write h_scaling 0 otherwise; GADGET-2's guide: h does not enter
    a non-cosmological run), GIZMO always (its guide: "LENGTH_code = UnitLength_in_cm / h"),
    SWIFT never (its h-scale exponents are 0)."""
    return code == "gizmo" or (code in ("gadget", "arepo") and cosmological)


def gadget_comoving(time: float, redshift: float, omega0: float, omega_lambda: float) -> tuple[bool, str]:
    """Whether a GADGET-format file without a ComovingIntegrationOn flag comes from a comoving run,
    and why. GADGET-2/3/4, AREPO and GIZMO write ``redshift = 1/Time - 1`` in comoving runs and 0
    otherwise (GADGET-2 io.c write_header; GADGET-4 snap_io.cc; AREPO io.c), N-GenIC-style ICs the
    pair (1/(1+z), z): Time (1 + z) = 1 marks a comoving run. Time = 1, z = 0 fits both; then a
    stated cosmology (Omega0 or OmegaLambda > 0) decides."""
    if time > 0 and redshift > 0 and abs(time * (1.0 + redshift) - 1.0) <= 1e-6:
        return True, "header Time (1 + Redshift) = 1"
    if time == 1.0 and redshift == 0.0 and (omega0 > 0 or omega_lambda > 0):
        return True, "header Time = 1, Redshift = 0 and a cosmology stated"
    return False, "header Redshift is not 1/Time - 1" if redshift else "header Redshift 0"


def _text(value) -> str:
    value = np.asarray(value).ravel()
    value = value[0] if value.size else b""
    return value.decode("ascii", "replace") if isinstance(value, bytes) else str(value)


def detect(groups: dict, header: dict, gas_fields: dict) -> tuple[str, str]:
    """``(code, why)``: ``groups`` maps root group name -> its attributes, ``header`` the
    /Header attributes, ``gas_fields`` the stored dataset names of /PartType0 -> shape."""
    if "Code" in groups or _text(header.get("Code", "")).upper() == "SWIFT":
        return "swift", "/Code group" if "Code" in groups else "/Header/Code = SWIFT"
    if "GIZMO_version" in header:
        return "gizmo", "/Header/GIZMO_version"
    config, params = groups.get("Config") or {}, groups.get("Parameters") or {}
    key = next((k for k in config if k.startswith(_AREPO_CONFIG)), None)
    if key:
        return "arepo", f"/Config/{key}"
    key = next((k for k in _AREPO_PARAMS if k in params), None)
    if key:
        return "arepo", f"/Parameters/{key}"
    metals = gas_fields.get("Metallicity", ())
    if len(metals) == 2 and metals[1] >= 11 and "Config" not in groups:   # GIZMO's 11 or 17 species
        return "gizmo", f"/PartType0/Metallicity with {metals[1]} columns"
    key = next((k for k in _AREPO_FIELDS if k in gas_fields), None)
    if key:
        return "arepo", f"/PartType0/{key}"
    if {"Density", "Masses"} <= set(gas_fields) and "SmoothingLength" not in gas_fields and "InternalEnergy" in gas_fields:
        return "arepo", "gas cells with Density and no SmoothingLength"
    if "ComovingIntegrationOn" in header:
        return "gizmo", "/Header/ComovingIntegrationOn"
    return "gadget", "no other code's mark"


def gadget_units(little: bool = True) -> dict:
    """The units of a file that records none (GADGET binary formats, GADGET-2/3 HDF5);
    ``little``: whether they carry 1/h (``little_h``)."""
    out = dict(GADGET_UNITS, source="GADGET default (not recorded in the file)", little_h=little)
    out["time_s"] = out["length_cm"] / out["velocity_cm_s"]
    return out


def cell_smoothing_length(mass, density=None, volume=None):
    """h (support radius) of AREPO cells: 2.5 × the radius of the sphere of the cell's volume,
    V = m/ρ (or the stored Volume): the rule of TNG's own visualisations (module doc)."""
    v = np.asarray(volume, np.float64) if volume is not None else \
        np.asarray(mass, np.float64) / np.asarray(density, np.float64)
    return CELL_H_FACTOR * np.cbrt(3.0 * v / (4.0 * np.pi))
