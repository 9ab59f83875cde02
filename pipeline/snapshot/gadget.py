"""GADGET binary snapshots, format 1 (unnamed blocks) and format 2 (``BLOCK`` name records).

A file is a sequence of Fortran records ``<int32 n> n bytes <int32 n>``. The first record is the
256-byte header (format 2: preceded by an 8-byte name record ``"HEAD" <int32 264>``); its leading
marker (256 or 8, read in either byte order) fixes the byte order and the format. Each data block
stores, type after type, the particles of the types that carry it (``blocks.types_with_block``).

Records longer than 2^32 bytes overflow GADGET's int32 marker, which then holds the length
mod 2^32: the reader computes each known block's length from the particle counts (float32 or
float64, uint32 or uint64 IDs) and accepts the record when it agrees with the marker mod 2^32;
it then skips by the computed length. Nothing but the header is read when a file is opened; the
block index (offset, dtype, types) is built on the first ``read`` by walking the markers, and a
read touches only the bytes of the requested type in the requested block.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError
from . import codes
from .cosmology import Cosmology
from .blocks import (BLOCKS, DEFAULT_FORMAT1_ORDER, FIT, GAS, NTYPES, OPTIONAL, Block, lookup,
                     parse_order, types_with_block)

HEADER_BYTES = 256
_HEADER = np.dtype([
    ("npart", "i4", 6), ("mass", "f8", 6), ("time", "f8"), ("redshift", "f8"),
    ("flag_sfr", "i4"), ("flag_feedback", "i4"), ("npartTotal", "u4", 6),
    ("flag_cooling", "i4"), ("num_files", "i4"), ("BoxSize", "f8"), ("Omega0", "f8"),
    ("OmegaLambda", "f8"), ("HubbleParam", "f8"), ("flag_stellarage", "i4"),
    ("flag_metals", "i4"), ("npartTotalHighWord", "u4", 6), ("flag_entropy_instead_u", "i4"),
    ("flag_doubleprecision", "i4"), ("fill", "V56")])
assert _HEADER.itemsize == HEADER_BYTES
# GADGET header field -> HDF5-convention header key (scalars).
_SCALARS = {"time": "Time", "redshift": "Redshift", "BoxSize": "BoxSize", "Omega0": "Omega0",
            "OmegaLambda": "OmegaLambda", "HubbleParam": "HubbleParam", "num_files": "NumFilesPerSnapshot",
            "flag_sfr": "Flag_Sfr", "flag_feedback": "Flag_Feedback", "flag_cooling": "Flag_Cooling",
            "flag_stellarage": "Flag_StellarAge", "flag_metals": "Flag_Metals",
            "flag_entropy_instead_u": "Flag_Entropy_ICs", "flag_doubleprecision": "Flag_DoublePrecision"}
_MOD = 1 << 32
# pipeline.snapshot.write records the file's size in the header's unused fill bytes (GADGET
# ignores them): this stamp, then the size as uint64 in the header's byte order. A stamped file of
# another size was cut (or grown) after writing: refused even where its format lets a file end.
_STAMP = b"gaepsi\0\0"


@dataclass(frozen=True)
class Entry:
    """Where one block lies in one file."""
    tag: str
    offset: int               # byte offset of the first data byte
    length: int               # data bytes (may exceed 2^32)
    dtype: np.dtype | None    # element dtype in file byte order (None: unknown block)
    comps: int
    types: tuple              # particle types stored, in order


def detect(path) -> tuple[str, str] | None:
    """``("gadget1"|"gadget2", byteorder)`` from the first record marker, or None."""
    with open(path, "rb") as f:
        return detect_bytes(f.read(4))


def detect_bytes(head: bytes) -> tuple[str, str] | None:
    """``detect`` from a file's first bytes (at least 4)."""
    if len(head) < 4:
        return None
    head = head[:4]
    for bo, order in (("<", "little"), (">", "big")):
        marker = int.from_bytes(head, order)
        if marker == HEADER_BYTES:
            return "gadget1", bo
        if marker == 8:
            return "gadget2", bo
    return None


