"""``pipeline remap SNAPSHOT --scene SCENE --matrix M --out {snap}.particles``: the remap stage.

Reads exactly the scene's fields (``Scene.needs()``), puts every position into the frame's
coordinates (``pipeline.view.View``: the remap cuboid or a region of it; x → image columns,
y → rows, z → the line of sight), keeps the points layers' particles inside the frame box, and
writes the ``{snap}.particles`` folder (docs/stages.md): ``PartType<p>/<Field>.npy`` and
``meta.json``, atomically (pipeline/atomic.py).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..geometry import is_periodic, parse_matrix, snapshot_view
from ..kernel import of_snapshot
from ..progress import Progress
from ..remap import matrix_for_shape, parse_aspect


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


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return value.decode("latin-1")
    return value


def _remap_coordinates(snap, ptype, remap, path, threads) -> int:
    """Remap one type's Coordinates file by file into a memory-mapped .npy (memory: one file's
    particles, not the snapshot's). ``remap``: a ``Remap`` or a ``pipeline.view.View`` (the
    frame's coordinates). Returns the particle count."""
    per_file = [int(h["NumPart_ThisFile"][ptype]) for h in snap.file_headers]
    total = sum(per_file)
    out = np.lib.format.open_memmap(path, mode="w+", dtype=np.float64, shape=(total, 3))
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


def run(args) -> int:
    from ..atomic import atomic_dir
    from .. import snapshot as snapshot_mod

    if (args.scene is None) == (args.needs is None):
        raise InputError("give exactly one of --scene or --needs", where="pipeline remap")
    scene = None
    if args.scene is not None:
        from .. import scene as scene_mod
        scene = scene_mod.load(args.scene)
        needs = scene.needs()
    else:
        needs = parse_needs(args.needs)
    needs = {int(t): (["Coordinates"] + [f for f in fields if f != "Coordinates"])
             for t, fields in needs.items()}
    if args.thickness is not None and args.shape_aspect is None:
        raise InputError("--thickness goes with --shape-aspect", where="--thickness", value=args.thickness)
    matrix = (parse_matrix(args.matrix) if args.matrix is not None else
              matrix_for_shape(parse_aspect(args.shape_aspect), thickness=args.thickness))

    snap = snapshot_mod.open(args.snapshot, box=args.box)
    header = dict(snap.header)
    box = header.get("BoxSize")
    from ..view import Region
    region = Region.from_cli(args.center, args.size, args.radius)
    periodic = is_periodic(snap)
    if periodic and (header.get("BoxSize_source") == "inferred" or not box or not float(box) > 0):
        raise InputError(f"the header's BoxSize is 0 (a guess from the coordinates is {box}); the remap "
                         "needs the true periodic box: give --box", where=f"{args.snapshot}: BoxSize")
    skipped = []
    if scene is not None:                    # names the layer that needs a missing field
        served = scene.served(snap, where=str(args.snapshot))
        skipped = [l.name for l in scene.layers if l not in served.layers]
        served.check(snap, where=str(args.snapshot))
        needs = {int(t): (["Coordinates"] + [f for f in fields if f != "Coordinates"])
                 for t, fields in served.needs().items()}
    for ptype, fields in needs.items():      # refuse before any heavy work
        have = snap.fields(ptype) if snap.counts[ptype] else fields
        missing = [f for f in fields if f not in have]
        if missing:
            raise InputError(f"the scene needs {missing}, the snapshot has (or can derive) only {have}",
                             where=f"{args.snapshot}: PartType{ptype}")
    sph = {p for p, fields in needs.items() if "SmoothingLength" in fields}
    view = snapshot_view(snap, needs, sph, None, matrix, region, where=str(args.snapshot))
    remap = view.remap

    counts = {}
    # one field of one type at a time: rate and ETA in the job's log every few seconds
    progress = Progress(f"remap {args.out}", sum(snap.counts[t] * len(f) for t, f in needs.items()),
                        "values", announce=True)
    with atomic_dir(args.out) as tmp:
        for ptype, fields in needs.items():
            folder = Path(tmp) / f"PartType{ptype}"
            folder.mkdir()
            coords = folder / "Coordinates.npy"
            counts[str(ptype)] = _remap_coordinates(snap, ptype, view, coords, args.threads)
            progress.update(snap.counts[ptype])
            keep = None
            if ptype not in sph and counts[str(ptype)]:   # points: those inside the frame box
                pos = np.load(coords)
                keep = view.inside(pos)
                if keep.all():
                    keep = None
                else:
                    np.save(coords, pos[keep])
                    counts[str(ptype)] = int(keep.sum())
                del pos
            for name in fields[1:]:
                values = np.asarray(snap.read(ptype, name))
                np.save(folder / f"{name}.npy", values if keep is None else values[keep])
                progress.update(snap.counts[ptype])
        sides = [b - a for a, b in view.frame]
        meta = {"snapshot": str(args.snapshot), "box": remap.box if remap else 0.0,
                "matrix": (remap.matrix if remap else np.eye(3, dtype=int)).tolist(),
                "sides": sides, "extent": list(view.extent),
                **snap.time_meta(), "header": _jsonable(header), "counts": counts,
                "remap": remap.meta() if remap else None, "view": _jsonable(view.meta()),
                "skipped_layers": skipped, "kernel": of_snapshot(snap)}
        (Path(tmp) / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    progress.done()
    print(f"{args.out}: {sum(counts.values())} particles in the frame "
          f"{' x '.join(f'{s:.6g}' for s in sides)}{'' if remap else ' (not periodic)'}")
    return 0

