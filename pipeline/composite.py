"""Compositing: layers stacked bottom to top over opaque black with Porter–Duff over, and point
layers (stars as antialiased points, black holes as antialiased circles) drawn by the C core.

* ``over(rgb, rgba)``: C = α·T + (1 − α)·B per channel, in place (core/composite.c);
* ``draw_points(rgb, layer, x, y, values, extent, shape, rows)``: a points or circles layer into a
  stripe of rows of the (ny, nx) plane (core/points.c; positions in the plane's length units);
* ``frame(scene, sph_rgba, particles, extent, shape, rows)``: the whole stack for one stripe;
* the ``composite`` stage command: ``{snap}.layers`` + ``{snap}.particles`` -> a PNG/TIFF frame.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import _core
from .errors import InputError
from .progress import Progress


def over(rgb: np.ndarray, rgba: np.ndarray, threads: int | None = None) -> np.ndarray:
    """Composite a straight-alpha RGBA layer over an RGB frame in place (C-contiguous float32
    frame; the layer float32, or uint16 as the colormap stage stores it (value / 65535), of the
    same rows × columns); returns ``rgb``."""
    if rgb.dtype != np.float32 or not rgb.flags.c_contiguous or rgb.shape[-1] != 3:
        raise InputError("frame must be a C-contiguous float32 (..., 3) array",
                         where="over", value=(rgb.dtype, rgb.shape))
    u16 = np.asarray(rgba).dtype == np.uint16
    rgba = np.ascontiguousarray(rgba, dtype=np.uint16 if u16 else np.float32)
    if rgba.shape[:-1] != rgb.shape[:-1] or rgba.shape[-1] != 4:
        raise InputError(f"layer shape {rgba.shape} does not fit frame {rgb.shape}", where="over")
    lib = _core.lib()
    fn, kind = (lib.gaepsi_over_u16, "uint16_t *") if u16 else (lib.gaepsi_over, "float *")
    code = fn(_core.ptr(rgb, "float *"), _core.ptr(rgba, kind), rgb.size // 3,
              _core.threads(threads))
    _core.check(code, "gaepsi_over")
    return rgb


def point_reach(layer) -> float:
    """How far (pixels) from its position a points/circles layer can draw a particle."""
    if layer.kind == "points":
        return layer.size / 2.0
    radius = layer.rmax if layer.radius_by == "log_mass" else layer.scale
    return radius + layer.width / 2.0


def circle_radii(layer, values) -> np.ndarray:
    """Ring radii in pixels: clip(scale · log10(mass · mass_unit), min, max), or scale if fixed."""
    if layer.radius_by == "fixed":
        return None
    m = np.asarray(values, dtype=np.float64) * layer.mass_unit
    with np.errstate(divide="ignore", invalid="ignore"):
        r = layer.scale * np.log10(m)
    r = np.clip(np.where(m > 0, r, layer.rmin), layer.rmin, layer.rmax)
    return np.ascontiguousarray(r)


def draw_points(rgb: np.ndarray, layer, x, y, values, extent, shape, rows=None,
                threads: int | None = None) -> np.ndarray:
    """Draw a points/circles layer into ``rgb`` = rows [j0, j1) of the (ny, nx) plane over
    ``extent`` (x → columns, y → rows), in place. ``values``: the masses for circles sized by
    mass (None otherwise). Positions outside the stripe are simply not drawn; the bytes of a
    stripe equal the same rows of a whole frame, whatever the split or thread count."""
    ny, nx = shape
    j0, j1 = rows if rows is not None else (0, ny)
    if rgb.shape != (j1 - j0, nx, 3) or rgb.dtype != np.float32 or not rgb.flags.c_contiguous:
        raise InputError(f"stripe must be C-contiguous float32 ({j1 - j0}, {nx}, 3)",
                         where=f"layer {layer.name!r}", value=(rgb.dtype, rgb.shape))
    xmin, xmax, ymin, ymax = (float(e) for e in extent)
    px = np.ascontiguousarray((np.asarray(x, dtype=np.float64) - xmin) / ((xmax - xmin) / nx))
    py = np.ascontiguousarray((np.asarray(y, dtype=np.float64) - ymin) / ((ymax - ymin) / ny))
    color = np.asarray(layer.color, dtype=np.float32)
    lib, threads = _core.lib(), _core.threads(threads)
    out, n = _core.ptr(rgb, "float *"), len(px)
    if layer.kind == "points":
        code = lib.gaepsi_draw_points(out, j1 - j0, nx, j0, _core.ptr(px, "double *"),
                                      _core.ptr(py, "double *"), n, layer.size,
                                      _core.ptr(color, "float *"), layer.opacity, threads)
    else:
        radii = circle_radii(layer, values)
        if radii is None:
            radii = np.full(n, layer.scale)
        if len(radii) != n:
            raise InputError(f"{len(radii)} masses for {n} positions", where=f"layer {layer.name!r}")
        code = lib.gaepsi_draw_circles(out, j1 - j0, nx, j0, _core.ptr(px, "double *"),
                                       _core.ptr(py, "double *"), _core.ptr(radii, "double *"), n,
                                       layer.width, _core.ptr(color, "float *"), layer.opacity,
                                       threads)
    _core.check(code, f"drawing layer {layer.name!r}")
    return rgb


def point_values(layer, fields: dict):
    """The per-particle values a point layer needs from its species' fields (masses or None)."""
    if layer.kind == "circles" and layer.radius_by == "log_mass":
        return fields[layer.mass_field]
    return None


