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

``compute_limits`` derives vmin/vmax (and mmin/mmax) by a layer's ``limits`` rule. The ``limits``
command writes them for reference snapshots; the ``colormap`` command is the stage.
"""
from __future__ import annotations

import functools
import json
import sys
from pathlib import Path

import numpy as np

from . import _core
from .errors import InputError

TABLE_SIZE = 1024
PASSED_ATTRIBUTES = ("extent", "sides", "redshift", "time", "snapshot")  # maps -> layers file

# The paper's fiducial gas map: black -> dark red -> yellow -> blue (positions, RGB).
GAEPSI_GAS = ((0.00, (0.00, 0.00, 0.00)),
              (0.35, (0.50, 0.02, 0.00)),
              (0.55, (0.85, 0.30, 0.02)),
              (0.75, (1.00, 0.95, 0.30)),
              (1.00, (0.35, 0.55, 1.00)))


def _interp_stops(stops, n: int) -> np.ndarray:
    pos = np.array([p for p, _ in stops])
    rgba = np.array([tuple(c) + (1.0,) * (4 - len(c)) for _, c in stops], dtype=np.float64)
    t = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(t, pos, rgba[:, k]) for k in range(4)], axis=1)


@functools.lru_cache(maxsize=64)
def _table_cached(spec, n: int) -> np.ndarray:
    if spec == "gaepsi_gas":
        return _interp_stops(GAEPSI_GAS, n)
    if isinstance(spec, str):
        import matplotlib
        return np.asarray(matplotlib.colormaps[spec](np.linspace(0.0, 1.0, n)), dtype=np.float64)
    import matplotlib.colors as mcolors
    colors = [mcolors.to_rgba(c) for c in spec]
    if len(colors) == 1:
        colors = colors * 2
    return _interp_stops(list(zip(np.linspace(0.0, 1.0, len(colors)), colors)), n)


def table(spec, n: int = TABLE_SIZE, where: str = "colormap") -> np.ndarray:
    """(n, 4) float32 RGBA table of a colour map: ``gaepsi_gas``, a matplotlib name, or a tuple
    of colours (names, '#rrggbb[aa]' or (r, g, b[, a]) in 0..1) as equally spaced stops."""
    import matplotlib
    if isinstance(spec, str) and spec != "gaepsi_gas" and spec not in matplotlib.colormaps:
        raise InputError(f"unknown colour map {spec!r}; choose a matplotlib name (viridis, "
                         "inferno, magma, ...) or gaepsi_gas", where=where)
    if isinstance(spec, list):
        spec = tuple(tuple(c) if isinstance(c, list) else c for c in spec)
    try:
        return _table_cached(spec, n).astype(np.float32)
    except ValueError as err:
        raise InputError(f"bad colour in the colour map list: {err}", where=where) from None


# ---------------------------------------------------------------------------------------------
# Array level (render, the stages and huge mode call these, on whole frames or stripes)


def layer_value(layer, mass, means):
    """The map a layer's value comes from: the mass map for ``density`` (scaled by
    ``value_scale``), else the mass-weighted mean map of its field."""
    from .scene import DENSITY
    if layer.field == DENSITY:
        return mass
    if layer.field not in means:
        raise InputError(f"no map of {layer.field!r} (have {sorted(means)})",
                         where=f"layer {layer.name!r}")
    return means[layer.field]


def value_scale(layer, pixel_area: float, depth: float) -> float:
    """value = map × this: density = M / (pixel area × depth L3); a mean field is itself."""
    from .scene import DENSITY
    return 1.0 / (pixel_area * depth) if layer.field == DENSITY else 1.0


def _positive(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64).ravel()
    return a[np.isfinite(a) & (a > 0)]


def _range(values, limits) -> tuple[float | None, float | None]:
    """(lo, hi) of the positive finite values by the rule; widened if degenerate; None if none."""
    v = _positive(values)
    if v.size == 0:
        return None, None
    if limits.method == "percentile":
        lo, hi = (float(x) for x in np.percentile(v, limits.percentiles))
    else:
        lo, hi = float(v.min()), float(v.max())
    if not hi > lo:  # a uniform map: centre it in one decade
        lo, hi = lo / np.sqrt(10.0), hi * np.sqrt(10.0)
    return lo, hi


def compute_limits(layer, mass, means, pixel_area: float = 1.0, depth: float = 1.0) -> dict:
    """The limits ``{"vmin", "vmax", "mmin", "mmax"}`` of one sph layer on these maps, by the
    layer's ``limits`` rule (``fixed`` values, or ``extremes``/``percentile`` of the positive
    finite pixels). ``intensity.mmin``/``mmax``, where given, fix the mass limits. Values are
    None where the maps have no positive pixel (the layer is then drawn transparent)."""
    if layer.limits.method == "fixed":
        vmin, vmax = float(layer.limits.vmin), float(layer.limits.vmax)
    else:
        vmin, vmax = _range(np.asarray(layer_value(layer, mass, means))
                            * value_scale(layer, pixel_area, depth), layer.limits)
    ins = layer.intensity
    if ins.mmin is not None and ins.mmax is not None:
        mmin, mmax = float(ins.mmin), float(ins.mmax)
    else:
        mmin, mmax = _range(mass, layer.limits)
    return {"vmin": vmin, "vmax": vmax, "mmin": mmin, "mmax": mmax}


def shade(layer, mass, means, limits: dict, pixel_area: float, depth: float,
          threads: int | None = None) -> np.ndarray:
    """Straight-alpha RGBA ``(rows, nx, 4) float32`` of one sph layer on any stripe of rows.

    ``mass``: the mass map M (snapshot mass units per pixel); ``means``: field name -> mass-
    weighted mean map; ``limits`` from ``compute_limits`` (or a limits file); ``pixel_area`` =
    dx·dy and ``depth`` = L3 (the cuboid depth) make density = M / (pixel_area · depth).
    """
    mass = np.ascontiguousarray(mass, dtype=np.float64)
    ny, nx = mass.shape
    rgba = np.zeros((ny, nx, 4), dtype=np.float32)
    intensity = layer.mode == "intensity"
    if limits.get("vmin") is None or (intensity and limits.get("mmin") is None):
        return rgba  # nothing positive to show: transparent
    value = np.ascontiguousarray(layer_value(layer, mass, means), dtype=np.float64)
    if value.shape != mass.shape:
        raise InputError(f"map shape {value.shape} differs from the mass map's {mass.shape}",
                         where=f"layer {layer.name!r}")
    scale = value_scale(layer, pixel_area, depth)
    tab = table(layer.colormap)
    ins = layer.intensity
    lib = _core.lib()
    code = lib.gaepsi_colormap(
        _core.ptr(value, "double *"), scale, _core.ptr(mass, "double *"), ny, nx,
        _core.ptr(tab, "float *"), len(tab), limits["vmin"], limits["vmax"], int(intensity),
        limits.get("mmin") or 0.0, limits.get("mmax") or 0.0, ins.a, ins.b, ins.gamma,
        layer.opacity, _core.ptr(rgba, "float *"), _core.threads(threads))
    if code == lib.GAEPSI_EINVAL:
        raise InputError(f"bad limits {limits} for layer {layer.name!r} (need 0 < min < max)",
                         where=f"layer {layer.name!r}")
    _core.check(code, "gaepsi_colormap")
    return rgba


# ---------------------------------------------------------------------------------------------
# Files: raster maps in, limits and RGBA layers out


def _attr(attrs: dict, key: str, path):
    """A list-valued attribute of a maps file (stored as JSON or Python text)."""
    import ast
    if key not in attrs:
        raise InputError(f"no attribute {key!r} (have {sorted(attrs)})", where=str(path))
    value = attrs[key]
    if not isinstance(value, str):
        return value
    try:
        return json.loads(value)
    except json.JSONDecodeError:
        try:
            return ast.literal_eval(value)
        except (ValueError, SyntaxError):
            raise InputError(f"attribute {key!r} is not a list", where=str(path),
                             value=value) from None


def read_raster_maps(path, scene, rows=None):
    """Read a raster stage's maps for a scene -> (mass_by_ptype, means_by_ptype, geometry).

    geometry: ``{"extent", "sides", "shape", "pixel_area", "depth", "attributes"}``."""
    from .images import image_size, read_maps
    names = []
    quantities = scene.raster_quantities()
    for ptype, fields in quantities.items():
        names += [f"PartType{ptype}.mass"] + [f"PartType{ptype}.{f}" for f in fields]
    maps, attrs = read_maps(path, names, rows=rows)
    ny, nx, _ = image_size(path)
    extent = [float(e) for e in _attr(attrs, "extent", path)]
    sides = [float(s) for s in _attr(attrs, "sides", path)]
    mass = {p: maps[f"PartType{p}.mass"] for p in quantities}
    means = {p: {f: maps[f"PartType{p}.{f}"] for f in fields} for p, fields in quantities.items()}
    geometry = {"extent": extent, "sides": sides, "shape": (ny, nx), "attributes": attrs,
                "pixel_area": (extent[1] - extent[0]) / nx * (extent[3] - extent[2]) / ny,
                "depth": sides[2]}
    return mass, means, geometry


def split_limits(scene, reference: dict | None = None, where: str = "limits",
                 note: bool = True) -> tuple[dict, list]:
    """(fixed, computed): layer name -> limits taken from ``reference`` (a limits file's dict)
    for the sph layers whose ``limits.reference`` is set, and the sph layers whose limits come
    from this frame's maps by their own rule (``compute_limits``). ``note``: say so on stderr
    where a layer wants a reference but none was given."""
    fixed, computed = {}, []
    for layer in scene.sph_layers:
        if layer.limits.reference and reference is not None:
            if layer.name not in reference:
                raise InputError(f"no limits for layer {layer.name!r} (have {sorted(reference)})",
                                 where=where)
            fixed[layer.name] = reference[layer.name]
            continue
        if layer.limits.reference and note:
            print(f"note: layer {layer.name!r} takes its limits from the {layer.limits.reference!r} "
                  "snapshot but no --limits file was given; using this frame's own limits",
                  file=sys.stderr)
        computed.append(layer)
    return fixed, computed


def frame_limits(scene, mass, means, geometry, reference: dict | None = None,
                 where: str = "limits") -> dict:
    """Layer name -> limits for one frame (``split_limits``): from ``reference`` for layers
    whose ``limits.reference`` is set, else by the layer's own rule on this frame's maps."""
    fixed, _ = split_limits(scene, reference, where)
    return {layer.name: fixed[layer.name] if layer.name in fixed else
            compute_limits(layer, mass[layer.species], means[layer.species],
                           geometry["pixel_area"], geometry["depth"])
            for layer in scene.sph_layers}


def read_limits(path) -> dict:
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError("no such limits file", where=str(path)) from None
    except json.JSONDecodeError as err:
        raise InputError(f"not valid JSON: {err}", where=str(path)) from None
    for name, lim in doc.items():
        if not isinstance(lim, dict) or not {"vmin", "vmax"} <= set(lim):
            raise InputError("each layer needs vmin and vmax", where=f"{path}: {name}")
    return doc


def _envelope(all_limits: list[dict]) -> dict:
    """Several snapshots' limits -> one set covering all (min of minima, max of maxima)."""
    out = {}
    for name in all_limits[0]:
        merged = {}
        for key, pick in (("vmin", min), ("vmax", max), ("mmin", min), ("mmax", max)):
            vals = [lim[name][key] for lim in all_limits if lim[name][key] is not None]
            merged[key] = pick(vals) if vals else None
        out[name] = merged
    return out


# ---------------------------------------------------------------------------------------------
# Commands


def add_arguments_limits(parser) -> None:
    parser.add_argument("maps", nargs="+", help="raster maps of the reference snapshot(s) (.exr)")
    parser.add_argument("--scene", required=True, help="scene file or name")
    parser.add_argument("--out", required=True, help="limits file to write (.json)")


def run_limits(args) -> int:
    """Each sph layer's limits, by its own rule, on the reference maps (several maps: the
    envelope, min of minima and max of maxima)."""
    from .atomic import write_text
    from .scene import load
    scene = load(args.scene)
    if not scene.sph_layers:
        raise InputError("the scene has no sph layer to take limits of", where=str(args.scene))
    per_file = []
    for path in args.maps:
        mass, means, geometry = read_raster_maps(path, scene)
        per_file.append({layer.name: compute_limits(layer, mass[layer.species],
                                                    means[layer.species],
                                                    geometry["pixel_area"], geometry["depth"])
                         for layer in scene.sph_layers})
    write_text(args.out, json.dumps(_envelope(per_file), indent=2) + "\n")
    return 0


def add_arguments_colormap(parser) -> None:
    parser.add_argument("maps", help="raster maps of one snapshot ({snap}.maps.exr)")
    parser.add_argument("--scene", required=True, help="scene file or name")
    parser.add_argument("--limits", help="limits file (pipeline limits) for reference layers")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--out", required=True, help="RGBA layers to write ({snap}.layers.exr)")


def run_colormap(args) -> int:
    from .images import write_maps
    from .scene import load
    scene = load(args.scene)
    reference = read_limits(args.limits) if args.limits else None
    mass, means, geometry = read_raster_maps(args.maps, scene)
    limits = frame_limits(scene, mass, means, geometry, reference, where=str(args.limits))
    channels = {}
    for layer in scene.sph_layers:
        rgba = shade(layer, mass[layer.species], means[layer.species], limits[layer.name],
                     geometry["pixel_area"], geometry["depth"], threads=args.threads)
        for k, c in enumerate("RGBA"):
            channels[f"{layer.name}.{c}"] = rgba[:, :, k]
    if not channels:
        raise InputError("the scene has no sph layer to colour-map", where=str(args.scene))
    attrs = {k: v for k, v in geometry["attributes"].items() if k in PASSED_ATTRIBUTES}
    attrs["limits"] = json.dumps(limits)
    write_maps(args.out, channels, attributes=attrs)
    return 0
