"""Snapshots in and out: GADGET format 1, format 2 and HDF5 (GADGET-2/3, GADGET-4, SWIFT, AREPO
and IllustrisTNG, GIZMO).

    snap = pipeline.snapshot.open("output/snap_007")    # a file, or the prefix of snap_007.0 ... .N
    snap.code, snap.units, snap.kernel, snap.periodic    # which code wrote it, and its conventions
    snap.header["BoxSize"], snap.header["NumPart_Total"]
    pos = snap.read(0, "Coordinates")                    # all files, concatenated
    h = snap.read(0, "SmoothingLength")                  # kernel support radius, whatever the code
    t = snap.read(0, "Temperature")                      # derived when not stored
    part = snap.read_file(3, 1, "Coordinates")           # one file of a multi-file snapshot
    one = pipeline.snapshot.open("snapdir_099/snap_099.3.hdf5", chunk=True)   # that chunk alone

    pipeline.snapshot.write("out/snap_000", {0: {"Coordinates": x, ...}, 1: {...}},
                            {"BoxSize": 50000.0, "Time": 0.5, ...}, format="gadget2", nfiles=4)

Field names follow the HDF5 convention (blocks.BLOCKS maps GADGET block names to them, and
codes.ALIASES every code's own names). The format, the byte order and the code are detected per
file; docs/formats.md documents the formats, the detection rules and every header quirk handled
here. Every field the stages use is checked as it is read (finite, in range); every problem a
file can provoke is an ``InputError`` naming file, block or dataset and index. The
``pipeline inspect`` command is pipeline/stages/inspect.py.
"""
from __future__ import annotations

import builtins
import contextlib
import functools
import glob
import math
import re
import warnings
from pathlib import Path

import numpy as np

from ..errors import InputError
from . import codes, derived, gadget, hdf5
from .blocks import BLOCKS, GAS, NTYPES, lookup

__all__ = ["open", "write", "Snapshot", "FORMATS"]
FORMATS = ("gadget1", "gadget2", "hdf5")
# Header keys that every file of one snapshot must agree on.
_SHARED_KEYS = ("NumPart_Total", "MassTable", "Time", "BoxSize", "NumFilesPerSnapshot",
                "Omega0", "OmegaLambda", "HubbleParam", "format", "Code")
# Fields the stages use, checked as they are read: (lowest allowed value, whether it may equal it).
CHECKED = {"Coordinates": (None, True), "Velocities": (None, True), "Masses": (0.0, True),
           "SmoothingLength": (0.0, False), "Density": (0.0, True), "InternalEnergy": (0.0, True),
           "Temperature": (0.0, True)}
# What a damaged file can make numpy, h5py or scipy raise; each becomes an InputError (_guard).
_FILE_ERRORS = (OSError, ValueError, TypeError, KeyError, IndexError, AttributeError, RuntimeError,
                OverflowError, UnicodeError, ZeroDivisionError, FloatingPointError, MemoryError, EOFError)


@contextlib.contextmanager
def _guard(where):
    """The one error path: whatever a file's content provokes below leaves as an InputError."""
    try:
        yield
    except InputError:
        raise
    except _FILE_ERRORS as err:
        raise InputError(f"cannot read the snapshot ({type(err).__name__}: {err})", where=str(where)) from None


def _guarded(method):
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with _guard(self.files[0] if self.files else "snapshot"):
            return method(self, *args, **kwargs)
    return wrapper


