"""Colour mapping of raster maps into straight-alpha RGBA layers (the C core does the pixels).

A layer's colour table (``table``) is sampled here in Python — the paper's fiducial gas map
``gaepsi_gas`` (black → dark red → yellow → blue), any matplotlib colour map by name, or a list of
colours as equally spaced stops (RGBA stops may carry opacity: the SFR overlay is a table from
transparent to opaque dark blue). ``core/colormap.c`` maps every pixel, O(pixels), threaded over
stripes of rows:

* value v: ``density`` → mass / (pixel area × depth L3); otherwise the mass-weighted mean field;
* t = clip((log10 v − log10 vmin) / (log10 vmax − log10 vmin), 0, 1); colour and table alpha are
  linearly interpolated at t·(N−1) in the N-entry table;
* simple mode: alpha = table alpha × layer opacity;
* intensity mode: alpha additionally × f_m, u = (log10 M − log10 Mmin)/(log10 Mmax − log10 Mmin),
  f_m = clip((u − a)/(b − a), 0, 1) ** gamma (M the pixel's mass);
* v ≤ 0 or NaN (and in intensity mode M ≤ 0 or NaN): fully transparent (0, 0, 0, 0), never NaN.

The limits (vmin/vmax, mmin/mmax) come from pipeline/limits.py, the one rule; the ``colormap``
command is the stage (pipeline/stages/colormap.py).
"""
from __future__ import annotations

import numpy as np

from . import _core
from .colortable import TABLE_SIZE, table  # noqa: F401  (colormap.table stays public)
from .errors import InputError
from .limits import layer_value, value_scale


# ---------------------------------------------------------------------------------------------
# Array level (render, the stages and huge mode call these, on whole frames or stripes)


def shade(layer, mass, means, limits: dict, pixel_area: float, depth: float,
          threads: int | None = None, dtype=np.float32, out: np.ndarray | None = None
          ) -> np.ndarray:
    """Straight-alpha RGBA ``(rows, nx, 4) float32`` of one sph layer on any stripe of rows
    (``dtype=np.uint16``: the same colours as round(c · 65535), the stage's stored form).

    ``mass``: the mass map M (snapshot mass units per pixel); ``means``: field name -> mass-
    weighted mean map; ``limits`` from ``compute_limits`` (or a limits file); ``pixel_area`` =
    dx·dy and ``depth`` = L3 (the cuboid depth) make density = M / (pixel_area · depth).
    float32 maps (as the raster stage stores them) are read as they are, others as float64.
    ``out``: a C-contiguous (rows, nx, 4) array of ``dtype`` to fill (a reused stripe buffer).
    """
    value = layer_value(layer, mass, means)
    same = value is mass                       # a density layer: the core takes one logarithm
    f32 = np.asarray(mass).dtype == np.float32 and np.asarray(value).dtype == np.float32
    mass = np.ascontiguousarray(mass, dtype=np.float32 if f32 else np.float64)
    value = mass if same else np.ascontiguousarray(value, dtype=mass.dtype)
    ny, nx = mass.shape
    if out is None:
        rgba = np.zeros((ny, nx, 4), dtype=dtype)
    else:
        if out.shape != (ny, nx, 4) or out.dtype != np.dtype(dtype) or not out.flags.c_contiguous:
            raise InputError(f"out must be C-contiguous {np.dtype(dtype)} {(ny, nx, 4)}",
                             where=f"layer {layer.name!r}", value=(out.dtype, out.shape))
        rgba = out
    intensity = layer.mode == "intensity"
    if limits.get("vmin") is None or (intensity and limits.get("mmin") is None):
        rgba.fill(0)
        return rgba  # nothing positive to show: transparent
    if value.shape != mass.shape:
        raise InputError(f"map shape {value.shape} differs from the mass map's {mass.shape}",
                         where=f"layer {layer.name!r}")
    lib = _core.lib()
    _colormap(layer, value, mass, f32, value_scale(layer, pixel_area, depth), limits, rgba,
              lib.GAEPSI_SHADE_U16 if np.dtype(dtype) == np.uint16 else lib.GAEPSI_SHADE_F32,
              threads)
    return rgba


def shade_over(layer, mass, means, limits: dict, pixel_area: float, depth: float,
               rgb: np.ndarray, threads: int | None = None) -> np.ndarray:
    """Composite one sph layer straight over ``rgb`` (a C-contiguous float32 (rows, nx, 3)
    stripe), in place: the bytes of ``composite.over(rgb, shade(...))`` (float32 RGBA) in one
    pass with no RGBA layer in memory (core/colormap.c, gaepsi_colormap with GAEPSI_SHADE_OVER). The maps are
    read as float64 (the raster's own type). A layer whose limits are None (nothing positive)
    leaves ``rgb`` as it is, as a transparent layer does."""
    value = layer_value(layer, mass, means)
    same = value is mass
    mass = np.ascontiguousarray(mass, dtype=np.float64)
    value = mass if same else np.ascontiguousarray(value, dtype=np.float64)
    ny, nx = mass.shape
    if rgb.shape != (ny, nx, 3) or rgb.dtype != np.float32 or not rgb.flags.c_contiguous:
        raise InputError(f"the frame must be C-contiguous float32 {(ny, nx, 3)}",
                         where=f"layer {layer.name!r}", value=(rgb.dtype, rgb.shape))
    if value.shape != mass.shape:
        raise InputError(f"map shape {value.shape} differs from the mass map's {mass.shape}",
                         where=f"layer {layer.name!r}")
    intensity = layer.mode == "intensity"
    if limits.get("vmin") is None or (intensity and limits.get("mmin") is None):
        return rgb
    _colormap(layer, value, mass, False, value_scale(layer, pixel_area, depth), limits, rgb,
              _core.lib().GAEPSI_SHADE_OVER, threads)
    return rgb


def _colormap(layer, value, mass, f32: bool, scale: float, limits: dict, out, output: int,
              threads) -> None:
    """One call of the core's colour map (core/colormap.c, ``gaepsi_colormap``): ``value`` and
    ``mass`` (C-contiguous, float32 if ``f32`` else float64) into ``out`` as ``output`` says
    (GAEPSI_SHADE_F32 / _U16: RGBA; GAEPSI_SHADE_OVER: composited over float32 RGB)."""
    tab, ins, lib = table(layer.colormap), layer.intensity, _core.lib()
    ctype = "float *" if f32 else "double *"
    args = _core.ffi.new("gaepsi_colormap_args *", {
        "value": _core.ptr(value, ctype), "mass": _core.ptr(mass, ctype), "f32": int(f32),
        "value_scale": scale, "ny": mass.shape[0], "nx": mass.shape[1],
        "table": _core.ptr(tab, "float *"), "ntable": len(tab), "vmin": limits["vmin"],
        "vmax": limits["vmax"], "intensity": int(layer.mode == "intensity"),
        "mmin": limits.get("mmin") or 0.0, "mmax": limits.get("mmax") or 0.0, "a": ins.a,
        "b": ins.b, "gamma": ins.gamma, "opacity": layer.opacity,
        "out": _core.ptr(out, "void *"), "output": output})
    code = lib.gaepsi_colormap(args, _core.threads(threads))
    if code == lib.GAEPSI_EINVAL:
        raise InputError(f"bad limits {limits} for layer {layer.name!r} (need 0 < min < max)",
                         where=f"layer {layer.name!r}")
    _core.check(code, "gaepsi_colormap")
