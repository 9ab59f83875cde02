"""``Snapshot``: one snapshot of one or several files, a merged header and field access.

Its parts live beside it: the header merged and the box settled in ``header.py``, the fields it
does not store derived in ``fields.py``, every value checked in ``checks.py``; the files are
read by the format's reader (``formats.py``). ``pipeline.snapshot.open`` builds one.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from . import codes, derived, fields
from . import header as header_mod
from .checks import check_field, guarded
from .cosmology import clock


class Snapshot:
    """One snapshot: its files' readers, a merged header and field access (stored or derived).

    ``readers`` (one per file, in order), ``offsets[i, t]`` (first index of file i's particles
    of type t in the concatenated arrays) and ``cache`` (derived fields) serve this package's
    modules; a stage uses the attributes and methods below them."""

    def __init__(self, readers, box=None, n_ngb=derived.N_NGB, ionisation="ionised", chunk=False, mu=None):
        self.readers = list(readers)
        self.files = [r.path for r in self.readers]
        self.n_ngb = n_ngb
        self.ionisation, self.mu = ionisation, mu
        self.file_headers = [r.header for r in self.readers]
        first = self.readers[0]
        #: which code wrote the snapshot ("gadget", "swift", "arepo", "gizmo") and the evidence
        self.code, self.code_evidence = first.code, first.code_evidence
        #: cgs values of the file's length, mass, velocity and time units; ``source``; ``little_h``
        self.units = dict(first.units)
        #: the simulation's SPH kernel (a name of codes.KERNELS) and where that came from
        self.kernel, self.kernel_source = first.kernel, first.kernel_source
        self.header = header_mod.merge(self.file_headers, self.files, chunk)
        self.counts = list(self.header["NumPart_Total"])
        per_file = np.array([h["NumPart_ThisFile"] for h in self.file_headers], dtype=np.int64)
        self.offsets = np.vstack([np.zeros(per_file.shape[1], np.int64), np.cumsum(per_file, axis=0)])
        self.cache: dict = {}
        header_mod.set_box(self, box)
        stated, self.periodic_source = first.periodic, first.periodic_source
        if self.header["BoxSize_source"] == "argument":
            stated, self.periodic_source = True, "box argument"
        #: whether the box is periodic (renderers wrap kernels at its faces only then)
        self.periodic = bool(self.header["BoxSize"] > 0 and (stated is None or stated))
        if stated is None and self.header["BoxSize_source"] != "header":
            self.periodic_source = f"BoxSize ({self.header['BoxSize_source']})"
        self.header.update(periodic=self.periodic, kernel=self.kernel)
        self._set_clock(first)

    def _set_clock(self, first) -> None:
        """The time model (docs/formats.md, "Time, cosmology and physical units"); the stages
        take time from these, never from ``header["Time"]`` (a, or a code time, by code)."""
        c = clock(first, self.units)
        #: whether the run integrated in comoving coordinates (and the file's evidence)
        self.cosmological, self.cosmological_source = c["cosmological"], first.clock["cosmological_source"]
        #: the scale factor (1 outside comoving runs) and the redshift 1/a - 1
        self.scale_factor, self.redshift = float(c["scale_factor"]), float(c["redshift"])
        #: cosmic time in Gyr (None where the file cannot tell) and how it was found
        self.time, self.time_source = c["time"], c["time_source"]
        #: Ω_m, Ω_Λ, Ω_b, h … as the file states them (a ``cosmology.Cosmology``)
        self.cosmology = first.cosmology
        #: what the Velocities are: ``peculiar_velocity`` converts
        self.velocity_convention = codes.VELOCITY_CONVENTION[self.code]

    def file_counts(self, i: int) -> list[int]:
        """Particles of each type in file ``i``."""
        return list(self.readers[i].counts)

    def field_units(self, ptype: int, name: str) -> dict:
        """The unit attributes a file stores with a dataset (SWIFT: conversion factors to cgs and
        the exponents of U_L, U_M, U_t, a and h); {} where the file has none."""
        return dict(self.readers[0].field_units.get((self._check_type(ptype), fields.canonical(name)), {}))

    def length_unit_cm(self, physical: bool = True) -> float:
        """One length unit of the coordinates in cm: physical (× a for comoving coordinates of a
        cosmological run, ÷ h where the units carry 1/h) or, ``physical=False``, as the unit
        system states it. For a scale bar."""
        cm = self.units["length_cm"]
        return cm * fields.physical_factor(self, 0, "Coordinates") if physical else cm

    def time_meta(self) -> dict:
        """The time model as JSON-ready keys for a frame's meta.json (the Time Machine's labels):
        ``a``, ``redshift``, ``time_gyr`` (None: unknown), ``cosmological``, ``time_source``."""
        return {"a": self.scale_factor, "redshift": self.redshift, "time_gyr": self.time,
                "cosmological": self.cosmological, "time_source": self.time_source}

    def peculiar_velocity(self, ptype: int) -> np.ndarray:
        """Peculiar velocities v_pec = a dx/dt of type ``ptype`` (float64, in the file's velocity
        unit, ``units["velocity_cm_s"]``), whatever the code writes (``velocity_convention``):
        GADGET/AREPO/GIZMO's u = v_pec/sqrt(a) × sqrt(a), SWIFT's as stored."""
        return self.read(ptype, "Velocities", physical=True)

    def temperature_source(self, ptype: int = 0) -> str:
        """How Temperature is derived for ``ptype``: from the file's ElectronAbundance, or
        the stated mean molecular weight (``mu``, else ``ionisation``)."""
        return fields.temperature_source(self, self._check_type(ptype))

    # -- fields ---------------------------------------------------------------------------
    def stored(self, ptype) -> set:
        """Fields stored for ``ptype`` in every file that has particles of that type; a field
        that some of those files store and others lack is an error, not something to derive."""
        files = [r for r in self.readers if r.counts[ptype]]
        sets = [set(r.describe(ptype)) for r in files]
        if not sets:
            return set()
        common = set.intersection(*sets)
        for name in set.union(*sets) - common:
            lacking = next(r for r, have in zip(files, sets) if name not in have)
            raise InputError(f"{name} of PartType{ptype} is stored in some files of the snapshot but not in "
                             "this one", where=f"{lacking.path}: PartType{ptype}/{name}")
        return common

    @guarded
    def fields(self, ptype: int) -> list[str]:
        """Names ``read(ptype, ...)`` accepts: stored ones, then derivable ones (none for a type
        without particles, for which every ``read`` returns an empty array)."""
        ptype = self._check_type(ptype)
        if not self.counts[ptype]:
            return []
        stored = self.stored(ptype)
        can = fields.derivable(self, ptype, stored)
        return sorted(stored, key=fields.order) + [n for n in fields.DERIVED if n in can and n not in stored]

    def _check(self, reader, ptype, name, arr, start=0):
        """``checks.check_field`` with this snapshot's periodic box (once it is known)."""
        box = self.header["BoxSize"] if getattr(self, "periodic", False) and \
            self.header["BoxSize_source"] == "header" else 0
        return check_field(reader, ptype, name, arr, start, box)

    @guarded
    def read(self, ptype: int, name: str, physical: bool = False) -> np.ndarray:
        """The ``name`` array of type ``ptype`` over all files (stored or derived), as stored
        (comoving, in units with 1/h where the code writes so) or, ``physical=True``, converted
        to physical (× a^α h^η: ``fields.scaling``; float64; still in the file's unit system).
        Fields the stages use (checks.CHECKED) are checked: finite and in range."""
        ptype, name = self._check_type(ptype), fields.canonical(name)
        if physical:
            return fields.to_physical(self, ptype, name, self.read(ptype, name))
        if name not in self.stored(ptype):
            return fields.derive(self, ptype, name, None)
        files = [r for r in self.readers if r.counts[ptype]]
        layouts = [r.layout(ptype, name) for r in files]
        if any(lay[0] != layouts[0][0] or lay[1][1:] != layouts[0][1][1:] for lay in layouts):
            # files disagree on dtype
            return np.concatenate([self._check(r, ptype, name, r.read(ptype, name)) for r in files])
        out = np.empty((self.counts[ptype],) + layouts[0][1][1:], layouts[0][0])
        start = 0
        for reader, (_, shape) in zip(files, layouts):   # each file straight into its slice
            part = out[start:start + shape[0]]
            reader.read(ptype, name, out=part)
            self._check(reader, ptype, name, part)
            start += shape[0]
        return out

    @guarded
    def read_file(self, i: int, ptype: int, name: str) -> np.ndarray:
        """The ``name`` array of type ``ptype`` in file ``i`` only. Stored fields, Masses and
        Temperature need that file alone; a derived SmoothingLength/Density needs neighbours from
        every file, so it is computed for the whole snapshot once and sliced."""
        ptype, name = self._check_type(ptype), fields.canonical(name)
        if not 0 <= i < len(self.readers):
            raise InputError(f"file index out of range 0..{len(self.readers) - 1}", where="file", value=i)
        reader = self.readers[i]
        if not reader.counts[ptype]:
            return fields.empty(ptype, name)
        data = reader.read(ptype, name)
        return self._check(reader, ptype, name, data) if data is not None else fields.derive(self, ptype, name, i)

    def _check_type(self, ptype):
        if not isinstance(ptype, (int, np.integer)) or not 0 <= ptype < len(self.counts):
            raise InputError(f"particle type must be 0..{len(self.counts) - 1}", where="ptype", value=ptype)
        return int(ptype)

    def unidentified(self) -> list[tuple]:
        """(file, tag, bytes) of GADGET records this package cannot name (format-2 blocks of
        unknown name, format-1 records beyond the block order): walked and checked, never read."""
        return [(r.path, e.tag, e.length) for r in self.readers if hasattr(r, "index")
                for e in r.index().values() if e.dtype is None]

    @guarded
    def describe(self) -> dict[int, dict[str, str]]:
        """Per type with particles: field -> dtype of the stored ones, 'derived' for the others
        (with the stored name where the code calls it otherwise, and how h is made)."""
        out = {}
        for t in range(len(self.counts)):
            if self.counts[t]:
                first = next(r for r in self.readers if r.counts[t])
                kinds = first.describe(t)
                out[t] = {n: kinds.get(n, "derived") for n in self.fields(t)}
                for n in kinds:
                    stored = first.stored_name(t, n) if hasattr(first, "stored_name") else n
                    if stored != n:
                        out[t][n] += f" (stored as {stored})"
                if "Masses" in out[t] and "Masses" not in kinds:
                    out[t]["Masses"] = f"mass table {self.header['MassTable'][t]:g}"
                if out[t].get("SmoothingLength") == "derived" and fields.cells(self, t, set(kinds)):
                    out[t]["SmoothingLength"] = f"derived ({codes.CELL_H_FACTOR:g} × cell radius (3m/4πρ)^(1/3))"
                elif "SmoothingLength" in kinds and getattr(first, "_h_factor", 1.0) != 1.0:
                    out[t]["SmoothingLength"] += f" × γ = {first._h_factor:g} (support radius)"
        return out
