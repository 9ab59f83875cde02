"""``pipeline synth``: write a seeded synthetic snapshot sequence (``pipeline.synthetic``).

What is simulated comes from a scene (``--scene``: exactly what it needs) or from
``--species``/``--fields``; the box side is in kpc/h (comoving), the particle count n³ per type.
"""
from __future__ import annotations

import argparse
import time as _time

from ..constants import SPECIES, SPECIES_NAME
from ..errors import InputError
from ..synthetic.needs import ALWAYS, FIELDS, FORMATS, normalize_needs
from ..synthetic.writers import universe


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output directory (snap_000 …)")
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--scene", help="scene YAML or name (config/scenes/): simulate exactly what it needs")
    what.add_argument("--species", default=None,
                      help="comma list of gas,dm,stars,bh (default gas) when there is no scene")
    parser.add_argument("--fields", default="",
                        help="comma list of fields for every species given (besides Coordinates, "
                             "ParticleIDs, Masses); TYPE:FIELD restricts one to a species, e.g. "
                             "gas:Temperature,stars:StellarFormationTime")
    parser.add_argument("--n", type=int, default=32, help="particles per side (n³ gas) [32]")
    parser.add_argument("--snapshots", type=int, default=8, help="snapshots in the sequence [8]")
    parser.add_argument("--format", default="gadget2", choices=FORMATS)
    parser.add_argument("--files", type=int, default=1, help="files per snapshot [1]")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--box", type=float, default=25000.0, help="box side, kpc/h [25000]")
    parser.add_argument("--z-start", type=float, default=3.0)
    parser.add_argument("--z-end", type=float, default=0.0)
    parser.add_argument("--byteorder", choices=("little", "big"), default="little",
                        help="byte order of GADGET files [little]")
    parser.add_argument("--hdf5-layout", choices=("gadget3", "gadget4"), default="gadget3",
                        help="HDF5 layout [gadget3]")
    parser.add_argument("--workers", type=int, default=None, help="processes [min(2, cores)]")
    parser.add_argument("--velocities", action="store_true",
                        help="also write every species' Velocities (frames interpolated between "
                             "snapshots need them: pipeline interpolate)")


def needs_from_args(args) -> dict[int, list[str]]:
    """The needs dict from ``--scene`` or ``--species/--fields``."""
    if args.scene:
        if args.fields:
            raise InputError("a scene decides the fields; give --fields with --species only",
                             where="--fields", value=args.fields)
        from .. import scene
        return normalize_needs(scene.load(args.scene).needs())
    species = [s.strip() for s in (args.species or "gas").split(",") if s.strip()]
    for s in species:
        if s not in SPECIES:
            raise InputError(f"unknown species; one of {list(SPECIES)}", where="--species", value=s)
    needs = {SPECIES[s]: [] for s in species}
    for item in (f.strip() for f in args.fields.split(",") if f.strip()):
        if ":" in item:
            s, name = item.split(":", 1)
            if s not in species:
                raise InputError("species of the field is not in --species", where="--fields", value=item)
            needs[SPECIES[s]].append(name)
        else:
            matched = [p for p in needs if item in FIELDS[p]]
            if not matched:
                raise InputError("no species given makes this field", where="--fields", value=item)
            for p in matched:
                needs[p].append(item)
    return normalize_needs(needs)


def run(args: argparse.Namespace) -> int:
    needs = needs_from_args(args)
    if args.velocities:
        needs = normalize_needs({p: list(v) + ["Velocities"] for p, v in needs.items()})
    summary = "; ".join(f"{SPECIES_NAME[p]}: {', '.join(ALWAYS + tuple(f for f in v if f not in ALWAYS))}"
                        for p, v in needs.items())
    print(f"synth: {args.snapshots} snapshots of {args.n}^3, box {args.box:g} kpc/h, seed {args.seed}, "
          f"{args.format} x{args.files} file(s), z {args.z_start:g} -> {args.z_end:g}; {summary}",
          flush=True)
    start = _time.perf_counter()
    paths = universe(args.out, needs, n=args.n, snapshots=args.snapshots, box=args.box,
                     seed=args.seed, format=args.format, nfiles=args.files, z_start=args.z_start,
                     z_end=args.z_end, workers=args.workers,
                     byteorder="<" if args.byteorder == "little" else ">", hdf5_layout=args.hdf5_layout,
                     progress=lambda line: print(line, flush=True))
    print(f"synth: wrote {len(paths)} snapshots to {args.out} in {_time.perf_counter() - start:.1f} s")
    return 0