def frame(scene, sph_rgba: dict, particles: dict, extent, shape, rows=None,
          threads: int | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """Stack a scene's layers, bottom to top, over opaque black for rows [j0, j1) -> float32
    (rows, nx, 3) in [0, 1]. ``sph_rgba``: layer name -> RGBA stripe; ``particles``: particle type
    -> {field: array} in the cuboid frame (a type absent or empty draws nothing). ``out``: a
    float32 array of that shape to fill (its old contents are cleared), else a new one."""
    ny, nx = shape
    j0, j1 = rows if rows is not None else (0, ny)
    if out is None:
        rgb = np.zeros((j1 - j0, nx, 3), dtype=np.float32)
    else:
        if out.shape != (j1 - j0, nx, 3) or out.dtype != np.float32:
            raise InputError(f"out must be float32 ({j1 - j0}, {nx}, 3)", where="frame",
                             value=(out.dtype, out.shape))
        rgb = out
        rgb.fill(0.0)
    for layer in scene.layers:
        if layer.kind == "sph":
            over(rgb, sph_rgba[layer.name], threads)
            continue
        fields = particles.get(layer.species) or {}
        pos = fields.get("Coordinates")
        if pos is None or len(pos) == 0:
            continue
        draw_points(rgb, layer, pos[:, 0], pos[:, 1], point_values(layer, fields), extent,
                    shape, rows=(j0, j1), threads=threads)
    return rgb


# ---------------------------------------------------------------------------------------------
# The stage command


def read_particles(directory, scene) -> tuple[dict, dict]:
    """The point layers' particles from a remap stage's ``{snap}.particles`` directory ->
    (ptype -> {field: array (memory-mapped)}, meta)."""
    directory = Path(directory)
    try:
        meta = json.loads((directory / "meta.json").read_text())
    except FileNotFoundError:
        raise InputError("no meta.json: not a remap output", where=str(directory)) from None
    needs = scene.needs()
    out = {}
    for layer in scene.layers:
        if layer.kind == "sph" or layer.species in out:
            continue
        ptype = layer.species
        if int(meta.get("counts", {}).get(str(ptype), 0)) == 0:
            out[ptype] = {}
            continue
        fields = {}
        for name in needs[ptype]:
            path = directory / f"PartType{ptype}" / f"{name}.npy"
            if not path.exists():
                raise InputError(f"no {name} for particle type {ptype} (layer {layer.name!r})",
                                 where=str(path))
            fields[name] = np.load(path, mmap_mode="r")
        out[ptype] = fields
    return out, meta


def add_arguments(parser) -> None:
    parser.add_argument("layers", help="RGBA layers of one snapshot ({snap}.layers)")
    parser.add_argument("--particles", help="remapped particles ({snap}.particles), for point layers")
    parser.add_argument("--scene", required=True, help="scene file or name")
    parser.add_argument("--bits", type=int, choices=(8, 16), default=8)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--out", required=True, help="frame to write (.png or .tif)")


STRIPE_BYTES = 64 << 20   # a stripe's float frame plus its layers' rows (bounded memory)


def run(args) -> int:
    """Stripe by stripe: the layers' rows (memory-mapped) over black, the point layers drawn
    into the same rows, quantised (8 bits: dithered) and appended to the frame file."""
    from .colormap import _attr, read_layers
    from .images import FrameWriter
    from .images import passive_openmp
    passive_openmp()
    from .scene import load, skipped_layers
    scene = load(args.scene).without(skipped_layers(args.layers))   # optional layers it lacks
    if not scene.sph_layers:
        raise InputError("the scene has no sph layer; a frame takes its size from one",
                         where=str(args.scene))
    point_layers = [layer for layer in scene.layers if layer.kind != "sph"]
    if point_layers and not args.particles:
        raise InputError(f"layers {[layer.name for layer in point_layers]} draw particles: "
                         "give --particles {snap}.particles", where=str(args.scene))
    particles, _ = read_particles(args.particles, scene) if point_layers else ({}, {})
    planes, meta = read_layers(args.layers)
    for layer in scene.sph_layers:
        if layer.name not in planes:
            raise InputError(f"no layer {layer.name!r} (have {sorted(planes)})",
                             where=str(args.layers))
    ny, nx = meta["shape"]
    extent = [float(e) for e in _attr(meta["attributes"], "extent", args.layers)]
    rows = max(1, STRIPE_BYTES // (nx * (12 + 8 * len(scene.sph_layers) + 4)))
    out = FrameWriter(args.out, ny, nx, 3, bits=args.bits, threads=args.threads)
    progress = Progress(f"composite {args.out}", ny * nx, "px")
    # one set of stripe buffers, reused: fresh pages for every stripe would cost their zeroing
    rgb = np.empty((min(rows, ny), nx, 3), np.float32)
    sph_buf = {layer.name: np.empty((min(rows, ny), nx, 4), planes[layer.name].dtype)
               for layer in scene.sph_layers}
    try:
        for j0 in range(0, ny, rows):
            j1 = min(ny, j0 + rows)
            progress.update((j1 - j0) * nx)
            sph = {name: planes[name].read_into(j0, buf[:j1 - j0])
                   for name, buf in sph_buf.items()}
            out.write_rows(frame(scene, sph, particles, extent, (ny, nx), rows=(j0, j1),
                                 threads=args.threads, out=rgb[:j1 - j0]))
    except BaseException:
        out.abort()
        raise
    out.close()
    progress.done()
    return 0