def _check_header(head: dict, path) -> None:
    """Header values the stages use: finite and in range, named by file and key."""
    def bad(key, message):
        raise InputError(message, where=f"{path}: header {key}", value=head[key])
    for key in ("Time", "Redshift", "BoxSize", "Omega0", "OmegaLambda", "HubbleParam"):
        value = head[key]
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            bad(key, "must be a finite number")
    for key in ("Time", "BoxSize", "Omega0", "OmegaLambda", "HubbleParam"):
        if head[key] < 0:
            bad(key, "must be >= 0")
    if head["Redshift"] <= -1:
        bad("Redshift", "must be > -1")
    if not all(math.isfinite(m) and m >= 0 for m in head["MassTable"]):
        bad("MassTable", "entries must be finite and >= 0")
    if not 0 <= int(head["NumFilesPerSnapshot"]) <= hdf5.MAX_FILES:
        bad("NumFilesPerSnapshot", f"must be 0..{hdf5.MAX_FILES}")
    for key in ("NumPart_ThisFile", "NumPart_Total"):
        if any(n < 0 or n >= 1 << 48 for n in head[key]):
            bad(key, "counts must be 0..2^48")

_MEMBER = re.compile(r"^(?P<stem>.*)\.(?P<i>\d+)(?P<ext>\.hdf5)?$")


def _open_file(path, format1_blocks):
    path = Path(path)
    if not path.is_file():
        raise InputError("snapshot file missing", where=str(path))
    if hdf5.is_hdf5(path):
        return hdf5.HDF5File(path)
    if gadget.detect(path):
        return gadget.GadgetFile(path, format1_blocks)
    with builtins.open(path, "rb") as f:
        head = f.read(8)
    raise InputError("unknown snapshot format: neither HDF5 nor a GADGET record marker of 256 "
                     "(format 1) or 8 (format 2) in either byte order", where=f"{path}: byte 0", value=head)


def _member_names(first: Path, nfiles: int, quiet: bool = False) -> list[Path] | None:
    m = _MEMBER.match(first.name)
    if m is None:
        if quiet:
            return None
        raise InputError(f"the header says the snapshot has {nfiles} files, but the file name does not "
                         f"end in .<i> or .<i>.hdf5, so its siblings cannot be named (open it with chunk=True, "
                         f"CLI --chunk, to read this file alone)", where=str(first))
    return [first.with_name(f"{m['stem']}.{i}{m['ext'] or ''}") for i in range(nfiles)]


def _resolve(path) -> Path:
    """The first file of the snapshot named by ``path`` (a file or a multi-file prefix)."""
    path = Path(path)
    if path.is_dir():   # GADGET's snapdir_007/: the one snapshot inside
        inside = sorted({p for pat in ("*.0", "*.0.hdf5") for p in path.glob(pat)})
        if len(inside) != 1:
            raise InputError(f"a directory must hold exactly one multi-file snapshot (*.0 or *.0.hdf5), "
                             f"found {[p.name for p in inside]}", where=str(path))
        return inside[0]
    base = path.with_name(path.name[:-5]) if path.name.endswith(".hdf5") else path
    candidates = [path, Path(f"{path}.0"), Path(f"{base}.hdf5"), Path(f"{base}.0.hdf5")]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise InputError(f"no snapshot file (tried {', '.join(c.name for c in dict.fromkeys(candidates))})",
                     where=str(path))


def member_files(path) -> list[Path]:
    """The files of the snapshot that ``path`` names, as ``open`` takes it, found by name
    without reading them: ``[path]`` for a file; for a multi-file prefix ``snap_007`` its
    members ``snap_007.0 … .N`` (or ``.0.hdf5 …``) on disk, in index order; [] where none."""
    path = Path(path)
    if path.is_file():
        return [path]
    found = [(int(m["i"]), p) for p in path.parent.glob(glob.escape(path.name) + ".*")
             if (m := _MEMBER.match(p.name)) and m["stem"] == path.name]
    return [p for _, p in sorted(found)]


def snapshot_of(file) -> str:
    """The name ``open`` takes for the snapshot a file belongs to: a member ``snap_007.K``
    (``snap_007.K.hdf5``) of a multi-file snapshot whose ``.0`` exists stands for its prefix
    ``snap_007``; any other file for itself."""
    m = _MEMBER.match(Path(file).name)
    if m and Path(file).with_name(f"{m['stem']}.0{m['ext'] or ''}").exists():
        return str(Path(file).with_name(m["stem"]))
    return str(file)


