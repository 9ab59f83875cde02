"""The raster core (core/raster.c through pipeline.raster): kernel, accuracy against the exact
quadrature, mass conservation, the hard cases of issue 2, determinism, bad input, the stage CLI.

Kept small so that it also runs under the ASan/UBSan build (``make test-asan``)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import integrate

from pipeline import _core, cli
from pipeline.errors import InputError
from pipeline.raster import PRESETS, Accuracy, rasterize

LIB = _core.lib()
PRESETS_TOL = {"fast": 1e-2, "default": 1e-3, "fine": 2e-4}


def one(x, y, h, n, accuracy="default", m=1.0, extent=None):
    """One particle on an n x n plane of unit pixels (or the given extent)."""
    mass, _ = rasterize([x], [y], [h], [m], (n, n), extent or (0, n, 0, n), accuracy=accuracy,
                        threads=1)
    return mass


def kernel_fraction(x, y, h, extent):
    """Exact fraction of a particle's kernel inside the extent (core quadrature, units of h)."""
    xmin, xmax, ymin, ymax = extent
    return LIB.gaepsi_kernel_box((xmin - x) / h, (xmax - x) / h, (ymin - y) / h, (ymax - y) / h)


def l1(a, ref):
    return float(np.abs(a - ref).sum() / ref.sum())


# ---------------------------------------------------------------- the kernel
@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")
def test_projected_kernel_is_the_line_of_sight_integral_of_w():
    for s in (0.0, 0.05, 0.3, 0.4999, 0.5, 0.5001, 0.77, 0.999):
        cuts = [0.0] + ([np.sqrt(0.25 - s * s)] if s < 0.5 else []) + [np.sqrt(1 - s * s)]
        num = 2 * sum(integrate.quad(lambda t: LIB.gaepsi_kernel_w(np.hypot(s, t)), a, b,
                                     epsabs=1e-16, epsrel=1e-14, limit=200)[0]
                      for a, b in zip(cuts[:-1], cuts[1:]))
        assert LIB.gaepsi_kernel_sigma(s) == pytest.approx(num, rel=1e-12, abs=1e-15)
    assert LIB.gaepsi_kernel_sigma(1.0) == 0.0 and LIB.gaepsi_kernel_sigma(3.0) == 0.0
    # W normalised in 3D, Sigma over the plane
    assert 4 * np.pi * integrate.quad(lambda q: q * q * LIB.gaepsi_kernel_w(q), 0, 1,
                                      points=[0.5])[0] == pytest.approx(1, abs=1e-13)
    assert 2 * np.pi * integrate.quad(lambda s: s * LIB.gaepsi_kernel_sigma(s), 0, 1,
                                      points=[0.5], epsabs=1e-15)[0] == pytest.approx(1, abs=1e-12)


def test_box_quadrature_matches_scipy_and_marginal():
    assert LIB.gaepsi_kernel_box(-1, 1, -1, 1) == pytest.approx(1, abs=1e-10)
    for box in [(0.1, 0.3, 0.2, 0.7), (-0.6, 0.45, -0.05, 0.02), (0.49, 0.51, 0.0, 0.3)]:
        ref = integrate.dblquad(lambda b, a: LIB.gaepsi_kernel_sigma(np.hypot(a, b)),
                                box[0], box[1], box[2], box[3], epsabs=1e-14, epsrel=1e-12)[0]
        assert LIB.gaepsi_kernel_box(*box) == pytest.approx(ref, rel=1e-9, abs=1e-14)
    for u in (-0.9, -0.3, 0.0, 0.25, 0.6):
        assert LIB.gaepsi_kernel_marginal_cdf(u) == pytest.approx(
            LIB.gaepsi_kernel_box(-1, u, -1, 1), abs=1e-10)


