"""Every kernel the project uses against core/kernel.h, its one definition (docs/conventions.md):
the 3D kernel and its derivative that pipeline.snapshot.derived sums over neighbours (through
pipeline.kernel and core/kernel.c), and the projected kernel the raster deposits."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate

from pipeline import _core, kernel
from pipeline.errors import InputError
from pipeline.snapshot import derived

LIB = _core.lib()


def spec_w(q):
    """W(r, h) h³ as docs/conventions.md writes it (the independent reference)."""
    q = np.asarray(q, dtype=np.float64)
    return 8 / np.pi * np.where(q <= 0.5, 1 - 6 * q ** 2 + 6 * q ** 3, 2 * np.clip(1 - q, 0, None) ** 3)


def test_derived_sums_neighbours_with_the_core_kernel():
    assert derived.kernel_w is kernel.w and derived.kernel_w_dwdq is kernel.w_dwdq


def test_the_core_entry_is_kernel_h_and_the_documented_spline():
    q = np.concatenate([np.linspace(0, 1.5, 3001), [0.5, np.nextafter(0.5, 0), 1.0, 7.0]])
    w, dw = kernel.w_dwdq(q)
    # bit for bit the raster's scalar view of the same kernel.h function
    assert np.array_equal(w, [LIB.gaepsi_kernel_w(v) for v in q])
    assert np.allclose(w, spec_w(q), rtol=1e-14, atol=1e-15)
    assert np.all(w[q >= 1] == 0) and np.all(dw[q >= 1] == 0)
    assert np.array_equal(kernel.w(q.reshape(5, -1)), w.reshape(5, -1))
    assert kernel.w([np.nan])[0] == 0 and kernel.w(np.zeros(0)).shape == (0,)


def test_3d_kernel_integrates_to_one():
    total = integrate.quad(lambda q: 4 * np.pi * q * q * kernel.w([q])[0], 0, 1, points=[0.5],
                           epsabs=1e-14, epsrel=1e-13)[0]
    assert total == pytest.approx(1.0, abs=1e-12)
    # and the particle's own weight in the neighbour number, (4π/3) w(0), is GADGET's 32/3
    assert 4 * np.pi / 3 * kernel.w([0.0])[0] == pytest.approx(32 / 3, rel=1e-15)


@pytest.mark.parametrize("s", [0.0, 0.1, 0.3, 0.49, 0.5, 0.51, 0.7, 0.95, 0.999])
def test_projection_of_the_3d_kernel_is_the_raster_column_kernel(s):
    """2 ∫₀^√(1−s²) W(√(s² + t²)) dt, numerically on derived's kernel, equals the raster's
    closed-form Σ(s) (core/kernel.h kernel_sigma, through raster.h's wrapper)."""
    top = np.sqrt(1 - s * s)
    cut = [np.sqrt(0.25 - s * s)] if s < 0.5 else []
    column = 2 * integrate.quad(lambda t: kernel.w([np.hypot(s, t)])[0], 0, top, points=cut or None,
                                epsabs=1e-14, epsrel=1e-12)[0]
    assert LIB.gaepsi_kernel_sigma(s) == pytest.approx(column, rel=1e-10, abs=1e-14)


def test_column_kernel_integrates_to_one_over_the_plane():
    total = integrate.quad(lambda s: 2 * np.pi * s * LIB.gaepsi_kernel_sigma(s), 0, 1, points=[0.5],
                           epsabs=1e-13)[0]
    assert total == pytest.approx(1.0, abs=1e-10)


def test_derivative_is_the_finite_difference_of_w():
    q = np.concatenate([np.linspace(0.01, 0.48, 60), np.linspace(0.52, 0.99, 60)])
    _, dw = kernel.w_dwdq(q)
    step = 1e-6
    fd = (kernel.w(q + step) - kernel.w(q - step)) / (2 * step)
    assert np.allclose(dw, fd, rtol=1e-8, atol=1e-9)
    # continuous where the pieces meet, zero at the centre and at the rim
    edges = kernel.w_dwdq([np.nextafter(0.5, 0), 0.5, 0.0, np.nextafter(1.0, 0)])[1]
    assert edges[0] == pytest.approx(edges[1], rel=1e-12)
    assert edges[2] == 0 and abs(edges[3]) < 1e-12


def test_an_unknown_kernel_id_is_refused():
    with pytest.raises(InputError, match="kernel"):
        kernel.w_dwdq([0.1], kernel=7)
    with pytest.raises(InputError, match="kernel"):
        kernel.w([0.1], kernel=-1)


# ---------------------------------------------------------------- every kernel (core/kernel.c)
# Dehnen & Aly 2012, Table 1, written here independently of core/kernel.c: (norm, [(a, c)], n, P)
# for w(q) = norm · Σ c (a − q)₊ⁿ · P(q).
DA2012 = {
    "cubic": (16 / np.pi, [(1, 1), (0.5, -4)], 3, [1]),
    "quartic": (15625 / (512 * np.pi), [(1, 1), (0.6, -5), (0.2, 10)], 4, [1]),
    "quintic": (2187 / (40 * np.pi), [(1, 1), (2 / 3, -6), (1 / 3, 15)], 5, [1]),
    "wendland2": (21 / (2 * np.pi), [(1, 1)], 4, [1, 4]),
    "wendland4": (495 / (32 * np.pi), [(1, 1)], 6, [1, 6, 35 / 3]),
    "wendland6": (1365 / (64 * np.pi), [(1, 1)], 8, [1, 8, 25, 32]),
}


def da_w(name, q):
    norm, terms, n, poly = DA2012[name]
    q = np.asarray(q, dtype=np.float64)
    return norm * sum(c * np.clip(a - q, 0, None) ** n for a, c in terms) * np.polyval(poly[::-1], q)


def breaks(name):
    return [a for a, _ in DA2012[name][1] if a < 1]


def test_names_ids_and_aliases():
    assert kernel.NAMES[0] == "cubic" and len(kernel.NAMES) == len(DA2012)
    assert kernel.kernel_id("Wendland C2") == kernel.NAMES.index("wendland2")
    assert kernel.kernel_name("Cubic spline (M4)") == "cubic"
    assert kernel.kernel_name("  QUINTIC  spline (M6) ") == "quintic"
    assert kernel.kernel_name(None) == "cubic" and kernel.kernel_name(5) == "wendland6"
    for bad in ("gaussian", 6, -1, True, 1.5):
        with pytest.raises(InputError, match="kernel"):
            kernel.kernel_id(bad)
    assert np.isnan(LIB.gaepsi_kernel_sigma_of(len(kernel.NAMES), 0.1))


@pytest.mark.parametrize("name", list(DA2012))
def test_w_and_dwdq_are_dehnen_aly(name):
    q = np.concatenate([np.linspace(0, 1.2, 2401), breaks(name)])
    w, dw = kernel.w_dwdq(q, name)
    assert np.allclose(w, da_w(name, q), rtol=1e-13, atol=1e-14)
    assert np.all(w >= 0) and np.all(w[q >= 1] == 0) and np.all(dw[q >= 1] == 0)
    inner = q[(q > 0.005) & (q < 0.995)]
    inner = inner[np.min(np.abs(inner[:, None] - np.array(breaks(name) or [9.0])), axis=1) > 2e-6]
    fd = (kernel.w(inner + 1e-6, name) - kernel.w(inner - 1e-6, name)) / 2e-6
    assert np.allclose(kernel.w_dwdq(inner, name)[1], fd, rtol=1e-7, atol=1e-7)
    assert kernel.w_dwdq([0.0], name)[1][0] == pytest.approx(0, abs=1e-12)
    assert kernel.w([np.nan], name)[0] == 0 and kernel.w_dwdq([np.nan], name)[1][0] == 0
    total = 4 * np.pi * integrate.quad(lambda r: r * r * kernel.w([r], name)[0], 0, 1,
                                       points=breaks(name) or None, epsabs=1e-15)[0]
    assert total == pytest.approx(1, abs=1e-13)          # ∫ W dV = 1


@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")
@pytest.mark.parametrize("name", list(DA2012))
def test_sigma_is_the_line_of_sight_integral_of_w(name):
    """Σ(s) against scipy's adaptive quadrature of Dehnen & Aly's w along the line of sight, split
    at the break circles; relative 1e-12 wherever Σ is above rounding of the sum (~1e-15 Σ(0))."""
    k = kernel.kernel_id(name)
    for s in (0.0, 1e-9, 0.05, 0.19999, 0.2, 0.3, 1 / 3, 0.4999, 0.5, 0.5001, 0.61, 2 / 3 + 1e-6,
              0.77, 0.9, 0.97, 0.999):
        cuts = [0.0] + [np.sqrt(b * b - s * s) for b in breaks(name) if b > s] + [np.sqrt(1 - s * s)]
        num = 2 * sum(integrate.quad(lambda t: float(da_w(name, np.hypot(s, t))), a, b,
                                     epsabs=1e-17, epsrel=1e-14, limit=200)[0]
                      for a, b in zip(cuts[:-1], cuts[1:]))
        got = LIB.gaepsi_kernel_sigma_of(k, s)
        if name == "cubic":            # the cubic's closed form: 1e-12 of Σ(0) at the rim
            assert got == pytest.approx(num, rel=1e-12, abs=2e-15)
        else:
            assert got == pytest.approx(num, rel=1e-12, abs=1e-30)
        assert got >= 0
    assert LIB.gaepsi_kernel_sigma_of(k, 1.0) == 0 and LIB.gaepsi_kernel_sigma_of(k, 3.0) == 0
    if name == "cubic":                # the cubic is today's closed form, bit for bit
        assert all(LIB.gaepsi_kernel_sigma_of(0, s) == LIB.gaepsi_kernel_sigma(s)
                   for s in np.linspace(0, 1, 101))
    area = 2 * np.pi * integrate.quad(lambda s: s * LIB.gaepsi_kernel_sigma_of(k, s), 0, 1,
                                      points=breaks(name) or None, epsabs=1e-15, limit=200)[0]
    assert area == pytest.approx(1, abs=1e-11)            # ∫ Σ dA = 1


@pytest.mark.parametrize("name", list(DA2012))
def test_box_fractions_and_marginal_cdf(name):
    k = kernel.kernel_id(name)
    assert LIB.gaepsi_kernel_box_of(k, -1, 1, -1, 1) == pytest.approx(1, abs=1e-10)
    for box in [(0.1, 0.3, 0.2, 0.7), (-0.6, 0.45, -0.05, 0.02), (0.19, 0.21, 0.3, 0.34)]:
        ref = integrate.dblquad(lambda b, a: LIB.gaepsi_kernel_sigma_of(k, np.hypot(a, b)),
                                box[0], box[1], box[2], box[3], epsabs=1e-14, epsrel=1e-12)[0]
        assert LIB.gaepsi_kernel_box_of(k, *box) == pytest.approx(ref, rel=1e-9, abs=1e-14)
    cdf = [LIB.gaepsi_kernel_marginal_cdf_of(k, u) for u in np.linspace(-1.1, 1.1, 221)]
    assert np.all(np.diff(cdf) >= 0)
    assert cdf[0] == pytest.approx(0, abs=1e-14) and cdf[-1] == pytest.approx(1, abs=1e-14)
    if name != "cubic":                # the tail by quadrature of a positive integrand: exact ends
        assert cdf[0] == 0 and cdf[-1] == 1
    for u in (-0.9, -0.3, 0.0, 0.25, 0.6, 0.99):
        assert LIB.gaepsi_kernel_marginal_cdf_of(k, u) == pytest.approx(
            LIB.gaepsi_kernel_box_of(k, -1, u, -1, 1), abs=1e-10)


@pytest.mark.parametrize("name", [n for n in DA2012 if n != "cubic"])
@pytest.mark.parametrize("preset", ["fast", "default", "fine"])
def test_presets_keep_the_cubic_error_bounds(name, preset):
    """The factored tables (one per kernel) and the Gauss scheme's Σ table meet the presets'
    bounds (docs/accuracy.md) for every kernel, against its exact preset."""
    from pipeline.raster import rasterize
    tol = {"fast": 1e-2, "default": 1e-3, "fine": 2e-4}[preset]
    rng = np.random.default_rng(5)
    for hp in (0.03, 0.6, 2.2, 7.5, 19.0, 40.0):
        n = int(2 * hp) + 4
        x, y = n / 2 + rng.random(), n / 2 + rng.random()
        ref, _ = rasterize([x], [y], [hp], [1.0], (n, n), (0, n, 0, n), accuracy="exact",
                           threads=1, kernel=name)
        got, _ = rasterize([x], [y], [hp], [1.0], (n, n), (0, n, 0, n), accuracy=preset,
                           threads=1, kernel=name)
        # whole Gauss-scheme kernels are not renormalised: 1 to < 3e-8, as the cubic's (raster.c)
        assert ref.sum() == pytest.approx(1, abs=1e-9) and got.sum() == pytest.approx(1, abs=3e-8)
        assert np.abs(got - ref).sum() / ref.sum() <= tol and got.min() >= 0


def test_kernels_differ_and_tables_are_per_kernel():
    """Same particle, different kernels: different images (the table cache is keyed by kernel),
    and going back to the cubic gives today's image bit for bit."""
    from pipeline.raster import rasterize
    args = ([5.3], [4.9], [3.1], [1.0], (10, 10), (0, 10, 0, 10))
    first = rasterize(*args, threads=1)[0]
    others = [rasterize(*args, threads=1, kernel=k)[0] for k in kernel.NAMES[1:]]
    again = rasterize(*args, threads=1, kernel="cubic")[0]
    assert np.array_equal(first, again)
    for o in others:
        assert o.sum() == pytest.approx(1, abs=1e-9) and np.abs(o - first).sum() > 1e-2
    # more centrally concentrated kernels put more mass in the centre pixel
    centre = [im[4, 5] for im in [first] + others]
    assert centre[kernel.NAMES.index("wendland6")] > centre[kernel.NAMES.index("wendland2")]
