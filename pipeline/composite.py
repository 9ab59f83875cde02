"""Compositing: layers stacked bottom to top over opaque black with Porter–Duff over, and point
layers (stars as antialiased points, black holes as antialiased circles) drawn by the C core.

* ``over(rgb, rgba)``: C = α·T + (1 − α)·B per channel, in place (core/composite.c);
* ``draw_points(rgb, layer, x, y, values, extent, shape, rows)``: a points or circles layer into a
  stripe of rows of the (ny, nx) plane (core/points.c; positions in the plane's length units);
* ``stack(scene, sph_rgba, particles, extent, shape, rows)``: the whole stack for one stripe;
* the ``composite`` stage command (pipeline/stages/composite.py): ``{snap}.layers`` +
  ``{snap}.particles`` -> a PNG/TIFF frame.
"""
from __future__ import annotations

import numpy as np

from . import _core
from .errors import InputError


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
                threads: int | None = None, cols=None) -> np.ndarray:
    """Draw a points/circles layer into ``rgb`` = rows [j0, j1) (columns [i0, i1): ``cols``,
    default all) of the (ny, nx) plane over ``extent`` (x → columns, y → rows), in place.
    ``values``: the masses for circles sized by mass (None otherwise). Positions outside the
    window are simply not drawn; the bytes of a window equal the same pixels of a whole frame,
    whatever the split or thread count."""
    ny, nx = shape
    j0, j1 = rows if rows is not None else (0, ny)
    i0, i1 = cols if cols is not None else (0, nx)
    if rgb.shape != (j1 - j0, i1 - i0, 3) or rgb.dtype != np.float32 or not rgb.flags.c_contiguous:
        raise InputError(f"stripe must be C-contiguous float32 ({j1 - j0}, {i1 - i0}, 3)",
                         where=f"layer {layer.name!r}", value=(rgb.dtype, rgb.shape))
    xmin, xmax, ymin, ymax = (float(e) for e in extent)
    px = np.ascontiguousarray((np.asarray(x, dtype=np.float64) - xmin) / ((xmax - xmin) / nx))
    if i0:
        px -= i0    # exact for every point near enough to reach the window: the same pixels
    py = np.ascontiguousarray((np.asarray(y, dtype=np.float64) - ymin) / ((ymax - ymin) / ny))
    color = np.asarray(layer.color, dtype=np.float32)
    lib, threads = _core.lib(), _core.threads(threads)
    out, n = _core.ptr(rgb, "float *"), len(px)
    if layer.kind == "points":
        code = lib.gaepsi_draw_points(out, j1 - j0, i1 - i0, j0, _core.ptr(px, "double *"),
                                      _core.ptr(py, "double *"), n, layer.size,
                                      _core.ptr(color, "float *"), layer.opacity, threads)
    else:
        radii = circle_radii(layer, values)
        if radii is None:
            radii = np.full(n, layer.scale)
        if len(radii) != n:
            raise InputError(f"{len(radii)} masses for {n} positions", where=f"layer {layer.name!r}")
        code = lib.gaepsi_draw_circles(out, j1 - j0, i1 - i0, j0, _core.ptr(px, "double *"),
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


def stack(scene, sph_rgba: dict, particles: dict, extent, shape, rows=None,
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