@pytest.mark.parametrize("k", range(6))
def test_box_fraction_by_quadrants_matches_nested_quadrature(k):
    """The raster's fraction of a particle clipped on both axes (quad_box_fast: quadrants as 1D
    angular integrals of the cylinder tail) against the nested quadrature and scipy, for every
    kernel, with corners near the centre, near the rim and anywhere."""
    rng = np.random.default_rng(11 + k)
    boxes = [(-1.5, 1.5, -1.5, 1.5), (0.0, 2.0, 0.0, 2.0), (-2.0, 0.0, 0.3, 2.0)]
    for _ in range(150):
        u0, v0 = rng.uniform(-1.1, 1.0, 2)
        boxes.append((u0, 2.0, v0, 2.0))
        (u0, u1), (v0, v1) = np.sort(rng.uniform(-1.1, 1.1, 2)), np.sort(rng.uniform(-1.1, 1.1, 2))
        boxes.append((u0, u1, v0, v1))
        e = 10.0 ** rng.uniform(-9, -1, 2) * rng.choice([-1, 1], 2)
        boxes.append((e[0], 2.0, e[1], 2.0))
        a, b = 1 - 10 ** rng.uniform(-6, -1), rng.uniform(-1, 1)
        boxes.append((a, 2.0, b, 2.0) if rng.random() < 0.5 else (b, 2.0, a, 2.0))
    for box in boxes:
        fast, nested = LIB.gaepsi_kernel_box_fast_of(k, *box), LIB.gaepsi_kernel_box_of(k, *box)
        assert fast >= 0 and fast == pytest.approx(nested, abs=5e-11), box
    for box in [(0.1, 0.3, 0.2, 0.7), (-0.6, 0.45, -0.05, 0.02), (0.3, 2.0, 0.55, 2.0)]:
        ref = integrate.dblquad(lambda b, a: LIB.gaepsi_kernel_sigma_of(k, np.hypot(a, b)),
                                box[0], min(box[1], 1), box[2], min(box[3], 1), epsabs=1e-14,
                                epsrel=1e-12)[0]
        assert LIB.gaepsi_kernel_box_fast_of(k, *box) == pytest.approx(ref, rel=1e-10, abs=1e-14)


# ---------------------------------------------------------------- accuracy and mass
@pytest.mark.parametrize("preset", ["fast", "default", "fine"])
@pytest.mark.parametrize("hp", [0.02, 0.37, 1.3, 3.7, 11.0, 19.0, 40.0])
def test_preset_error_against_exact(preset, hp):
    rng = np.random.default_rng(int(hp * 100))
    n = int(2 * hp) + 4
    for _ in range(2):
        x, y = n / 2 + rng.random(), n / 2 + rng.random()
        ref = one(x, y, hp, n, "exact")
        assert ref.sum() == pytest.approx(1, abs=1e-9)
        assert l1(one(x, y, hp, n, preset), ref) <= PRESETS_TOL[preset]


@pytest.mark.parametrize("preset", ["fast", "default", "exact"])
def test_mass_is_the_kernel_fraction_inside(preset):
    rng = np.random.default_rng(7)
    k = 60
    extent = (-3.0, 5.0, 10.0, 16.0)             # 40 x 30 pixels of 0.2
    x = rng.uniform(-4, 6, k)
    y = rng.uniform(9, 17, k)
    h = np.exp(rng.uniform(np.log(0.01), np.log(3.0), k))
    m = np.exp(rng.uniform(np.log(1e-10), np.log(1e10), k))   # 20 decades in one image
    mass, _ = rasterize(x, y, h, m, (30, 40), extent, accuracy=preset, threads=2)
    want = np.array([kernel_fraction(*p, extent) for p in zip(x, y, h)])
    assert mass.sum() == pytest.approx(float((m * want).sum()), rel=1e-6)
    # each particle alone, including the 1e-10 ones next to 1e10 ones
    for i in np.argsort(m)[:5]:
        alone, _ = rasterize(x[i:i + 1], y[i:i + 1], h[i:i + 1], m[i:i + 1], (30, 40), extent,
                             accuracy=preset, threads=1)
        assert alone.sum() == pytest.approx(m[i] * want[i], rel=1e-6, abs=1e-30)


def test_many_contributions_into_one_pixel_keep_mass():
    n = 200_000
    rng = np.random.default_rng(3)
    x = 2.5 + rng.uniform(-0.3, 0.3, n)
    y = 2.5 + rng.uniform(-0.3, 0.3, n)
    h = rng.uniform(0.01, 0.2, n)
    m = rng.uniform(0, 1, n)
    mass, _ = rasterize(x, y, h, m, (5, 5), (0, 5, 0, 5), threads=2)
    assert mass[2, 2] == pytest.approx(m.sum(), rel=1e-12)
    assert mass.sum() == mass[2, 2]


# ---------------------------------------------------------------- hard cases
def test_pixel_convention_row_is_y():
    mass = one(3.5, 1.5, 0.2, 6)
    assert mass[1, 3] == pytest.approx(1.0, abs=1e-15)
    assert mass.sum() == mass[1, 3]


