"""Colour mapping in the C core against a numpy reference; intensity-mode opacity; NaN/zero
transparency; limits rules; stripe and thread independence."""
import numpy as np
import pytest

from pipeline import colormap, limits, scene
from pipeline.colormap import shade, table
from pipeline.limits import compute_limits
from pipeline.errors import InputError
from pipeline.formats import layers as layer_files


def layer(**kw):
    spec = {"name": "g", "kind": "sph", "species": "gas"}
    spec.update(kw)
    return scene.from_dict({"name": "t", "layers": [spec]}).layers[0]


def reference_shade(lay, value, mass, lim):
    """numpy transcription of docs/scenes.md's formulae."""
    tab = table(lay.colormap).astype(np.float64)
    n = len(tab)
    ok = np.isfinite(value) & (value > 0)
    with np.errstate(all="ignore"):
        t = np.clip((np.log10(value) - np.log10(lim["vmin"]))
                    / (np.log10(lim["vmax"]) - np.log10(lim["vmin"])), 0, 1)
        x = np.where(ok, t, 0) * (n - 1)
        k = np.minimum(x.astype(int), n - 2)
        f = (x - k)[..., None]
        rgba = (1 - f) * tab[k] + f * tab[k + 1]
        alpha = rgba[..., 3] * lay.opacity
        if lay.mode == "intensity":
            ok &= np.isfinite(mass) & (mass > 0)
            u = (np.log10(mass) - np.log10(lim["mmin"])) / (np.log10(lim["mmax"]) - np.log10(lim["mmin"]))
            ins = lay.intensity
            alpha = alpha * np.clip((u - ins.a) / (ins.b - ins.a), 0, 1) ** ins.gamma
    rgba[..., 3] = alpha
    rgba[~ok] = 0
    return rgba


@pytest.fixture
def maps():
    rng = np.random.default_rng(3)
    mass = rng.lognormal(0, 2, size=(37, 53))
    temp = rng.lognormal(10, 1, size=(37, 53))
    mass[0, :5] = 0.0
    mass[1, 3] = np.nan
    temp[2, :4] = np.nan
    temp[3, 7] = 0.0
    return mass, {"Temperature": temp}


@pytest.mark.parametrize("cmap", ["gaepsi_gas", "inferno", ["black", "red", [0, 0, 1, 0.5]]])
def test_simple_mode_matches_numpy_reference(maps, cmap):
    mass, means = maps
    lay = layer(field="Temperature", colormap=cmap, limits={"method": "percentile",
                                                            "percentiles": [5, 95]})
    lim = compute_limits(lay, mass, means)
    got = shade(lay, mass, means, lim, pixel_area=1.0, depth=1.0)
    want = reference_shade(lay, means["Temperature"], mass, lim)
    assert got.dtype == np.float32 and got.shape == (37, 53, 4)
    np.testing.assert_allclose(got, want, atol=2e-6)
    # values clipped at the limits take the end colours of the table
    tab = table(lay.colormap)
    top = means["Temperature"] >= lim["vmax"]
    np.testing.assert_allclose(got[top][:, :3], np.broadcast_to(tab[-1, :3], (top.sum(), 3)), atol=1e-6)


def test_density_is_mass_per_pixel_volume(maps):
    mass, means = maps
    area, depth = 0.25, 8.0
    lay = layer(limits={"method": "fixed", "vmin": 0.01, "vmax": 100.0})
    got = shade(lay, mass, means, compute_limits(lay, mass, means, area, depth), area, depth)
    want = reference_shade(lay, mass / (area * depth), mass, {"vmin": 0.01, "vmax": 100.0})
    np.testing.assert_allclose(got, want, atol=2e-6)
    # per-frame limits of a density layer are those of the density, not of the mass
    lim = compute_limits(layer(), mass, means, area, depth)
    pos = mass[np.isfinite(mass) & (mass > 0)]
    assert lim["vmin"] == pytest.approx(pos.min() / (area * depth))
    assert lim["vmax"] == pytest.approx(pos.max() / (area * depth))


