"""Colour tables: a layer's ``colormap`` (scene key) sampled into an (n, 4) RGBA table.

A leaf module (it imports nothing of the pipeline but the errors), so both the scene loader,
which validates a layer's colour map, and the colour stage (pipeline.colormap) import it without
importing each other. A table is one of:

* ``gaepsi_gas``: the paper's fiducial gas map (black → dark red → yellow → blue);
* any matplotlib colour map by name (viridis, inferno, ...);
* a list of colours (names, ``'#rrggbb[aa]'`` or ``(r, g, b[, a])`` in 0..1) as equally spaced
  stops; RGBA stops may carry opacity (the SFR overlay fades from transparent to dark blue).
"""
from __future__ import annotations

import functools

import numpy as np

from .errors import InputError

TABLE_SIZE = 1024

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
    if isinstance(spec, str) and spec != "gaepsi_gas":
        import matplotlib
        if spec not in matplotlib.colormaps:
            raise InputError(f"unknown colour map {spec!r}; choose a matplotlib name (viridis, "
                             "inferno, magma, ...) or gaepsi_gas", where=where)
    if isinstance(spec, list):
        spec = tuple(tuple(c) if isinstance(c, list) else c for c in spec)
    try:
        return _table_cached(spec, n).astype(np.float32)
    except ValueError as err:
        raise InputError(f"bad colour in the colour map list: {err}", where=where) from None
