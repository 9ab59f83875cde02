"""Porter–Duff over; antialiased points (exact coverage) and circles (radii ∝ log mass);
stripe/thread determinism of point drawing; the frame stack."""
import numpy as np
import pytest

from pipeline import composite, scene
from pipeline.composite import draw_points, over
from pipeline.errors import InputError


def layers(*specs):
    return scene.from_dict({"name": "t", "layers": list(specs)})


STARS = {"name": "s", "kind": "points", "species": "stars", "color": [1, 1, 1]}
BH = {"name": "b", "kind": "circles", "species": "bh", "color": [0, 1, 0], "width": 1.0,
      "radius": {"by": "log_mass", "scale": 2.0, "mass_unit": 1e10, "min": 1, "max": 100}}


def test_over_formula():
    rng = np.random.default_rng(0)
    bottom = rng.random((9, 11, 3)).astype(np.float32)
    top = rng.random((9, 11, 4)).astype(np.float32)
    top[0, 0, 3] = 0.0
    top[0, 1, 3] = 1.0
    top[0, 2] = np.nan
    want = top[..., 3:] * top[..., :3] + (1 - top[..., 3:]) * bottom
    want[0, 2] = bottom[0, 2]  # a NaN layer pixel is transparent
    got = over(bottom.copy(), top)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    assert np.array_equal(got[0, 0], bottom[0, 0]) and np.allclose(got[0, 1], top[0, 1, :3])
    with pytest.raises(InputError):
        over(bottom.copy(), top[:5])


@pytest.mark.parametrize("size", [0.3, 1.0, 2.5])
@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.5, 0.5), (0.17, 0.83), (0.999, 0.001)])
def test_point_coverage_sums_to_area(size, offset):
    lay = layers(dict(STARS, size=size)).layers[0]
    rgb = np.zeros((16, 16, 3), np.float32)
    x, y = 7.0 + offset[0], 6.0 + offset[1]
    draw_points(rgb, lay, [x], [y], None, (0, 16, 0, 16), (16, 16))
    cov = rgb[..., 0].astype(np.float64)
    assert cov.sum() == pytest.approx(size * size, rel=1e-6)
    # exact coverage: each pixel is the overlap area of [x±s/2]×[y±s/2] with the pixel
    i = np.arange(16)
    ox = np.clip(np.minimum(i + 1, x + size / 2) - np.maximum(i, x - size / 2), 0, None)
    oy = np.clip(np.minimum(i + 1, y + size / 2) - np.maximum(i, y - size / 2), 0, None)
    np.testing.assert_allclose(cov, np.minimum(np.outer(oy, ox), 1.0), atol=1e-6)
    if size != 1.0:
        return
    # a one-pixel point splats bilinearly: its coverage centroid is its position exactly
    jj, ii = np.mgrid[:16, :16] + 0.5
    assert (cov * ii).sum() / cov.sum() == pytest.approx(x, abs=1e-5)
    assert (cov * jj).sum() / cov.sum() == pytest.approx(y, abs=1e-5)


def test_point_colour_and_opacity():
    lay = layers(dict(STARS, color="red", opacity=0.5, size=1.0)).layers[0]
    rgb = np.full((4, 4, 3), 0.2, np.float32)
    draw_points(rgb, lay, [1.5], [2.5], None, (0, 4, 0, 4), (4, 4))
    np.testing.assert_allclose(rgb[2, 1], [0.5 * 1 + 0.5 * 0.2, 0.1, 0.1], atol=1e-6)
    assert np.allclose(np.delete(rgb.reshape(16, 3), 2 * 4 + 1, axis=0), 0.2)


def test_circle_radius_proportional_to_log_mass():
    lay = layers(BH).layers[0]
    masses = np.array([1e-4, 1e-2, 1.0])           # 1e6, 1e8, 1e10 Msun/h
    radii = composite.circle_radii(lay, masses)
    np.testing.assert_allclose(radii, 2.0 * np.array([6.0, 8.0, 10.0]))
    n = 96
    for m, r in zip(masses, radii):
        rgb = np.zeros((n, n, 3), np.float32)
        draw_points(rgb, lay, [48.3], [47.6], [m], (0, n, 0, n), (n, n))
        cov = rgb[..., 1].astype(np.float64)
        # a ring of width w covers ≈ 2πr·w pixels; its coverage-weighted mean radius is r
        assert cov.sum() == pytest.approx(2 * np.pi * r * 1.0, rel=0.02)
        jj, ii = np.mgrid[:n, :n] + 0.5
        d = np.hypot(ii - 48.3, jj - 47.6)
        assert (cov * d).sum() / cov.sum() == pytest.approx(r, rel=0.01)
        assert cov.max() <= 1.0 and rgb[..., 0].max() == 0
    # clipping: mass 0 or tiny -> min radius; huge -> max
    np.testing.assert_allclose(composite.circle_radii(lay, [0.0, 1e-12, 1e60]), [1.0, 1.0, 100.0])


