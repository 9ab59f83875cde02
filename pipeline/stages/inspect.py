"""``pipeline inspect SNAPSHOT``: a snapshot's files, format, code, units, kernel, header and
blocks (``pipeline.snapshot.Snapshot.describe``), as text or ``--json``."""
from __future__ import annotations

import json
import sys
import warnings

from ..snapshot import open as open_snapshot
from .options import add_format1_argument, format1_blocks_of


# -- pipeline inspect ---------------------------------------------------------------------------
def add_arguments(parser) -> None:
    parser.add_argument("snapshot", help="a snapshot file or the prefix of a multi-file snapshot")
    parser.add_argument("--box", type=float, default=None, help="box size when the header has 0")
    add_format1_argument(parser)
    parser.add_argument("--chunk", action="store_true",
                        help="read the named file alone, even if its header says the snapshot has several")
    parser.add_argument("--json", action="store_true", help="print files, header and fields as JSON")


def run(args) -> int:
    blocks = format1_blocks_of(args)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        snap = open_snapshot(args.snapshot, box=args.box, format1_blocks=blocks, chunk=args.chunk)
        info = snap.describe()
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps({"files": [str(p) for p in snap.files], "code": snap.code,
                          "code_evidence": snap.code_evidence, "units": snap.units, "kernel": snap.kernel,
                          "kernel_source": snap.kernel_source, "periodic": snap.periodic,
                          "periodic_source": snap.periodic_source, "header": snap.header,
                          "scale_factor": snap.scale_factor, "redshift": snap.redshift, "time_gyr": snap.time,
                          "time_source": snap.time_source, "cosmological": snap.cosmological,
                          "cosmology": snap.cosmology.as_dict(), "velocity_convention": snap.velocity_convention,
                          "fields": {str(t): f for t, f in info.items()}}, indent=1))
        return 0
    h = snap.header
    print(f"{'snapshot':<12}{snap.files[0]}" + (f" (+{len(snap.files) - 1} files)" if len(snap.files) > 1 else ""))
    fmt = h["format"] + (f" {h['hdf5_layout']}" if "hdf5_layout" in h else "") + \
        (f" {'little' if h.get('byteorder') == '<' else 'big'}-endian" if "byteorder" in h else "")
    print(f"{'format':<12}{fmt}")
    print(f"{'code':<12}{snap.code.upper() if snap.code != 'gadget' else 'GADGET'} ({snap.code_evidence})")
    u = snap.units
    print(f"{'units':<12}length {u['length_cm']:.6g} cm, mass {u['mass_g']:.6g} g, velocity "
          f"{u['velocity_cm_s']:.6g} cm/s{' (× 1/h)' if u['little_h'] else ''} ({u['source']})")
    print(f"{'kernel':<12}{snap.kernel} ({snap.kernel_source})")
    print(f"{'comoving':<12}{'yes' if snap.cosmological else 'no'} ({snap.cosmological_source})")
    print(f"{'a':<12}{snap.scale_factor:.6g}")
    print(f"{'z':<12}{snap.redshift:.6g}")
    t = "unknown" if snap.time is None else f"{snap.time:.6g} Gyr"
    print(f"{'t':<12}{t} ({snap.time_source})")
    c = snap.cosmology
    print(f"{'cosmology':<12}Ω_m {c.Omega_m:g}, Ω_Λ {c.Omega_Lambda:g}, Ω_b "
          f"{'not stated' if c.Omega_b is None else f'{c.Omega_b:g}'}, h {c.h:g} ({c.source})")
    print(f"{'velocities':<12}{snap.velocity_convention}")
    if snap.counts[0] and "Temperature" in snap.fields(0):
        print(f"{'temperature':<12}{snap.temperature_source(0)}")
    for key in ("Time", "Redshift", "BoxSize", "Omega0", "OmegaLambda", "HubbleParam"):   # as the header states
        extra = f" ({h['BoxSize_source']})" if key == "BoxSize" else \
            f" ({h['Time_source']})" if key == "Time" and h.get("Time_source", "header") != "header" else ""
        print(f"{key:<12}{h[key]:g}{extra}")
    print(f"{'periodic':<12}{'yes' if snap.periodic else 'no'} ({snap.periodic_source})")
    if "Chunk" in h:
        which = f"file {h['Chunk']['file']}" if h["Chunk"]["file"] is not None else "this file"
        what = ("it holds every particle of the header's totals" if h["Chunk"]["complete"] else
                "counts below are this file's")
        print(f"{'chunk':<12}{which} of {h['Chunk']['of']}: {what}; the header's totals for the whole "
              f"snapshot are {h['NumPart_Total_Snapshot']}")
    print(f"{'NumFiles':<12}{h['NumFilesPerSnapshot']}")
    print(f"{'NumPart':<12}{h['NumPart_Total']}")
    print(f"{'MassTable':<12}{h['MassTable']}")
    for t, fields in info.items():
        print(f"PartType{t}  {snap.counts[t]} particles")
        for name, kind in fields.items():
            print(f"    {name:<26}{kind}")
    for path, tag, size in snap.unidentified():
        print(f"unidentified block {tag} ({size} bytes) in {path}")
    return 0

