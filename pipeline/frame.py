"""One frame in memory: what ``pipeline render`` and ``pipeline huge`` (and the benches) share.

A frame is one snapshot seen through one remap with one scene, on a grid of ``shape = (ny, nx)``
pixels over the cuboid's image plane ``extent = (0, L1, 0, L2)`` (pixel (i, j) spans
[x0+i·dx, x0+(i+1)·dx) × [y0+j·dy, y0+(j+1)·dy), docs/conventions.md). The steps, each usable on
the whole frame or on a stripe of rows ``rows = (j0, j1)``:

* ``open_frame``: open the snapshot, check the scene against it, the cuboid and its geometry;
* ``read_particles``: exactly the scene's fields, positions remapped (x → columns, y → rows);
* ``raster_maps``: the mass and mean maps of every species an sph layer shows (``pipeline.raster``);
* ``colour_rows``: shade every sph layer (``colormap.shade``) and composite the stack
  (``composite.stack``) into RGB.

Nothing here writes files; the commands do (atomically, through their own outputs).
"""
from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass

import numpy as np

from .errors import InputError


@dataclass(frozen=True)
class Frame:
    """An opened snapshot and the frame's geometry. ``empty``: the species the scene needs that
    the snapshot has none of (nothing is read for them); ``scene``: the scene as this snapshot
    serves it (``Scene.served``: without optional layers it lacks a field for; None where the
    frame was opened for ``needs`` alone); ``needs``: ptype -> the fields read (Coordinates
    first); ``sph``: the types deposited by kernels (the others are points, kept inside the
    frame box); ``view``: what the frame looks at (``pipeline.view.View``: the cuboid or a
    region of it, periodic images); ``remap``: its ``Remap`` (None for a non-periodic snapshot);
    ``sides``: the frame box's sides (the cuboid's L1, L2, L3 when there is no region);
    ``kernel``: the SPH kernel the raster uses (pipeline.kernel.of_snapshot)."""
    snap: object
    view: object
    empty: frozenset
    shape: tuple | None
    scene: object = None
    kernel: str = "cubic"
    needs: dict | None = None
    sph: frozenset = frozenset()

    @property
    def remap(self):
        return self.view.remap

    @property
    def sides(self) -> tuple:
        return tuple(b - a for a, b in self.view.frame_box)

    @property
    def extent(self) -> tuple:
        return self.view.extent

    @property
    def dx(self) -> float:
        return self.sides[0] / self.shape[1]

    @property
    def dy(self) -> float:
        return self.sides[1] / self.shape[0]

    @property
    def geometry(self) -> dict:
        """What a density needs: ``{"pixel_area": dx·dy, "depth": the frame's depth}``."""
        return {"pixel_area": self.dx * self.dy, "depth": self.view.depth}


def open_frame(snapshot_path, scene, shape=None, matrix=None, box=None, quiet: bool = False,
               region=None, kernel=None, needs=None, true_box: bool = False,
               format1_blocks=None) -> Frame:
    """Open the snapshot (a path, or an opened ``pipeline.snapshot.Snapshot``; ``box``: the
    periodic side where the header's BoxSize is 0 or wrong),
    check the scene against it (``quiet``: without its warnings) and set up the view
    (``matrix``: text or 3×3; default identity, the whole box projected along z; ``region``: a
    ``pipeline.view.Region`` or None). A snapshot that is not periodic (BoxSize 0, an isolated
    run) is framed around its particles or the region's centre. ``kernel``: the SPH kernel,
    overriding the snapshot's own (pipeline.kernel.of_snapshot). ``scene`` None: the frame of
    ``needs`` (ptype -> fields; those with SmoothingLength are deposited by kernels), each
    field checked against the snapshot. ``true_box``: refuse a periodic snapshot whose BoxSize
    is a guess from its coordinates (the remap needs the true box). ``format1_blocks``: the
    block order of a GADGET format-1 file (``pipeline.snapshot.open``)."""
    from .kernel import of_snapshot
    from . import snapshot as snapshot_mod
    from .geometry import check_true_box, parse_matrix, snapshot_view
    from .remap import check_matrix

    if matrix is not None:
        matrix = parse_matrix(matrix) if isinstance(matrix, str) else check_matrix(matrix)
    # an opened Snapshot (pipeline.project, pipeline.render from a notebook) or a path
    if hasattr(snapshot_path, "read"):
        snap = snapshot_path
        snapshot_path = snap.files[0] if getattr(snap, "files", None) else "snapshot"
    else:
        snap = snapshot_mod.open(snapshot_path, box=box, format1_blocks=format1_blocks)
    where = str(snapshot_path)
    if true_box:
        check_true_box(snap, f"{where}: BoxSize", "give --box")
    if scene is not None:
        hush = contextlib.redirect_stderr(io.StringIO()) if quiet else contextlib.nullcontext()
        with hush:
            scene = scene.served(snap, where=where)
            empty = frozenset(scene.check(snap, where=where))
        needs, sph = scene.needs(), frozenset(scene.raster_quantities())
    else:
        empty = frozenset(p for p in needs if not snap.counts[p])
        for ptype, fields in needs.items():      # refuse before any heavy work
            have = snap.fields(ptype) if ptype not in empty else fields
            missing = [f for f in fields if f not in have]
            if missing:
                raise InputError(f"the scene needs {missing}, the snapshot has (or can derive) "
                                 f"only {have}", where=f"{where}: PartType{ptype}")
        sph = frozenset(p for p, fields in needs.items() if "SmoothingLength" in fields)
    needs = {int(t): ["Coordinates"] + [f for f in fields if f != "Coordinates"]
             for t, fields in needs.items()}
    view = snapshot_view(snap, needs, sph, shape, matrix, region, empty, where=where)
    return Frame(snap, view, empty, None if shape is None else tuple(shape), scene,
                 of_snapshot(snap, kernel), needs, sph)


