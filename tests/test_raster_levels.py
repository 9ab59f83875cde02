"""The raster's coarse levels (core/levels.h, docs/accuracy.md "Coarse levels"): kernels of
2S pixels or more are deposited on a coarser level and prolonged to the plane. Their promises:
the preset's L1 bound against exact pixel integrals at every support from 0.01 to 1000 pixels,
alone and in an overlapping population; each particle's exact kernel fraction inside the plane;
no negative pixel; means within the range of the particles' values; bit-identical for any thread
count and any row window (a window's coarse levels are those of the whole plane)."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import _core
from pipeline.errors import InputError
from pipeline.raster import PRESETS, Accuracy, rasterize

LIB = _core.lib()
BOUND = {"fast": 1e-2, "default": 1e-3, "fine": 1e-4}
# Reference for supports >= 64 px, where the exact quadrature of every pixel is too slow for a
# test: 8 x 8 Gauss points per pixel, no coarse levels (checked against exact below).
GAUSS8 = Accuracy(large_support=0.0, large_points=8, coarse_support=0.0)


def reference(x, y, h, m, shape, extent, fields=None):
    """Exact pixel integrals (below 64 px of support) plus the Gauss-8 scheme (above)."""
    x, y, h, m = (np.asarray(a, dtype=float) for a in (x, y, h, m))
    dx = (extent[1] - extent[0]) / shape[1]
    big = h / dx >= 64
    total = np.zeros(shape)
    for sel, acc in ((~big, "exact"), (big, GAUSS8)):
        if sel.any():
            total += rasterize(x[sel], y[sel], h[sel], m[sel], shape, extent, accuracy=acc,
                               threads=2)[0]
    return total


def l1(a, ref):
    return float(np.abs(a - ref).sum() / ref.sum())


def test_gauss8_reference_is_exact_at_64_px():
    n, hp = 140, 64.0
    ref = rasterize([70.3], [69.8], [hp], [1.0], (n, n), (0, n, 0, n), accuracy="exact",
                    threads=2)[0]
    got = rasterize([70.3], [69.8], [hp], [1.0], (n, n), (0, n, 0, n), accuracy=GAUSS8,
                    threads=2)[0]
    assert l1(got, ref) < 1e-7


@pytest.mark.parametrize("preset", ["fast", "default", "fine"])
def test_one_particle_error_bound_at_every_support(preset):
    """Supports on both sides of every level boundary (2S, 4S, ...) and up to 1000 px."""
    S = PRESETS[preset].coarse_support
    sizes = [0.01, 0.3, 3.0, 1.99 * S, 2.01 * S, 3.9 * S, 4.1 * S, 8.2 * S, 100.0, 333.0, 1000.0]
    rng = np.random.default_rng(5)
    for hp in sizes:
        n = int(2 * hp + 12)
        x, y = n / 2 + rng.random(), n / 2 + rng.random()
        ref = reference([x], [y], [hp], [1.0], (n, n), (0, n, 0, n))
        got = rasterize([x], [y], [hp], [1.0], (n, n), (0, n, 0, n), accuracy=preset,
                        threads=2)[0]
        assert got.min() >= 0.0
        assert got.sum() == pytest.approx(1.0, abs=1e-9)
        assert l1(got, ref) <= BOUND[preset], hp


def _population(n, side, seed=3, lo=0.1, hi=1000.0):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0, side, n), rng.uniform(0, side, n)
    h = np.exp(rng.uniform(np.log(lo), np.log(hi), n))
    m = rng.uniform(0.5, 2.0, n)
    return x, y, h, m, {"T": rng.uniform(1e3, 1e7, n), "v": rng.normal(0, 100, n)}


@pytest.mark.parametrize("preset", ["fast", "default", "fine"])
def test_mixed_population_within_the_bound(preset):
    side = 600
    x, y, h, m, _ = _population(200, side)
    x, y = x * 0.5 + side / 4, y * 0.5 + side / 4          # overlapping, mostly inside
    ref = reference(x, y, h, m, (side, side), (0, side, 0, side))
    got = rasterize(x, y, h, m, (side, side), (0, side, 0, side), accuracy=preset, threads=2)[0]
    assert got.min() >= 0.0
    assert l1(got, ref) <= BOUND[preset]


@pytest.mark.parametrize("preset", ["fast", "default", "fine"])
def test_each_particle_deposits_its_fraction_inside_an_odd_plane(preset):
    """A plane whose sides 2^k does not divide (coarse levels' last pixels cut by its edge), and
    particles across its edges and corners, larger than it, or outside it."""
    shape, extent = (389, 517), (0.0, 517.0, 0.0, 389.0)
    rng = np.random.default_rng(11)
    cases = [(516.7, 200.0, 90.0), (0.2, 388.9, 300.0), (250.0, 0.0, 47.0), (-30.0, 190.0, 80.0),
             (258.0, 194.0, 3000.0), (600.0, 500.0, 150.0)]
    cases += [(rng.uniform(-50, 570), rng.uniform(-50, 440), rng.uniform(20, 700))
              for _ in range(6)]
    for x, y, h in cases:
        want = LIB.gaepsi_kernel_box((0 - x) / h, (517 - x) / h, (0 - y) / h, (389 - y) / h)
        got = rasterize([x], [y], [h], [1.0], shape, extent, accuracy=preset, threads=2)[0]
        assert got.min() >= 0.0
        assert got.sum() == pytest.approx(want, abs=1e-9), (x, y, h)


def test_means_stay_within_the_particles_values():
    side = 300
    x, y, h, m, fields = _population(120, side, seed=8, lo=25.0, hi=400.0)
    mass, means = rasterize(x, y, h, m, (side, side), (0, side, 0, side), fields=fields,
                            threads=2)
    for name, values in fields.items():
        got = means[name][mass > 0]
        assert np.isfinite(got).all()
        assert got.min() >= values.min() and got.max() <= values.max(), name
    one, one_means = rasterize([150.2], [149.7], [120.0], [2.0], (side, side), (0, side, 0, side),
                               fields={"T": [4.5e5]}, threads=2)
    inside = one > 0
    assert np.allclose(one_means["T"][inside], 4.5e5, rtol=1e-12)
    assert np.isnan(one_means["T"][~inside]).all()


@pytest.mark.parametrize("preset", ["fast", "default", "fine"])
def test_bit_identical_for_threads_and_row_windows(preset):
    shape, extent = (333, 250), (0.0, 250.0, 0.0, 333.0)
    x, y, h, m, fields = _population(600, 300, seed=2, lo=0.1, hi=600.0)
    x, y = x - 25, y + 10
    ref_mass, ref_means = rasterize(x, y, h, m, shape, extent, fields, preset, threads=1)
    for threads in (2, 3, 8):
        mass, means = rasterize(x, y, h, m, shape, extent, fields, preset, threads=threads)
        assert np.array_equal(mass, ref_mass)
        for k in fields:
            assert np.array_equal(means[k], ref_means[k], equal_nan=True)
    for cuts in ([0, 1, 333], [0, 17, 18, 150, 151, 333], [0, 128, 256, 333], [0, 331, 333]):
        parts = [rasterize(x, y, h, m, shape, extent, fields, preset, threads=2, rows=(a, b))
                 for a, b in zip(cuts[:-1], cuts[1:])]
        assert np.array_equal(np.concatenate([p[0] for p in parts]), ref_mass), cuts
        for k in fields:
            assert np.array_equal(np.concatenate([p[1][k] for p in parts]), ref_means[k],
                                  equal_nan=True)


@pytest.mark.parametrize("preset", ["fast", "default", "fine", "exact"])
def test_column_and_rectangle_windows_equal_the_whole_render_byte_for_byte(preset):
    """A window of rows x columns (huge mode's chunks; core/raster.h i0, i1) gives the bytes of the
    same pixels of the whole render: windows cut across the render's tile columns (512 px), the
    coarse levels' stencils and particles of 0.1-600 px straddling every cut, a 1-column window,
    the last column alone; mass and both means, 1 and 2 threads."""
    shape, extent = (150, 1100), (0.0, 1100.0, 0.0, 150.0)
    n = 60 if preset == "exact" else 900
    x, y, h, m, fields = _population(n, 1100, seed=5, lo=0.1, hi=600.0)
    x, y = x - 20, y * (150 / 1100) * 1.2 - 10
    if preset == "exact":
        h = np.minimum(h, 6.0)                              # quadrature per pixel: keep it small
    ref_mass, ref_means = rasterize(x, y, h, m, shape, extent, fields, preset, threads=1)
    assert ref_mass.sum() > 0 and np.isfinite(ref_means["T"]).any()
    windows = [([0, 1, 1100], [0, 150], 1), ([0, 511, 512, 513, 1024, 1100], [0, 150], 2),
               ([0, 300, 700, 1099, 1100], [0, 64, 65, 150], 2), ([0, 1100], [0, 64, 65, 150], 1)]
    for cols, rows, threads in windows:
        parts = [[rasterize(x, y, h, m, shape, extent, fields, preset, threads=threads,
                            rows=(a, b), cols=(c, d))
                  for c, d in zip(cols[:-1], cols[1:])]
                 for a, b in zip(rows[:-1], rows[1:])]
        mass = np.block([[p[0] for p in row] for row in parts])
        assert mass.tobytes() == ref_mass.tobytes(), (cols, rows, threads)
        for k in fields:
            got = np.block([[p[1][k] for p in row] for row in parts])
            assert got.tobytes() == ref_means[k].tobytes(), (k, cols, rows, threads)


def test_a_column_window_out_of_the_plane_is_refused():
    x, y, h, m, _ = _population(5, 20, seed=1)
    for cols in ((0, 21), (5, 5), (-1, 3), (1, 2, 3)):
        with pytest.raises(InputError, match="cols"):
            rasterize(x, y, h, m, (10, 20), (0, 20, 0, 10), cols=cols)
    assert rasterize(x, y, h, m, (10, 20), (0, 20, 0, 10), cols=(3, 7))[0].shape == (10, 4)


def test_coarse_support_zero_is_the_plane_alone():
    """coarse_support = 0 turns the levels off: large kernels then take the plane's Gauss
    scheme, as before the levels."""
    x, y, h, m, _ = _population(50, 200, seed=4, lo=30.0, hi=300.0)
    off = Accuracy(coarse_support=0.0)
    a = rasterize(x, y, h, m, (200, 200), (0, 200, 0, 200), accuracy=off, threads=2)[0]
    b = rasterize(x, y, h, m, (200, 200), (0, 200, 0, 200), threads=2)[0]
    assert not np.array_equal(a, b)
    assert l1(a, b) < 1e-3
