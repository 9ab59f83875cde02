"""One header for a snapshot of several files, and its box (docs/formats.md, "Header quirks of
real files"): ``merge`` checks the files against each other and resolves the quirks of real
initial conditions (``NumFilesPerSnapshot`` 0, ``NumPart_Total`` 0); ``box`` settles the
periodic box side (argument, header, or inferred from coordinates where the header has 0).
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from ..errors import InputError
from .files import chunk_index

# Header keys that every file of one snapshot must agree on.
SHARED_KEYS = ("NumPart_Total", "MassTable", "Time", "BoxSize", "NumFilesPerSnapshot",
               "Omega0", "OmegaLambda", "HubbleParam", "format", "Code")


def merge(file_headers: list[dict], files: list, chunk: bool = False) -> dict:
    """File 0's header with the snapshot's totals; every file checked against it (InputError
    naming the file and key that disagree). ``chunk``: one file of several, read alone."""
    head = dict(file_headers[0])
    nfiles = len(file_headers)
    if head["NumFilesPerSnapshot"] == 0:   # real ICs write 0: one file
        head["NumFilesPerSnapshot"] = 1
    if chunk:   # one file of several: what read() returns is this file's; the header's totals kept
        head["Chunk"] = {"file": chunk_index(files[0]), "of": head["NumFilesPerSnapshot"],
                         "complete": list(head["NumPart_ThisFile"]) == list(head["NumPart_Total"])}
        head["NumPart_Total_Snapshot"] = list(head["NumPart_Total"])
        head["NumFilesPerSnapshot_Snapshot"] = head["NumFilesPerSnapshot"]
        head["NumPart_Total"] = list(head["NumPart_ThisFile"])
        head["NumPart_Total_HighWord"] = [x >> 32 for x in head["NumPart_Total"]]
        head["NumFilesPerSnapshot"] = 1
    summed = [sum(h["NumPart_ThisFile"][t] for h in file_headers) for t in range(len(head["MassTable"]))]
    if not any(head["NumPart_Total"]) and any(summed):   # ICs with npartTotal 0: count npart
        head["NumPart_Total"] = summed
        head["NumPart_Total_HighWord"] = [x >> 32 for x in summed]
    for i, h in enumerate(file_headers[1:], start=1):
        for key in SHARED_KEYS:
            mine = h[key] if key != "NumFilesPerSnapshot" else max(1, h[key])
            if key == "NumPart_Total" and not any(h[key]):
                continue
            if mine != head[key]:
                raise InputError(f"header {key} = {mine} disagrees with {head[key]} in {files[0]}",
                                 where=f"{files[i]}: header {key}")
    if head["NumFilesPerSnapshot"] != nfiles:
        raise InputError(f"header says {head['NumFilesPerSnapshot']} files, {nfiles} opened",
                         where=f"{files[0]}: header NumFilesPerSnapshot")
    if summed != list(head["NumPart_Total"]):
        raise InputError(f"NumPart_ThisFile summed over the {nfiles} file(s) is {summed}, but the header "
                         f"NumPart_Total is {head['NumPart_Total']}",
                         where=f"{files[0]}: header NumPart_Total")
    head["NumPart_ThisFile"] = list(file_headers[0]["NumPart_ThisFile"])
    return head


def set_box(snap, box) -> None:
    """``snap.header["BoxSize"]`` and ``["BoxSize_source"]``: the ``box`` argument ("argument",
    a warning where it overrides another), the header's ("header"), or ``infer_box`` ("inferred",
    with a warning). Called by Snapshot.__init__ (the warnings name the caller of ``open``)."""
    stored = float(snap.header["BoxSize"])
    if box is not None and not (isinstance(box, (int, float, np.floating, np.integer))
                                and math.isfinite(box) and box > 0):
        raise InputError("box must be a finite length > 0", where="box", value=box)
    if box is not None:
        if stored and not np.isclose(stored, box):
            warnings.warn(f"{snap.files[0]}: box={box} overrides the header BoxSize {stored}", stacklevel=4)
        snap.header["BoxSize"], source = float(box), "argument"
    elif stored > 0:
        source = "header"
    else:
        snap.header["BoxSize"], source = infer_box(snap), "inferred"
        what = (f"inferred {snap.header['BoxSize']:g} from the particle coordinates" if snap.header["BoxSize"]
                else "coordinates not all in [0, L): treated as not periodic")
        warnings.warn(f"{snap.files[0]}: header BoxSize is 0; {what} (pass box= to set it)", stacklevel=4)
    snap.header["BoxSize_source"] = source


def infer_box(snap) -> float:
    """The smallest 'round' length (1, 1.25, 1.5, 2, 2.5, 3, 4, 5, 6, 8 × 10^k) ≥ every
    coordinate of the first file; 0 (not periodic) when a coordinate is negative or there
    are no particles. One file is enough for a guess and keeps open() cheap."""
    lo, hi = np.inf, 0.0
    for t in range(len(snap.counts)):
        if snap.file_counts(0)[t]:
            x = snap.read_file(0, t, "Coordinates")
            lo, hi = min(lo, float(x.min())), max(hi, float(x.max()))
    if not hi > 0 or lo < 0:
        return 0.0
    exp = 10.0 ** np.floor(np.log10(hi))
    return float(next(m * exp for m in (1, 1.25, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10) if m * exp >= hi))