@pytest.mark.parametrize("a,b,gamma", [(0.0, 1.0, 1.0), (0.2, 0.7, 1.0), (0.1, 0.9, 0.5), (0.0, 1.0, 2.2)])
def test_intensity_opacity_math(maps, a, b, gamma):
    mass, means = maps
    lay = layer(mode="intensity", intensity={"a": a, "b": b, "gamma": gamma})
    lim = compute_limits(lay, mass, means)
    got = shade(lay, mass, means, lim, 1.0, 1.0)
    np.testing.assert_allclose(got, reference_shade(lay, mass, mass, lim), atol=2e-6)
    # the gaepsi_gas table is opaque, so alpha is exactly f_m: 0 at Mmin (if a >= 0), 1 at Mmax
    ok = np.isfinite(mass) & (mass > 0)
    jmax = np.unravel_index(np.where(ok, mass, -1).argmax(), mass.shape)
    assert got[jmax][3] == pytest.approx(1.0)
    jmin = np.unravel_index(np.where(ok, mass, np.inf).argmin(), mass.shape)
    assert got[jmin][3] == pytest.approx(0.0, abs=1e-7)
    # under-exposure: pixels with u <= a are transparent; over-exposure: u >= b opaque
    with np.errstate(invalid="ignore", divide="ignore"):
        u = (np.log10(mass) - np.log10(lim["mmin"])) / np.log10(lim["mmax"] / lim["mmin"])
        assert np.all(got[ok & (u <= a)][:, 3] == 0)
        assert np.allclose(got[ok & (u >= b)][:, 3], 1.0)


def test_zero_and_nan_pixels_are_transparent_never_nan(maps):
    mass, means = maps
    for lay in (layer(field="Temperature"), layer(mode="intensity"),
                layer(field="Temperature", mode="intensity")):
        got = shade(lay, mass, means, compute_limits(lay, mass, means), 1.0, 1.0)
        assert np.isfinite(got).all()
        value = mass if lay.field == "density" else means["Temperature"]
        bad = ~(np.isfinite(value) & (value > 0))
        if lay.mode == "intensity":
            bad |= ~(np.isfinite(mass) & (mass > 0))
        assert bad.any() and np.all(got[bad] == 0)
        assert np.all(got[~bad][:, :3].sum(axis=1) >= 0)


def test_overlay_transparent_where_field_vanishes():
    sfr = np.zeros((20, 20))
    sfr[5:8, 5:8] = np.geomspace(1e-3, 1.0, 9).reshape(3, 3)
    lay = layer(field="StarFormationRate", colormap=[[0, 0, 0.35, 0.0], [0, 0.05, 0.55, 0.9]])
    got = shade(lay, np.ones_like(sfr), {"StarFormationRate": sfr},
                compute_limits(lay, np.ones_like(sfr), {"StarFormationRate": sfr}), 1.0, 1.0)
    assert np.all(got[sfr == 0] == 0)
    alpha = got[5:8, 5:8, 3].ravel()
    assert alpha[0] == pytest.approx(0.0) and alpha[-1] == pytest.approx(0.9)
    assert np.all(np.diff(alpha) > 0)


def test_rows_and_threads_do_not_change_bytes(maps):
    mass, means = maps
    lay = layer(mode="intensity", intensity={"a": 0.1, "b": 0.8, "gamma": 0.7})
    lim = compute_limits(lay, mass, means)
    whole = shade(lay, mass, means, lim, 1.0, 1.0, threads=1)
    for threads in (2, 3):
        assert shade(lay, mass, means, lim, 1.0, 1.0, threads=threads).tobytes() == whole.tobytes()
    parts = [shade(lay, mass[a:b], means, lim, 1.0, 1.0, threads=2) for a, b in ((0, 5), (5, 6), (6, 37))]
    assert np.concatenate(parts).tobytes() == whole.tobytes()


def test_limit_rules(maps):
    mass, means = maps
    pos = mass[np.isfinite(mass) & (mass > 0)]
    lim = compute_limits(layer(limits={"method": "percentile", "percentiles": [10, 90]}), mass, means)
    assert lim["vmin"] == pytest.approx(np.percentile(pos, 10))
    assert lim["vmax"] == pytest.approx(np.percentile(pos, 90))
    lim = compute_limits(layer(mode="intensity", limits={"method": "fixed", "vmin": 1, "vmax": 2},
                               intensity={"mmin": 0.5, "mmax": 4}), mass, means)
    assert lim == {"vmin": 1.0, "vmax": 2.0, "mmin": 0.5, "mmax": 4.0}
    # a uniform map gets a one-decade window around its value; an empty map a transparent layer
    lim = compute_limits(layer(), np.full((4, 4), 3.0), {})
    assert lim["vmin"] < 3.0 < lim["vmax"]
    empty = compute_limits(layer(), np.zeros((4, 4)), {})
    assert empty["vmin"] is None
    assert np.all(shade(layer(), np.zeros((4, 4)), {}, empty, 1.0, 1.0) == 0)


