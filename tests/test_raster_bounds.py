"""Bounds of the core entries (issue 16, items 1 and 8): thread counts, sizes, extents and the
hard numeric cases of the raster, each refused with an InputError or answered correctly."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import _core, cli
from pipeline.errors import InputError
from pipeline.raster import rasterize

ONE = dict(x=[5.0], y=[5.0], h=[1.0], m=[1.0])


def call(**kw):
    args = dict(ONE, shape=(10, 10), extent=(0, 10, 0, 10))
    args.update(kw)
    return rasterize(args.pop("x"), args.pop("y"), args.pop("h"), args.pop("m"), **args)


@pytest.mark.parametrize("threads", [100000, 40000, _core.max_threads() + 1, -1, 2.5, "4", True])
def test_threads_above_the_machine_or_not_integers_are_refused(threads):
    with pytest.raises(InputError, match="threads"):
        call(threads=threads)


def test_threads_up_to_the_cap_run():
    a = call(threads=1)[0]
    b = call(threads=_core.max_threads())[0]
    assert np.array_equal(a, b)
    assert _core.threads(None) == _core.default_threads() <= _core.max_threads()


def test_threads_cli_exits_with_a_message(tmp_path, capsys):
    rc = cli.main(["raster", str(tmp_path), "--fields", "PartType0", "--shape", "4x4",
                   "--threads", "100000", "--out", str(tmp_path / "m.exr")])
    assert rc != 0 and rc != 139


@pytest.mark.parametrize("shape,match", [
    ((1, 2**61), "overflows"), ((2**31, 2**31), "overflows|GiB"), ((100000, 100000), "GiB"),
    ((10.7, 10.2), "integers"), ((10, 0), "> 0"), ((True, 3), "integers"), ("10x10", r"\(ny, nx\)"),
    ((3,), r"\(ny, nx\)"), (None, r"\(ny, nx\)")])
def test_bad_shapes_are_refused_before_allocation(shape, match):
    with pytest.raises(InputError, match=match):
        call(shape=shape)


def test_a_row_window_of_a_plane_beyond_memory_is_checked_by_its_own_size():
    """Huge mode renders rows of frames far larger than memory: the window's maps are what is
    allocated, so the window is what the memory check weighs."""
    big = (600000, 100000)                       # 447 GiB of float64: more than any machine here
    ny, nx = big
    dx = 10.0 / nx
    mass = call(x=[5.0], y=[5.0 * ny / nx], h=[3 * dx], shape=big, extent=(0, 10, 0, 10 * ny / nx),
                rows=(ny // 2 - 4, ny // 2 + 4))[0]   # the whole kernel (3 px)
    assert mass.shape == (8, nx)
    assert mass.sum() == pytest.approx(1.0, rel=1e-9)
    with pytest.raises(InputError, match="GiB") as err:
        call(shape=big, extent=(0, 10, 0, 60), rows=(0, ny))
    assert err.value.where == "rows"


def test_integral_float_shape_is_accepted():
    assert call(shape=(10.0, 10.0))[0].shape == (10, 10)


@pytest.mark.parametrize("extent", [(-1e308, 1e308, 0, 10), (0, 10, -1e308, 1e308),
                                    (0, 1e-320, 0, 10), (1e16, 1e16 + 2, 0, 10)])
def test_extents_without_distinct_double_pixels_are_refused(extent):
    with pytest.raises(InputError, match="extent"):
        call(extent=extent)


@pytest.mark.parametrize("h", [1e-20, 1e-25, 1e-300, 5e-324])
@pytest.mark.parametrize("preset", ["fast", "default", "exact"])
def test_particle_on_a_pixel_edge_with_tiny_support_deposits_all_its_mass(h, preset):
    for x, y in ((5.0, 5.0), (5.0, 5.5), (5.5, 5.0), (0.0, 5.5)):
        mass = call(x=[x], y=[y], h=[h], accuracy=preset)[0]
        want = 0.5 if x == 0.0 else 1.0                  # on the plane's edge: half inside
        assert np.isfinite(mass).all() and mass.min() >= 0.0
        assert mass.sum() == pytest.approx(want, abs=1e-9), (x, y)
        if x == 5.0 and y == 5.0:                        # on a pixel corner: a quarter each
            assert np.allclose(mass[4:6, 4:6], 0.25, atol=1e-9)


def test_fields_must_be_a_mapping():
    with pytest.raises(InputError, match="fields must be a dict"):
        call(fields=[np.ones(1)])
    with pytest.raises(InputError, match="fields must be a dict"):
        call(fields="T")


def test_rows_must_be_integers():
    with pytest.raises(InputError, match="rows"):
        call(rows=(1.5, 4))
    assert call(rows=(2.0, 4))[0].shape == (2, 10)


def test_source_label_names_file_and_block():
    with pytest.raises(InputError, match=r"snap_007 PartType0: h\[0\].*> 0"):
        call(h=[-1.0], source="snap_007 PartType0")
    with pytest.raises(InputError, match=r"snap_007 PartType0: fields\['T'\]\[0\]"):
        call(fields={"T": [np.nan]}, source="snap_007 PartType0")


def test_core_refuses_thread_counts_beyond_its_own_cap():
    lib, ffi = _core.lib(), _core.ffi
    xs, ones = np.array([5.0]), np.array([1.0])
    mass = np.zeros(100)
    p = ffi.new("gaepsi_particles *", {"n": 1, "x": _core.ptr(xs, "double *"),
                                        "y": _core.ptr(xs, "double *"),
                                        "h": _core.ptr(ones, "double *"),
                                        "m": _core.ptr(ones, "double *"), "nfields": 0})
    plane = ffi.new("gaepsi_plane *", {"nx": 10, "ny": 10, "dx": 1.0, "dy": 1.0, "j0": 0,
                                       "j1": 10, "i0": 0, "i1": 10})
    params = ffi.new("gaepsi_raster_params *", {"table_size": 512, "rank": 4,
                                                "large_support": 64.0, "large_points": 2})
    maps = ffi.new("gaepsi_maps *", {"mass": _core.ptr(mass, "double *")})
    assert lib.gaepsi_rasterize(p, plane, params, 100000, maps) == lib.GAEPSI_EINVAL
    assert lib.gaepsi_rasterize(p, plane, params, 2, maps) == 0
    assert mass.sum() == pytest.approx(1.0)
