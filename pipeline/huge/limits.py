"""Huge mode's normalisation: the limits of every sph layer over the whole still.

Layers with a reference snapshot take theirs from ``--limits`` (``limits.split_limits``, as
``pipeline render`` does); the others are computed by ``limits.compute_limits`` — the one rule —
on rank 0 from what every rank's stripe contributes in a first raster pass: the positive finite
pixels (percentile limits; frames up to ``PERCENTILE_PIXELS``) or their [min, max] (extremes).
That pass keeps its maps for the render when they fit ``--cache-mb``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

PERCENTILE_PIXELS = 1 << 26   # largest frame whose percentile limits are gathered on rank 0


@dataclass(frozen=True)
class LimitPlan:
    """``fixed``: layer name -> limits from the file; ``computed``: the sph layers whose limits
    the limits pass computes; ``order``: every sph layer's name, in the scene's order."""
    fixed: dict
    computed: list
    order: list


def plan(scene, reference, shape, limits_where: str, scene_where: str,
         note: bool = True) -> LimitPlan:
    """Which layers take limits from ``reference`` (a limits file's dict, or None), which are
    computed over the frame; refuses percentile limits of frames above ``PERCENTILE_PIXELS``."""
    from ..limits import split_limits
    fixed, computed = split_limits(scene, reference, where=limits_where, note=note)
    ny, nx = shape
    if any(layer.limits.method == "percentile" for layer in computed) and ny * nx > PERCENTILE_PIXELS:
        raise InputError(f"percentile limits of a {nx}x{ny} still are not computed across "
                         f"ranks (above {PERCENTILE_PIXELS} pixels): give --limits, e.g. "
                         "from a smaller render with --limits-out", where=scene_where)
    return LimitPlan(fixed, computed, [layer.name for layer in scene.sph_layers])


def _positive_or_extremes(layer, values) -> np.ndarray:
    """The positive finite values (percentile) or their [min, max] (otherwise; none if none)."""
    v = np.asarray(values, np.float64).ravel()
    v = v[np.isfinite(v) & (v > 0)]
    if layer.limits.method != "percentile" and v.size:
        v = np.array([v.min(), v.max()])
    return v


def _reduce(comm, layer, parts: list):
    """On rank 0: ``_positive_or_extremes`` of the whole frame's values; None elsewhere."""
    mine = _positive_or_extremes(layer, np.concatenate(parts) if parts else np.zeros(0))
    gathered = comm.gather(mine)
    if comm.rank != 0:
        return None
    return _positive_or_extremes(layer, np.concatenate(gathered))


def global_limits(comm, stages, limit_plan: LimitPlan, stripe, cache_mb: float):
    """Collective: (layer name -> limits, identical to ``limits.frame_limits`` on the whole
    frame; the maps kept by chunk of rows and held columns for ``Stripe.render``). Each chunk's
    own columns (not the halo the neighbouring window renders too) give the statistics."""
    from ..limits import compute_limits, layer_value
    from ..scene import DENSITY
    cache: dict = {}
    if not limit_plan.computed:
        return dict(limit_plan.fixed), cache
    stats: dict = {}
    with stages("limits"):
        nx = stripe.frame.shape[1]
        fields = sum(len(v) for v in stripe.scene.raster_quantities().values())
        keep = (stripe.b - stripe.a) * nx * 8 * (1 + fields) <= cache_mb * 2**20
        for window in stripe.windows():
            cols = stripe.held(window)
            own = slice(window[0] - cols[0], window[1] - cols[0])
            for rows in stripe.chunks(stripe.a, stripe.b, cols):
                maps = stripe.raster(rows, stages, cols=cols)
                if keep:
                    cache[rows, cols] = maps
                for layer in limit_plan.computed:
                    mass, means = maps[layer.species]
                    for key, values in (("m", mass), ("v", layer_value(layer, mass, means))):
                        stats.setdefault((layer.name, key), []).append(
                            _positive_or_extremes(layer, values[:, own]))
    out = {}
    for layer in limit_plan.computed:
        m = _reduce(comm, layer, stats.get((layer.name, "m"), []))
        v = _reduce(comm, layer, stats.get((layer.name, "v"), []))
        if comm.rank == 0:   # the same rule on the frame's positive values (or extremes)
            means = {} if layer.field == DENSITY else {layer.field: v}
            out[layer.name] = compute_limits(layer, m, means, stripe.frame.geometry["pixel_area"],
                                             stripe.frame.geometry["depth"])
    if comm.rank == 0:
        out = {name: limit_plan.fixed[name] if name in limit_plan.fixed else out[name]
               for name in limit_plan.order}
    return comm.bcast(out if comm.rank == 0 else None), cache
