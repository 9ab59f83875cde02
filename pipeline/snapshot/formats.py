"""The snapshot formats, one registry: for each, how a file is recognised (its first bytes),
the class that reads one file and the function that writes one. ``open`` and ``write`` both
dispatch here, nothing else names a format (docs/formats.md, "Detection").

    fmt = formats.detect(path)                  # a Format, or an InputError naming byte 0
    reader = fmt.reader(path, format1_blocks)   # one file: header, counts, describe, read
    formats.BY_NAME["hdf5"].writer(path, particles, header, options)
"""
from __future__ import annotations

import builtins
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..errors import InputError
from . import gadget, hdf5

MAGIC_BYTES = 8     # the first bytes every detect() looks at


@dataclass(frozen=True)
class WriteOptions:
    """How ``write`` lays out a file; each format uses the options that apply to it."""
    byteorder: str = "<"            # GADGET formats ("<" or ">"); HDF5 records it in its datatypes
    double: bool = False            # float64 floats
    ids64: bool = False             # uint64 ParticleIDs
    hdf5_layout: str = "gadget3"    # "gadget3" or "gadget4" (HDF5 only)
    format1_blocks: tuple | None = None   # block order (GADGET formats)


@dataclass(frozen=True)
class Format:
    name: str                                   # the ``format`` of write() and of header["format"]
    detect: Callable[[bytes], bool]             # from the file's first MAGIC_BYTES bytes
    reader: Callable[[Path, object], object]    # (path, format1_blocks) -> one file's reader
    writer: Callable[[Path, dict, dict, WriteOptions], None]   # one file, atomically
    suffix: str = ""                            # added to the written file names


def _gadget(name):
    def detect(head: bytes) -> bool:
        return gadget.detect_bytes(head) is not None and gadget.detect_bytes(head)[0] == name

    def write(path, particles, header, o: WriteOptions) -> None:
        gadget.write_file(path, particles, header, name, o.byteorder, o.double, o.ids64, o.format1_blocks)
    return Format(name, detect, lambda path, blocks: gadget.GadgetFile(path, blocks), write)


def _hdf5_write(path, particles, header, o: WriteOptions) -> None:
    hdf5.write_file(path, particles, header, o.hdf5_layout, o.byteorder, o.double, o.ids64)


# Detection order: HDF5's signature first, then GADGET's record markers.
REGISTRY = (
    Format("hdf5", lambda head: head == hdf5.SIGNATURE, lambda path, blocks: hdf5.HDF5File(path),
           _hdf5_write, ".hdf5"),
    _gadget("gadget1"),
    _gadget("gadget2"),
)
BY_NAME = {f.name: f for f in REGISTRY}
NAMES = ("gadget1", "gadget2", "hdf5")   # the formats write() takes, as documented


def detect(path) -> Format:
    """The format of the file at ``path``, or an InputError naming byte 0."""
    with builtins.open(path, "rb") as f:
        head = f.read(MAGIC_BYTES)
    for fmt in REGISTRY:
        if fmt.detect(head):
            return fmt
    raise InputError("unknown snapshot format: neither HDF5 nor a GADGET record marker of 256 "
                     "(format 1) or 8 (format 2) in either byte order", where=f"{path}: byte 0", value=head)


def open_file(path, format1_blocks=None):
    """A reader of the one file at ``path`` (InputError if absent or of no known format)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("snapshot file missing", where=str(path))
    return detect(path).reader(path, format1_blocks)


def by_name(name: str) -> Format:
    if name not in NAMES:
        raise InputError(f"format must be one of {NAMES}", where="format", value=name)
    return BY_NAME[name]
