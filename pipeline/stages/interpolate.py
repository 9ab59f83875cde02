"""``pipeline interpolate A B --scale-factor a | --redshift z | --time t | --fraction f --out FILE``:
a snapshot between two others, its particles moved along their orbits (pipeline/interpolate.py
has the rules; docs/interpolation.md the accuracy).

Writes one HDF5 file in the GADGET-4 layout, atomically: the fields the scene needs (``--scene``)
or those given (``--needs``), else every field stored in both; always Coordinates, Velocities,
ParticleIDs and Masses. Prints one line: the target's a, z and t, and the particles paired,
changed type or present in one snapshot only.
"""
from __future__ import annotations

from ..errors import InputError
from .options import add_format1_argument, format1_blocks_of


def add_arguments(parser) -> None:
    parser.add_argument("a", metavar="A", help="the earlier snapshot (file, or multi-file prefix)")
    parser.add_argument("b", metavar="B", help="the later snapshot of the same run")
    when = parser.add_mutually_exclusive_group(required=True)
    when.add_argument("--scale-factor", type=float, help="target scale factor, in [a_A, a_B]")
    when.add_argument("--redshift", type=float, help="target redshift, in [z_B, z_A]")
    when.add_argument("--time", type=float,
                      help="target time in Gyr: cosmic time (a non-cosmological run: the code's time, in Gyr)")
    when.add_argument("--fraction", type=float, help="fraction of the way from A to B, in [0, 1], of --spacing")
    parser.add_argument("--spacing", default="log_a", choices=("log_a", "a", "time"),
                        help="what --fraction is a fraction of (default: ln a)")
    parser.add_argument("--scene", help="scene file or name: write only the fields it needs")
    parser.add_argument("--needs", help='instead of --scene: "0:Density,SmoothingLength;1:"')
    parser.add_argument("--box", type=float, default=None, help="periodic box side when the headers have 0")
    add_format1_argument(parser)
    parser.add_argument("--threads", type=int, default=None, help="OpenMP threads (default: all cores)")
    parser.add_argument("--out", required=True, help="output snapshot, a .hdf5 file")


def run(args) -> int:
    from .. import interpolate, snapshot
    if args.scene is not None and args.needs is not None:
        raise InputError("give --scene or --needs, not both", where="pipeline interpolate")
    needs = None
    if args.scene is not None:
        from ..scene import load
        needs = load(args.scene).needs()
    elif args.needs is not None:
        needs = parse_needs(args.needs)
    if not str(args.out).endswith(".hdf5"):
        raise InputError("the output is an HDF5 snapshot: its name must end in .hdf5", where="--out",
                         value=args.out)
    blocks = format1_blocks_of(args)
    snap_a = snapshot.open(args.a, box=args.box, format1_blocks=blocks)
    snap_b = snapshot.open(args.b, box=args.box, format1_blocks=blocks)
    ea, eb = interpolate.epoch(snap_a), interpolate.epoch(snap_b)
    tgt = interpolate.target(ea, eb, scale_factor=args.scale_factor, redshift=args.redshift, time=args.time,
                             fraction=args.fraction, spacing=args.spacing)
    report = interpolate.Report()
    particles, header = interpolate.between(snap_a, snap_b, tgt, needs=needs, threads=args.threads, report=report)
    interpolate.write(args.out, particles, header)
    when = f"a = {tgt.a:.6g} (z = {tgt.redshift:.4g}, t = {tgt.t:.4g} Gyr)" if tgt.cosmological else f"t = {tgt.t:.6g} Gyr"
    print(f"interpolate: {args.out} at {when}, s = {tgt.s:.4f}: {report.pairs} paired ({report.method}), "
          f"{report.type_changed} changed type, {report.only_a} in A only, {report.only_b} in B only; "
          f"written {sum(report.written.values())}")
    return 0


def parse_needs(text: str) -> dict:
    """``"0:Density,SmoothingLength;1:"`` -> {0: ["Density", "SmoothingLength"], 1: []}."""
    needs: dict = {}
    for part in filter(None, (p.strip() for p in text.split(";"))):
        ptype, sep, names = part.partition(":")
        if not sep or not ptype.strip().isdigit():
            raise InputError('expected "TYPE:Field,Field;TYPE:..."', where="--needs", value=part)
        needs[int(ptype)] = [n.strip() for n in names.split(",") if n.strip()]
    return needs
