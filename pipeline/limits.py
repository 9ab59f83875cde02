"""Normalisation limits: the one rule that fixes each sph layer's colour scale (docs/scenes.md,
limits), for the limits stage (pipeline/stages/limits.py), the colormap stage, render and huge
mode alike.

A layer's value: ``density`` → mass / (pixel area × depth L3) (``layer_value`` × ``value_scale``);
otherwise the mass-weighted mean field. Its limits ``{"vmin", "vmax", "mmin", "mmax"}``: the
layer's ``fixed`` values, or ``extremes``/``percentile`` of the positive finite pixels
(``compute_limits``; ``LayerLimits`` the same over stripes, ``stream_limits`` over a maps file);
``split_limits``: which layers take theirs from a reference snapshot's limits file.
"""
from __future__ import annotations

import sys

import numpy as np

from .errors import InputError
from .scene import DENSITY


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


def stream_limits(maps, layers) -> dict:
    """Layer name -> limits of these layers by their own rules, over the stripes of a maps file
    (``formats.maps.RasterMaps``; one pass; the same numbers as ``compute_limits`` on the whole maps)."""
    geometry = maps.geometry
    accs = {layer.name: LayerLimits(layer, geometry["pixel_area"], geometry["depth"])
            for layer in layers}
    if any(acc.value is not None or acc.mass is not None for acc in accs.values()):
        for _, _, mass, means in maps.stripes(layers):
            for layer in layers:
                accs[layer.name].add(mass[layer.species], means[layer.species])
    return {name: acc.result() for name, acc in accs.items()}
