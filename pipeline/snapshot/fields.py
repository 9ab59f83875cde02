"""Fields a snapshot does not store, and what it may derive (docs/formats.md, "Derived
quantities"): Masses from the mass table, Temperature from u, SmoothingLength and Density from
neighbours (``derived.py``, the numerics) or, for AREPO cells, from the cell volume
(``codes.cell_smoothing_length``). The functions take a ``Snapshot``; a field derived from
neighbours is computed over the whole snapshot once and cached in ``snap.cache``.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from . import codes, derived
from .blocks import BLOCKS, GAS, lookup

DERIVED = ("Masses", "Temperature", "SmoothingLength", "Density")   # in the order fields() lists them


def order(name):
    """Stored fields listed in block-table order, unknown ones after, by name."""
    names = [b.name for b in BLOCKS]
    return (0, names.index(name), "") if name in names else (1, 0, name)


def canonical(name: str) -> str:
    """Pipeline name of a field; GADGET block tags (``"HSML"``, ``"BHMASS"``) and each code's
    own names (``"SmoothingLengths"``, ``"GFM_Metallicity"``: codes.ALIASES) are accepted too."""
    if not isinstance(name, str):
        raise InputError("a field name must be a string", where="name", value=name)
    block = lookup(name) if name.strip().upper() == name.strip() else None
    return block.name if block else codes.ALIASES.get(name, name)


def empty(ptype, name):
    """The 0-row array of a field of a type without particles."""
    block = lookup(name)
    comps = block.comps if block else 1
    dtype = np.uint32 if block is not None and block.kind == "u" else np.float32
    return np.zeros((0, comps) if comps > 1 else (0,), dtype)


def derivable(snap, ptype, stored) -> set:
    """Names of the fields that can be derived for ``ptype`` from the ``stored`` ones."""
    can = set()
    if "Masses" in stored or snap.header["MassTable"][ptype] > 0:
        can.add("Masses")
    if ptype == GAS and "InternalEnergy" in stored:
        can.add("Temperature")
    if "Coordinates" in stored and "Masses" in can:
        can.update(("SmoothingLength", "Density"))
    elif "Coordinates" in stored:   # N-body files without masses: h of equal masses (GADGET's own rule)
        can.add("SmoothingLength")
    return can


def cells(snap, ptype, stored) -> bool:
    """AREPO gas cells: h from the cell volume (codes.cell_smoothing_length), not neighbours."""
    return snap.code == "arepo" and ptype == GAS and ("Volume" in stored or "Density" in stored)


def derive(snap, ptype, name, i):
    """A field not stored: from the mass table or computed (pipeline.snapshot.derived).
    ``i``: for file ``i`` only (None: the whole snapshot)."""
    stored = snap.stored(ptype) if i is None else set(snap.readers[i].describe(ptype))
    if not snap.counts[ptype]:
        return empty(ptype, name)
    if name not in derivable(snap, ptype, stored):
        raise InputError(f"PartType{ptype} has no {name}: stored {sorted(stored)}, derivable "
                         f"{sorted(derivable(snap, ptype, stored))}",
                         where=f"{snap.files[i or 0]}: PartType{ptype}/{name}")
    get = (lambda n: snap.read(ptype, n)) if i is None else (lambda n: snap.read_file(i, ptype, n))
    if name == "Masses":
        n = snap.counts[ptype] if i is None else snap.readers[i].counts[ptype]
        return np.full(n, snap.header["MassTable"][ptype], dtype=np.float64)
    if name == "Temperature":
        ne = get("ElectronAbundance") if "ElectronAbundance" in stored else None
        u = to_physical(snap, ptype, "InternalEnergy", internal_energy(snap, get))   # SWIFT: a^-2 u
        return derived.temperature(u, ne, snap.ionisation, unit_velocity=snap.units["velocity_cm_s"], mu=snap.mu)
    value = whole(snap, ptype, name, stored if i is None else snap.stored(ptype))
    if i is None:
        return value
    return value[snap.offsets[i, ptype]:snap.offsets[i + 1, ptype]]


def internal_energy(snap, get):
    u = get("InternalEnergy")
    if snap.header.get("Flag_Entropy_ICs"):
        raise InputError("the U block holds entropy, not internal energy (Flag_Entropy_ICs set); "
                         "Temperature needs u", where=f"{snap.files[0]}: header Flag_Entropy_ICs")
    return u


def whole(snap, ptype, name, stored):
    """SmoothingLength / Density of all particles of ``ptype`` (computed once, cached)."""
    key = (ptype, name)
    if key in snap.cache:
        return snap.cache[key]
    if name == "SmoothingLength" and cells(snap, ptype, stored):
        snap.cache[key] = value = cell_h(snap, ptype, stored)
        return value
    pos = snap.read(ptype, "Coordinates")
    mass = snap.read(ptype, "Masses") if "Masses" in derivable(snap, ptype, stored) else \
        np.ones(len(pos))   # masses unknown (an N-body file of POS VEL ID): the neighbour count alone
    box = snap.header["BoxSize"] if snap.periodic else None
    label = f"{snap.files[0]}: PartType{ptype} {name} (derived)"    # progress of a long search
    try:
        if name == "SmoothingLength":
            value = derived.smoothing_length(pos, mass, box, snap.n_ngb, label=label)
        elif "SmoothingLength" in stored:
            value = derived.density(pos, mass, snap.read(ptype, "SmoothingLength"), box, label=label)
        else:
            value = derived.density_from_h(mass, whole(snap, ptype, "SmoothingLength", stored), snap.n_ngb)
    except InputError as err:   # name the snapshot: index i counts over all its files
        if str(snap.files[0]) in (err.where or ""):
            raise                # already named (Density from a derived SmoothingLength)
        raise InputError(f"cannot derive {name}: {err.message}", value=err.value,
                         where=f"{snap.files[0]}: PartType{ptype} {err.where}") from None
    snap.cache[key] = value
    return value


def cell_h(snap, ptype, stored):
    """h of AREPO cells from Masses and Volume (or Density): an InputError naming the first
    cell whose volume or mass is not > 0."""
    mass = snap.read(ptype, "Masses")
    if "Volume" in stored:
        volume = snap.read(ptype, "Volume")
        bad = ~(np.isfinite(volume) & (volume > 0))
        what = "Volume"
    else:
        density = snap.read(ptype, "Density")
        bad = ~(density > 0)
        what, volume = "Density", None
    if bad.any() or not np.all(mass > 0):
        i = int(np.argmax(bad)) if bad.any() else int(np.argmin(mass > 0))
        what = what if bad.any() else "Masses"
        raise InputError(f"an AREPO cell's h needs Masses and {what} > 0 (its volume m/rho)",
                         where=f"{snap.files[0]}: PartType{ptype}/{what}[{i}]")
    return codes.cell_smoothing_length(mass, None if volume is not None else density, volume)


# -- physical units ---------------------------------------------------------------------------
def scaling(snap, ptype, name) -> tuple[float, float, str] | None:
    """(α, η, source): the field is stored as physical × a^-α h^-η, i.e. physical = stored ×
    a^α h^η. From the file's own attributes where it writes them (SWIFT "a-scale exponent" /
    "h-scale exponent", 0 where "Value stored as physical"; GADGET-4 and AREPO "a_scaling" /
    "h_scaling"), else the code's writer convention (``codes.SCALING``); None where unknown."""
    attrs = snap.field_units(ptype, name)
    if "a-scale exponent" in attrs:
        a_exp = 0.0 if attrs.get("Value stored as physical") else float(attrs["a-scale exponent"])
        return a_exp, float(attrs.get("h-scale exponent", 0.0)), "the dataset's a-scale/h-scale exponents"
    if "a_scaling" in attrs:
        return float(attrs["a_scaling"]), float(attrs.get("h_scaling", 0.0)), "the dataset's a_scaling/h_scaling"
    table = codes.SCALING[snap.code]
    if name in table:
        return (*table[name], f"{snap.code} writer convention")
    return None


