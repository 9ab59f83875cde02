"""The ``{snap}.particles`` folder (docs/stages.md) and a frame's ``meta.json``.

A particles folder holds ``PartType<p>/<Field>.npy`` (positions in the frame's coordinates:
x → image columns, y → rows, z → the line of sight; the other fields as the snapshot gives them)
and ``meta.json``. A frame's meta.json (in the folder, or the workflow's ``work/{snap}.meta.json``
from the header alone) always holds ``frame_meta``'s keys: the snapshot, its box and remap
matrix, the frame's sides and extent, the time model (``Snapshot.time_meta``) and the header;
the folder's adds ``counts`` (ptype -> particles written), ``remap``, ``view``
(``pipeline.view.View.meta``), ``skipped_layers`` and ``kernel``.

Written by the remap stage (``write_type`` per type, ``write_meta``; the folder published whole
by pipeline.atomic.atomic_dir); read by the raster stage (``read_meta``, ``load``) and the
composite stage (``read_points``).
"""
from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import numpy as np

from ..atomic import check_complete
from ..errors import InputError


def jsonable(value):
    """``value`` with numpy arrays and scalars as lists and numbers, bytes as latin-1 text."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return value.decode("latin-1")
    return value


def frame_meta(path, snap, view) -> dict:
    """The keys every frame's meta.json holds, of the snapshot ``snap`` opened from ``path``
    seen through ``view`` (pipeline.view.View): ``snapshot``, ``box`` (0: not periodic),
    ``matrix``, ``sides`` and ``extent`` of the frame (length unit), ``a``, ``redshift``,
    ``time_gyr``, ``cosmological``, ``time_source`` and the ``header``."""
    remap = view.remap
    return {"snapshot": str(path), "box": remap.box if remap else 0.0,
            "matrix": (remap.matrix if remap else np.eye(3, dtype=int)).tolist(),
            "sides": [b - a for a, b in view.frame_box], "extent": list(view.extent),
            **snap.time_meta(), "header": jsonable(dict(snap.header))}


def read_meta(directory) -> dict:
    """A particles folder's meta.json (refused where there is none, or it is not JSON)."""
    path = Path(directory) / "meta.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError("no meta.json: not a particles folder (pipeline remap writes them)",
                         where=str(directory)) from None
    except json.JSONDecodeError as err:
        raise InputError(f"meta.json is not valid JSON: {err}", where=str(directory)) from None


def count(meta: dict, ptype: int):
    """The number of particles of type ``ptype`` meta.json records (None: it records none)."""
    counts = meta.get("counts") or {}
    return int(counts[str(ptype)]) if str(ptype) in counts else None


def has_type(directory, ptype: int) -> bool:
    """Whether the folder holds a ``PartType<p>`` subfolder."""
    return (Path(directory) / f"PartType{ptype}").exists()


def load(directory, ptype: int, name: str, why: str = "the remap stage writes what the scene needs"):
    """Field ``name`` of type ``ptype`` (memory-mapped, read only); a missing file is refused,
    saying ``why`` it should be there."""
    path = Path(directory) / f"PartType{ptype}" / f"{name}.npy"
    if not path.exists():
        raise InputError(f"missing ({why})", where=str(path))
    return np.load(path, mmap_mode="r")


def write_type(folder, snap, view, ptype: int, fields, points: bool, threads=None,
               progress=None) -> int:
    """Type ``ptype``'s ``fields`` (Coordinates first) of the opened snapshot into
    ``folder/PartType<p>/``: positions in the frame's coordinates (``view.apply``, file by file
    into a memory-mapped .npy: memory is one file's particles), the other fields as the
    snapshot gives them; ``points``: keep only the particles inside the frame box
    (``view.inside``); ``progress(n)``, if given, after each field (n: the type's particles).
    Returns the count written."""
    folder = Path(folder) / f"PartType{ptype}"
    folder.mkdir()
    coords = folder / "Coordinates.npy"
    n = _remap_coordinates(snap, ptype, view, coords, threads)
    total = n
    if progress is not None:
        progress(total)
    keep = None
    if points and n:
        pos = np.load(coords)
        keep = view.inside(pos)
        if keep.all():
            keep = None
        else:
            np.save(coords, pos[keep])
            n = int(keep.sum())
        del pos
    for name in fields[1:]:
        values = np.asarray(snap.read(ptype, name))
        np.save(folder / f"{name}.npy", values if keep is None else values[keep])
        if progress is not None:
            progress(total)
    return n


def write_meta(folder, meta: dict) -> None:
    """``meta`` as the folder's meta.json (the folder itself is published whole by its
    writer: pipeline.atomic.atomic_dir)."""
    (Path(folder) / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")


def _remap_coordinates(snap, ptype, remap, path, threads) -> int:
    """Remap one type's Coordinates file by file into a memory-mapped .npy (memory: one file's
    particles, not the snapshot's). ``remap``: a ``Remap`` or a ``pipeline.view.View`` (the
    frame's coordinates). Returns the particle count."""
    per_file = [int(h["NumPart_ThisFile"][ptype]) for h in snap.file_headers]
    total = sum(per_file)
    out = np.lib.format.open_memmap(path, mode="w+", dtype=np.float64, shape=(total, 3))
    # the map's blocks reserved now: a full disk is an ENOSPC here (one line naming the output),
    # not a SIGBUS when a page of the sparse file is first written
    fd = os.open(path, os.O_RDWR)
    try:
        os.posix_fallocate(fd, 0, os.fstat(fd).st_size)
    except OSError as err:
        if err.errno not in (errno.EOPNOTSUPP, errno.EINVAL):     # (a file system without it)
            raise
    finally:
        os.close(fd)
    start = 0
    for i, n in enumerate(per_file):
        if not n:
            continue
        coords = snap.read_file(i, ptype, "Coordinates")   # the reader names its own bad values
        try:
            remap.apply(coords, threads=threads, out=out[start:start + n])
        except InputError as err:
            index = int(err.where[len("positions["):-1])      # "positions[<i>]" in this file
            raise InputError(err.message, where=f"{snap.files[i]}: PartType{ptype}/Coordinates"
                             f"[{start + index}] (particle {index} of this file)",
                             value=err.value) from None
        start += n
    out.flush()
    del out
    return total


def read_points(directory, scene) -> tuple[dict, dict]:
    """The particles of the scene's point layers (points, circles) in a particles folder ->
    (ptype -> {field: array (memory-mapped)}; {} for a type it holds none of, meta)."""
    directory = Path(directory)
    check_complete(directory, "particles folder")
    meta = read_meta(directory)
    needs = scene.needs()
    out = {}
    for layer in scene.layers:
        if layer.kind == "sph" or layer.species in out:
            continue
        ptype = layer.species
        if not count(meta, ptype):
            out[ptype] = {}
            continue
        out[ptype] = {name: load(directory, ptype, name, f"layer {layer.name!r} needs its {name}")
                      for name in needs[ptype]}
    return out, meta
