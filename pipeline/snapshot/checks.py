"""The snapshot's checks and its one error path (docs/formats.md, "Validation at the reader").

- ``guard``/``guarded``: whatever a damaged file provokes in numpy, h5py or scipy leaves as an
  ``InputError`` naming the file;
- ``check_header``: the header values the stages use, finite and in range, named by file and key;
- ``check_field``: the fields the stages use (``CHECKED``), finite and in range as they are
  read, named by file, GADGET block or HDF5 dataset, and the particle's index there.
"""
from __future__ import annotations

import contextlib
import functools
import math

import numpy as np

from ..errors import InputError
from .blocks import lookup
from .hdf5 import MAX_FILES

# Fields the stages use, checked as they are read: (lowest allowed value, whether it may equal it).
CHECKED = {"Coordinates": (None, True), "Velocities": (None, True), "Masses": (0.0, True),
           "SmoothingLength": (0.0, False), "Density": (0.0, True), "InternalEnergy": (0.0, True),
           "Temperature": (0.0, True)}
# What a damaged file can make numpy, h5py or scipy raise; each becomes an InputError (guard).
FILE_ERRORS = (OSError, ValueError, TypeError, KeyError, IndexError, AttributeError, RuntimeError,
               OverflowError, UnicodeError, ZeroDivisionError, FloatingPointError, MemoryError, EOFError)


@contextlib.contextmanager
def guard(where):
    """The one error path: whatever a file's content provokes below leaves as an InputError."""
    try:
        yield
    except InputError:
        raise
    except FILE_ERRORS as err:
        raise InputError(f"cannot read the snapshot ({type(err).__name__}: {err})", where=str(where)) from None


def guarded(method):
    """``guard`` around a Snapshot method, naming the snapshot's first file."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with guard(self.files[0] if self.files else "snapshot"):
            return method(self, *args, **kwargs)
    return wrapper


def check_header(head: dict, path) -> None:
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
    if not 0 <= int(head["NumFilesPerSnapshot"]) <= MAX_FILES:
        bad("NumFilesPerSnapshot", f"must be 0..{MAX_FILES}")
    for key in ("NumPart_ThisFile", "NumPart_Total"):
        if any(n < 0 or n >= 1 << 48 for n in head[key]):
            bad(key, "counts must be 0..2^48")


def place(reader, ptype, name) -> str:
    """A field's place in a file: GADGET block tag or HDF5 dataset path."""
    block = lookup(name)
    if getattr(reader, "format", "") != "hdf5" and block:
        return f"block {block.tag}"
    return f"/PartType{ptype}/{reader.stored_name(ptype, name) if hasattr(reader, 'stored_name') else name}"


def _within(flat, low, equal: bool, box: float) -> bool:
    """Whether every value is finite, above ``low`` (``>=`` if ``equal``) and, with a ``box``,
    within [-box, 2 box]: from the minimum and maximum alone (a NaN makes both NaN)."""
    lo, hi = float(flat.min()), float(flat.max())
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return False
    if low is not None and not (lo >= low if equal else lo > low):
        return False
    return not box or (lo >= -box and hi <= 2 * box)


def check_field(reader, ptype, name, arr, start=0, box=0.0):
    """A checked field (CHECKED) read from ``reader``: finite and in range, or an InputError
    naming the file, the block (GADGET) or dataset (HDF5) and the particle's index there.
    ``start``: index of ``arr[0]`` within that file's particles of ``ptype``; ``box``: the side
    of a periodic box the header states (coordinates then lie within [-L, 2L]), else 0."""
    if name not in CHECKED or arr.dtype.kind != "f" or not arr.size:
        return arr
    low, equal = CHECKED[name]
    flat = arr.reshape(len(arr), -1)
    if _within(flat, low, equal, box if name == "Coordinates" else 0.0):
        return arr                       # the common case in two reductions (no temporaries)
    with np.errstate(invalid="ignore"):
        good = np.isfinite(flat).all(axis=1)
        if low is not None:
            good &= ((flat >= low) if equal else (flat > low)).all(axis=1)
    if box and name == "Coordinates" and good.all():   # a periodic box holds its particles (GADGET wraps them)
        with np.errstate(invalid="ignore"):
            inside = ((flat >= -box) & (flat <= 2 * box)).all(axis=1)
        if not inside.all():
            i = int(np.argmin(inside))
            raise InputError(f"Coordinates of PartType{ptype} lie far outside the periodic box of side "
                             f"{box:g} (allowed: [-L, 2L]); is BoxSize wrong?",
                             where=f"{reader.path}: {place(reader, ptype, name)}[{start + i}]",
                             value=flat[i].tolist())
    if good.all():
        return arr
    i = int(np.argmin(good))
    need = "finite" if low is None else f"finite and {'>=' if equal else '>'} {low:g}"
    raise InputError(f"{name} of PartType{ptype} must be {need}",
                     where=f"{reader.path}: {place(reader, ptype, name)}[{start + i}]",
                     value=flat[i].tolist() if flat.shape[1] > 1 else float(flat[i, 0]))