class GadgetFile:
    """One file of a GADGET format-1/2 snapshot: header at open, blocks indexed on demand."""

    def __init__(self, path, format1_blocks=None):
        self.path = Path(path)
        self.size = os.path.getsize(self.path)
        found = detect(self.path)
        if found is None:
            raise InputError("not a GADGET file: the first record marker is neither 256 (format 1) "
                             "nor 8 (format 2) in either byte order", where=f"{self.path}: byte 0")
        self.format, self.byteorder = found
        self.order = tuple(_order(format1_blocks))
        self.user_order = format1_blocks is not None   # a user-given order is positional throughout
        with open(self.path, "rb") as f:
            pos = 0
            if self.format == "gadget2":
                tag, pos = self._name_record(f, pos)
                if tag != "HEAD":
                    raise InputError(f"format-2 file must start with a HEAD block, found {tag!r}",
                                     where=f"{self.path}: byte 0")
            raw, pos = self._record(f, pos, "HEAD", HEADER_BYTES)
        self.raw = np.frombuffer(raw, _HEADER.newbyteorder(self.byteorder))[0]
        self.data_start = pos
        self.header = self._header()
        self.counts = list(self.header["NumPart_ThisFile"])
        self._index: dict[str, Entry] | None = None
        # GADGET binary files record no code, units, kernel or periodicity (docs/formats.md)
        self.code, self.code_evidence = "gadget", f"GADGET {self.format[-1]} record markers"
        self.clock, self.cosmology = self._clock()
        self.units, self.field_units = codes.gadget_units(codes.little_h("gadget", self.clock["cosmological"])), {}
        self.kernel, self.kernel_source = "cubic", "GADGET default"
        self.periodic, self.periodic_source = None, "BoxSize"

    # -- header ---------------------------------------------------------------------------
    def _header(self) -> dict:
        r = self.raw
        high = [int(x) for x in r["npartTotalHighWord"]]
        total = [int(lo) + (hi << 32) for lo, hi in zip(r["npartTotal"], high)]
        head = {"NumPart_ThisFile": [int(x) for x in r["npart"]], "NumPart_Total": total,
                "NumPart_Total_HighWord": high, "MassTable": [float(x) for x in r["mass"]]}
        for key, name in _SCALARS.items():
            head[name] = r[key].item()
        comoving, _ = codes.gadget_comoving(head["Time"], head["Redshift"], head["Omega0"], head["OmegaLambda"])
        head.update(format=self.format, byteorder=self.byteorder, Code="gadget", Time_source="header",
                    Cosmological=comoving)
        if any(n < 0 for n in head["NumPart_ThisFile"]):
            raise InputError("negative particle count in the header", where=f"{self.path}: HEAD npart",
                             value=head["NumPart_ThisFile"])
        return head

    def _clock(self):
        """Scale factor, redshift, time and cosmology as GADGET-2's write_header states them (io.c:
        ``header.time = All.Time``, the scale factor in comoving runs; ``header.redshift`` 1/a - 1
        there, 0 otherwise; Omega0, OmegaLambda, HubbleParam from the parameter file)."""
        h = self.header
        comoving, why = codes.gadget_comoving(h["Time"], h["Redshift"], h["Omega0"], h["OmegaLambda"])
        clock = {"a": h["Time"] if comoving else 1.0, "z": h["Redshift"] if comoving else 0.0,
                 "time": None if comoving else h["Time"], "time_source": "header time",
                 "cosmological": comoving, "cosmological_source": why,
                 "a_source": "header time" if comoving else "not comoving: a = 1"}
        return clock, Cosmology(Omega_m=h["Omega0"], Omega_Lambda=h["OmegaLambda"], h=h["HubbleParam"],
                                source="header Omega0, OmegaLambda, HubbleParam")

    # -- records ----------------------------------------------------------------------------
    def _marker(self, f, pos, tag) -> int:
        if pos + 4 > self.size:
            raise InputError(f"file truncated: record marker of block {tag} needs bytes {pos}..{pos + 4} "
                             f"but the file has {self.size}", where=f"{self.path}: block {tag} at byte {pos}")
        f.seek(pos)
        raw = f.read(4)
        if len(raw) < 4:
            raise InputError("file truncated (it shrank after it was opened)",
                             where=f"{self.path}: block {tag} at byte {pos}")
        return int(np.frombuffer(raw, self.byteorder + "u4")[0])

    def _close(self, f, pos, marker, length, tag) -> int:
        """Check the trailing marker of a record of ``length`` data bytes starting at ``pos``."""
        end = pos + 4 + length
        if end + 4 > self.size:
            raise InputError(f"file truncated: block {tag} of {length} bytes ends at byte {end + 4} "
                             f"but the file has {self.size}", where=f"{self.path}: block {tag} at byte {pos}")
        trailer = self._marker(f, end, tag)
        if trailer != marker:
            raise InputError(f"record markers disagree ({marker} at byte {pos}, {trailer} at byte {end})",
                             where=f"{self.path}: block {tag} at byte {pos}")
        return end + 4

    def _record(self, f, pos, tag, length):
        marker = self._marker(f, pos, tag)
        if marker != length:
            raise InputError(f"record length {marker} bytes, expected {length}",
                             where=f"{self.path}: block {tag} at byte {pos}")
        end = self._close(f, pos, marker, length, tag)
        f.seek(pos + 4)
        return f.read(length), end

    def _name_record(self, f, pos):
        marker = self._marker(f, pos, "name")
        if marker != 8:
            raise InputError(f"format 2: expected an 8-byte block-name record, found a marker of {marker}",
                             where=f"{self.path}: block name at byte {pos}")
        end = self._close(f, pos, marker, 8, "name")
        f.seek(pos + 4)
        raw = f.read(4)
        try:
            tag = raw.decode("ascii").strip(" \0")
        except UnicodeDecodeError:
            raise InputError(f"format 2: block name {raw!r} is not ASCII",
                             where=f"{self.path}: block name at byte {pos}") from None
        return tag, end

    # -- block index ----------------------------------------------------------------------------
    def index(self) -> dict[str, Entry]:
        """Tag -> Entry for every block of the file (built once, by walking the record markers)."""
        if self._index is None:
            self.size = os.path.getsize(self.path)
            with open(self.path, "rb") as f:
                self._index = self._walk_format2(f) if self.format == "gadget2" else self._walk_format1(f)
        return self._index

    def _sizes(self, block: Block, types):
        """Candidate (length, dtype, comps) of a known block holding ``types``."""
        n = sum(self.counts[t] for t in types)
        kinds = ("u4", "u8") if block.kind == "u" else ("f4", "f8")
        for kind in kinds:
            yield n * block.comps * int(kind[1]), np.dtype(self.byteorder + kind), block.comps

    def _match(self, f, pos, block: Block, type_sets, strict: bool = True):
        """Length and layout of the record at ``pos`` for a known block, checked against the
        counts (``strict=False``: (None, marker) where they disagree, instead of an InputError)."""
        marker = self._marker(f, pos, block.tag)
        expected = []
        for types in type_sets:
            for length, dtype, comps in self._sizes(block, types):
                if length % _MOD == marker and (length or marker == 0):
                    return Entry(block.tag, pos + 4, length, dtype, comps, tuple(types)), marker
                expected.append(f"{length} ({dtype.str[1:]}, types {list(types)})")
        if not strict:
            return None, marker
        hint = (f"; format 1 identifies blocks by their order ({' '.join(self.order)}): pass "
                "format1_blocks if this file was written with another" if self.format == "gadget1" else "")
        raise InputError(f"block size {marker} bytes does not match the header counts "
                         f"{self.counts}: expected {' or '.join(expected)}{hint}",
                         where=f"{self.path}: block {block.tag} at byte {pos}")

    def _type_sets(self, block: Block):
        sets = [types_with_block(block, self.counts, self.header["MassTable"])]
        if block.tag == "MASS":  # some writers store MASS for every type, mass table or not
            sets.append([t for t in range(NTYPES) if self.counts[t] > 0])
        return sets

    def _walk_format1(self, f) -> dict[str, Entry]:
        index, pos, stopped = {}, self.data_start, False
        for tag in self.order:
            block = lookup(tag)
            types = types_with_block(block, self.counts, self.header["MassTable"])
            if not types:
                continue  # GADGET writes no block that no particle of this file carries
            while pos + 8 <= self.size and self._marker(f, pos, block.tag) == 0:
                pos = self._close(f, pos, 0, 0, block.tag)   # an empty record (some IC writers' empty MASS)
            if pos == self.size:
                break  # the file ends here: _check_complete says whether it may
            optional = not self.user_order and block.tag in OPTIONAL
            entry, marker = self._match(f, pos, block, [types], strict=not optional)
            why = self._misfit(entry, block, marker) if optional else None
            if why:   # a guess would be garbage: this record and the ones after it stay unnamed
                warnings.warn(f"{self.path}: the format-1 record at byte {pos} is not named {block.tag} "
                              f"({block.name}): {why}; it and the records after it are left unnamed "
                              "(name them with format1_blocks, CLI --format1-blocks, config format1_blocks)",
                              stacklevel=4)
                stopped = True
                break
            pos = self._close(f, pos, marker, entry.length, block.tag)
            index[block.tag] = entry
        extra = 0
        while pos < self.size:  # records beyond the configured order: walked, kept as unnamed
            tag = f"#{len(index) + 1}"
            marker = self._marker(f, pos, tag)
            end = self._close(f, pos, marker, marker, tag)
            index[tag] = Entry(tag, pos + 4, marker, None, 0, ())
            pos, extra = end, extra + 1
        if extra and not stopped:
            warnings.warn(f"{self.path}: {extra} record(s) after the format-1 block order "
                          f"{' '.join(self.order)} are not identified (pass format1_blocks)", stacklevel=3)
        self._check_complete(index)
        return index

    def _misfit(self, entry, block, marker) -> str | None:
        """Why the record (``entry``: its size fits, None: it does not) is not ``block``: None
        where its size fits the counts and every value lies in ``FIT[block.tag]``."""
        if entry is None:
            return f"its {marker} bytes are not the size of {block.tag} for the counts {self.counts}"
        low, high = FIT[block.tag]
        n = entry.length // entry.dtype.itemsize
        values = np.memmap(self.path, dtype=entry.dtype, mode="r", offset=entry.offset, shape=(n,))
        step = 1 << 22
        for start in range(0, n, step):
            chunk = np.asarray(values[start:start + step], np.float64)
            with np.errstate(invalid="ignore"):
                bad = ~(np.isfinite(chunk) & (chunk >= low) & (chunk <= high))
            if bad.any():
                i = start + int(np.argmax(bad))
                return (f"its value {float(values[i]):g} (entry {i}) lies outside [{low:g}, {high:g}], "
                        f"the range of {block.name}")
        return None

    def _check_complete(self, index) -> None:
        """A GADGET file may end early only where the format allows: initial conditions end
        after POS VEL ID [MASS] U, an N-body file after POS VEL ID. Format 1 names no blocks, so a file cut exactly at a record
        boundary looks complete; refused here: no POS (format 2 cut after its header), no MASS
        for a type whose mass-table entry is 0, gas without U (format 1: U is in every IC and
        snapshot with gas), gas with RHO but no HSML (format 1: GADGET writes both or neither).
        Docs: docs/formats.md, "Truncated files"."""
        present = {k for k, e in index.items() if e.dtype is not None}
        last = max(index.values(), key=lambda e: e.offset).tag if index else "HEAD"
        ends = f"the file ends after block {last} at byte {self.size}"
        missing, rho_only = incomplete(present, self.counts, self.header["MassTable"], self.format)
        if missing:
            raise InputError(f"{ends}, without {' '.join(missing)}: a GADGET file holds at least POS VEL ID, "
                             "MASS for the types whose mass-table entry is 0 (an N-body file may end after "
                             "POS VEL ID) and, with gas, U; truncated at a record boundary?",
                             where=f"{self.path}: block {missing[0]}")
        massless = [t for t in types_with_block(lookup("MASS"), self.counts, self.header["MassTable"])
                    if "MASS" not in present]
        if massless:
            warnings.warn(f"{self.path}: an N-body file of POS VEL ID without a MASS block, though the mass "
                          f"table is 0 for types {massless}: their masses are unknown (points layers and "
                          "equal-mass smoothing lengths only)", stacklevel=4)
        if rho_only:
            raise InputError(f"{ends}: RHO without HSML (a GADGET snapshot writes both); truncated at a "
                             "record boundary? (pass format1_blocks if this file's order differs)",
                             where=f"{self.path}: block HSML")
        fill = bytes(self.raw["fill"])
        if fill.startswith(_STAMP):
            recorded = int.from_bytes(fill[8:16], "little" if self.byteorder == "<" else "big")
            if recorded != self.size:
                raise InputError(f"{ends}, but its writer (pipeline.snapshot.write) recorded {recorded} bytes: "
                                 "truncated at a record boundary (or grown) after writing",
                                 where=f"{self.path}: header fill")

    def _walk_format2(self, f) -> dict[str, Entry]:
        index, pos = {}, self.data_start
        while pos < self.size:
            name_pos = pos
            tag, pos = self._name_record(f, pos)
            block = lookup(tag)
            key = block.tag if block else tag
            if key in index:
                raise InputError(f"block {tag} appears twice", where=f"{self.path}: block {tag} at byte {name_pos}")
            if block is None:  # a block this package does not know: walked and listed, not read
                marker = self._marker(f, pos, tag)
                index[key] = Entry(tag, pos + 4, marker, None, 0, ())
            else:
                index[key], marker = self._match(f, pos, block, self._type_sets(block))
            pos = self._close(f, pos, marker, index[key].length, tag)
        self._check_complete(index)
        return index

    # -- reading ----------------------------------------------------------------------------
    def describe(self, ptype: int) -> dict[str, str]:
        """HDF5 name -> dtype (e.g. ``"float32[3]"``) of the blocks that hold type ``ptype``."""
        return {lookup(e.tag).name: e.dtype.newbyteorder("=").name + (f"[{e.comps}]" if e.comps > 1 else "")
                for e in self.index().values() if e.dtype is not None and ptype in e.types}

    def _entry(self, ptype, name):
        block = lookup(name)
        entry = self.index().get(block.tag) if block else None
        return entry if entry is not None and ptype in entry.types else None

    def layout(self, ptype: int, name: str):
        """(native dtype, shape) of the ``name`` array of type ``ptype`` here, or None if absent."""
        entry = self._entry(ptype, name)
        if entry is None:
            return None
        n = self.counts[ptype]
        return entry.dtype.newbyteorder("="), ((n, entry.comps) if entry.comps > 1 else (n,))

    def read(self, ptype: int, name: str, out=None):
        """The ``name`` array of type ``ptype`` in this file (native byte order), or None if
        absent. ``out``: a C-contiguous array of ``layout(ptype, name)`` to read into."""
        entry = self._entry(ptype, name)
        if entry is None:
            return None
        dtype, shape = self.layout(ptype, name)
        out = np.empty(shape, dtype) if out is None else out
        per = entry.comps * entry.dtype.itemsize
        skip = sum(self.counts[t] for t in entry.types[:entry.types.index(ptype)])
        buf = memoryview(out.reshape(-1).view(np.uint8))
        with open(self.path, "rb", buffering=0) as f:
            f.seek(entry.offset + skip * per)
            got = 0
            while got < len(buf):          # one read() returns at most ~2 GiB on Linux
                chunk = f.readinto(buf[got:])
                if not chunk:
                    raise InputError(f"file truncated inside block {entry.tag} (type {ptype})",
                                     where=f"{self.path}: block {entry.tag} at byte {entry.offset - 4}")
                got += chunk
        if not entry.dtype.isnative:
            out.byteswap(inplace=True)
        return out


