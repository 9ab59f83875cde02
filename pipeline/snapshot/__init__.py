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
file can provoke is an ``InputError`` naming file, block or dataset and index.

The package: ``formats`` (the registry: detect, reader, writer per format), ``files`` (which
files form a snapshot), ``snapshot`` (the ``Snapshot`` class) with ``header``, ``fields`` and
``checks``, ``writer``, the readers ``gadget`` and ``hdf5`` with ``blocks`` and ``codes``, the
numerics ``derived``; ``inspect`` the ``pipeline inspect`` command.
"""
from __future__ import annotations

import warnings

from . import derived
from .checks import check_header, guard
from .files import member_files, member_names, resolve, snapshot_of  # noqa: F401 - the API
from .formats import NAMES as FORMATS
from .formats import open_file
from .snapshot import Snapshot
from .writer import full_header as _full_header  # noqa: F401 - tests build headers with it
from .writer import write

__all__ = ["open", "write", "Snapshot", "FORMATS", "member_files", "snapshot_of"]


def open(path, box: float | None = None, format1_blocks=None, n_ngb: float = derived.N_NGB,  # noqa: A001
         ionisation: str = "ionised", chunk: bool = False, mu: float | None = None) -> Snapshot:
    """Open a snapshot: a file, or the prefix of a multi-file snapshot (``snap_007`` names
    ``snap_007.0 … snap_007.N-1`` or ``snap_007.0.hdf5 …``). Any member file names the whole
    snapshot. ``box`` overrides (or supplies, when the header has 0) the periodic box size;
    ``format1_blocks`` is the block order of format-1 files (default blocks.DEFAULT_FORMAT1_ORDER);
    ``n_ngb`` the neighbour number of derived smoothing lengths; ``ionisation`` ("ionised" or
    "neutral") the state assumed for Temperature when there is no ElectronAbundance, unless
    ``mu`` states the mean molecular weight for it.
    ``chunk``: read the named file alone even if it is one of several (``header["Chunk"]``
    then says which, ``header["NumPart_Total_Snapshot"]`` holds the header's totals).
    A file whose header names siblings that do not exist, but which itself holds every particle
    its ``NumPart_Total`` counts (such as ../shared/data/arepo_auriga_cosmo.hdf5), is read alone
    too, with a warning: nothing is missing."""
    with guard(path):
        first = open_file(resolve(path), format1_blocks)
        check_header(first.header, first.path)
        nfiles = max(1, int(first.header["NumFilesPerSnapshot"]))
        if nfiles == 1 or chunk:
            return Snapshot([first], box=box, n_ngb=n_ngb, ionisation=ionisation, mu=mu, chunk=nfiles > 1)
        whole = any(first.header["NumPart_Total"]) and \
            list(first.header["NumPart_ThisFile"]) == list(first.header["NumPart_Total"])
        names = member_names(first.path, nfiles, quiet=whole)
        if whole and (names is None or not all(n.is_file() for n in names)):
            warnings.warn(f"{first.path}: the header says {nfiles} files, but this one holds every particle "
                          "NumPart_Total counts and its siblings are absent: read alone", stacklevel=2)
            return Snapshot([first], box=box, n_ngb=n_ngb, ionisation=ionisation, mu=mu, chunk=True)
        readers = [first if name == first.path else open_file(name, format1_blocks) for name in names]
        for r in readers[1:]:
            check_header(r.header, r.path)
        return Snapshot(readers, box=box, n_ngb=n_ngb, ionisation=ionisation, mu=mu)


# The `pipeline inspect` command (cli.COMMANDS names this package); it moves to pipeline/stages/.
from .inspect import add_arguments, run  # noqa: E402,F401
