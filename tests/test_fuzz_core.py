"""Seeded fuzz of the C core's entries (issue 16): raster, colormap, composite (over), points
and circles, remap. Each try draws hostile arguments (non-finite, huge, subnormal, negative
values, odd shapes and dtypes, thread counts, windows); the only exception allowed is an
InputError, the process must not crash (`make test-asan` runs this file under ASan/UBSan), and
no returned map may hold a non-finite value where the entry promises finite ones (mass maps,
colours; means are NaN exactly where the mass is 0).

Tries: conftest.fuzz_tries (x GAEPSI_FUZZ_SCALE under `make fuzz`)."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import fuzz_tries
from pipeline import _core, scene
from pipeline.colormap import shade
from pipeline.limits import compute_limits
from pipeline.composite import draw_points, over
from pipeline.errors import InputError
from pipeline.raster import PRESETS, rasterize
from pipeline.remap import Remap

pytestmark = pytest.mark.fuzz

SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, 1e-310, 5e-324, 1e-20, 1e20, 1e300, -1e300, 1.7e308,
           np.inf, -np.inf, np.nan, 2.0**31, 2.0**53 + 1, 0.1 + 0.2]


def values(rng, n, lo=-2.0, hi=12.0, special=0.1):
    """n doubles mostly in [lo, hi) with some special values."""
    a = rng.uniform(lo, hi, n)
    k = rng.random(n) < special
    a[k] = rng.choice(SPECIAL, k.sum())
    return a


def maybe_dtype(rng, a):
    if rng.random() < 0.2:
        kinds = [np.float64, np.float32, np.int32, np.int64, np.uint8]
        with np.errstate(invalid="ignore", over="ignore"):
            return a.astype(kinds[int(rng.integers(0, len(kinds)))])
    return a


def thread_count(rng):
    choices = [None, 1, 2, 3, 8, 0, -1, _core.max_threads(), _core.max_threads() + 1, 100000, 2.5]
    return choices[int(rng.integers(0, len(choices)))]


def shape_of(rng):
    if rng.random() < 0.15:
        bad = [(0, 5), (1, 2**61), (10.7, 10.2), (True, 4), (3,), "8x8", (-4, 4),
               (2**40, 2**40), (100000, 100000)]
        return bad[int(rng.integers(0, len(bad)))]
    return (int(rng.integers(1, 48)), int(rng.integers(1, 48)))


def extent_of(rng, shape):
    if rng.random() < 0.15:
        return tuple(rng.choice(SPECIAL, 4))
    ny, nx = shape if isinstance(shape, tuple) and len(shape) == 2 else (10, 10)
    x0, y0 = rng.uniform(-5, 5, 2)
    return (x0, x0 + rng.uniform(0.1, 50), y0, y0 + rng.uniform(0.1, 50))


def test_fuzz_raster():
    rng = np.random.default_rng(1601)
    for _ in range(fuzz_tries(60)):
        n = int(rng.integers(0, 200))
        shape = shape_of(rng)
        extent = extent_of(rng, shape)
        span = 40.0
        x, y = values(rng, n, -10, span, 0.05), values(rng, n, -10, span, 0.05)
        h = np.exp(rng.uniform(np.log(1e-3), np.log(300), n))
        k = rng.random(n) < 0.05
        h[k] = rng.choice(SPECIAL, k.sum())
        m = np.abs(values(rng, n, 0, 3, 0.03))
        fields = None
        if rng.random() < 0.5:
            fields = {"T": values(rng, n, 1, 1e6, 0.02)}
        if rng.random() < 0.05:
            fields = ["T"]
        choices = ["fast", "default", "fine", "exact", "bogus",
                   {"coarse_support": float(rng.choice([0, 2, 7.5, 1e6, -1, np.nan]))}]
        accuracy = choices[int(rng.integers(0, len(choices)))]
        if accuracy == "exact":
            n = min(n, 5)
            x, y, h, m = x[:n], y[:n], h[:n], m[:n]
            if fields and not isinstance(fields, list):
                fields = {"T": fields["T"][:n]}
        rows = None
        if rng.random() < 0.3 and isinstance(shape, tuple) and len(shape) == 2:
            a = int(rng.integers(-2, 50))
            rows = (a, a + int(rng.integers(-1, 20)))
        try:
            mass, means = rasterize(maybe_dtype(rng, x), y, h, m, shape, extent, fields=fields,
                                    accuracy=accuracy, threads=thread_count(rng), rows=rows,
                                    source="fuzz")
        except InputError:
            continue
        assert np.isfinite(mass).all() and mass.min(initial=0.0) >= 0.0
        for v in means.values():
            assert np.isfinite(v[mass > 0]).all()
            assert np.isnan(v[mass == 0]).all()


def _sph_layer(rng):
    spec = {"name": "g", "kind": "sph", "species": "gas"}
    if rng.random() < 0.5:
        spec["field"] = "Temperature"
    return scene.from_dict({"name": "t", "layers": [spec]}).layers[0]


def test_fuzz_colormap_and_over():
    rng = np.random.default_rng(1602)
    for _ in range(fuzz_tries(60)):
        ny, nx = int(rng.integers(1, 40)), int(rng.integers(1, 40))
        mass = np.abs(values(rng, ny * nx, 0, 5, 0.1)).reshape(ny, nx)
        means = {"Temperature": values(rng, ny * nx, 1, 1e7, 0.1).reshape(ny, nx)}
        lay = _sph_layer(rng)
        try:
            lim = compute_limits(lay, mass, means)
            if rng.random() < 0.2:
                lim = dict(lim, vmin=float(rng.choice(SPECIAL)), vmax=float(rng.choice(SPECIAL)))
            rgba = shade(lay, mass, means, lim, float(rng.choice([1.0, 1e-30, 1e30])), 1.0,
                         threads=thread_count(rng))
        except InputError:
            continue
        assert rgba.shape == (ny, nx, 4) and np.isfinite(rgba).all()
        rgb = rng.random((ny, nx, 3)).astype(np.float32)
        try:
            over(rgb, rgba, threads=thread_count(rng))
        except InputError:
            continue
        assert np.isfinite(rgb).all()


def test_fuzz_points_and_circles():
    rng = np.random.default_rng(1603)
    layers = scene.from_dict({"name": "t", "layers": [
        {"name": "s", "kind": "points", "species": "stars", "color": [1, 1, 1],
         "size": float(rng.choice([0.3, 1.0, 4.0]))},
        {"name": "b", "kind": "circles", "species": "bh", "color": [0, 1, 0], "width": 1.0,
         "radius": {"by": "log_mass", "scale": 2.0, "mass_unit": 1e10, "min": 1, "max": 100}},
    ]}).layers
    for _ in range(fuzz_tries(60)):
        ny, nx = int(rng.integers(1, 40)), int(rng.integers(1, 40))
        n = int(rng.integers(0, 100))
        x, y = values(rng, n, -5, nx + 5), values(rng, n, -5, ny + 5)
        lay = layers[int(rng.integers(0, 2))]
        vals = np.abs(values(rng, n, 1e8, 1e12, 0.1)) if lay.kind == "circles" else None
        rgb = np.zeros((ny, nx, 3), np.float32)
        rows = None
        if rng.random() < 0.3:
            a = int(rng.integers(0, ny))
            rows = (a, int(rng.integers(a + 1, ny + 1)))
            rgb = np.zeros((rows[1] - rows[0], nx, 3), np.float32)
        try:
            draw_points(rgb, lay, x, y, vals, extent_of(rng, (ny, nx)), (ny, nx), rows=rows,
                        threads=thread_count(rng))
        except InputError:
            continue
        assert np.isfinite(rgb).all()


def test_fuzz_remap():
    rng = np.random.default_rng(1604)
    for _ in range(fuzz_tries(60)):
        try:
            if rng.random() < 0.2:
                M = rng.normal(0, 3, (3, 3))
            else:
                M = np.eye(3, dtype=int)[rng.permutation(3)]
            box = float(rng.choice([1.0, 7.0, 533.0, 0.0, -1.0, np.inf, np.nan, 1e-300]))
            r = Remap(M, box)
            n = int(rng.integers(0, 300))
            pos = values(rng, 3 * n, -box if np.isfinite(box) else -1, 2 * box
                         if np.isfinite(box) else 1, 0.05).reshape(n, 3)
            out = r.apply(maybe_dtype(rng, pos), threads=thread_count(rng))
        except InputError:
            continue
        assert np.isfinite(out).all()


def test_fuzz_presets_only_inputerror_on_degenerate_planes():
    """The presets on tiny and elongated planes and windows (coarse levels need 5 pixels)."""
    rng = np.random.default_rng(1605)
    for _ in range(fuzz_tries(30)):
        shape = (int(rng.integers(1, 12)), int(rng.integers(1, 300)))
        if rng.random() < 0.5:
            shape = shape[::-1]
        n = int(rng.integers(1, 30))
        x, y = rng.uniform(-20, 320, n), rng.uniform(-20, 320, n)
        h = np.exp(rng.uniform(np.log(0.01), np.log(2000), n))
        extent = (0.0, float(shape[1]), 0.0, float(shape[0]))
        preset = str(rng.choice(list(PRESETS)[:3]))
        mass = rasterize(x, y, h, np.ones(n), shape, extent, accuracy=preset, threads=2)[0]
        assert np.isfinite(mass).all() and mass.min() >= 0.0
