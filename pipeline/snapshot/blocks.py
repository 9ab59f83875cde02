"""The one table of snapshot blocks: GADGET block tag, HDF5 name, particle types, components.

Every reader and writer in this package looks blocks up here; docs/formats.md prints the same
table. A block's ``types`` are the particle types that carry it (``None``: every type); MASS is
special: only the types whose mass-table entry is 0 carry it (``types_with_block``).
"""
from __future__ import annotations

from dataclasses import dataclass

NTYPES = 6          # GADGET-2/3 particle types 0..5 (GADGET-4 HDF5 may declare more)
GAS, DM, STARS, BH = 0, 1, 4, 5


@dataclass(frozen=True)
class Block:
    tag: str                  # format-2 block name (4 characters, blank padded in the file)
    name: str                 # HDF5-convention dataset name
    types: tuple | None       # particle types that carry the block; None = all
    comps: int = 1            # components per particle (3 for vectors)
    kind: str = "f"           # "f": float32/float64, "u": particle IDs uint32/uint64


BLOCKS = (
    Block("POS", "Coordinates", None, 3),
    Block("VEL", "Velocities", None, 3),
    Block("ID", "ParticleIDs", None, 1, "u"),
    Block("MASS", "Masses", None),                      # restricted by the mass table
    Block("U", "InternalEnergy", (GAS,)),
    Block("RHO", "Density", (GAS,)),
    Block("HSML", "SmoothingLength", (GAS,)),
    Block("NE", "ElectronAbundance", (GAS,)),
    Block("NH", "NeutralHydrogenAbundance", (GAS,)),
    Block("SFR", "StarFormationRate", (GAS,)),
    Block("AGE", "StellarFormationTime", (STARS,)),
    Block("Z", "Metallicity", (GAS, STARS)),
    Block("BHMA", "BH_Mass", (BH,)),
    Block("BHMD", "BH_Mdot", (BH,)),
    Block("POT", "Potential", None),
    Block("ACCE", "Acceleration", None, 3),
    Block("ENDT", "RateOfChangeOfEntropy", (GAS,)),
    Block("TSTP", "TimeStep", None),
)
BY_TAG = {b.tag: b for b in BLOCKS}
BY_NAME = {b.name: b for b in BLOCKS}
ALIASES = {"BHMASS": "BHMA", "BHMDOT": "BHMD", "ACCEL": "ACCE", "DTENTR": "ENDT"}

# Format 1 has no block names: the blocks follow an order, each one present only when some
# particle of this file carries it (GADGET's blockpresent/get_particles_in_block rule).
# POSITIONAL: public GADGET-2's order (Gadget2/allvars.h, enum iofields: POS VEL ID MASS U RHO
# HSML), the blocks of every snapshot. OPTIONAL: P-GADGET's extra gas/star/BH blocks that may
# follow; by default each is named only when its record has the block's size and its values
# fit the field (FIT), and once one does not, it and the records after it stay unnamed.
# A user-given order (format1_blocks) is taken as it is, every block positional.
POSITIONAL = ("POS", "VEL", "ID", "MASS", "U", "RHO", "HSML")
OPTIONAL = ("NE", "NH", "SFR", "AGE", "Z", "BHMA")
DEFAULT_FORMAT1_ORDER = POSITIONAL + OPTIONAL
# [low, high] of an optional block's values (all finite): n_e/n_H of H+He at most 1 + 2Y/(4X)
# (1.16 for X = 0.76; 1.5 allows X >= 0.5), a neutral fraction, a rate, a formation time
# (a, or a time), a mass fraction, a mass.
FIT = {"NE": (0.0, 1.5), "NH": (0.0, 1.0), "SFR": (0.0, float("inf")), "AGE": (0.0, float("inf")),
       "Z": (0.0, 1.0), "BHMA": (0.0, float("inf"))}


def parse_order(text, where: str = "format1_blocks"):
    """A format-1 block order given as ``"POS,VEL,ID"`` or a list of tags/names -> the list of
    tags (None stays None: the default order); an InputError naming ``where`` for an unknown or
    repeated block."""
    from ..errors import InputError
    if text is None:
        return None
    if not isinstance(text, (str, list, tuple)):
        raise InputError("expected block names, comma separated or a list", where=where, value=text)
    items = text.split(",") if isinstance(text, str) else list(text)
    tags = []
    for item in items:
        block = lookup(str(item)) if str(item).strip() else None
        if block is None:
            raise InputError(f"unknown block {str(item).strip()!r}; known: {' '.join(b.tag for b in BLOCKS)}",
                             where=where)
        if block.tag in tags:
            raise InputError(f"block {str(item).strip()!r} listed twice", where=where)
        tags.append(block.tag)
    if not tags:
        raise InputError("no block named", where=where, value=text)
    return tags


def lookup(tag_or_name: str) -> Block | None:
    """A block by format-2 tag (``"HSML"``, ``"BHMASS"``) or HDF5 name (``"SmoothingLength"``)."""
    key = tag_or_name.strip()
    key = ALIASES.get(key.upper(), key)
    return BY_TAG.get(key.upper()) or BY_NAME.get(key)


def types_with_block(block: Block, counts, mass_table) -> list[int]:
    """The particle types of a file that carry ``block`` (and have particles in it)."""
    types = range(len(counts)) if block.types is None else block.types
    out = [t for t in types if t < len(counts) and counts[t] > 0]
    if block.tag == "MASS":
        out = [t for t in out if mass_table[t] == 0]
    return out
