"""The colormap stage's ``{snap}.layers/`` folder (docs/stages.md): ``meta.json`` (shape, layer
names and files, limits, the maps' attributes) and one ``<k>.npy`` per sph layer, (ny, nx, 4)
uint16 straight-alpha RGBA (colour and alpha as round(c · 65535)), uncompressed so that the
composite stage reads any stripe directly.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..atomic import check_complete, naming
from ..errors import InputError


LAYER_DTYPE = np.uint16   # colour and alpha as round(c · 65535): never float RGBA on disk


class LayerWriter:
    """``{snap}.layers/``: ``meta.json`` (shape, layer names and files, limits, the maps'
    attributes) and one ``<k>.npy`` per sph layer, (ny, nx, 4) uint16 straight-alpha RGBA,
    uncompressed so that composite reads any stripe directly. Filled stripe by stripe, top to
    bottom (``write``; plain file writes, not a memory map, so memory stays one stripe),
    published whole at ``close()`` (pipeline.atomic.atomic_dir)."""

    def __init__(self, path, names, shape, attributes: dict, limits: dict):
        from ..atomic import atomic_dir
        self.path, self.names, self.shape = Path(path), list(names), tuple(shape)
        self._ctx = atomic_dir(self.path)
        self._tmp = Path(self._ctx.__enter__())
        self.meta = {"shape": list(self.shape), "layers": self.names,
                     "files": {n: f"{k}.npy" for k, n in enumerate(self.names)},
                     "dtype": np.dtype(LAYER_DTYPE).name, "limits": limits,
                     "attributes": attributes}
        self.rows = {n: 0 for n in self.names}
        self.files = {}
        header = {"descr": np.lib.format.dtype_to_descr(np.dtype(LAYER_DTYPE)),
                  "fortran_order": False, "shape": self.shape + (4,)}
        for n in self.names:
            f = open(self._tmp / self.meta["files"][n], "wb")
            np.lib.format.write_array_header_1_0(f, header)
            self.files[n] = f

    def write(self, name: str, j0: int, rgba) -> None:
        rgba = np.ascontiguousarray(rgba, dtype=LAYER_DTYPE)
        if j0 != self.rows[name] or rgba.shape[1:] != (self.shape[1], 4):
            raise InputError(f"stripe at row {j0} of shape {rgba.shape} out of order",
                             where=f"{self.path}: {name}")
        with naming(self.path):            # ENOSPC names the layers folder
            self.files[name].write(memoryview(rgba).cast("B"))
        self.rows[name] += len(rgba)

    def close(self) -> None:
        for name, f in self.files.items():
            with naming(self.path):
                f.close()
            if self.rows[name] != self.shape[0]:
                self.abort()
                raise InputError(f"only {self.rows[name]} of {self.shape[0]} rows written",
                                 where=f"{self.path}: {name}")
        with naming(self.path):
            (self._tmp / "meta.json").write_text(json.dumps(self.meta, indent=1) + "\n")
        self._ctx.__exit__(None, None, None)

    def abort(self) -> None:
        for f in self.files.values():
            f.close()
        self._ctx.__exit__(OSError, OSError("aborted"), None)


class LayerPlane:
    """One layer of a ``{snap}.layers/`` folder: ``plane[j0:j1]`` reads those rows from the file
    ((rows, nx, 4) uint16), nothing else; ``.shape``, ``.dtype`` as an array's."""

    def __init__(self, file, shape):
        self.file, self.shape, self.dtype = Path(file), tuple(shape) + (4,), np.dtype(LAYER_DTYPE)
        with open(self.file, "rb") as f:
            version = np.lib.format.read_magic(f)
            read = (np.lib.format.read_array_header_1_0 if version == (1, 0) else
                    np.lib.format.read_array_header_2_0)
            shape_, fortran, dtype = read(f)
            self.offset = f.tell()
        if tuple(shape_) != self.shape or fortran or dtype != self.dtype:
            raise InputError(f"is {dtype} {shape_}, meta.json says {LAYER_DTYPE.__name__} "
                             f"{self.shape}", where=str(self.file))
        self.row_bytes = self.shape[1] * 4 * self.dtype.itemsize

    def __getitem__(self, rows: slice) -> np.ndarray:
        j0, j1, _ = rows.indices(self.shape[0])
        return self.read_into(j0, np.empty((max(0, j1 - j0),) + self.shape[1:], self.dtype))

    def read_into(self, j0: int, out: np.ndarray) -> np.ndarray:
        """Rows [j0, j0 + len(out)) read into ``out`` (a C-contiguous array of this dtype and
        row shape, e.g. a reused stripe buffer); returns it."""
        if out.shape[1:] != self.shape[1:] or out.dtype != self.dtype or not out.flags.c_contiguous:
            raise InputError(f"buffer {out.dtype} {out.shape} does not fit rows {self.shape[1:]}",
                             where=str(self.file))
        j1 = j0 + len(out)
        if not 0 <= j0 <= j1 <= self.shape[0]:
            raise InputError(f"rows [{j0}, {j1}) outside [0, {self.shape[0]})", where=str(self.file))
        with open(self.file, "rb") as f:
            f.seek(self.offset + j0 * self.row_bytes)
            if f.readinto(memoryview(out).cast("B")) != out.nbytes:
                raise InputError(f"truncated at rows [{j0}, {j1})", where=str(self.file))
        return out

    def __array__(self, dtype=None, copy=None):
        return self[:].astype(dtype) if dtype is not None else self[:]


def read_layers(path) -> tuple[dict, dict]:
    """A ``{snap}.layers/`` folder -> (layer name -> ``LayerPlane`` (rows read on slicing), meta)."""
    path = Path(path)
    check_complete(path, "layers folder")
    try:
        meta = json.loads((path / "meta.json").read_text())
    except FileNotFoundError:
        raise InputError("no meta.json: not a colormap output", where=str(path)) from None
    except json.JSONDecodeError as err:
        raise InputError(f"meta.json is not valid JSON: {err}", where=str(path)) from None
    planes = {}
    for name in meta.get("layers", []):
        file = path / meta["files"][name]
        try:
            planes[name] = LayerPlane(file, meta["shape"])
        except (FileNotFoundError, ValueError) as err:
            raise InputError(f"cannot read layer {name!r}: {err}", where=str(file)) from None
    return planes, meta