def open(path, box: float | None = None, format1_blocks=None, n_ngb: float = derived.N_NGB,  # noqa: A001
         ionisation: str = "ionised", chunk: bool = False) -> "Snapshot":
    """Open a snapshot: a file, or the prefix of a multi-file snapshot (``snap_007`` names
    ``snap_007.0 … snap_007.N-1`` or ``snap_007.0.hdf5 …``). Any member file names the whole
    snapshot. ``box`` overrides (or supplies, when the header has 0) the periodic box size;
    ``format1_blocks`` is the block order of format-1 files (default blocks.DEFAULT_FORMAT1_ORDER);
    ``n_ngb`` the neighbour number of derived smoothing lengths; ``ionisation`` ("ionised" or
    "neutral") the state assumed for Temperature when there is no ElectronAbundance.
    ``chunk``: read the named file alone even if it is one of several (``header["Chunk"]``
    then says which, ``header["NumPart_Total_Snapshot"]`` holds the header's totals).
    A file whose header names siblings that do not exist, but which itself holds every particle
    its ``NumPart_Total`` counts (such as ../shared/data/arepo_auriga_cosmo.hdf5), is read alone
    too, with a warning: nothing is missing."""
    with _guard(path):
        first = _open_file(_resolve(path), format1_blocks)
        _check_header(first.header, first.path)
        nfiles = max(1, int(first.header["NumFilesPerSnapshot"]))
        if nfiles == 1 or chunk:
            return Snapshot([first], box=box, n_ngb=n_ngb, ionisation=ionisation, chunk=nfiles > 1)
        whole = any(first.header["NumPart_Total"]) and \
            list(first.header["NumPart_ThisFile"]) == list(first.header["NumPart_Total"])
        names = _member_names(first.path, nfiles, quiet=whole)
        if whole and (names is None or not all(n.is_file() for n in names)):
            warnings.warn(f"{first.path}: the header says {nfiles} files, but this one holds every particle "
                          "NumPart_Total counts and its siblings are absent: read alone", stacklevel=2)
            return Snapshot([first], box=box, n_ngb=n_ngb, ionisation=ionisation, chunk=True)
        readers = [first if name == first.path else _open_file(name, format1_blocks) for name in names]
        for r in readers[1:]:
            _check_header(r.header, r.path)
        return Snapshot(readers, box=box, n_ngb=n_ngb, ionisation=ionisation)


