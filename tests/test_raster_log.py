"""Issue 28: kernels on a log colour scale -- no holes inside the support, no lit pixels outside
it (docs/accuracy.md, "On a log scale"; bench/log_accuracy_bench.py measures the rest).

Every table kernel, on the plane and on a coarse level (core/levels.h: supports of 2 S f pixels or
more, S the preset's coarse_support, f = 1 for the cubic spline and 1.5 for the others), takes
weights only on the pixels its support meets, never <= 0 there (its floor, table.h rim_floor1),
and a coarse kernel keeps its support's shape through the prolongation: prolong_rect gives no
mass to a child pixel outside the support of the one particle that owns its parent. So, for one
particle at any sub-pixel offset, against the exact preset's map (peak: its largest pixel; t: the
preset's threshold, as the issue's targets):

  * no pixel <= 0 where the exact map is >= t x peak ("holes");
  * no pixel above t x peak where the exact map is 0 ("lit", outside the support);
  * the issue's own table: no zero pixel inside r < h - 2, no lit pixel beyond r > h + 1.5.

A population of such kernels (an isolated r^-2 halo, supports growing with radius) keeps mass,
non-negativity and bit-identity across threads and row windows; where two coarse kernels overlap
(its edge) the prolongation still leaves holes and lit pixels (the strict xfail below)."""
from __future__ import annotations

import functools

import numpy as np
import pytest

from pipeline.kernel import NAMES
from pipeline.raster import PRESETS, rasterize

N = 256
T_POS = {"fast": 1e-4, "default": 1e-6, "fine": 1e-8}


def coarse_from(preset, kernel):
    """The smallest support (pixels) deposited on a coarse level."""
    return 2.0 * PRESETS[preset].coarse_support * (1.0 if kernel == "cubic" else 1.5)


def one(x, y, h, accuracy, kernel, threads=2):
    return rasterize([x], [y], [h], [1.0], (N, N), (0.0, N, 0.0, N), accuracy=accuracy,
                     threads=threads, kernel=kernel)[0]


def placement(h, rng):
    """Sub-pixel offsets; a support larger than the plane is centred below it, so that its rim
    crosses the plane (where holes and rims show)."""
    fx, fy = rng.random(), rng.random()
    return (N / 2 + fx, N / 2 + fy) if h <= 120 else (N / 2 + fx, N - 60 - h + fy)


def check(ours, ref, x, y, h, preset):
    peak = ref.max()
    t = T_POS[preset]
    jj, ii = np.mgrid[0:N, 0:N]
    r = np.hypot(ii + 0.5 - x, jj + 0.5 - y)
    assert (ours >= 0).all()
    holes = np.count_nonzero((ours <= 0) & (ref >= t * peak))
    lit = np.count_nonzero((ours > t * peak) & (ref == 0))
    zero_inside = np.count_nonzero((ours <= 0) & (r < h - 2))
    lit_beyond = np.count_nonzero((ours > 0) & (r > h + 1.5))
    assert (holes, lit, zero_inside, lit_beyond) == (0, 0, 0, 0), (preset, h, x, y)


def cases(kernels, supports, plane=False):
    """(kernel, preset, h) for the supports deposited on a coarse level (with the smallest, just
    above the preset's first coarse support) or, with plane, on the plane itself (with the
    largest, just below it)."""
    out = []
    for kernel in kernels:
        for preset in ("fast", "default", "fine"):
            s0 = coarse_from(preset, kernel)
            for h in sorted({s0 * (0.97 if plane else 1.03), *supports}):
                if (h < s0) == plane:
                    out.append((kernel, preset, h))
    return out


@pytest.mark.parametrize("kernel,preset,h", cases(["cubic", "wendland2"], [40.0, 90.0, 150.0]))
def test_coarse_kernel_has_no_holes_and_no_rim(kernel, preset, h):
    """The issue's table (cubic 40, 90, 150 px: 13..1742 zero pixels inside, 174..2342 lit
    beyond before) and the smallest coarse support of each preset."""
    rng = np.random.default_rng(int(h * 100) + len(kernel))
    for _ in range(2):
        x, y = placement(h, rng)
        ref = one(x, y, h, "exact", kernel)
        check(one(x, y, h, preset, kernel), ref, x, y, h, preset)


PLANE_SUPPORTS = [0.3, 0.7, 1.0, 1.5, 2.0, 3.0, 5.0, 8.0, 11.9, 12.1, 16.5, 20.0, 23.9]


@pytest.mark.parametrize("kernel,preset,h", cases(["cubic", "wendland2"],
                                                  [0.7, 1.5, 3.0, 5.0, 8.0, 12.1], plane=True))
def test_plane_kernel_has_no_holes_and_no_rim(kernel, preset, h):
    """The plane's own table kernels, a pixel to 24 px: their truncated table left rim pixels at 0
    (e.g. 12 at 12 px, default) and lit pixels just outside the support (23 there)."""
    rng = np.random.default_rng(int(h * 100) + len(kernel))
    for _ in range(2):
        x, y = placement(h, rng)
        check(one(x, y, h, preset, kernel), one(x, y, h, "exact", kernel), x, y, h, preset)