def physical_factor(snap, ptype, name) -> float:
    """a^α h^η of ``name`` (1 where the run is not comoving and its units carry no h); an
    InputError naming the field where its scaling is unknown but would matter."""
    cosmo_a = snap.scale_factor if snap.cosmological else 1.0
    h = snap.cosmology.h if snap.units.get("little_h") and snap.cosmology.h > 0 else 1.0
    if cosmo_a == 1.0 and h == 1.0:
        return 1.0
    found = scaling(snap, ptype, name)
    if found is None:
        raise InputError(f"how {name} scales with a and h is not known for {snap.code} files (no "
                         "attributes in the file, not in codes.SCALING): read it with physical=False",
                         where=f"{snap.files[0]}: PartType{ptype}/{name}")
    a_exp, h_exp, _ = found
    return cosmo_a ** a_exp * h ** (h_exp if snap.units.get("little_h") else 0.0)


def to_physical(snap, ptype, name, arr):
    """``arr`` (the stored ``name``) in physical units of the file's unit system, float64
    (integer fields, such as ParticleIDs, come back unchanged)."""
    if np.asarray(arr).dtype.kind not in "f":
        return arr
    factor = physical_factor(snap, ptype, name)
    return np.asarray(arr, np.float64) * factor


def temperature_source(snap, ptype) -> str:
    """How Temperature is derived: the file's ElectronAbundance, or the stated μ."""
    if "ElectronAbundance" in snap.stored(ptype):
        return "μ from the file's ElectronAbundance, X_H = 0.76"
    if snap.mu is not None:
        return f"no ionisation state in the file: stated μ = {snap.mu:g}"
    mu = float(derived.mean_molecular_weight(derived.electron_abundance_ionised() if snap.ionisation == "ionised"
                                             else 0.0))
    state = "fully ionised H and He" if snap.ionisation == "ionised" else "neutral gas"
    return f"no ionisation state in the file: μ = {mu:.4f}, {state} (X_H = 0.76)"