def incomplete(present, counts, mass_table, fmt) -> tuple[list[str], bool]:
    """(blocks missing, RHO-without-HSML) of a file holding block tags ``present``: the rule of
    where a GADGET file may end (GadgetFile._check_complete; the writer applies it too)."""
    gas = counts[GAS] > 0
    missing = ["POS"] if "POS" not in present and any(counts) else []
    if "MASS" not in present and types_with_block(lookup("MASS"), counts, mass_table) and \
            (gas or not {"POS", "VEL", "ID"} <= present):   # an N-body file may end after POS VEL ID
        missing.append("MASS")
    if fmt == "gadget1" and gas and "U" not in present:
        missing.append("U")
    return missing, fmt == "gadget1" and gas and "RHO" in present and "HSML" not in present


def _order(format1_blocks):
    return parse_order(DEFAULT_FORMAT1_ORDER if format1_blocks is None else format1_blocks)


# -- writing ----------------------------------------------------------------------------------
def header_record(header: dict, counts, byteorder: str, file_size: int | None = None) -> bytes:
    """The 256-byte GADGET header for one file (``header`` in HDF5-convention keys);
    ``file_size``: stamped into the fill bytes (``_STAMP``) for the reader to check."""
    rec = np.zeros((), _HEADER.newbyteorder(byteorder))
    if file_size is not None:
        order = "little" if byteorder == "<" else "big"
        rec["fill"] = (_STAMP + int(file_size).to_bytes(8, order)).ljust(56, b"\0")
    total = [int(x) for x in header["NumPart_Total"]]
    rec["npart"] = counts
    rec["mass"] = header.get("MassTable", [0.0] * NTYPES)
    rec["npartTotal"] = [x % _MOD for x in total]
    rec["npartTotalHighWord"] = [x >> 32 for x in total]
    for key, name in _SCALARS.items():
        rec[key] = header.get(name, 0)
    return rec.tobytes()


