"""``pipeline raster {snap}.particles --scene SCENE --shape NYxNX --out {snap}.maps.exr``: the
raster stage.

Reads a remap stage's particles folder once (``load_particles_dir``: each particle's periodic
images and depth fractions, ``View.deposits``), rasterises it band by band
(``pipeline.raster.rasterize(rows=...)``, bit-identical to a whole-frame render) and streams the
bands into one float maps file (pipeline.formats.maps.MapWriter): each type's mass per pixel (the
snapshot's mass unit) and mass-weighted means (``formats.maps.channel``).
Memory is one band, whatever the frame.
"""
from __future__ import annotations

import json
from pathlib import Path

from ..atomic import check_complete
from ..errors import InputError
from ..formats import particles
from ..formats.maps import channels_of
from ..geometry import parse_shape
from ..kernel import kernel_name
from ..progress import Bands, Progress, band_seconds
from ..raster import PRESETS, Deposited, maps as raster_maps


def parse_fields(text: str) -> dict[int, list[str]]:
    """'PartType0:Temperature,PartType0:Metallicity,PartType4' -> {0: [...], 4: []}."""
    out: dict[int, list[str]] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        kind, _, field = item.partition(":")
        if not kind.startswith("PartType") or not kind[8:].isdigit():
            raise InputError("expected PartTypeN[:Field]", where="--fields", value=item)
        names = out.setdefault(int(kind[8:]), [])
        if field and field not in names:
            names.append(field)
    return out


def load_particles_dir(directory, quantities: dict[int, list[str]], kernel=None) -> dict:
    """What the raster of a ``{snap}.particles`` directory (docs/stages.md) deposits, read once
    for all its bands: ``{"extent", "kernel", "attributes", "types": {ptype:
    pipeline.raster.Deposited or None (no particles)}}``, each particle's periodic images and
    depth fractions (``View.deposits``) already applied. ``kernel``: as ``raster_particles_dir``'s."""
    directory = Path(directory)
    check_complete(directory, "particles folder")
    meta_path = directory / "meta.json"
    meta = particles.read_meta(directory)
    if "extent" not in meta:
        raise InputError("no 'extent' key", where=f"{meta_path}")
    extent = tuple(float(v) for v in meta["extent"])
    view = None
    if meta.get("view"):             # periodic images and depth fractions (pipeline.view)
        from ..view import View
        view = View.from_meta(meta["view"], where=str(meta_path))
    kernel = kernel_name(kernel if kernel is not None else meta.get("kernel"),
                         "--kernel" if kernel is not None else f"{meta_path}: kernel")
    types = {}
    for ptype, names in sorted(quantities.items()):
        if particles.count(meta, ptype) == 0 or not particles.has_type(directory, ptype):
            types[ptype] = None
            continue
        pos = particles.load(directory, ptype, "Coordinates")
        if pos.ndim != 2 or pos.shape[1] < 2:
            raise InputError(f"Coordinates must be (N, 3), not {pos.shape}",
                             where=str(directory / f"PartType{ptype}" / "Coordinates.npy"))
        fields = {"Coordinates": pos}
        fields.update((name, particles.load(directory, ptype, name))
                      for name in ("SmoothingLength", "Masses", *names))
        types[ptype] = Deposited.of(fields, names, view, kernel)
    attributes = {"extent": json.dumps(list(extent)),
                  "sides": json.dumps(meta.get("sides")),
                  "redshift": json.dumps(meta.get("redshift")),
                  "time": json.dumps(meta.get("time")), "kernel": json.dumps(kernel),
                  "skipped_layers": json.dumps(meta.get("skipped_layers") or [])}
    return {"extent": extent, "kernel": kernel, "attributes": attributes, "types": types}


def raster_particles_dir(directory, quantities: dict[int, list[str]], shape, accuracy="default",
                         threads=None, rows=None, kernel=None, loaded=None):
    """Channels (``formats.maps.channel``: each type's mass map and mean maps) and attributes of a
    ``{snap}.particles`` directory (docs/stages.md); ``rows=(j0, j1)``: only those rows.
    ``kernel``: the SPH kernel, by default the snapshot's as remap recorded it in meta.json (the
    cubic spline where it names none). ``loaded``: ``load_particles_dir``'s result, so that
    the bands of one frame read the particles and make their periodic images once."""
    if loaded is None:
        loaded = load_particles_dir(directory, quantities, kernel)
    maps = raster_maps(quantities, loaded["types"], shape, loaded["extent"], accuracy, threads,
                       rows, kernel=loaded["kernel"], source=str(directory))
    return channels_of(quantities, maps), dict(loaded["attributes"])


