"""``write``: a snapshot in GADGET format 1, format 2 or HDF5 (GADGET-2/3 or GADGET-4 layout),
one or several files, each written atomically, file 0 last. The format's own writer comes from
the registry (formats.py); this module checks the particles and completes the header."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from . import formats
from .blocks import NTYPES
from .files import file_names


def write(path, particles: dict, header: dict, format: str = "gadget2", nfiles: int = 1,  # noqa: A002
          byteorder: str = "<", double: bool = False, ids64: bool = False, hdf5_layout: str = "gadget3",
          format1_blocks=None) -> list[Path]:
    """Write a snapshot; returns the files written (each atomically, file 0 last).

    ``particles`` is ``{ptype: {name: array}}`` (HDF5 names; ``Coordinates`` sets each type's
    count); ``header`` holds BoxSize, Time (or Redshift), Omega0, OmegaLambda, HubbleParam,
    optionally MassTable and Flag_* keys; particle counts come from the arrays. A type whose
    MassTable entry is > 0 stores no Masses (any given must equal the entry); every other type
    with particles must give Masses. ``nfiles`` splits each type into contiguous near-equal
    parts. ``double``: float64 floats; ``ids64``: uint64 IDs; ``byteorder`` "<" or ">" (GADGET
    formats; HDF5 records it in its datatypes).
    """
    fmt = formats.by_name(format)
    if byteorder not in ("<", ">"):
        raise InputError("byteorder must be '<' or '>'", where="byteorder", value=byteorder)
    if hdf5_layout not in ("gadget3", "gadget4"):
        raise InputError("hdf5_layout must be 'gadget3' or 'gadget4'", where="hdf5_layout", value=hdf5_layout)
    if not isinstance(nfiles, (int, np.integer)) or nfiles < 1:
        raise InputError("nfiles must be an integer >= 1", where="nfiles", value=nfiles)
    options = formats.WriteOptions(byteorder, double, ids64, hdf5_layout, format1_blocks)
    particles = checked_particles(particles, header)
    counts = [len(particles[t]["Coordinates"]) if t in particles else 0 for t in range(NTYPES)]
    head = full_header(header, counts, nfiles, double)
    names = file_names(path, fmt.suffix, nfiles)
    cuts = [np.linspace(0, n, nfiles + 1).round().astype(np.int64) for n in counts]
    for i in reversed(range(nfiles)):
        part = {t: {k: np.asarray(v)[cuts[t][i]:cuts[t][i + 1]] for k, v in fields.items()}
                for t, fields in particles.items()}
        fmt.writer(names[i], part, head, options)
    return names


def checked_particles(particles, header):
    """``particles`` with types checked, row counts agreeing and Masses dropped where the
    MassTable entry stands for them (InputError naming type and field otherwise)."""
    table = list(header.get("MassTable", [0.0] * NTYPES))
    if len(table) != NTYPES:
        raise InputError(f"MassTable must have {NTYPES} entries", where="header MassTable", value=table)
    out = {}
    for t, fields in particles.items():
        if not isinstance(t, (int, np.integer)) or not 0 <= t < NTYPES:
            raise InputError(f"particle type must be an int 0..{NTYPES - 1}", where="particles", value=t)
        t = int(t)
        fields = dict(fields)
        if not fields:
            continue
        if "Coordinates" not in fields:
            raise InputError("every particle type needs Coordinates", where=f"particles[{t}]")
        n = len(fields["Coordinates"])
        for name, arr in fields.items():
            if len(arr) != n:
                raise InputError(f"{len(arr)} rows but {n} Coordinates", where=f"particles[{t}][{name!r}]")
        if table[t] > 0 and "Masses" in fields:
            if not np.allclose(np.asarray(fields["Masses"], np.float64), table[t], rtol=1e-6, atol=0):
                raise InputError(f"Masses differ from the MassTable entry {table[t]} (set it to 0 to store them)",
                                 where=f"particles[{t}]['Masses']")
            del fields["Masses"]
        if n and table[t] == 0 and "Masses" not in fields:
            raise InputError("Masses are needed when the MassTable entry is 0", where=f"particles[{t}]")
        if n:
            out[t] = fields
    return out


def full_header(header, counts, nfiles, double):
    """The header every file gets: Time and Redshift both, counts from the arrays, defaults 0."""
    head = dict(header)
    if "Time" not in head and "Redshift" not in head:
        raise InputError("header needs Time (scale factor) or Redshift", where="header")
    head.setdefault("Time", 1.0 / (1.0 + head["Redshift"]) if "Redshift" in head else 1.0)
    head.setdefault("Redshift", 1.0 / head["Time"] - 1.0 if head["Time"] > 0 else 0.0)
    head.setdefault("MassTable", [0.0] * NTYPES)
    for key in ("BoxSize", "Omega0", "OmegaLambda", "HubbleParam"):
        head.setdefault(key, 0.0)
    head["NumPart_Total"] = counts
    head["NumFilesPerSnapshot"] = nfiles
    head["Flag_DoublePrecision"] = int(bool(double))
    return head