def check_pixels(fr, shape, where: str = "--shape") -> None:
    """Refuse a shape whose pixels would be more than ``geometry.MAX_PIXEL_ASPECT`` times wider
    than tall (or taller than wide) on the frame's image plane (``render --shape 10x10000000`` of
    a cube), before any particle is read; name a shape of the plane's aspect instead."""
    from .geometry import check_pixel_aspect
    check_pixel_aspect(fr.sides[0], fr.sides[1], shape, where)


def read_particles(snap, scene, view, empty=(), threads=None, progress=None) -> dict:
    """ptype -> {field: array} of exactly ``scene.needs()``, positions in the frame's coordinates
    (``view.apply``: x → columns, y → rows, z → line of sight). Types in ``empty`` get {}
    (nothing read); types no sph layer shows keep only the particles inside the frame box."""
    out = {}
    sph = set(scene.raster_quantities())
    for ptype, names in scene.needs().items():
        if ptype in empty:
            out[ptype] = {}
            continue
        fields = {"Coordinates": view.apply(snap.read(ptype, "Coordinates"), threads=threads)}
        for name in names:
            if name != "Coordinates":
                fields[name] = np.asarray(snap.read(ptype, name))
        if ptype not in sph and hasattr(view, "inside"):
            keep = view.inside(fields["Coordinates"])
            if not keep.all():
                fields = {k: v[keep] for k, v in fields.items()}
        out[ptype] = fields
        if progress:
            progress(f"read {len(fields['Coordinates'])} particles of type {ptype} "
                     f"({', '.join(names)}) into the frame")
    return out


def raster_maps(scene, particles, shape, extent, accuracy="default", threads=None, rows=None,
                progress=None, view=None, kernel="cubic", meter=None, cols=None):
    """ptype -> (mass map, {field: mean map}) for every species an sph layer shows
    (``pipeline.raster.maps`` of ``scene.raster_quantities()``, the raster stage's loop): with a
    ``view`` every particle deposits what ``view.deposits`` says (its periodic images, its mass
    fraction inside the frame's depth); without one (huge mode, whose records already hold the
    deposits) the particles as they are. ``meter``: a ``pipeline.progress.Progress`` over the
    pixels of every species (``raster_pixels``), updated band by band (``raster.maps``).
    ``rows``, ``cols``: the window of the frame (default: all of it)."""
    from .raster import maps
    return maps(scene.raster_quantities(), particles, shape, extent, accuracy, threads, rows,
                progress, view, kernel, meter=meter, cols=cols)


def raster_pixels(scene, shape, rows=None) -> int:
    """The pixels ``raster_maps`` makes: the rows times nx, once per species an sph layer
    shows (the total of its ``meter``)."""
    ny, nx = shape
    j0, j1 = rows or (0, ny)
    return (j1 - j0) * nx * len(scene.raster_quantities())


def split_maps(maps: dict) -> tuple[dict, dict]:
    """``raster_maps``' ptype -> (mass, means) as (ptype -> mass, ptype -> means)."""
    return {p: m for p, (m, _) in maps.items()}, {p: mm for p, (_, mm) in maps.items()}


COLOUR_BLOCK_BYTES = 8 << 20   # float RGB rows composited and quantised at once (one buffer)