def test_stripes_and_threads_give_identical_bytes():
    rng = np.random.default_rng(5)
    ny, nx, n = 77, 64, 3000
    extent = (10.0, 74.0, -3.0, 74.0)
    x = rng.uniform(8, 76, n)
    y = rng.uniform(-5, 76, n)
    sc = layers({"name": "g", "kind": "sph", "species": "gas"}, dict(STARS, size=1.7, opacity=0.6),
                BH)
    particles = {4: {"Coordinates": np.stack([x, y, y], 1)},
                 5: {"Coordinates": np.stack([x[:40], y[:40], y[:40]], 1), "BH_Mass": rng.lognormal(-8, 2, 40)}}
    bg = rng.random((ny, nx, 4)).astype(np.float32)
    whole = composite.stack(sc, {"g": bg}, particles, extent, (ny, nx), threads=1)
    assert whole.max() > 0
    for threads in (2, 4):
        assert composite.stack(sc, {"g": bg}, particles, extent, (ny, nx),
                               threads=threads).tobytes() == whole.tobytes()
    for cuts in ((0, 16, 77), (0, 1, 2, 33, 50, 77), (0, 40, 77)):
        parts = [composite.stack(sc, {"g": bg[a:b]}, particles, extent, (ny, nx), rows=(a, b),
                                 threads=3) for a, b in zip(cuts[:-1], cuts[1:])]
        assert np.concatenate(parts).tobytes() == whole.tobytes()


def test_nonfinite_positions_skipped_and_empty_layers():
    lay = layers(STARS).layers[0]
    rgb = np.zeros((8, 8, 3), np.float32)
    draw_points(rgb, lay, [np.nan, 1e300, -1e300, 3.5], [2.5, 1e300, 2.0, np.inf], None,
                (0, 8, 0, 8), (8, 8))
    assert rgb.sum() == 0
    sc = layers({"name": "g", "kind": "sph", "species": "gas"}, STARS, BH)
    bg = np.zeros((8, 8, 4), np.float32)
    out = composite.stack(sc, {"g": bg}, {4: {}, 5: {"Coordinates": np.zeros((0, 3))}},
                          (0, 8, 0, 8), (8, 8))
    assert out.shape == (8, 8, 3) and out.sum() == 0


# --- 8-bit output: dithered quantisation (core/composite.c, gaepsi_quantize8) -------------------

def _ramp(ny=64, nx=2048, lo=0.02, hi=0.06):
    """A smooth dark ramp, like an early frame's red channel: 10 steps of 8 bits over 2048 px."""
    return np.broadcast_to(np.linspace(lo, hi, nx, dtype=np.float32)[None, :, None],
                           (ny, nx, 3)).copy()


def _block_error(q, truth, width=8):
    """Largest gap (in 8-bit steps) between the mean of `width`-column blocks and the true ramp.
    A flat band wider than a block puts the blocks inside it up to half a step off the ramp."""
    ny, nx, _ = q.shape
    got = q[..., 0].astype(np.float64).reshape(ny, nx // width, width).mean(axis=(0, 2))
    want = 255.0 * truth[..., 0].astype(np.float64).reshape(ny, nx // width, width).mean(axis=(0, 2))
    return np.abs(got - want).max()


def test_dark_ramp_shows_no_band_wider_than_a_few_pixels():
    from pipeline.quantize import quantize
    ramp = _ramp()
    q = quantize(ramp, 8)
    assert q.dtype == np.uint8
    assert _block_error(q, ramp) < 0.2              # dithered: every 8-px block on the ramp
    rounded = np.floor(ramp * 255 + 0.5)            # what rounding alone gives: ~200-px bands
    runs = np.diff(np.flatnonzero(np.diff(rounded[0, :, 0]) != 0))
    assert runs.max() > 150 and _block_error(rounded, ramp) > 0.4
    assert np.abs(q.astype(np.float64) - 255 * ramp).max() <= 1.5   # noise of at most ±1 step


def test_dither_bytes_do_not_depend_on_stripes_or_threads():
    from pipeline.quantize import quantize
    rng = np.random.default_rng(3)
    img = rng.random((50, 33, 3), dtype=np.float32)
    whole = quantize(img, 8, threads=1)
    assert quantize(img, 8, threads=3).tobytes() == whole.tobytes()
    parts = [quantize(img[a:b], 8, row0=a, threads=2) for a, b in ((0, 7), (7, 8), (8, 50))]
    assert np.concatenate(parts).tobytes() == whole.tobytes()
    # the noise is a function of the global row: a stripe quantised as row 0 differs
    assert quantize(img[7:20], 8).tobytes() != whole[7:20].tobytes()


def test_dither_keeps_black_white_and_16_bits_undithered():
    from pipeline.quantize import quantize
    img = np.zeros((4, 300, 3), np.float32)
    img[1] = 1.0
    img[2] = np.nan
    img[3] = 0.5 / 255                       # half a step: dithered to 0 or 1, mean near 0.5
    q = quantize(img, 8)
    assert np.all(q[0] == 0) and np.all(q[1] == 255) and np.all(q[2] == 0)
    assert set(np.unique(q[3])) <= {0, 1, 2} and 0.3 < q[3].mean() < 0.7
    ramp = _ramp(4, 256)
    q16 = quantize(ramp, 16)
    assert q16.dtype == np.uint16
    assert np.array_equal(q16, np.floor(ramp.astype(np.float64) * 65535 + 0.5).astype(np.uint16))