def write_file(path, particles: dict, header: dict, fmt: str, byteorder: str = "<",
               double: bool = False, ids64: bool = False, format1_blocks=None) -> None:
    """Write one GADGET file of ``particles`` ({type: {name: array}}) atomically.

    Blocks go in ``format1_blocks`` order (default ``DEFAULT_FORMAT1_ORDER``; format 2 appends
    any other known block). A block is written for every type that carries it, so every such
    type must supply the array; format 1 cannot skip a block in the middle of its order.
    """
    counts = [len(particles.get(t, {}).get("Coordinates", ())) for t in range(NTYPES)]
    mass_table = list(header.get("MassTable", [0.0] * NTYPES))
    order = _order(format1_blocks)
    if fmt == "gadget2":
        order += [b.tag for b in BLOCKS if b.tag not in order]
    records, gap = [], None
    for tag in order:
        block = lookup(tag)
        types = types_with_block(block, counts, mass_table)
        have = [t for t in types if block.name in particles.get(t, {})]
        if not have:
            gap = gap or (tag if types else None)
            continue
        if len(have) != len(types):
            raise InputError(f"GADGET block {tag} holds types {types}, but {block.name} is given only "
                             f"for {have}", where=f"{path}: block {tag}")
        if fmt == "gadget1" and gap:
            raise InputError(f"format 1 cannot skip block {gap} before {tag} (the reader identifies "
                             f"blocks by their order); supply {lookup(gap).name} or pass format1_blocks",
                             where=f"{path}: block {gap}")
        kind = ("u8" if ids64 else "u4") if block.kind == "u" else ("f8" if double else "f4")
        dtype = np.dtype(byteorder + kind)
        arrays = [_checked(particles[t][block.name], counts[t], block, t, dtype, path) for t in types]
        records.append((block, arrays))
    written = {(t, block.name) for block, arrays in records for t in types_with_block(block, counts, mass_table)}
    for t, fields in particles.items():
        for name in fields:
            if counts[t] and (t, name) not in written:
                raise InputError(f"{name} of type {t} has no GADGET block for that type",
                                 where=f"{path}: PartType{t}/{name}")
    missing, rho_only = incomplete({block.tag for block, _ in records}, counts, mass_table, fmt)
    if missing or rho_only:   # the reader would take such a file for a truncated one
        raise InputError(f"a {fmt} file needs {' '.join(missing) or 'HSML beside RHO'} (docs/formats.md, "
                         "'Truncated files')", where=f"{path}: block {(missing or ['HSML'])[0]}")
    named = 16 if fmt == "gadget2" else 0   # a format-2 name record: marker, 4 chars, int32, marker
    size = named + 8 + HEADER_BYTES + sum(named + 8 + sum(a.nbytes for a in arrays) for _, arrays in records)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        _write_record(f, byteorder, [header_record(header, counts, byteorder, size)], fmt == "gadget2", "HEAD")
        for block, arrays in records:
            _write_record(f, byteorder, arrays, fmt == "gadget2", block.tag)