def colour_rows(scene, maps: dict, limits: dict, geometry: dict, particles: dict, extent, shape,
                rows=None, threads=None, step=None, bits=None, out=None, cols=None) -> np.ndarray:
    """The RGB of rows [j0, j1) (default: the whole frame) and columns [i0, i1) (``cols``,
    default all): ``(rows, columns, 3) float32`` in [0, 1], or with ``bits=8`` the ``uint8``
    pixels ``pipeline.quantize`` makes of them (dithered by the frame's global rows and
    columns), written into ``out`` if given.

    The scene's stack, bottom to top over opaque black: every sph layer is shaded from ``maps``
    (``raster_maps`` of the same rows) with its ``limits`` and composited in the same pass
    (``colormap.shade_over``: the bytes of ``shade`` + ``composite.over``), the points layers
    drawn from ``particles``. The rows go in blocks of about ``COLOUR_BLOCK_BYTES`` of float RGB,
    each finished (and quantised) before the next: with ``bits=8`` no float frame is ever held,
    and the bytes do not depend on the blocks. ``step(stage)``, if given, is called after each
    part of each block: "colour" (an sph layer), "points" (a points layer), "8-bit"."""
    from .colormap import shade_over
    from .composite import draw_points, point_values
    from .quantize import quantize
    ny, nx = shape
    j0, j1 = rows or (0, ny)
    i0, i1 = cols or (0, nx)
    n, w = j1 - j0, i1 - i0
    if bits not in (None, 8):
        raise InputError("colour_rows gives float or 8-bit rows", where="bits", value=bits)
    dtype = np.uint8 if bits else np.float32
    if out is None:
        out = np.empty((n, w, 3), dtype)
    elif out.shape != (n, w, 3) or out.dtype != dtype or not out.flags.c_contiguous:
        raise InputError(f"out must be C-contiguous {np.dtype(dtype)} {(n, w, 3)}",
                         where="colour_rows", value=(out.dtype, out.shape))
    mass, means = split_maps(maps)
    block = max(1, min(n, COLOUR_BLOCK_BYTES // max(1, 12 * w)))
    points = _PointBlocks(scene, particles, extent, shape, j0, j1, block)
    buf = np.empty((block, w, 3), np.float32) if bits else None
    tick = step or (lambda stage: None)
    for b0 in range(j0, j1, block):
        b1 = min(j1, b0 + block)
        rgb = buf[:b1 - b0] if bits else out[b0 - j0:b1 - j0]
        rgb.fill(0.0)
        for k, layer in enumerate(scene.layers):
            if layer.kind == "sph":
                s = slice(b0 - j0, b1 - j0)
                shade_over(layer, mass[layer.species][s],
                           {f: m[s] for f, m in means[layer.species].items()},
                           limits[layer.name], geometry["pixel_area"], geometry["depth"], rgb,
                           threads=threads)
                tick("colour")
                continue
            fields = points.fields(k, b0)
            if fields is not None:
                pos = fields["Coordinates"]
                draw_points(rgb, layer, pos[:, 0], pos[:, 1], point_values(layer, fields),
                            extent, shape, rows=(b0, b1), threads=threads, cols=(i0, i1))
            tick("points")
        if bits:
            quantize(rgb, 8, row0=b0, threads=threads, out=out[b0 - j0:b1 - j0], col0=i0)
            tick("8-bit")
    return out


class _PointBlocks:
    """Each points/circles layer's particles cut by the blocks of rows they can touch, each
    block's in particle order (the order drawing follows), so that drawing a block with its
    own particles gives the pixels that drawing it with all of them would."""

    def __init__(self, scene, particles: dict, extent, shape, j0: int, j1: int, block: int):
        from .composite import point_reach
        self.j0, self.block, self.layers = j0, block, {}
        ny = shape[0]
        dy = (float(extent[3]) - float(extent[2])) / ny
        nblocks = -(-(j1 - j0) // block)
        for k, layer in enumerate(scene.layers):
            fields = particles.get(layer.species) or {}
            pos = fields.get("Coordinates")
            if layer.kind == "sph" or pos is None or len(pos) == 0:
                continue
            r = (np.asarray(pos[:, 1], np.float64) - float(extent[2])) / dy - j0
            e = point_reach(layer) + 1.0               # pixels, with one to spare
            with np.errstate(invalid="ignore"):
                lo = np.floor((r - e) / block)
                hi = np.floor((r + e) / block)
            ok = (hi >= 0) & (lo < nblocks)            # NaN positions: none (not drawn anyway)
            lo = np.clip(lo[ok], 0, nblocks - 1).astype(np.int64)
            hi = np.clip(hi[ok], 0, nblocks - 1).astype(np.int64)
            index = np.flatnonzero(ok)
            count = hi - lo + 1
            which = np.repeat(index, count)            # particle order within each block ...
            blocks = np.repeat(lo, count) + (np.arange(len(which))
                                             - np.repeat(np.cumsum(count) - count, count))
            order = np.argsort(blocks, kind="stable")  # ... kept by a stable sort
            starts = np.searchsorted(blocks[order], np.arange(nblocks + 1))
            self.layers[k] = (fields, which[order], starts)

    def fields(self, k: int, b0: int):
        """Layer ``k``'s particle fields for the block starting at row ``b0`` (None: none)."""
        if k not in self.layers:
            return None
        fields, which, starts = self.layers[k]
        b = (b0 - self.j0) // self.block
        sel = which[starts[b]:starts[b + 1]]
        if len(sel) == 0:
            return None
        return {name: np.asarray(v)[sel] for name, v in fields.items()}
