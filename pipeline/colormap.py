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
command writes them for reference snapshots; the ``colormap`` command is the stage (both in
pipeline/stages/).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from . import _core
from .colortable import TABLE_SIZE, table  # noqa: F401  (colormap.table stays public)
from .atomic import naming
from .errors import InputError
from .scene import DENSITY


# ---------------------------------------------------------------------------------------------
# Array level (render, the stages and huge mode call these, on whole frames or stripes)


def layer_value(layer, mass, means):
    """The map a layer's value comes from: the mass map for ``density`` (scaled by
    ``value_scale``), else the mass-weighted mean map of its field."""
    if layer.field == DENSITY:
        return mass
    if layer.field not in means:
        raise InputError(f"no map of {layer.field!r} (have {sorted(means)})",
                         where=f"layer {layer.name!r}")
    return means[layer.field]


def value_scale(layer, pixel_area: float, depth: float) -> float:
    """value = map × this: density = M / (pixel area × depth L3); a mean field is itself."""
    return 1.0 / (pixel_area * depth) if layer.field == DENSITY else 1.0


def _positive(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64).ravel()
    return a[np.isfinite(a) & (a > 0)]


class _Range:
    """The positive finite values of a map, seen stripe by stripe, reduced by a ``limits`` rule:
    extremes keep two numbers; percentile keeps the values (8 B per positive pixel) and takes
    ``np.percentile`` of them all at the end, so any stripe split gives the same limits."""

    def __init__(self, limits):
        self.limits = limits
        self.parts: list[np.ndarray] = []
        self.lo, self.hi = np.inf, -np.inf

    def add(self, values) -> None:
        v = _positive(values)
        if not v.size:
            return
        if self.limits.method == "percentile":
            self.parts.append(v)
        else:
            self.lo, self.hi = min(self.lo, float(v.min())), max(self.hi, float(v.max()))

    def result(self) -> tuple[float | None, float | None]:
        """(lo, hi) by the rule; widened if degenerate; None if no positive value was seen."""
        if self.limits.method == "percentile":
            if not self.parts:
                return None, None
            v = self.parts[0] if len(self.parts) == 1 else np.concatenate(self.parts)
            self.parts = []
            lo, hi = (float(x) for x in np.percentile(v, self.limits.percentiles,
                                                      overwrite_input=True))
        elif self.hi < self.lo:
            return None, None
        else:
            lo, hi = self.lo, self.hi
        if not hi > lo:  # a uniform map: centre it in one decade
            lo, hi = lo / np.sqrt(10.0), hi * np.sqrt(10.0)
        return lo, hi


class LayerLimits:
    """One sph layer's limits accumulated over stripes of its maps (``add``), then ``result()``:
    what ``compute_limits`` gives on the whole frame, in memory bounded by the stripes
    (percentile layers: by the positive pixels)."""

    def __init__(self, layer, pixel_area: float = 1.0, depth: float = 1.0):
        self.layer, self.scale = layer, value_scale(layer, pixel_area, depth)
        ins = layer.intensity
        self.value = None if layer.limits.method == "fixed" else _Range(layer.limits)
        self.mass = None if ins.mmin is not None and ins.mmax is not None else _Range(layer.limits)

    def add(self, mass, means) -> None:
        if self.value is not None:
            self.value.add(np.asarray(layer_value(self.layer, mass, means), np.float64)
                           * self.scale)
        if self.mass is not None:
            self.mass.add(mass)

    def result(self) -> dict:
        layer = self.layer
        if self.value is None:
            vmin, vmax = float(layer.limits.vmin), float(layer.limits.vmax)
        else:
            vmin, vmax = self.value.result()
        if self.mass is None:
            mmin, mmax = float(layer.intensity.mmin), float(layer.intensity.mmax)
        else:
            mmin, mmax = self.mass.result()
        return {"vmin": vmin, "vmax": vmax, "mmin": mmin, "mmax": mmax}


