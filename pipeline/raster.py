"""SPH rasterisation: the kernel-pixel overlap integrals of the C core (core/raster.c); the
``pipeline raster`` stage is pipeline/stages/raster.py.

``rasterize(x, y, h, m, shape, extent, fields=None, accuracy="default", threads=None, rows=None,
kernel="cubic", cols=None)``
returns ``(mass, means)``: ``mass[j, i]`` = M(P) = Σ_i m_i ∫_P Σ(|X − X_i|, h_i) d²X, the mass pixel
(i, j) receives (same units as m), and ``means[name][j, i]`` = Σ_i A_i M_i(P) / M(P), the
mass-weighted mean of each field (NaN where M(P) = 0). Pixel (i, j) spans
[xmin + i·dx, xmin + (i+1)·dx) × [ymin + j·dy, ymin + (j+1)·dy) (docs/conventions.md); h is the
kernel support radius (``kernel``: GADGET's cubic spline by default, or another of
``pipeline.kernel.NAMES``; core/kernel.h). ``rows=(j0, j1)`` and ``cols=(i0, i1)`` render only
that window of the plane, bit-identical to the same pixels of a full render, for any thread count
(a window's height need not depend on the plane's width).

Accuracy presets (their measured errors and costs: docs/accuracy.md and
bench/results/raster_levels.json; their bounds are tested in tests/test_raster_levels.py):

* ``"fast"``    — 128² summed-area table in rank-2 factored form, centre value × area above
  24 px; supports of 12 px or more on coarse levels (S = 6), L1 ≤ 1e-2;
* ``"default"`` — 512² summed-area table in rank-4 factored form, 2×2 Gauss points per pixel
  above 64 px; supports of 16 px or more on coarse levels (S = 8), L1 ≤ 1e-3;
* ``"fine"``    — rank 6 up to 16 px, 2×2 Gauss points beyond; coarse levels from 32 px
  (S = 16), L1 ≤ 1e-4;
* ``"exact"``   — every pixel by quadrature of the closed-form projected kernel, no coarse levels.

A kernel of support hp ≥ 2S pixels is deposited on the level 2^k coarser where it spans S…2S
pixels and prolonged to the plane once per level (core/levels.h), so its cost no longer grows
with its area.

``accuracy`` may also be an :class:`Accuracy` (or a dict of its fields, optionally with
``"preset"`` naming the base) to set the table size and thresholds directly.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields as dc_fields, replace
from pathlib import Path

import numpy as np

from . import _core
from .errors import InputError
from .kernel import kernel_id


@dataclass(frozen=True)
class Accuracy:
    """The parameters of the raster schemes (see core/raster.h).

    table_size:    summed-area table cells per axis over [-h, h] (even, 8…8192);
    rank:          terms of the table's factored form (1…16; cost per pixel ∝ rank);
    large_support: support radius in pixels above which pixels take Gauss points of Σ;
    large_points:  Gauss–Legendre points per axis per pixel there (1 = centre value × area);
    coarse_support: S: a support of 2S pixels or more is deposited on the coarse level where it
                   spans S…2S pixels, then prolonged to the plane (core/levels.h); 0 = never;
    exact:         integrate every pixel by quadrature (ignores the others; the reference).
    """
    table_size: int = 512
    rank: int = 4
    large_support: float = 64.0
    large_points: int = 2
    coarse_support: float = 8.0
    exact: bool = False


PRESETS = {
    "fast": Accuracy(table_size=128, rank=2, large_support=24.0, large_points=1,
                     coarse_support=6.0),
    "default": Accuracy(),
    "fine": Accuracy(rank=6, large_support=16.0, coarse_support=16.0),
    "exact": Accuracy(exact=True, coarse_support=0.0),
}


def resolve_accuracy(accuracy) -> Accuracy:
    """A preset name, an Accuracy, or a dict of Accuracy fields (with optional "preset")."""
    if isinstance(accuracy, Accuracy):
        acc = accuracy
    elif isinstance(accuracy, str):
        if accuracy not in PRESETS:
            raise InputError(f"unknown accuracy preset; choose one of {sorted(PRESETS)}",
                             where="accuracy", value=accuracy)
        acc = PRESETS[accuracy]
    elif isinstance(accuracy, dict):
        spec = dict(accuracy)
        base = resolve_accuracy(spec.pop("preset", "default"))
        names = {f.name for f in dc_fields(Accuracy)}
        for key in spec:
            if key not in names:
                raise InputError(f"unknown accuracy parameter; known: {sorted(names)}",
                                 where=f"accuracy.{key}", value=spec[key])
        acc = replace(base, **spec)
    else:
        raise InputError("accuracy must be a preset name, an Accuracy or a dict", where="accuracy",
                         value=accuracy)
    if not (isinstance(acc.table_size, (int, np.integer)) and 8 <= acc.table_size <= 8192
            and acc.table_size % 2 == 0):
        raise InputError("table_size must be an even integer in 8..8192",
                         where="accuracy.table_size", value=acc.table_size)
    if not (isinstance(acc.rank, (int, np.integer)) and 1 <= acc.rank <= 16):
        raise InputError("rank must be an integer in 1..16", where="accuracy.rank", value=acc.rank)
    if not (np.isfinite(acc.large_support) and acc.large_support >= 0):
        raise InputError("large_support must be finite and >= 0", where="accuracy.large_support",
                         value=acc.large_support)
    if not (np.isfinite(acc.coarse_support) and (acc.coarse_support == 0
                                                  or 2 <= acc.coarse_support <= 1e6)):
        raise InputError("coarse_support must be 0 (no coarse levels) or in 2..1e6",
                         where="accuracy.coarse_support", value=acc.coarse_support)
    if not (isinstance(acc.large_points, (int, np.integer)) and 1 <= acc.large_points <= 8):
        raise InputError("large_points must be an integer in 1..8", where="accuracy.large_points",
                         value=acc.large_points)
    return acc


def _as_float64(name: str, values, n: int | None):
    """A contiguous float64 copy/view of a 1-D float or integer array; refuses other dtypes."""
    arr = np.asarray(values)
    if arr.dtype.kind not in "fiu" or arr.dtype.itemsize > 8:
        raise InputError(f"unsupported dtype {arr.dtype} (float32/float64/integers)", where=name)
    if arr.ndim != 1:
        raise InputError(f"must be one-dimensional, not shape {arr.shape}", where=name)
    if n is not None and len(arr) != n:
        raise InputError(f"length {len(arr)} differs from len(x) = {n}", where=name)
    return np.ascontiguousarray(arr, dtype=np.float64)


def _first_bad(name: str, arr, bad, message: str):
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(message, where=f"{name}[{k}]", value=float(arr[k]))


def check_particles(xs, ys, hs, ms, source=None):
    """The first bad particle value, as an InputError naming its array and index (run when the
    core reports one: its prepass reads every particle anyway, numpy passes would cost more;
    docs/accuracy.md)."""
    for name, arr in (("x", xs), ("y", ys)):
        _first_bad(_named(source, name), arr, ~np.isfinite(arr), "position is not finite")
    _first_bad(_named(source, "h"), hs, ~(np.isfinite(hs) & (hs > 0)),
               "support radius h must be finite and > 0")
    _first_bad(_named(source, "m"), ms, ~(np.isfinite(ms) & (ms >= 0)),
               "mass must be finite and >= 0")


def _named(source, name: str) -> str:
    """An array's name in error messages, prefixed by the caller's label (file and block)."""
    return name if not source else f"{source}: {name}"


def _window(window, n: int, name: str, axis: str) -> tuple:
    """(a, b) of a ``rows`` or ``cols`` window of an axis of n pixels: (0, n) for None."""
    lo, hi = ("j0", "j1") if name == "rows" else ("i0", "i1")
    if window is None:
        return 0, n
    if isinstance(window, (str, bytes)) or not hasattr(window, "__len__") or len(window) != 2:
        raise InputError(f"{name} must be ({lo}, {hi})", where=name, value=window)
    a, b = (_core.as_int(v, name) for v in window)
    if not 0 <= a < b <= n:
        raise InputError(f"{name} must satisfy 0 <= {lo} < {hi} <= {axis} = {n}", where=name,
                         value=(a, b))
    return a, b


def _check_plane(shape, extent, rows, nmaps=1, cols=None):
    if isinstance(shape, (str, bytes)) or not hasattr(shape, "__len__") or len(shape) != 2:
        raise InputError("shape must be (ny, nx)", where="shape", value=shape)
    ny, nx = _core.check_shape(shape, where="shape", maps=nmaps, memory=False)
    try:
        xmin, xmax, ymin, ymax = (float(v) for v in extent)
    except (TypeError, ValueError):
        raise InputError("extent must be (xmin, xmax, ymin, ymax)", where="extent",
                         value=extent) from None
    if not all(np.isfinite([xmin, xmax, ymin, ymax])):
        raise InputError("extent must be finite", where="extent", value=tuple(extent))
    if not (xmax > xmin and ymax > ymin):
        raise InputError("extent is inverted or empty (need xmax > xmin, ymax > ymin)",
                         where="extent", value=tuple(extent))
    dx, dy = (xmax - xmin) / nx, (ymax - ymin) / ny
    # the pixel size, its inverse and every pixel edge must be finite and distinct
    if not (np.isfinite([xmax - xmin, ymax - ymin, 1 / dx, 1 / dy]).all()
            and xmin + dx > xmin and xmax - dx < xmax and ymin + dy > ymin and ymax - dy < ymax):
        raise InputError("extent is too wide or too narrow for double precision pixels",
                         where="extent", value=tuple(extent))
    j0, j1 = _window(rows, ny, "rows", "ny")
    i0, i1 = _window(cols, nx, "cols", "nx")
    # only the window's maps are allocated (huge mode renders frames far beyond memory)
    where = "shape" if rows is None and cols is None else "rows" if cols is None else "cols"
    _core.check_shape((j1 - j0, i1 - i0), where=where, maps=nmaps)
    return ny, nx, xmin, ymin, dx, dy, j0, j1, i0, i1


def rasterize(x, y, h, m, shape, extent, fields=None, accuracy="default", threads=None,
              rows=None, stats=None, source=None, kernel="cubic", cols=None):
    """Rasterise particles onto an image plane (see the module docstring).

    x, y, h, m: 1-D arrays (float32/float64/integer; converted to float64) of positions in the
    plane, support radii (> 0) and masses (>= 0), in the units of ``extent``. ``fields``: dict
    name -> 1-D array of per-particle values. ``shape = (ny, nx)``; ``extent = (xmin, xmax, ymin,
    ymax)``. ``threads``: OpenMP threads (default: $OMP_NUM_THREADS or all cores; at most
    ``_core.max_threads()``). ``rows``: ``(j0, j1)``, ``cols``: ``(i0, i1)``, the window of
    the plane rendered (default: all of it; bit-identical to the same pixels of the whole
    render, for any window and thread count). ``stats``: a dict that receives
    ``contributions`` (particle–pixel pairs visited). ``source``: a label for error messages
    naming where the arrays come from, e.g. ``"snap_007 PartType0"``. ``kernel``: the SPH
    kernel, a name of ``pipeline.kernel.NAMES`` (or alias, or core id).
    Returns ``(mass, means)``: float64 arrays of shape (j1 - j0, i1 - i0) and a dict of them.
    """
    if fields is not None and not isinstance(fields, Mapping):
        raise InputError("fields must be a dict name -> array", where=_named(source, "fields"),
                         value=type(fields).__name__)
    nfields = len(fields or {})
    if nfields > 64:
        raise InputError("at most 64 fields per call", where=_named(source, "fields"),
                         value=nfields)
    ny, nx, xmin, ymin, dx, dy, j0, j1, i0, i1 = _check_plane(shape, extent, rows, 1 + nfields,
                                                              cols)
    acc = resolve_accuracy(accuracy)
    kernel = kernel_id(kernel)
    xs = _as_float64(_named(source, "x"), x, None)
    n = len(xs)
    if n >= 2**32:
        raise InputError("at most 2**32 - 1 particles per call: rasterise in chunks and add the "
                         "mass maps", where=_named(source, "x"), value=n)
    ys, hs, ms = (_as_float64(_named(source, name), v, n)
                  for name, v in (("y", y), ("h", h), ("m", m)))
    field_arrays = {}
    for name, values in (fields or {}).items():
        where = _named(source, f"fields[{name!r}]")
        arr = _as_float64(where, values, n)
        _first_bad(where, arr, ~np.isfinite(arr), "field value is not finite")
        field_arrays[str(name)] = arr
    threads = _core.threads(threads)

    lib, ffi = _core.lib(), _core.ffi
    window = (j1 - j0, i1 - i0)
    mass = _core.empty(window)
    means = {name: _core.empty(window) for name in field_arrays}
    params = ffi.new("gaepsi_raster_params *", {
        "table_size": int(acc.table_size), "rank": int(acc.rank),
        "large_support": float(acc.large_support), "large_points": int(acc.large_points),
        "coarse_support": float(acc.coarse_support), "exact": int(bool(acc.exact)),
        "kernel": kernel})
    field_ptrs = ffi.new("double *[]", [_core.ptr(a, "double *") for a in field_arrays.values()]
                         or [ffi.NULL])
    mean_ptrs = ffi.new("double *[]", [_core.ptr(a, "double *") for a in means.values()]
                        or [ffi.NULL])
    particles = ffi.new("gaepsi_particles *", {
        "n": n, "x": _core.ptr(xs, "double *"), "y": _core.ptr(ys, "double *"),
        "h": _core.ptr(hs, "double *"), "m": _core.ptr(ms, "double *"),
        "nfields": len(field_arrays), "fields": ffi.cast("const double *const *", field_ptrs)})
    plane = ffi.new("gaepsi_plane *", {"nx": nx, "ny": ny, "xmin": xmin, "ymin": ymin, "dx": dx,
                                       "dy": dy, "j0": j0, "j1": j1, "i0": i0, "i1": i1})
    maps = ffi.new("gaepsi_maps *", {"mass": _core.ptr(mass, "double *"), "means": mean_ptrs})
    code = lib.gaepsi_rasterize(particles, plane, params, threads, maps)
    if code == lib.GAEPSI_EINPUT:         # the core's prepass found a bad particle: name it
        check_particles(xs, ys, hs, ms, source)
        raise InputError("a particle's x, y, h or m is out of range",
                         where=_named(source, "x, y, h, m"))
    _core.check(code, "gaepsi_rasterize")
    if stats is not None:
        stats["contributions"] = int(maps.contributions)
    return mass, means


# Plane pixels per 2^k that a level-k particle's deposits may move beyond its support: its level
# footprint's rounding (2^k) and, on each level j <= k, a stencil of STENCIL_W = 7 pixels (at most
# 6 of level j's pixels from the one split, at the plane's edges): 2^k + 6 (2 + ... + 2^k) < 13·2^k.
REACH_LEVEL = 14.0


def reach(h, dx, dy, accuracy="default"):
    """How far from its position, in plane pixels, a particle of support h (units of the
    extent; array) can change pixels: h / min(dx, dy), plus for one on a coarse level k
    (core/levels.h) that level's rounding and the prolongation stencils, REACH_LEVEL·2^k
    pixels. A row window needs every particle whose reach meets it (huge mode's stripes:
    bit-identical to the whole plane's rows)."""
    acc = resolve_accuracy(accuracy)
    hp = np.asarray(h, dtype=np.float64) / min(dx, dy)
    S = float(acc.coarse_support)
    if acc.exact or S == 0:
        return hp
    with np.errstate(all="ignore"):
        k = np.frexp(np.where(np.isfinite(hp) & (hp >= 2 * S), hp / S, 1.0))[1] - 1
    return hp + np.where(k > 0, REACH_LEVEL * np.exp2(np.maximum(k, 0)), 0.0)



@dataclass(frozen=True)
class Deposited:
    """What one particle type deposits on the plane: ``pos`` (N, ≥2) frame coordinates (x →
    columns, y → rows), support radii ``h``, masses ``m`` (each deposit's share: its depth
    fraction of the particle's mass) and ``values`` {field: per-deposit value} whose
    mass-weighted means are made; ``images``: how many of them are periodic images."""
    pos: object
    h: object
    m: object
    values: dict
    images: int = 0

    @classmethod
    def of(cls, fields: dict, names, view=None, kernel: str = "cubic") -> "Deposited":
        """From a type's fields (``Coordinates``, ``SmoothingLength``, ``Masses`` and ``names``):
        with a ``view``, what its ``deposits`` make of them (each particle's periodic images,
        its mass fraction inside the frame's depth: pipeline.view.View.deposits); without one,
        the particles as they are."""
        pos, h, m = fields["Coordinates"], fields["SmoothingLength"], fields["Masses"]
        values = {n: fields[n] for n in names}
        if view is None:
            return cls(pos, h, m, values)
        dep = view.deposits(pos, h, kernel=kernel)
        return cls(dep.position, dep.take(h), dep.masses(m),
                   {n: dep.take(v) for n, v in values.items()}, dep.images)


def maps(quantities: dict, particles: dict, shape, extent, accuracy="default", threads=None,
         rows=None, progress=None, view=None, kernel="cubic", source=None, meter=None,
         cols=None) -> dict:
    """ptype -> (mass map, {field: mean map}) of rows ``rows`` and columns ``cols`` (default
    all) for each ``quantities`` ptype -> fields whose means are shown (``Scene.raster_quantities()``):
    the one raster loop of a frame, for the raster stage and ``pipeline.frame`` alike.

    ``particles``: ptype -> {"Coordinates" (frame x, y first), "SmoothingLength", "Masses",
    field: array}, or a ``Deposited`` (the raster stage deposits once for all its bands); a
    type without particles: {} or None, its maps zero mass and NaN means. With a ``view`` a
    fields dict deposits what ``Deposited.of`` says; without one (huge mode, whose records hold
    the deposits) the particles as they are. ``kernel``: a name of pipeline.kernel.NAMES;
    ``source``: the folder named in error messages (``<source>/PartType<p>``);
    ``progress(line)``: one line per type. ``meter``: a ``pipeline.progress.Progress`` over the
    rows' pixels of every type: each type's rows then go in bands (``pipeline.progress.Bands``,
    bit-identical to one call) and the meter is updated after each band, so a long raster shows
    its rate and ETA within seconds."""
    ny, full_nx = shape
    j0, j1 = rows or (0, ny)
    c = cols or (0, full_nx)
    nx = c[1] - c[0]                      # the window's width
    out = {}
    for ptype, names in quantities.items():
        dep = particles.get(ptype) or {}
        if not isinstance(dep, Deposited):
            dep = Deposited.of(dep, names, view, kernel) if len(dep.get("Coordinates", ())) else None
        if dep is None or len(dep.pos) == 0:
            out[ptype] = (np.zeros((j1 - j0, nx)), {n: np.full((j1 - j0, nx), np.nan) for n in names})
            if meter is not None:
                meter.update((j1 - j0) * nx)
            continue
        label = f"PartType{ptype}" if source is None else str(Path(source) / f"PartType{ptype}")

        def draw(b0, b1, dep=dep, label=label):
            return rasterize(dep.pos[:, 0], dep.pos[:, 1], dep.h, dep.m, shape, extent,
                             fields=dep.values or None, accuracy=accuracy, threads=threads,
                             rows=(b0, b1), kernel=kernel, source=label, cols=cols)
        if meter is None:
            mass, means = draw(j0, j1)
        else:
            from .progress import Bands, band_seconds
            mass = np.empty((j1 - j0, nx))
            means = {n: np.empty((j1 - j0, nx)) for n in dep.values}
            for b0, b1 in Bands(j1 - j0, j1 - j0, seconds=band_seconds(len(dep.pos))):
                mb, mm = draw(j0 + b0, j0 + b1)
                mass[b0:b1] = mb
                for n in dep.values:
                    means[n][b0:b1] = mm[n]
                meter.update((b1 - b0) * nx)
        out[ptype] = (mass, dict(means or {}))
        if progress:
            progress(f"rasterised {len(dep.pos)} particles of type {ptype}"
                     + (f" ({dep.images} periodic images)" if dep.images else "")
                     + f" onto {nx}x{j1 - j0} pixels"
                     + (f" with means of {', '.join(names)}" if names else ""))
    return out