@pytest.mark.parametrize("preset", ["fast", "default", "exact"])
def test_tiny_support_1e_minus_6_pixels(preset):
    mass = one(2.3, 3.7, 1e-6, 6, preset)
    assert mass[3, 2] == pytest.approx(1.0, rel=1e-10) and mass.sum() == mass[3, 2]
    edge = one(2.0, 3.7, 1e-6, 6, preset)               # exactly on a pixel edge
    assert edge[3, 1] == pytest.approx(0.5, rel=1e-6) and edge[3, 2] == pytest.approx(0.5, rel=1e-6)
    corner = one(2.0, 3.0, 1e-6, 6, preset)             # on a pixel corner
    np.testing.assert_allclose(corner[2:4, 1:3], 0.25, rtol=1e-6)


@pytest.mark.parametrize("preset", ["fast", "default", "exact"])
def test_huge_support_1e6_pixels_and_kernel_larger_than_image(preset):
    n = 16
    x, y, h = 3.2, 11.9, 1e6
    mass = one(x, y, h, n, preset, m=5.0)
    frac = kernel_fraction(x, y, h, (0, n, 0, n))
    assert mass.sum() == pytest.approx(5.0 * frac, rel=1e-6)
    # flat at the centre value of Sigma times the pixel area
    centre = 5.0 * LIB.gaepsi_kernel_sigma(0.0) / h ** 2
    np.testing.assert_allclose(mass, centre, rtol=1e-6)
    assert np.isfinite(mass).all() and (mass > 0).all()


@pytest.mark.parametrize("preset", ["fast", "default", "exact"])
def test_particles_on_edges_and_image_corners(preset):
    n = 8
    for (x, y), part in [((0.0, 0.0), 0.25), ((8.0, 0.0), 0.25), ((0.0, 8.0), 0.25),
                         ((8.0, 8.0), 0.25), ((0.0, 4.3), 0.5), ((4.7, 8.0), 0.5)]:
        for h in (0.4, 2.5):
            mass = one(x, y, h, n, preset)
            assert mass.sum() == pytest.approx(part, rel=1e-6), (x, y, h)
    # on an interior pixel edge the deposit is mirror-symmetric
    mass = one(4.0, 4.5, 0.7, n, preset)
    np.testing.assert_allclose(mass[:, :4], mass[:, 4:][:, ::-1], rtol=1e-9, atol=1e-15)
    assert l1(mass, one(4.0, 4.5, 0.7, n, "exact")) <= PRESETS_TOL.get(preset, 1e-9)


def test_far_outside_particles_give_zero_not_nan():
    x = [1e12, -1e12, 5.0, 5.0, -20.0]
    y = [5.0, 5.0, 1e300, -1e300, -20.0]
    for preset in ("default", "exact"):
        mass, means = rasterize(x, y, [1.0, 1e6, 1.0, 2.0, 19.0], [1, 1, 1, 1, 1], (8, 8),
                                (0, 8, 0, 8), fields={"T": [1, 2, 3, 4, 5]}, accuracy=preset)
        assert (mass == 0).all() and np.isnan(means["T"]).all()


def test_float32_coordinates_near_1e6_keep_subpixel_offsets():
    rng = np.random.default_rng(11)
    base = 1.0e6
    off_x = rng.integers(0, 16 * 40, 200) / 16.0          # representable in float32 at 1e6
    off_y = rng.integers(0, 16 * 30, 200) / 16.0
    h = rng.uniform(0.05, 3.0, 200)
    far32 = (np.float32(base) + off_x.astype(np.float32)).astype(np.float32)
    assert np.array_equal(far32.astype(np.float64) - base, off_x)
    far, _ = rasterize(far32, (np.float32(base) + off_y.astype(np.float32)), h.astype(np.float32),
                       np.ones(200, np.float32), (30, 40), (base, base + 40, base, base + 30))
    near, _ = rasterize(off_x, off_y, h.astype(np.float32).astype(np.float64), np.ones(200),
                        (30, 40), (0, 40, 0, 30))
    np.testing.assert_allclose(far, near, rtol=1e-9, atol=1e-12)
    assert far.sum() > 100


