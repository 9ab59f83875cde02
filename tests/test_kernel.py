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