def compute_limits(layer, mass, means, pixel_area: float = 1.0, depth: float = 1.0) -> dict:
    """The limits ``{"vmin", "vmax", "mmin", "mmax"}`` of one sph layer on these maps, by the
    layer's ``limits`` rule (``fixed`` values, or ``extremes``/``percentile`` of the positive
    finite pixels). ``intensity.mmin``/``mmax``, where given, fix the mass limits. Values are
    None where the maps have no positive pixel (the layer is then drawn transparent).
    (``LayerLimits`` is the same over stripes.)"""
    acc = LayerLimits(layer, pixel_area, depth)
    acc.add(mass, means)
    return acc.result()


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
    scale = value_scale(layer, pixel_area, depth)
    tab = table(layer.colormap)
    ins = layer.intensity
    lib = _core.lib()
    ctype = "float *" if f32 else "double *"
    args = _core.ffi.new("gaepsi_colormap_args *", {
        "value": _core.ptr(value, ctype), "mass": _core.ptr(mass, ctype), "f32": int(f32),
        "value_scale": scale, "ny": ny, "nx": nx, "table": _core.ptr(tab, "float *"),
        "ntable": len(tab), "vmin": limits["vmin"], "vmax": limits["vmax"],
        "intensity": int(intensity), "mmin": limits.get("mmin") or 0.0,
        "mmax": limits.get("mmax") or 0.0, "a": ins.a, "b": ins.b, "gamma": ins.gamma,
        "opacity": layer.opacity, "out": _core.ptr(rgba, "void *"),
        "output": lib.GAEPSI_SHADE_U16 if np.dtype(dtype) == np.uint16 else lib.GAEPSI_SHADE_F32})
    code = lib.gaepsi_colormap(args, _core.threads(threads))
    if code == lib.GAEPSI_EINVAL:
        raise InputError(f"bad limits {limits} for layer {layer.name!r} (need 0 < min < max)",
                         where=f"layer {layer.name!r}")
    _core.check(code, "gaepsi_colormap")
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
    tab, ins, lib = table(layer.colormap), layer.intensity, _core.lib()
    args = _core.ffi.new("gaepsi_colormap_args *", {
        "value": _core.ptr(value, "double *"), "mass": _core.ptr(mass, "double *"), "f32": 0,
        "value_scale": value_scale(layer, pixel_area, depth), "ny": ny, "nx": nx,
        "table": _core.ptr(tab, "float *"), "ntable": len(tab), "vmin": limits["vmin"],
        "vmax": limits["vmax"], "intensity": int(intensity), "mmin": limits.get("mmin") or 0.0,
        "mmax": limits.get("mmax") or 0.0, "a": ins.a, "b": ins.b, "gamma": ins.gamma,
        "opacity": layer.opacity, "out": _core.ptr(rgb, "float *"),
        "output": lib.GAEPSI_SHADE_OVER})
    code = lib.gaepsi_colormap(args, _core.threads(threads))
    if code == lib.GAEPSI_EINVAL:
        raise InputError(f"bad limits {limits} for layer {layer.name!r} (need 0 < min < max)",
                         where=f"layer {layer.name!r}")
    _core.check(code, "gaepsi_colormap")
    return rgb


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


def _map_names(scene) -> list[str]:
    names = []
    for ptype, fields in scene.raster_quantities().items():
        names += [f"PartType{ptype}.mass"] + [f"PartType{ptype}.{f}" for f in fields]
    return names


def _split_maps(scene, maps: dict):
    """{channel: map} -> (mass by ptype, means by ptype)."""
    quantities = scene.raster_quantities()
    mass = {p: maps[f"PartType{p}.mass"] for p in quantities}
    means = {p: {f: maps[f"PartType{p}.{f}"] for f in fields} for p, fields in quantities.items()}
    return mass, means


def _geometry(attrs: dict, shape, path) -> dict:
    ny, nx = shape
    extent = [float(e) for e in _attr(attrs, "extent", path)]
    sides = [float(s) for s in _attr(attrs, "sides", path)]
    return {"extent": extent, "sides": sides, "shape": (ny, nx), "attributes": attrs,
            "pixel_area": (extent[1] - extent[0]) / nx * (extent[3] - extent[2]) / ny,
            "depth": sides[2]}


def read_raster_maps(path, scene, rows=None):
    """Read a raster stage's maps for a scene -> (mass_by_ptype, means_by_ptype, geometry).

    geometry: ``{"extent", "sides", "shape", "pixel_area", "depth", "attributes"}``."""
    from .images import image_size, read_maps
    maps, attrs = read_maps(path, _map_names(scene), rows=rows)
    ny, nx, _ = image_size(path)
    mass, means = _split_maps(scene, maps)
    return mass, means, _geometry(attrs, (ny, nx), path)