def test_zero_mass_particles_and_means():
    x, y, h = [1.5, 1.6, 6.5], [1.5, 1.4, 6.5], [0.4, 0.3, 0.4]
    mass, means = rasterize(x, y, h, [2.0, 0.0, 0.0], (8, 8), (0, 8, 0, 8),
                            fields={"T": [10.0, 1e6, 5.0]})
    assert mass[1, 1] == pytest.approx(2.0) and mass.sum() == pytest.approx(2.0)
    assert means["T"][1, 1] == pytest.approx(10.0, rel=1e-12)   # the zero-mass 1e6 is ignored
    assert np.isnan(means["T"][6, 6])                             # zero mass: no mean


def test_means_are_mass_weighted():
    rng = np.random.default_rng(5)
    x, y = rng.uniform(0, 20, 50), rng.uniform(0, 20, 50)
    h, m = rng.uniform(0.5, 4, 50), rng.uniform(0.1, 2, 50)
    T = rng.uniform(1e3, 1e7, 50)
    mass, means = rasterize(x, y, h, m, (20, 20), (0, 20, 0, 20),
                            fields={"T": T, "one": np.full(50, 3.0)})
    want = np.zeros((20, 20))
    for i in range(50):
        mi, _ = rasterize(x[i:i + 1], y[i:i + 1], h[i:i + 1], m[i:i + 1], (20, 20), (0, 20, 0, 20))
        want += mi * T[i]
    hit = mass > 0
    np.testing.assert_allclose(means["T"][hit], want[hit] / mass[hit], rtol=1e-10)
    np.testing.assert_allclose(means["one"][hit], 3.0, rtol=1e-12)
    assert np.isnan(means["T"][~hit]).all()


def test_empty_inputs():
    mass, means = rasterize([], [], [], [], (4, 5), (0, 1, 0, 1), fields={"T": []})
    assert mass.shape == (4, 5) and (mass == 0).all() and np.isnan(means["T"]).all()
    mass, means = rasterize([], [], [], [], (4, 5), (0, 1, 0, 1), rows=(1, 3))
    assert mass.shape == (2, 5) and means == {}


def test_integer_inputs_are_converted():
    a, _ = rasterize(np.array([3, 5]), np.array([2, 6]), np.array([2, 1]), np.array([1, 4]),
                     (8, 8), (0, 8, 0, 8))
    b, _ = rasterize([3.0, 5.0], [2.0, 6.0], [2.0, 1.0], [1.0, 4.0], (8, 8), (0, 8, 0, 8))
    assert np.array_equal(a, b)


def test_accuracy_parameters():
    x, y, h = [4.3], [3.9], [2.6]
    exact = one(4.3, 3.9, 2.6, 9, "exact")
    for spec in ({"table_size": 64}, {"preset": "fast", "large_support": 0.5, "large_points": 3},
                 Accuracy(table_size=1024, large_support=1.0, large_points=3)):
        mass, _ = rasterize(x, y, h, [1.0], (9, 9), (0, 9, 0, 9), accuracy=spec)
        assert l1(mass, exact) < 1e-2
    for size in range(8, 34, 2):       # more table sizes than the core caches
        mass, _ = rasterize(x, y, h, [1.0], (9, 9), (0, 9, 0, 9), accuracy={"table_size": size})
        assert mass.sum() == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(InputError, match="table_size"):
        rasterize(x, y, h, [1.0], (9, 9), (0, 9, 0, 9), accuracy={"table_size": 7})
    for rank in (0, 17, 2.5):
        with pytest.raises(InputError, match="accuracy.rank"):
            rasterize(x, y, h, [1.0], (9, 9), (0, 9, 0, 9), accuracy={"rank": rank})
    with pytest.raises(InputError, match="accuracy.bogus"):
        rasterize(x, y, h, [1.0], (9, 9), (0, 9, 0, 9), accuracy={"bogus": 1})
    with pytest.raises(InputError, match="preset"):
        rasterize(x, y, h, [1.0], (9, 9), (0, 9, 0, 9), accuracy="best")


@pytest.mark.parametrize("hp", [0.7, 2.6, 6.1, 14.0])
def test_factored_table_converges_with_rank(hp):
    """The table scheme is the rank-R eigen-expansion of the kernel's summed-area table: its
    error against exact falls with the rank until the table's cells limit it."""
    rng = np.random.default_rng(int(hp * 10))
    n = int(2 * hp) + 4
    x, y = n / 2 + rng.random(), n / 2 + rng.random()
    ref = one(x, y, hp, n, "exact")
    err = {r: l1(one(x, y, hp, n, {"table_size": 512, "rank": r}), ref) for r in (1, 2, 4, 6, 8)}
    assert err[1] > 1e-3                          # rank 1 is a separable kernel: visibly wrong
    assert err[2] > err[4] > err[6] or err[6] < 1e-4
    assert err[4] < 1e-3 and err[6] < 2e-4 and err[8] < 2e-4