class Snapshot:
    """One snapshot: its files' readers, a merged header and field access (stored or derived)."""

    def __init__(self, readers, box=None, n_ngb=derived.N_NGB, ionisation="ionised", chunk=False):
        self._readers = list(readers)
        self.files = [r.path for r in self._readers]
        self.n_ngb = n_ngb
        self.ionisation = ionisation
        self.file_headers = [r.header for r in self._readers]
        first = self._readers[0]
        #: which code wrote the snapshot ("gadget", "swift", "arepo", "gizmo") and the evidence
        self.code, self.code_evidence = first.code, first.code_evidence
        #: cgs values of the file's length, mass, velocity and time units; ``source``; ``little_h``
        self.units = dict(first.units)
        #: the simulation's SPH kernel (a name of codes.KERNELS) and where that came from
        self.kernel, self.kernel_source = first.kernel, first.kernel_source
        self.header = self._merge_headers(chunk)
        self.counts = list(self.header["NumPart_Total"])
        # start of each file's particles of each type within the concatenated arrays
        per_file = np.array([h["NumPart_ThisFile"] for h in self.file_headers], dtype=np.int64)
        self._offsets = np.vstack([np.zeros(per_file.shape[1], np.int64), np.cumsum(per_file, axis=0)])
        self._cache: dict = {}
        self._set_box(box)
        stated, self.periodic_source = first.periodic, first.periodic_source
        if self.header["BoxSize_source"] == "argument":
            stated, self.periodic_source = True, "box argument"
        #: whether the box is periodic (renderers wrap kernels at its faces only then)
        self.periodic = bool(self.header["BoxSize"] > 0 and (stated is None or stated))
        if stated is None and self.header["BoxSize_source"] != "header":
            self.periodic_source = f"BoxSize ({self.header['BoxSize_source']})"
        self.header.update(periodic=self.periodic, kernel=self.kernel)

    def field_units(self, ptype: int, name: str) -> dict:
        """The unit attributes a file stores with a dataset (SWIFT: conversion factors to cgs and
        the exponents of U_L, U_M, U_t, a and h); {} where the file has none."""
        return dict(self._readers[0].field_units.get((self._check_type(ptype), self._name(name)), {}))

    def length_unit_cm(self, physical: bool = True) -> float:
        """One length unit of the coordinates in cm: physical (× a for comoving coordinates of a
        cosmological run, ÷ h where the units carry 1/h) or, ``physical=False``, as the unit
        system states it. For a scale bar."""
        cm = self.units["length_cm"]
        if not physical:
            return cm
        if self.header.get("Cosmological") or (self.code == "gadget" and self.header["OmegaLambda"] > 0):
            cm *= self.header["Time"] if self.header["Time"] > 0 else 1.0
        if self.units.get("little_h") and self.header["HubbleParam"] > 0:
            cm /= self.header["HubbleParam"]
        return cm

    # -- header ---------------------------------------------------------------------------
    def _merge_headers(self, chunk=False) -> dict:
        head = dict(self.file_headers[0])
        nfiles = len(self._readers)
        if head["NumFilesPerSnapshot"] == 0:   # real ICs write 0: one file
            head["NumFilesPerSnapshot"] = 1
        if chunk:   # one file of several: what read() returns is this file's; the header's totals kept
            m = _MEMBER.match(self.files[0].name)
            head["Chunk"] = {"file": int(m["i"]) if m else None, "of": head["NumFilesPerSnapshot"],
                             "complete": list(head["NumPart_ThisFile"]) == list(head["NumPart_Total"])}
            head["NumPart_Total_Snapshot"] = list(head["NumPart_Total"])
            head["NumFilesPerSnapshot_Snapshot"] = head["NumFilesPerSnapshot"]
            head["NumPart_Total"] = list(head["NumPart_ThisFile"])
            head["NumPart_Total_HighWord"] = [x >> 32 for x in head["NumPart_Total"]]
            head["NumFilesPerSnapshot"] = 1
        summed = [sum(h["NumPart_ThisFile"][t] for h in self.file_headers) for t in range(len(head["MassTable"]))]
        if not any(head["NumPart_Total"]) and any(summed):   # ICs with npartTotal 0: count npart
            head["NumPart_Total"] = summed
            head["NumPart_Total_HighWord"] = [x >> 32 for x in summed]
        for i, h in enumerate(self.file_headers[1:], start=1):
            for key in _SHARED_KEYS:
                mine = h[key] if key != "NumFilesPerSnapshot" else max(1, h[key])
                if key == "NumPart_Total" and not any(h[key]):
                    continue
                if mine != head[key]:
                    raise InputError(f"header {key} = {mine} disagrees with {head[key]} in {self.files[0]}",
                                     where=f"{self.files[i]}: header {key}")
        if head["NumFilesPerSnapshot"] != nfiles:
            raise InputError(f"header says {head['NumFilesPerSnapshot']} files, {nfiles} opened",
                             where=f"{self.files[0]}: header NumFilesPerSnapshot")
        if summed != list(head["NumPart_Total"]):
            raise InputError(f"NumPart_ThisFile summed over the {nfiles} file(s) is {summed}, but the header "
                             f"NumPart_Total is {head['NumPart_Total']}",
                             where=f"{self.files[0]}: header NumPart_Total")
        head["NumPart_ThisFile"] = list(self.file_headers[0]["NumPart_ThisFile"])
        return head

    def _set_box(self, box):
        stored = float(self.header["BoxSize"])
        if box is not None and not (isinstance(box, (int, float, np.floating, np.integer))
                                    and math.isfinite(box) and box > 0):
            raise InputError("box must be a finite length > 0", where="box", value=box)
        if box is not None:
            if stored and not np.isclose(stored, box):
                warnings.warn(f"{self.files[0]}: box={box} overrides the header BoxSize {stored}", stacklevel=4)
            self.header["BoxSize"], source = float(box), "argument"
        elif stored > 0:
            source = "header"
        else:
            self.header["BoxSize"], source = self._infer_box(), "inferred"
            what = (f"inferred {self.header['BoxSize']:g} from the particle coordinates" if self.header["BoxSize"]
                    else "coordinates not all in [0, L): treated as not periodic")
            warnings.warn(f"{self.files[0]}: header BoxSize is 0; {what} (pass box= to set it)", stacklevel=4)
        self.header["BoxSize_source"] = source

    def _infer_box(self) -> float:
        """The smallest 'round' length (1, 1.25, 1.5, 2, 2.5, 3, 4, 5, 6, 8 × 10^k) ≥ every
        coordinate of the first file; 0 (not periodic) when a coordinate is negative or there
        are no particles. One file is enough for a guess and keeps open() cheap."""
        lo, hi = np.inf, 0.0
        for t in range(len(self.counts)):
            if self._readers[0].counts[t]:
                x = self.read_file(0, t, "Coordinates")
                lo, hi = min(lo, float(x.min())), max(hi, float(x.max()))
        if not hi > 0 or lo < 0:
            return 0.0
        exp = 10.0 ** np.floor(np.log10(hi))
        return float(next(m * exp for m in (1, 1.25, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10) if m * exp >= hi))

    # -- fields ---------------------------------------------------------------------------
    def _stored(self, ptype):
        """Fields stored for ``ptype`` in every file that has particles of that type; a field
        that some of those files store and others lack is an error, not something to derive."""
        files = [r for r in self._readers if r.counts[ptype]]
        sets = [set(r.describe(ptype)) for r in files]
        if not sets:
            return set()
        common = set.intersection(*sets)
        for name in set.union(*sets) - common:
            lacking = next(r for r, fields in zip(files, sets) if name not in fields)
            raise InputError(f"{name} of PartType{ptype} is stored in some files of the snapshot but not in "
                             "this one", where=f"{lacking.path}: PartType{ptype}/{name}")
        return common

    @_guarded
    def fields(self, ptype: int) -> list[str]:
        """Names ``read(ptype, ...)`` accepts: stored ones, then derivable ones (none for a type
        without particles, for which every ``read`` returns an empty array)."""
        ptype = self._check_type(ptype)
        if not self.counts[ptype]:
            return []
        stored = self._stored(ptype)
        out = sorted(stored, key=_field_order)
        can = self._derivable(ptype, stored)
        return out + [n for n in ("Masses", "Temperature", "SmoothingLength", "Density")
                      if n in can and n not in stored]

    def _derivable(self, ptype, stored) -> set:
        can = set()
        if "Masses" in stored or self.header["MassTable"][ptype] > 0:
            can.add("Masses")
        if ptype == GAS and "InternalEnergy" in stored:
            can.add("Temperature")
        if "Coordinates" in stored and "Masses" in can:
            can.update(("SmoothingLength", "Density"))
        return can

    def _cells(self, ptype, stored) -> bool:
        """AREPO gas cells: h from the cell volume (codes.cell_smoothing_length), not neighbours."""
        return self.code == "arepo" and ptype == GAS and ("Volume" in stored or "Density" in stored)

    def _check(self, reader, ptype, name, arr, start=0):
        """A checked field (CHECKED) read from ``reader``: finite and in range, or an InputError
        naming the file, the block (GADGET) or dataset (HDF5) and the particle's index there.
        ``start``: index of ``arr[0]`` within that file's particles of ``ptype``."""
        if name not in CHECKED or arr.dtype.kind != "f" or not arr.size:
            return arr
        low, equal = CHECKED[name]
        flat = arr.reshape(len(arr), -1)
        with np.errstate(invalid="ignore"):
            good = np.isfinite(flat).all(axis=1)
            if low is not None:
                good &= ((flat >= low) if equal else (flat > low)).all(axis=1)
        box = self.header["BoxSize"] if name == "Coordinates" and getattr(self, "periodic", False) and \
            self.header["BoxSize_source"] == "header" else 0
        if box and good.all():   # a file's periodic box holds its particles (GADGET wraps them into [0, L))
            with np.errstate(invalid="ignore"):
                inside = ((flat >= -box) & (flat <= 2 * box)).all(axis=1)
            if not inside.all():
                i = int(np.argmin(inside))
                raise InputError(f"Coordinates of PartType{ptype} lie far outside the periodic box of side "
                                 f"{box:g} (allowed: [-L, 2L]); is BoxSize wrong?",
                                 where=f"{reader.path}: {self._place(reader, ptype, name)}[{start + i}]",
                                 value=flat[i].tolist())
        if good.all():
            return arr
        i = int(np.argmin(good))
        need = "finite" if low is None else f"finite and {'>=' if equal else '>'} {low:g}"
        raise InputError(f"{name} of PartType{ptype} must be {need}",
                         where=f"{reader.path}: {self._place(reader, ptype, name)}[{start + i}]",
                         value=flat[i].tolist() if flat.shape[1] > 1 else float(flat[i, 0]))

    @staticmethod
    def _place(reader, ptype, name) -> str:
        """A field's place in a file: GADGET block tag or HDF5 dataset path."""
        block = lookup(name)
        if getattr(reader, "format", "") != "hdf5" and block:
            return f"block {block.tag}"
        return f"/PartType{ptype}/{reader.stored_name(ptype, name) if hasattr(reader, 'stored_name') else name}"

    @_guarded
    def read(self, ptype: int, name: str) -> np.ndarray:
        """The ``name`` array of type ``ptype`` over all files (stored or derived). Fields the
        stages use (CHECKED) are checked: finite and in range."""
        ptype, name = self._check_type(ptype), self._name(name)
        if name not in self._stored(ptype):
            return self._derive(ptype, name, None)
        files = [r for r in self._readers if r.counts[ptype]]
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

    @_guarded
    def read_file(self, i: int, ptype: int, name: str) -> np.ndarray:
        """The ``name`` array of type ``ptype`` in file ``i`` only. Stored fields, Masses and
        Temperature need that file alone; a derived SmoothingLength/Density needs neighbours from
        every file, so it is computed for the whole snapshot once and sliced."""
        ptype, name = self._check_type(ptype), self._name(name)
        if not 0 <= i < len(self._readers):
            raise InputError(f"file index out of range 0..{len(self._readers) - 1}", where="file", value=i)
        reader = self._readers[i]
        if not reader.counts[ptype]:
            return self._empty(ptype, name)
        data = reader.read(ptype, name)
        return self._check(reader, ptype, name, data) if data is not None else self._derive(ptype, name, i)

    @staticmethod
    def _name(name: str) -> str:
        """Pipeline name of a field; GADGET block tags (``"HSML"``, ``"BHMASS"``) and each code's
        own names (``"SmoothingLengths"``, ``"GFM_Metallicity"``: codes.ALIASES) are accepted too."""
        if not isinstance(name, str):
            raise InputError("a field name must be a string", where="name", value=name)
        block = lookup(name) if name.strip().upper() == name.strip() else None
        return block.name if block else codes.ALIASES.get(name, name)

    def _check_type(self, ptype):
        if not isinstance(ptype, (int, np.integer)) or not 0 <= ptype < len(self.counts):
            raise InputError(f"particle type must be 0..{len(self.counts) - 1}", where="ptype", value=ptype)
        return int(ptype)

    def _empty(self, ptype, name):
        block = lookup(name)
        comps = block.comps if block else 1
        dtype = np.uint32 if block is not None and block.kind == "u" else np.float32
        return np.zeros((0, comps) if comps > 1 else (0,), dtype)

    def _derive(self, ptype, name, i):
        """A field not stored: from the mass table or computed (pipeline.snapshot.derived).
        ``i``: for file ``i`` only (None: the whole snapshot)."""
        stored = self._stored(ptype) if i is None else set(self._readers[i].describe(ptype))
        if not self.counts[ptype]:
            return self._empty(ptype, name)
        if name not in self._derivable(ptype, stored):
            raise InputError(f"PartType{ptype} has no {name}: stored {sorted(stored)}, derivable "
                             f"{sorted(self._derivable(ptype, stored))}",
                             where=f"{self.files[i or 0]}: PartType{ptype}/{name}")
        get = (lambda n: self.read(ptype, n)) if i is None else (lambda n: self.read_file(i, ptype, n))
        if name == "Masses":
            n = self.counts[ptype] if i is None else self._readers[i].counts[ptype]
            return np.full(n, self.header["MassTable"][ptype], dtype=np.float64)
        if name == "Temperature":
            ne = get("ElectronAbundance") if "ElectronAbundance" in stored else None
            u = self._internal_energy(get)
            a_exp = self.field_units(ptype, "InternalEnergy").get("a-scale exponent", 0)
            if a_exp and self.header.get("Cosmological") and self.header["Time"] > 0:
                u = u * self.header["Time"] ** float(a_exp)   # SWIFT: comoving u -> physical
            return derived.temperature(u, ne, self.ionisation, unit_velocity=self.units["velocity_cm_s"])
        whole = self._whole(ptype, name, stored if i is None else self._stored(ptype))
        if i is None:
            return whole
        return whole[self._offsets[i, ptype]:self._offsets[i + 1, ptype]]

    def _internal_energy(self, get):
        u = get("InternalEnergy")
        if self.header.get("Flag_Entropy_ICs"):
            raise InputError("the U block holds entropy, not internal energy (Flag_Entropy_ICs set); "
                             "Temperature needs u", where=f"{self.files[0]}: header Flag_Entropy_ICs")
        return u

    def _whole(self, ptype, name, stored):
        """SmoothingLength / Density of all particles of ``ptype`` (computed once, cached)."""
        key = (ptype, name)
        if key in self._cache:
            return self._cache[key]
        if name == "SmoothingLength" and self._cells(ptype, stored):
            self._cache[key] = value = self._cell_h(ptype, stored)
            return value
        pos, mass = self.read(ptype, "Coordinates"), self.read(ptype, "Masses")
        box = self.header["BoxSize"] if self.periodic else None
        try:
            if name == "SmoothingLength":
                value = derived.smoothing_length(pos, mass, box, self.n_ngb)
            elif "SmoothingLength" in stored:
                value = derived.density(pos, mass, self.read(ptype, "SmoothingLength"), box)
            else:
                value = derived.density_from_h(mass, self._whole(ptype, "SmoothingLength", stored), self.n_ngb)
        except InputError as err:   # name the snapshot: index i counts over all its files
            if str(self.files[0]) in (err.where or ""):
                raise                # already named (Density from a derived SmoothingLength)
            raise InputError(f"cannot derive {name}: {err.message}", value=err.value,
                             where=f"{self.files[0]}: PartType{ptype} {err.where}") from None
        self._cache[key] = value
        return value

    def _cell_h(self, ptype, stored):
        mass = self.read(ptype, "Masses")
        if "Volume" in stored:
            volume = self.read(ptype, "Volume")
            bad = ~(np.isfinite(volume) & (volume > 0))
            what = "Volume"
        else:
            density = self.read(ptype, "Density")
            bad = ~(density > 0)
            what, volume = "Density", None
        if bad.any() or not np.all(mass > 0):
            i = int(np.argmax(bad)) if bad.any() else int(np.argmin(mass > 0))
            what = what if bad.any() else "Masses"
            raise InputError(f"an AREPO cell's h needs Masses and {what} > 0 (its volume m/rho)",
                             where=f"{self.files[0]}: PartType{ptype}/{what}[{i}]")
        return codes.cell_smoothing_length(mass, None if volume is not None else density, volume)

    def unidentified(self) -> list[tuple]:
        """(file, tag, bytes) of GADGET records this package cannot name (format-2 blocks of
        unknown name, format-1 records beyond the block order): walked and checked, never read."""
        return [(r.path, e.tag, e.length) for r in self._readers if hasattr(r, "index")
                for e in r.index().values() if e.dtype is None]

    @_guarded
    def describe(self) -> dict[int, dict[str, str]]:
        """Per type with particles: field -> dtype of the stored ones, 'derived' for the others
        (with the stored name where the code calls it otherwise, and how h is made)."""
        out = {}
        for t in range(len(self.counts)):
            if self.counts[t]:
                first = next(r for r in self._readers if r.counts[t])
                kinds = first.describe(t)
                out[t] = {n: kinds.get(n, "derived") for n in self.fields(t)}
                for n in kinds:
                    stored = first.stored_name(t, n) if hasattr(first, "stored_name") else n
                    if stored != n:
                        out[t][n] += f" (stored as {stored})"
                if "Masses" in out[t] and "Masses" not in kinds:
                    out[t]["Masses"] = f"mass table {self.header['MassTable'][t]:g}"
                if out[t].get("SmoothingLength") == "derived" and self._cells(t, set(kinds)):
                    out[t]["SmoothingLength"] = f"derived ({codes.CELL_H_FACTOR:g} × cell radius (3m/4πρ)^(1/3))"
                elif "SmoothingLength" in kinds and getattr(first, "_h_factor", 1.0) != 1.0:
                    out[t]["SmoothingLength"] += f" × γ = {first._h_factor:g} (support radius)"
        return out