class RasterMaps:
    """A raster stage's maps file, read stripe by stripe (pipeline.images.MapReader):
    ``.geometry`` as ``read_raster_maps`` gives it, ``.stripes(channels_per_row)`` yields
    (j0, j1, mass_by_ptype, means_by_ptype) for consecutive stripes of about 64 MB."""

    def __init__(self, path, scene):
        from .images import MapReader
        self.path, self.scene = str(path), scene
        self.reader = MapReader(path)
        self.names = _map_names(scene)
        self.geometry = _geometry(self.reader.attributes, (self.reader.height, self.reader.width),
                                  path)

    def stripes(self, layers=None):
        """Stripes of the channels the given sph layers use (default: all of the scene's)."""
        names = self.names
        if layers is not None:
            want = set()
            for layer in layers:
                want.add(f"PartType{layer.species}.mass")
                if layer.field != DENSITY:
                    want.add(f"PartType{layer.species}.{layer.field}")
            names = [n for n in names if n in want]
        rows = self.reader.stripe_rows(self.reader.width * (4 + 8) * max(1, len(names)))
        quantities = self.scene.raster_quantities()
        for j0, j1, maps in self.reader.stripes(names, rows):
            mass = {p: maps.get(f"PartType{p}.mass") for p in quantities}
            means = {p: {f: maps[f"PartType{p}.{f}"] for f in fields
                         if f"PartType{p}.{f}" in maps} for p, fields in quantities.items()}
            yield j0, j1, mass, means

    def close(self) -> None:
        self.reader.close()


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


def stream_limits(maps: RasterMaps, layers) -> dict:
    """Layer name -> limits of these layers by their own rules, over a maps file's stripes
    (one pass; the same numbers as ``compute_limits`` on the whole maps)."""
    geometry = maps.geometry
    accs = {layer.name: LayerLimits(layer, geometry["pixel_area"], geometry["depth"])
            for layer in layers}
    if any(acc.value is not None or acc.mass is not None for acc in accs.values()):
        for _, _, mass, means in maps.stripes(layers):
            for layer in layers:
                accs[layer.name].add(mass[layer.species], means[layer.species])
    return {name: acc.result() for name, acc in accs.items()}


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


# ---------------------------------------------------------------------------------------------
# The layers a colormap stage writes: a folder {snap}.layers/ of uint16 RGBA planes


LAYER_DTYPE = np.uint16   # colour and alpha as round(c · 65535): never float RGBA on disk


class LayerWriter:
    """``{snap}.layers/``: ``meta.json`` (shape, layer names and files, limits, the maps'
    attributes) and one ``<k>.npy`` per sph layer, (ny, nx, 4) uint16 straight-alpha RGBA,
    uncompressed so that composite reads any stripe directly. Filled stripe by stripe, top to
    bottom (``write``; plain file writes, not a memory map, so memory stays one stripe),
    published whole at ``close()`` (pipeline.atomic.atomic_dir)."""

    def __init__(self, path, names, shape, attributes: dict, limits: dict):
        from .atomic import atomic_dir
        self.path, self.names, self.shape = Path(path), list(names), tuple(shape)
        self._ctx = atomic_dir(self.path)
        self._tmp = Path(self._ctx.__enter__())
        self.meta = {"shape": list(self.shape), "layers": self.names,
                     "files": {n: f"{k}.npy" for k, n in enumerate(self.names)},
                     "dtype": np.dtype(LAYER_DTYPE).name, "limits": limits,
                     "attributes": attributes}
        self.rows = {n: 0 for n in self.names}
        self.files = {}
        header = {"descr": np.lib.format.dtype_to_descr(np.dtype(LAYER_DTYPE)),
                  "fortran_order": False, "shape": self.shape + (4,)}
        for n in self.names:
            f = open(self._tmp / self.meta["files"][n], "wb")
            np.lib.format.write_array_header_1_0(f, header)
            self.files[n] = f

    def write(self, name: str, j0: int, rgba) -> None:
        rgba = np.ascontiguousarray(rgba, dtype=LAYER_DTYPE)
        if j0 != self.rows[name] or rgba.shape[1:] != (self.shape[1], 4):
            raise InputError(f"stripe at row {j0} of shape {rgba.shape} out of order",
                             where=f"{self.path}: {name}")
        with naming(self.path):            # ENOSPC names the layers folder
            self.files[name].write(memoryview(rgba).cast("B"))
        self.rows[name] += len(rgba)

    def close(self) -> None:
        for name, f in self.files.items():
            with naming(self.path):
                f.close()
            if self.rows[name] != self.shape[0]:
                self.abort()
                raise InputError(f"only {self.rows[name]} of {self.shape[0]} rows written",
                                 where=f"{self.path}: {name}")
        with naming(self.path):
            (self._tmp / "meta.json").write_text(json.dumps(self.meta, indent=1) + "\n")
        self._ctx.__exit__(None, None, None)

    def abort(self) -> None:
        for f in self.files.values():
            f.close()
        self._ctx.__exit__(OSError, OSError("aborted"), None)