@pytest.mark.parametrize("preset", ["fast", "default", "fine"])
def test_table_weights_are_clamped_and_renormalised(preset):
    """Truncating the expansion leaves weights slightly negative at the kernel's rim: they are
    clamped to 0 and each particle renormalised, so isolated particles give no negative pixel
    and exactly their mass, at any size and sub-pixel offset."""
    rng = np.random.default_rng(11)
    for hp in np.exp(rng.uniform(np.log(0.05), np.log(16.0), 40)):
        n = int(2 * hp) + 6
        mass = one(n / 2 + rng.random(), n / 2 + rng.random(), float(hp), n, preset, m=3.5)
        assert mass.min() >= 0.0
        assert mass.sum() == pytest.approx(3.5, rel=1e-13)


# ---------------------------------------------------------------- determinism
def _scene(n, seed=2):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-5, 75, n), rng.uniform(-5, 55, n)
    h = np.exp(rng.normal(np.log(2.0), 1.2, n))           # 0.05 ... 60 pixels
    m = rng.uniform(0, 1, n)
    return x, y, h, m, {"T": rng.uniform(1, 100, n), "Z": rng.uniform(0, 0.02, n)}


@pytest.mark.parametrize("preset,n", [("fast", 3000), ("default", 3000), ("fine", 1000),
                                      ("exact", 40)])
def test_bit_identical_for_threads_and_row_windows(preset, n):
    x, y, h, m, fields = _scene(n)
    shape, extent = (50, 70), (0, 70, 0, 50)
    ref_mass, ref_means = rasterize(x, y, h, m, shape, extent, fields, preset, threads=1)
    for threads in (2, 3, 8):
        mass, means = rasterize(x, y, h, m, shape, extent, fields, preset, threads=threads)
        assert np.array_equal(mass, ref_mass)
        for k in fields:
            assert np.array_equal(means[k], ref_means[k], equal_nan=True)
    for cuts in ([0, 1, 50], [0, 17, 18, 33, 50], [0, 25, 50]):
        parts = [rasterize(x, y, h, m, shape, extent, fields, preset, threads=2, rows=(a, b))
                 for a, b in zip(cuts[:-1], cuts[1:])]
        assert np.array_equal(np.concatenate([p[0] for p in parts]), ref_mass)
        for k in fields:
            assert np.array_equal(np.concatenate([p[1][k] for p in parts]), ref_means[k],
                                  equal_nan=True)


@pytest.mark.parametrize("preset", ["fast", "default", "fine"])
def test_particle_cut_by_tile_edges_deposits_as_inside_one_tile(preset):
    """The render cuts a footprint at tile edges (such a particle is normalised in the prepass,
    one inside a tile in the render; rank 2 and 4 particles up to 16 columns wide take a
    register-held path, wider ones and other ranks the general one) and handles each row in blocks
    with masked tails: a particle straddling a tile corner must give the same weights, bit for
    bit, as the same particle (same sub-pixel offset) inside one tile, for every footprint width,
    and nothing outside its footprint."""
    rows, cols = _core.ffi.new("int64_t *"), _core.ffi.new("int64_t *")
    _core.lib().gaepsi_raster_tile(rows, cols)
    ty, tx = int(rows[0]), int(cols[0])
    shape, extent = (ty + 32, tx + 64), (0, tx + 64, 0, ty + 32)
    fx, fy = 0.375, 0.625                          # exact in binary: shifts keep the offsets
    for hp in (0.3, 0.6, 1.1, 1.6, 2.2, 2.9, 3.5, 4.4, 5.5, 7.25, 9.75, 12.5, 15.0):
        maps = []
        for cx, cy in ((tx, ty), (60, 24)):        # across a tile corner; inside tile (0, 0)
            mass, _ = rasterize([cx + fx], [cy + fy], [hp], [1.0], shape, extent,
                                accuracy=preset, threads=2)
            box = mass[cy - 16:cy + 17, cx - 16:cx + 17]
            assert mass.sum() == pytest.approx(1.0, abs=1e-13) and mass.min() >= 0.0
            rest = mass.copy()
            rest[cy - 16:cy + 17, cx - 16:cx + 17] = 0.0
            assert not rest.any()                   # nothing outside the footprint
            maps.append(box)
        assert np.array_equal(maps[0], maps[1]), hp
        # on the plane, nothing outside the footprint; from a coarse level (support >= 2 S) the
        # prolongation reaches a few of that level's pixels further (5 2^k plane pixels at most)
        S = PRESETS[preset].coarse_support
        k = int(np.floor(np.log2(hp / S))) if hp >= 2 * S else 0
        grow = 5 * 2**k if k else 0
        lo, hi = int(np.floor(fx - hp)) + 16 - grow, int(np.floor(fx + hp)) + 16 + grow
        assert maps[0][:, :max(lo, 0)].max(initial=0.0) == 0.0
        assert maps[0][:, hi + 1:].max(initial=0.0) == 0.0


