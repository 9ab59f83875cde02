"""What can be asked of the synthetic universe, and what a file format adds to it.

A scene asks for ``needs = {ptype or species name: [field, ...]}`` (what
``pipeline.scene.Scene.needs()`` returns; HDF5-convention field names). ``FIELDS`` lists what
each particle type can make; ``pipeline.synthetic.quantities.QUANTITIES`` holds the function that
makes each of them (a test checks the two agree). Only what ``needs`` names is evaluated; the
file formats add Coordinates, ParticleIDs and Masses and the blocks GADGET cannot omit
(``file_needs``).
"""
from __future__ import annotations

from ..constants import SPECIES, SPECIES_NAME
from ..errors import InputError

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
                                 f"{SPECIES_NAME[ptype]}; it makes {list(FIELDS[ptype])}",
                                 where=f"needs[{key!r}]", value=name)
        out[int(ptype)] = list(dict.fromkeys(out.get(int(ptype), []) + names))
    return out


def blocks_of(names) -> list[str]:
    """The stored blocks that make ``names``: ALWAYS, then each name or the blocks it derives
    from (``DERIVED``), without repeats, in order."""
    wanted = list(ALWAYS)
    for name in names:
        for block in DERIVED.get(name, (name,)):
            if block not in wanted:
                wanted.append(block)
    return wanted


def file_needs(needs, format="gadget2") -> dict[int, list[str]]:
    """``needs`` plus what the file format requires (HDF5: nothing). A GADGET block holds every
    particle type that carries it (Velocities of all types, Metallicity of gas and stars), so a
    block one type needs is written for all of them. Format 1 has no block names: its reader
    identifies blocks by their order (``pipeline.snapshot.blocks.DEFAULT_FORMAT1_ORDER``), so
    every block before the last one written must be there too."""
    needs = normalize_needs(needs)
    if format == "hdf5":
        return needs
    from ..snapshot.blocks import BLOCKS, DEFAULT_FORMAT1_ORDER, lookup
    wanted = {t: set(blocks_of(names)) for t, names in needs.items()}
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