def _checked(arr, n, block, ptype, dtype, path):
    arr = np.asarray(arr)
    shape = (n, block.comps) if block.comps > 1 else (n,)
    if arr.shape != shape:
        raise InputError(f"{block.name} of type {ptype} has shape {arr.shape}, expected {shape}",
                         where=f"{path}: block {block.tag}")
    if block.kind == "u":
        if arr.size and (arr.min() < 0 or arr.max() > np.iinfo(dtype).max):
            raise InputError(f"ParticleIDs of type {ptype} do not fit {dtype.name} (use ids64=True)",
                             where=f"{path}: block ID", value=(int(arr.min()), int(arr.max())))
    return arr.astype(dtype, copy=False)


def _write_record(f, byteorder, chunks, named, tag):
    length = sum(len(c) if isinstance(c, bytes) else c.nbytes for c in chunks)
    marker = np.array([length % _MOD], byteorder + "u4").tobytes()
    if named:
        f.write(np.array([8], byteorder + "u4").tobytes())
        f.write(tag.ljust(4).encode("ascii"))
        f.write(np.array([(length + 8) % _MOD], byteorder + "u4").tobytes())
        f.write(np.array([8], byteorder + "u4").tobytes())
    f.write(marker)
    for c in chunks:
        f.write(c) if isinstance(c, bytes) else c.tofile(f)
    f.write(marker)