def test_tables():
    gas = table("gaepsi_gas")
    assert gas.shape == (colormap.TABLE_SIZE, 4) and np.all(gas[:, 3] == 1)
    assert np.allclose(gas[0, :3], 0)                    # black
    assert gas[-1, 2] > gas[-1, 0]                       # ends in blue
    mid = gas[int(0.75 * (len(gas) - 1)), :3]
    assert mid[0] > 0.9 and mid[1] > 0.9 and mid[2] < 0.5  # yellow on the way
    import matplotlib
    np.testing.assert_allclose(table("viridis")[-1], matplotlib.colormaps["viridis"](1.0), atol=1e-6)
    with pytest.raises(InputError, match="unknown colour map 'foo'.*matplotlib.*gaepsi_gas"):
        table("foo", where="layers[1].colormap")


def test_bad_limits_refused(maps):
    mass, means = maps
    with pytest.raises(InputError, match="bad limits"):
        shade(layer(), mass, means, {"vmin": 2.0, "vmax": 1.0}, 1.0, 1.0)


@pytest.mark.parametrize("rule", [{"method": "extremes"},
                                  {"method": "percentile", "percentiles": [3, 97]}])
def test_limits_over_stripes_equal_the_whole_frame(maps, rule):
    """The colormap stage accumulates limits stripe by stripe: any split gives the numbers
    compute_limits gives on the whole maps (the render command's path)."""
    mass, means = maps
    lay = layer(mode="intensity", limits=rule)
    whole = compute_limits(lay, mass, means, 2.0, 3.0)
    acc = limits.LayerLimits(lay, 2.0, 3.0)
    for a, b in ((0, 1), (1, 17), (17, len(mass))):
        acc.add(mass[a:b], {k: v[a:b] for k, v in means.items()})
    assert acc.result() == whole


def test_uint16_layers_are_the_float_colours_rounded(maps):
    mass, means = maps
    lay = layer(mode="intensity", intensity={"a": 0.1, "b": 0.8, "gamma": 0.7}, opacity=0.6)
    lim = compute_limits(lay, mass, means)
    f = shade(lay, mass, means, lim, 1.0, 1.0)
    u = shade(lay, mass, means, lim, 1.0, 1.0, dtype=np.uint16)
    assert u.dtype == np.uint16
    assert np.array_equal(u, np.round(np.clip(f.astype(np.float64), 0, 1) * 65535).astype(np.uint16))


def test_colormap_stage_streams_stripes_into_the_whole_frame_colours(tmp_path, maps, monkeypatch):
    """pipeline colormap reads the maps in stripes (here forced to a few rows) and writes the
    same uint16 planes and limits as shading the whole frame at once."""
    from pipeline import cli
    from pipeline.formats import maps as map_files
    mass, means = maps
    ny, nx = mass.shape
    map_files.write_maps(tmp_path / "m.exr", {"PartType0.mass": mass},
                      attributes={"extent": [0.0, 2.0 * nx, 0.0, 3.0 * ny], "sides": [1, 1, 5.0]},
                      tile=8)
    sc = tmp_path / "s.yaml"
    sc.write_text("name: s\nlayers:\n  - {name: g, kind: sph, species: gas, mode: intensity,"
                  " limits: {method: percentile, percentiles: [1, 99]}}\n")
    monkeypatch.setattr(map_files.MapReader, "stripe_rows", lambda self, *a, **k: 8)
    assert cli.main(["colormap", str(tmp_path / "m.exr"), "--scene", str(sc), "--out",
                     str(tmp_path / "l")]) == 0
    planes, meta = layer_files.read_layers(tmp_path / "l")
    lay = scene.load(sc).layers[0]
    m32 = mass.astype(np.float32)                           # what the EXR file holds
    lim = compute_limits(lay, m32, {}, 2.0 * 3.0, 5.0)
    assert meta["limits"]["g"] == lim
    assert np.array_equal(planes["g"][:], shade(lay, m32, {}, lim, 6.0, 5.0, dtype=np.uint16))


@pytest.mark.parametrize("mode", ["simple", "intensity"])
def test_float32_maps_shade_as_the_reference(maps, mode):
    """float32 maps (the raster stage's, shaded with no conversion: float logarithms) against
    the numpy reference in float64, for a density layer (one logarithm) and a field layer."""
    mass, means = maps
    mass = mass.astype(np.float32)
    temp = means["Temperature"].astype(np.float32)
    for field, value in (("density", mass / (0.5 * 3.0)), ("Temperature", temp)):
        lay = layer(field=field, mode=mode, intensity={"a": 0.1, "b": 0.9, "gamma": 0.7})
        lim = compute_limits(lay, mass, {"Temperature": temp}, 0.5, 3.0)
        got = shade(lay, mass, {"Temperature": temp}, lim, 0.5, 3.0)
        want = reference_shade(lay, value.astype(np.float64), mass.astype(np.float64), lim)
        np.testing.assert_allclose(got, want, atol=2e-5)
        assert np.array_equal(got[..., 3] == 0, want[..., 3] == 0)   # the same pixels transparent
