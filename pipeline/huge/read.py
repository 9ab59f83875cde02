"""Huge mode's reading: each rank reads its share of a multi-file snapshot's files, remaps the
positions and packs every particle into a record that carries its global index.

A record is ``(index, x, y, fields...)``: ``index`` the particle's place in the concatenated
snapshot (from the files' headers; for the deposits of sph types ``slot · total + index``, slot 0
the particle itself, 1, 2, ... its periodic images: ``pipeline.view``), ``x, y`` its image-plane
position in the frame (x → columns, y → rows), then the scene's other fields of its type. Records are what
``decompose.exchange_records`` sends; sorting them by index restores the global order.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError

RECORD_HEAD = [("index", np.int64), ("x", np.float64), ("y", np.float64)]


def assign_files(sizes, ranks: int) -> list[list[int]]:
    """Deal file indices to ranks, largest file first to the least loaded rank; each rank's
    files in file order. Any assignment gives the same image (global indices are carried)."""
    load = [0] * ranks
    out: list[list[int]] = [[] for _ in range(ranks)]
    for i in sorted(range(len(sizes)), key=lambda i: (-sizes[i], i)):
        r = min(range(ranks), key=lambda r: (load[r], r))
        out[r].append(i)
        load[r] += sizes[i]
    return [sorted(files) for files in out]


def my_files(snap, rank: int, ranks: int) -> list[int]:
    """The indices of the files rank ``rank`` reads."""
    return assign_files([Path(f).stat().st_size for f in snap.files], ranks)[rank]


def read(snap, needs: dict, files) -> dict:
    """ptype -> list of (file index, {field: array}) of ``needs`` (ptype -> field names) in
    these files."""
    out = {}
    for ptype, names in needs.items():
        parts = []
        for i in files:
            if snap.file_headers[i]["NumPart_ThisFile"][ptype] == 0:
                continue
            parts.append((i, {name: snap.read_file(i, ptype, name) for name in names}))
        out[ptype] = parts
    return out


def _offsets(snap, ptype: int) -> np.ndarray:
    counts = [int(h["NumPart_ThisFile"][ptype]) for h in snap.file_headers]
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def _checked(where: str, call, *args, **kwargs):
    """``call(...)``, its InputError prefixed with ``where`` (the file and particle type)."""
    try:
        return call(*args, **kwargs)
    except InputError as err:
        raise InputError(err.message, where=f"{where}/{err.where}", value=err.value) from None


def _particles_good(pos, h, m) -> bool:
    """What ``raster.check_particles`` accepts, from minima and maxima (a NaN makes both NaN):
    x, y finite, h finite and > 0, m finite and >= 0. False: let it name the bad one."""
    if not len(pos):
        return True
    xy = pos[:, :2]
    h, m = np.asarray(h), np.asarray(m)
    lo = (float(xy.min()), float(h.min()), float(m.min()))
    hi = (float(xy.max()), float(h.max()), float(m.max()))
    return all(np.isfinite(lo)) and all(np.isfinite(hi)) and lo[1] > 0 and lo[2] >= 0


def remap(data: dict, snap, needs: dict, view, threads=None, sph=(), kernel="cubic") -> dict:
    """ptype -> list of record arrays, one per file read. Refuses, naming the file, field and
    index, what the remap or the raster would refuse (``raster``'s particle checks).

    ``view`` (``pipeline.view.View``) maps positions into the frame; the types in ``sph`` (those
    an sph layer shows) become their deposits (``View.deposits``: periodic images, mass
    fractions inside the frame's depth; ``Masses`` in float64), keyed ``slot · total + index``
    so that sorting by the key gives ``render``'s order (depth fractions of the SPH ``kernel``);
    the other types keep the particles
    inside the frame box. Images exist before the exchange, so each goes to the ranks its own
    kernel touches."""
    from ..raster import check_particles
    out = {}
    for ptype, parts in data.items():
        names = [n for n in needs[ptype] if n != "Coordinates"]
        offsets = _offsets(snap, ptype)
        chunks = []
        for i, fields in parts:
            where = f"{snap.files[i]}: PartType{ptype}"
            n = len(fields["Coordinates"])
            pos = _checked(where, view.apply, fields["Coordinates"], threads=threads)
            for name in names:
                if len(fields[name]) != n:
                    raise InputError(f"{len(fields[name])} values for {n} particles",
                                     where=f"{where}/{name}")
            if "SmoothingLength" in fields and "Masses" in fields and not _particles_good(
                    pos, fields["SmoothingLength"], fields["Masses"]):
                _checked(where, check_particles, pos[:, 0], pos[:, 1],
                         np.asarray(fields["SmoothingLength"]), np.asarray(fields["Masses"]))
            index = offsets[i] + np.arange(n, dtype=np.int64)
            values = {name: np.asarray(fields[name]) for name in names}
            if ptype in sph and hasattr(view, "deposits"):
                dep = view.deposits(pos, values["SmoothingLength"], index=index,
                                    total=int(offsets[-1]), kernel=kernel)
                index, pos = dep.key, dep.position
                values = {name: (dep.masses(v) if name == "Masses" else dep.take(v))
                          for name, v in values.items()}
            elif hasattr(view, "inside"):
                keep = view.inside(pos)
                if not keep.all():
                    index, pos = index[keep], pos[keep]
                    values = {name: v[keep] for name, v in values.items()}
            rec = np.empty(len(index), np.dtype(RECORD_HEAD + [(name, values[name].dtype)
                                                               for name in names]))
            rec["index"] = index
            rec["x"], rec["y"] = pos[:, 0], pos[:, 1]
            for name in names:
                rec[name] = values[name]
            chunks.append(rec)
        out[ptype] = chunks
    return out


def unify(comm, parts: dict, needs: dict) -> dict:
    """Collective: ptype -> one record array per rank, in one dtype on every rank (the fields'
    common type over all files, as concatenating the files would give), for the exchange."""
    descr = {p: [r.dtype.descr for r in recs] for p, recs in parts.items()}
    everyone = comm.allgather(descr)
    out = {}
    for ptype in needs:
        dtypes = [np.dtype(d) for rank in everyone for d in rank.get(ptype, [])]
        names = [n for n in needs[ptype] if n != "Coordinates"]
        common = np.dtype(RECORD_HEAD + [(n, np.result_type(*[d[n] for d in dtypes]) if dtypes
                                          else np.float32) for n in names])
        recs = [r.astype(common) for r in parts.get(ptype, [])]
        out[ptype] = np.concatenate(recs) if recs else np.empty(0, common)
    return out
