"""``pipeline remap SNAPSHOT --scene SCENE --matrix M --out {snap}.particles``: the remap stage.

Reads exactly the scene's fields (``Scene.needs()``), puts every position into the frame's
coordinates (``pipeline.view.View``: the remap cuboid or a region of it; x → image columns,
y → rows, z → the line of sight), keeps the points layers' particles inside the frame box, and
writes the ``{snap}.particles`` folder (docs/stages.md): ``PartType<p>/<Field>.npy`` and
``meta.json``, atomically (pipeline/atomic.py).
"""
from __future__ import annotations

from ..errors import InputError
from ..geometry import parse_matrix
from ..progress import Progress
from ..remap import matrix_for_shape, parse_aspect
from .options import add_format1_argument, format1_blocks_of


def add_arguments(parser) -> None:
    parser.add_argument("snapshot", help="snapshot file, or the prefix of a multi-file snapshot")
    parser.add_argument("--scene", help="scene file or name: only its needs() are read")
    parser.add_argument("--needs", help='instead of --scene: "0:Coordinates,Masses;4:Coordinates"')
    how = parser.add_mutually_exclusive_group(required=True)
    how.add_argument("--matrix", help='unimodular integer matrix, rows ";"-separated: "3,1,0;2,1,0;0,2,1"')
    how.add_argument("--shape-aspect", metavar="W:H",
                     help="find a slab matrix with this image aspect (see find_matrices)")
    parser.add_argument("--thickness", type=float, default=None,
                        help="with --shape-aspect: slab thickness L3 / box (default 1/64)")
    parser.add_argument("--box", type=float, default=None,
                        help="periodic box side (default: the header's BoxSize)")
    parser.add_argument("--center", default=None, metavar="X,Y,Z|auto",
                        help="a region's centre in the snapshot's coordinates, or auto: the potential "
                             "minimum, else shrinking spheres (docs/remap.md, Regions)")
    parser.add_argument("--size", default=None, metavar="LX,LY,LZ",
                        help="the region's sides along the frame's axes (one length: a cube)")
    parser.add_argument("--radius", default=None, metavar="R", help="instead of --size: a cube of side 2R")
    add_format1_argument(parser)
    parser.add_argument("--threads", type=int, default=None, help="OpenMP threads (default: all cores)")
    parser.add_argument("--out", required=True, help="output directory {snap}.particles")


def parse_needs(text: str) -> dict[int, list[str]]:
    """``"0:Coordinates,Masses;4:Coordinates"`` -> {0: [...], 4: [...]}."""
    needs: dict[int, list[str]] = {}
    for part in (p for p in text.replace(" ", "").split(";") if p):
        ptype, sep, names = part.partition(":")
        if not sep or not ptype.isdigit() or not names:
            raise InputError('expected "TYPE:Field,Field;TYPE:..."', where="--needs", value=part)
        needs[int(ptype)] = [n for n in names.split(",") if n]
    return needs


def run(args) -> int:
    from ..atomic import atomic_dir
    from ..formats.particles import frame_meta, jsonable, write_meta, write_type
    from ..frame import open_frame
    from ..view import Region

    if (args.scene is None) == (args.needs is None):
        raise InputError("give exactly one of --scene or --needs", where="pipeline remap")
    scene = None
    if args.scene is not None:
        from .. import scene as scene_mod
        scene = scene_mod.load(args.scene)
    if args.thickness is not None and args.shape_aspect is None:
        raise InputError("--thickness goes with --shape-aspect", where="--thickness", value=args.thickness)
    matrix = (parse_matrix(args.matrix) if args.matrix is not None else
              matrix_for_shape(parse_aspect(args.shape_aspect), thickness=args.thickness))
    region = Region.from_cli(args.center, args.size, args.radius)
    fr = open_frame(args.snapshot, scene, matrix=matrix, box=args.box, region=region,
                    needs=None if scene else parse_needs(args.needs), true_box=True,
                    format1_blocks=format1_blocks_of(args))
    snap, view, remap, needs, sph = fr.snap, fr.view, fr.remap, fr.needs, fr.sph
    skipped = [l.name for l in scene.layers if l not in fr.scene.layers] if scene else []

    counts = {}
    # one field of one type at a time: rate and ETA in the job's log every few seconds
    progress = Progress(f"remap {args.out}", sum(snap.counts[t] * len(f) for t, f in needs.items()),
                        "values", announce=True)
    with atomic_dir(args.out) as tmp:
        for ptype, fields in needs.items():
            counts[str(ptype)] = write_type(tmp, snap, view, ptype, fields, ptype not in sph,
                                            args.threads, progress=progress.update)
        meta = {**frame_meta(args.snapshot, snap, view), "counts": counts,
                "remap": remap.meta() if remap else None, "view": jsonable(view.meta()),
                "skipped_layers": skipped, "kernel": fr.kernel}
        write_meta(tmp, meta)
    progress.done()
    print(f"{args.out}: {sum(counts.values())} particles in the frame "
          f"{' x '.join(f'{s:.6g}' for s in fr.sides)}{'' if remap else ' (not periodic)'}")
    return 0