class LayerPlane:
    """One layer of a ``{snap}.layers/`` folder: ``plane[j0:j1]`` reads those rows from the file
    ((rows, nx, 4) uint16), nothing else; ``.shape``, ``.dtype`` as an array's."""

    def __init__(self, file, shape):
        self.file, self.shape, self.dtype = Path(file), tuple(shape) + (4,), np.dtype(LAYER_DTYPE)
        with open(self.file, "rb") as f:
            version = np.lib.format.read_magic(f)
            read = (np.lib.format.read_array_header_1_0 if version == (1, 0) else
                    np.lib.format.read_array_header_2_0)
            shape_, fortran, dtype = read(f)
            self.offset = f.tell()
        if tuple(shape_) != self.shape or fortran or dtype != self.dtype:
            raise InputError(f"is {dtype} {shape_}, meta.json says {LAYER_DTYPE.__name__} "
                             f"{self.shape}", where=str(self.file))
        self.row_bytes = self.shape[1] * 4 * self.dtype.itemsize

    def __getitem__(self, rows: slice) -> np.ndarray:
        j0, j1, _ = rows.indices(self.shape[0])
        return self.read_into(j0, np.empty((max(0, j1 - j0),) + self.shape[1:], self.dtype))

    def read_into(self, j0: int, out: np.ndarray) -> np.ndarray:
        """Rows [j0, j0 + len(out)) read into ``out`` (a C-contiguous array of this dtype and
        row shape, e.g. a reused stripe buffer); returns it."""
        if out.shape[1:] != self.shape[1:] or out.dtype != self.dtype or not out.flags.c_contiguous:
            raise InputError(f"buffer {out.dtype} {out.shape} does not fit rows {self.shape[1:]}",
                             where=str(self.file))
        j1 = j0 + len(out)
        if not 0 <= j0 <= j1 <= self.shape[0]:
            raise InputError(f"rows [{j0}, {j1}) outside [0, {self.shape[0]})", where=str(self.file))
        with open(self.file, "rb") as f:
            f.seek(self.offset + j0 * self.row_bytes)
            if f.readinto(memoryview(out).cast("B")) != out.nbytes:
                raise InputError(f"truncated at rows [{j0}, {j1})", where=str(self.file))
        return out

    def __array__(self, dtype=None, copy=None):
        return self[:].astype(dtype) if dtype is not None else self[:]


def read_layers(path) -> tuple[dict, dict]:
    """A ``{snap}.layers/`` folder -> (layer name -> ``LayerPlane`` (rows read on slicing), meta)."""
    from .atomic import check_complete

    path = Path(path)
    check_complete(path, "layers folder")
    try:
        meta = json.loads((path / "meta.json").read_text())
    except FileNotFoundError:
        raise InputError("no meta.json: not a colormap output", where=str(path)) from None
    except json.JSONDecodeError as err:
        raise InputError(f"meta.json is not valid JSON: {err}", where=str(path)) from None
    planes = {}
    for name in meta.get("layers", []):
        file = path / meta["files"][name]
        try:
            planes[name] = LayerPlane(file, meta["shape"])
        except (FileNotFoundError, ValueError) as err:
            raise InputError(f"cannot read layer {name!r}: {err}", where=str(file)) from None
    return planes, meta