# ---------------------------------------------------------------- bad input
GOOD = dict(x=[1.0, 2.0, 3.0, 4.0], y=[1.0, 2.0, 3.0, 4.0], h=[1.0, 1.0, 1.0, 1.0],
            m=[1.0, 1.0, 1.0, 1.0])


@pytest.mark.parametrize("key,index,value,match", [
    ("x", 2, np.nan, r"x\[2\].*not finite.*nan"),
    ("y", 3, np.inf, r"y\[3\].*not finite.*inf"),
    ("x", 0, -np.inf, r"x\[0\]"),
    ("h", 1, 0.0, r"h\[1\].*> 0.*0\.0"),
    ("h", 2, -1.5, r"h\[2\].*-1\.5"),
    ("h", 0, np.nan, r"h\[0\]"),
    ("m", 3, -2.0, r"m\[3\].*>= 0.*-2\.0"),
    ("m", 1, np.inf, r"m\[1\]"),
])
def test_bad_values_name_index_and_value(key, index, value, match):
    args = {k: np.array(v) for k, v in GOOD.items()}
    args[key][index] = value
    with pytest.raises(InputError, match=match):
        rasterize(args["x"], args["y"], args["h"], args["m"], (4, 4), (0, 4, 0, 4))


@pytest.mark.parametrize("accuracy", ["default", "exact"])
def test_bad_value_among_many_is_found_by_the_core_prepass(accuracy):
    """The core checks every particle in its parallel prepass (four at a time on the fast path)
    and Python names the first bad one; nothing is rendered."""
    rng = np.random.default_rng(3)
    n = 10_000
    x, y = rng.random(n) * 64, rng.random(n) * 64
    h, m = np.full(n, 1.5), np.ones(n)
    for key, index, value in (("h", 7777, -1.0), ("h", 4097, 0.0), ("m", 5001, -0.5),
                              ("y", 9998, np.nan), ("m", 3, np.inf)):
        args = {"x": x.copy(), "y": y.copy(), "h": h.copy(), "m": m.copy()}
        args[key][index] = value
        with pytest.raises(InputError, match=rf"{key}\[{index}\]"):
            rasterize(args["x"], args["y"], args["h"], args["m"], (64, 64), (0, 64, 0, 64),
                      accuracy=accuracy, threads=3)


def test_bad_shapes_dtypes_extents():
    g = GOOD
    with pytest.raises(InputError, match=r"^h: length 3 differs"):
        rasterize(g["x"], g["y"], g["h"][:3], g["m"], (4, 4), (0, 4, 0, 4))
    with pytest.raises(InputError, match=r"fields\['T'\]: length 2"):
        rasterize(g["x"], g["y"], g["h"], g["m"], (4, 4), (0, 4, 0, 4), fields={"T": [1, 2]})
    with pytest.raises(InputError, match=r"fields\['T'\]\[1\].*not finite"):
        rasterize(g["x"], g["y"], g["h"], g["m"], (4, 4), (0, 4, 0, 4),
                  fields={"T": [1, np.nan, 2, 3]})
    for bad in (np.array([1 + 1j] * 4), np.array(["a"] * 4), np.array([None] * 4),
                np.array([1.0] * 4, dtype=np.float128) if hasattr(np, "float128") else None):
        if bad is None:
            continue
        with pytest.raises(InputError, match="unsupported dtype"):
            rasterize(bad, g["y"], g["h"], g["m"], (4, 4), (0, 4, 0, 4))
    with pytest.raises(InputError, match="one-dimensional"):
        rasterize(np.ones((2, 2)), g["y"], g["h"], g["m"], (4, 4), (0, 4, 0, 4))
    for shape in ((0, 4), (4, 0), (-1, 3)):
        with pytest.raises(InputError, match="shape"):
            rasterize(g["x"], g["y"], g["h"], g["m"], shape, (0, 4, 0, 4))
    for extent in ((4, 0, 0, 4), (0, 4, 4, 4), (0, np.nan, 0, 4)):
        with pytest.raises(InputError, match="extent"):
            rasterize(g["x"], g["y"], g["h"], g["m"], (4, 4), extent)
    for rows in ((2, 2), (-1, 2), (0, 5)):
        with pytest.raises(InputError, match="rows"):
            rasterize(g["x"], g["y"], g["h"], g["m"], (4, 4), (0, 4, 0, 4), rows=rows)
    with pytest.raises(InputError, match="threads"):
        rasterize(g["x"], g["y"], g["h"], g["m"], (4, 4), (0, 4, 0, 4), threads=0)