@pytest.mark.slow
@pytest.mark.parametrize("kernel", NAMES)
def test_every_kernel_and_plane_support(kernel):
    rng = np.random.default_rng(13)
    for kern, preset, h in cases([kernel], PLANE_SUPPORTS, plane=True):
        for _ in range(2):
            x, y = placement(h, rng)
            check(one(x, y, h, preset, kern), one(x, y, h, "exact", kern), x, y, h, preset)


@pytest.mark.slow
@pytest.mark.parametrize("kernel", NAMES)
def test_every_kernel_and_coarse_support_up_to_1000_px(kernel):
    rng = np.random.default_rng(11)
    for kern, preset, h in cases([kernel], [31.9, 32.5, 47.9, 48.1, 64.5, 90.0, 300.0, 600.0,
                                            1000.0]):
        x, y = placement(h, rng)
        check(one(x, y, h, preset, kern), one(x, y, h, "exact", kern), x, y, h, preset)


def halo(n, seed=5):
    """An isolated halo of n particles: density ~ r^-2 (radii uniform up to 60 px), supports
    growing with radius (2 + 0.8 r pixels, up to 50: few neighbours at the edge), centred on the
    plane, whose corners lie outside every support."""
    rng = np.random.default_rng(seed)
    r = rng.random(n) * 60.0
    mu, phi = rng.uniform(-1, 1, n), rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(1 - mu ** 2)
    x, y = N / 2 + r * s * np.cos(phi), N / 2 + r * s * np.sin(phi)
    return x, y, 2.0 + 0.8 * r, rng.uniform(0.5, 1.5, n)


@functools.lru_cache(maxsize=1)
def halo_exact():
    x, y, h, m = halo(400)
    return rasterize(x, y, h, m, (N, N), (0.0, N, 0.0, N), accuracy="exact", threads=2)[0]


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["fast", "default", "fine"])
def test_halo_mass_and_sign_against_exact(preset):
    """Each particle's kernel fraction inside the plane (mass to 1e-9), no negative pixel."""
    x, y, h, m = halo(400)
    ours = rasterize(x, y, h, m, (N, N), (0.0, N, 0.0, N), accuracy=preset, threads=2)[0]
    exact = halo_exact()
    assert (ours >= 0).all()
    assert abs(ours.sum() - exact.sum()) <= 1e-9 * exact.sum()
    assert (exact == 0).any()             # the corners: outside every support


@pytest.mark.parametrize("preset", ["fast", "default", "fine"])
def test_halo_bit_identical_for_threads_and_row_windows(preset):
    x, y, h, m = halo(400)
    fields = {"T": np.exp(np.random.default_rng(1).normal(10, 1, x.size))}
    ext = (0.0, N, 0.0, N)
    ref, ref_means = rasterize(x, y, h, m, (N, N), ext, fields, preset, threads=1)
    for threads in (2, 3):
        mass, means = rasterize(x, y, h, m, (N, N), ext, fields, preset, threads=threads)
        assert np.array_equal(mass, ref)
        assert np.array_equal(means["T"], ref_means["T"], equal_nan=True)
    for cuts in ([0, 1, N], [0, 77, 78, 200, N]):
        parts = [rasterize(x, y, h, m, (N, N), ext, fields, preset, threads=2, rows=(a, b))[0]
                 for a, b in zip(cuts[:-1], cuts[1:])]
        assert np.array_equal(np.concatenate(parts), ref), cuts


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="issue 28 open: where two coarse kernels overlap at the "
                   "halo's edge the pixel has no single owner: the prolongation's clamp still "
                   "leaves children at 0 (about 290 pixels for default, 76 for fine) and lights "
                   "children outside every support (~155 for default, 36 for fine)")
@pytest.mark.parametrize("preset", ["fast", "default", "fine"])
def test_halo_has_no_holes_and_no_rim(preset):
    """No pixel <= 0 where the exact map reaches t x the faintest particle's peak; no pixel lit
    where the exact map is 0 beyond 2 px of the plane's own table kernels."""
    x, y, h, m = halo(400)
    ours = rasterize(x, y, h, m, (N, N), (0.0, N, 0.0, N), accuracy=preset, threads=2)[0]
    exact = halo_exact()
    faint = one(N / 2, N / 2, h.max(), "exact", "cubic").max() * m.min()
    holes = np.count_nonzero((ours <= 0) & (exact >= T_POS[preset] * faint))
    big = h >= coarse_from(preset, "cubic")
    far = np.ones((N, N), bool)
    jj, ii = np.mgrid[0:N, 0:N]
    for xi, yi, hi in zip(x[~big], y[~big], h[~big]):
        far &= np.hypot(ii + 0.5 - xi, jj + 0.5 - yi) > hi + 2.0
    lit = np.count_nonzero((ours > 0) & (exact == 0) & far)
    assert (holes, lit) == (0, 0)