def add_arguments(parser) -> None:
    parser.add_argument("particles", help="{snap}.particles directory (written by pipeline remap)")
    parser.add_argument("--scene", default=None, help="scene file or name: which maps to make")
    parser.add_argument("--fields", default=None,
                        help="instead of --scene: PartTypeN[:Field],... e.g. PartType0:Temperature")
    parser.add_argument("--shape", required=True, help="image size NYxNX")
    parser.add_argument("--accuracy", default="default", choices=sorted(PRESETS),
                        help="raster accuracy preset (docs/accuracy.md)")
    parser.add_argument("--threads", type=int, default=None, help="OpenMP threads")
    parser.add_argument("--kernel", default=None,
                        help="SPH kernel (pipeline.kernel.NAMES; default: the snapshot's, from "
                             "meta.json, else cubic)")
    parser.add_argument("--out", required=True, help="output float maps, {snap}.maps.exr")


def refuse_empty(directory, quantities, loaded) -> None:
    """A frame with nothing in view is an error, not a black image (as ``pipeline render``'s):
    the sph types have particles but none of them deposits on the frame (a region placed where
    the particles are not) and no points type has one inside it."""
    types = [t for p, t in loaded["types"].items() if t is not None]
    if not types or any(len(t.pos) for t in types):
        return                                    # something to draw, or no particles at all
    meta = particles.read_meta(Path(directory))
    if any(particles.count(meta, p) for p in range(6) if p not in quantities):
        return                                    # points inside the frame box (remap kept those)
    region = (meta.get("view") or {}).get("region")
    sides = [round(b - a, 6) for a, b in (meta.get("view") or {}).get("frame", [])]
    raise InputError("no particles in view: the frame would be black"
                     + (f" (region {region}, frame sides {sides})" if region else ""),
                     where=f"{directory}: {meta.get('snapshot', 'snapshot')}")


BAND_BYTES = 1 << 30   # maps rendered per band at most (tall bands amortise each particle's set-up)
BAND_SECONDS = 3.0     # a band's time, once the rate is known (pipeline.progress.Bands)


def run(args) -> int:
    """The maps band by band (``rasterize(rows=...)``, bit-identical to a whole-frame render)
    into one streamed file (pipeline.formats.maps.MapWriter): memory is one band, whatever the frame."""
    from ..formats.maps import MapWriter
    if (args.scene is None) == (args.fields is None):
        raise InputError("give exactly one of --scene and --fields", where="pipeline raster")
    if args.scene is not None:
        from .. import scene as scene_mod
        scene = scene_mod.load(args.scene).without(scene_mod.skipped_layers(args.particles))
        quantities = scene.raster_quantities()
    else:
        quantities = parse_fields(args.fields)
    shape = parse_shape(args.shape)
    if not quantities:
        raise InputError("the scene has no sph layer: nothing to rasterise", where="--scene")
    ny, nx = shape
    nch = sum(1 + len(f) for f in quantities.values())
    band = max(64, BAND_BYTES // (nx * 12 * nch) // 64 * 64)   # whole 64-row tiles of the file
    out = None
    loaded = load_particles_dir(args.particles, quantities, args.kernel)   # once, for every band
    refuse_empty(args.particles, quantities, loaded)
    progress = Progress(f"raster {args.out}", ny * nx, "px", announce=True)
    # bands of whole 64-row tiles: 64 rows first, then about BAND_SECONDS each (at most `band`;
    # longer where a band's own cost would exceed 5%: progress.band_seconds), so the first
    # progress line comes within seconds, whatever the frame
    try:
        count = sum(len(t.pos) for t in loaded["types"].values() if t is not None)
        for j0, j1 in Bands(ny, band, seconds=band_seconds(count, BAND_SECONDS)):
            channels, attributes = raster_particles_dir(args.particles, quantities, shape,
                                                        args.accuracy, args.threads,
                                                        rows=(j0, j1), loaded=loaded)
            if out is None:
                out = MapWriter(args.out, list(channels), shape, attributes)
            out.write_rows(j0, channels)
            progress.update((j1 - j0) * nx)
    except BaseException:
        if out is not None:
            out.abort()
        raise
    out.close()
    progress.done()
    return 0