# ---------------------------------------------------------------- the stage
def _particles_dir(path, rng):
    """A {snap}.particles directory as pipeline remap writes it (docs/stages.md)."""
    n = 400
    sides = [20.0, 10.0, 5.0]
    pos = rng.uniform(0, 1, (n, 3)) * sides
    (path / "PartType0").mkdir(parents=True)
    np.save(path / "PartType0" / "Coordinates.npy", pos)
    np.save(path / "PartType0" / "SmoothingLength.npy", rng.uniform(0.1, 1.5, n).astype(np.float32))
    np.save(path / "PartType0" / "Masses.npy", rng.uniform(0.5, 1, n).astype(np.float32))
    np.save(path / "PartType0" / "Temperature.npy", rng.uniform(1e4, 1e6, n).astype(np.float32))
    np.save(path / "PartType0" / "StarFormationRate.npy", rng.uniform(0, 1, n))
    meta = {"snapshot": "snap_000", "box": 20.0, "matrix": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
            "sides": sides, "extent": [0, 20.0, 0, 10.0], "redshift": 1.5, "time": 0.4,
            "header": {}, "counts": {"0": n}}
    (path / "meta.json").write_text(json.dumps(meta))
    return pos


def test_stage_writes_maps(tmp_path):
    from pipeline.formats.maps import read_maps
    rng = np.random.default_rng(9)
    parts = tmp_path / "snap_000.particles"
    pos = _particles_dir(parts, rng)
    out = tmp_path / "snap_000.maps.exr"
    assert cli.main(["raster", str(parts), "--fields", "PartType0:Temperature", "--shape", "16x32",
                     "--threads", "2", "--out", str(out)]) == 0
    maps, attrs = read_maps(out)
    assert set(maps) == {"PartType0.mass", "PartType0.Temperature"}
    h = np.load(parts / "PartType0" / "SmoothingLength.npy")
    m = np.load(parts / "PartType0" / "Masses.npy")
    T = np.load(parts / "PartType0" / "Temperature.npy")
    mass, means = rasterize(pos[:, 0], pos[:, 1], h, m, (16, 32), (0, 20, 0, 10), {"T": T})
    np.testing.assert_allclose(maps["PartType0.mass"], mass.astype(np.float32), rtol=1e-6)
    np.testing.assert_allclose(maps["PartType0.Temperature"], means["T"].astype(np.float32),
                               rtol=1e-6)
    assert json.loads(attrs["extent"]) == [0, 20.0, 0, 10.0]
    assert json.loads(attrs["redshift"]) == 1.5 and json.loads(attrs["sides"])[2] == 5.0

    # the scene decides which maps: massiveblack shows gas density and star formation rate
    out2 = tmp_path / "scene.maps.exr"
    assert cli.main(["raster", str(parts), "--scene", "massiveblack", "--shape", "16x32",
                     "--out", str(out2)]) == 0
    assert set(read_maps(out2)[0]) == {"PartType0.mass", "PartType0.StarFormationRate"}


def test_stage_refuses_missing_field(tmp_path, capsys):
    parts = tmp_path / "p.particles"
    _particles_dir(parts, np.random.default_rng(1))
    out = tmp_path / "x.exr"
    assert cli.main(["raster", str(parts), "--fields", "PartType0:Metallicity", "--shape", "8x8",
                     "--out", str(out)]) == 2
    assert "Metallicity.npy" in capsys.readouterr().err and not out.exists()