def _field_order(name):
    """Stored fields listed in block-table order, unknown ones after, by name."""
    names = [b.name for b in BLOCKS]
    return (0, names.index(name), "") if name in names else (1, 0, name)


# -- writing ------------------------------------------------------------------------------------
def file_names(path, format: str, nfiles: int) -> list[Path]:  # noqa: A002
    """The files ``write`` creates: ``path`` or ``path.0 … path.N-1``; HDF5 adds ``.hdf5``."""
    path = Path(path)
    if format == "hdf5":
        base = path.with_name(path.name[:-5]) if path.name.endswith(".hdf5") else path
        return [Path(f"{base}.hdf5")] if nfiles == 1 else [Path(f"{base}.{i}.hdf5") for i in range(nfiles)]
    return [path] if nfiles == 1 else [Path(f"{path}.{i}") for i in range(nfiles)]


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
    if format not in FORMATS:
        raise InputError(f"format must be one of {FORMATS}", where="format", value=format)
    if byteorder not in ("<", ">"):
        raise InputError("byteorder must be '<' or '>'", where="byteorder", value=byteorder)
    if hdf5_layout not in ("gadget3", "gadget4"):
        raise InputError("hdf5_layout must be 'gadget3' or 'gadget4'", where="hdf5_layout", value=hdf5_layout)
    if not isinstance(nfiles, (int, np.integer)) or nfiles < 1:
        raise InputError("nfiles must be an integer >= 1", where="nfiles", value=nfiles)
    particles = _checked_particles(particles, header)
    counts = [len(particles[t]["Coordinates"]) if t in particles else 0 for t in range(NTYPES)]
    head = _full_header(header, counts, nfiles, double)
    names = file_names(path, format, nfiles)
    cuts = [np.linspace(0, n, nfiles + 1).round().astype(np.int64) for n in counts]
    for i in reversed(range(nfiles)):
        part = {t: {k: np.asarray(v)[cuts[t][i]:cuts[t][i + 1]] for k, v in fields.items()}
                for t, fields in particles.items()}
        if format == "hdf5":
            hdf5.write_file(names[i], part, head, hdf5_layout, byteorder, double, ids64)
        else:
            gadget.write_file(names[i], part, head, format, byteorder, double, ids64, format1_blocks)
    return names


def _checked_particles(particles, header):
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


def _full_header(header, counts, nfiles, double):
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
