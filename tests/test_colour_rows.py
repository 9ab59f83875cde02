"""frame.colour_rows: the fused colour pass (colormap.shade_over) and its blocks of rows give
the bytes of the layer-by-layer path (colormap.shade, composite.over, composite.draw_points,
pipeline.quantize) for any block height and stripe of rows."""
import numpy as np
import pytest

from pipeline import frame as frame_mod, scene
from pipeline import quantize
from pipeline.colormap import shade, shade_over
from pipeline.composite import draw_points, over, point_values

SCENE = scene.from_dict({"name": "t", "layers": [
    {"name": "gas", "kind": "sph", "species": "gas", "field": "density",
     "colormap": "gaepsi_gas"},
    {"name": "stars", "kind": "points", "species": "stars", "color": "white", "size": 2.5,
     "opacity": 0.7},
    {"name": "temp", "kind": "sph", "species": "gas", "field": "Temperature", "mode": "intensity",
     "colormap": "gaepsi_gas", "intensity": {"a": 0.1, "b": 0.9, "gamma": 0.8}, "opacity": 0.6},
    {"name": "bh", "kind": "circles", "species": "bh", "color": [0.2, 1.0, 0.2], "width": 1.5,
     "radius": {"by": "log_mass", "scale": 4.0, "mass_unit": 1.0, "min": 3, "max": 9}}]})
NY, NX = 53, 71
EXTENT = (0.0, 7.1, 0.0, 5.3)
LIMITS = {"gas": {"vmin": 1e-3, "vmax": 10.0},
          "temp": {"vmin": 1e3, "vmax": 1e7, "mmin": 1e-2, "mmax": 5.0}}


def inputs(seed=0):
    rng = np.random.default_rng(seed)
    mass = rng.lognormal(-1, 2, (NY, NX))
    mass[3, :7] = 0.0                                    # transparent pixels
    mass[4, 2] = np.nan
    temp = rng.lognormal(11, 2, (NY, NX))
    maps = {0: (mass, {"Temperature": temp})}
    stars = np.column_stack([rng.uniform(-0.5, 7.6, 400), rng.uniform(-0.5, 5.8, 400)])
    stars[:40, 1] = np.round(stars[:40, 1] * 10) / 10   # centres on row edges (block edges)
    bh = np.column_stack([rng.uniform(0, 7.1, 30), rng.uniform(0, 5.3, 30)])
    particles = {4: {"Coordinates": stars},
                 5: {"Coordinates": bh, "BH_Mass": rng.uniform(1, 1e4, 30)}}
    return maps, particles


def layer_by_layer(maps, particles, rows):
    j0, j1 = rows
    rgb = np.zeros((j1 - j0, NX, 3), np.float32)
    for layer in SCENE.layers:
        if layer.kind == "sph":
            mass, means = maps[layer.species]
            over(rgb, shade(layer, mass[j0:j1], {k: v[j0:j1] for k, v in means.items()},
                            LIMITS[layer.name], 1.0, 1.0, threads=1), threads=1)
        else:
            fields = particles[layer.species]
            pos = fields["Coordinates"]
            draw_points(rgb, layer, pos[:, 0], pos[:, 1], point_values(layer, fields), EXTENT,
                        (NY, NX), rows=rows, threads=1)
    return rgb


@pytest.mark.parametrize("block_rows", [1, 3, 16, 100])
@pytest.mark.parametrize("rows", [(0, NY), (5, 37)])
def test_blocks_give_the_layer_by_layer_bytes(monkeypatch, block_rows, rows):
    monkeypatch.setattr(frame_mod, "COLOUR_BLOCK_BYTES", 12 * NX * block_rows)
    maps, particles = inputs()
    want = layer_by_layer(maps, particles, rows)
    j0, j1 = rows
    sub = {0: (maps[0][0][j0:j1], {k: v[j0:j1] for k, v in maps[0][1].items()})}
    geometry = {"pixel_area": 1.0, "depth": 1.0}
    got = frame_mod.colour_rows(SCENE, sub, LIMITS, geometry, particles, EXTENT, (NY, NX),
                                rows=rows, threads=1)
    assert got.dtype == np.float32 and np.array_equal(got, want)
    assert want.max() > 0.5 and (want[..., 1] > want[..., 0] + 0.3).any()   # stars and rings drawn
    calls = []
    out = np.full((j1 - j0, NX, 3), 7, np.uint8)
    got8 = frame_mod.colour_rows(SCENE, sub, LIMITS, geometry, particles, EXTENT, (NY, NX),
                                 rows=rows, threads=2, bits=8, out=out, step=calls.append)
    assert got8 is out and np.array_equal(out, quantize.quantize(want, 8, row0=j0))
    blocks = -(-(j1 - j0) // min(block_rows, j1 - j0))
    assert calls.count("colour") == 2 * blocks and calls.count("points") == 2 * blocks
    assert calls.count("8-bit") == blocks


def test_shade_over_is_shade_then_over():
    maps, _ = inputs(1)
    mass, means = maps[0]
    base = np.random.default_rng(2).uniform(0, 1, (NY, NX, 3)).astype(np.float32)
    for layer in SCENE.sph_layers:
        want = over(base.copy(), shade(layer, mass, means, LIMITS[layer.name], 2.0, 0.5))
        got = shade_over(layer, mass, means, LIMITS[layer.name], 2.0, 0.5, base.copy())
        assert np.array_equal(got, want) and not np.array_equal(got, base)
    empty = shade_over(SCENE.sph_layers[0], mass, means, {"vmin": None, "vmax": None}, 1, 1,
                       base.copy())
    assert np.array_equal(empty, base)


@pytest.mark.parametrize("cols", [(0, 1), (0, 30), (17, 50), (70, 71)])
def test_a_column_window_gives_those_columns_of_the_whole_rows(cols):
    """Huge mode's chunks of rows x columns: colour_rows of a window (its maps only, every
    particle given) equals the same columns of the whole rows, float and 8-bit (the dither is
    keyed by the global column), points and rings cut at the window's edges included."""
    maps, particles = inputs(seed=3)
    geometry = {"pixel_area": 1.0, "depth": 1.0}
    rows, (i0, i1) = (5, 37), cols
    j0, j1 = rows
    whole = {0: (maps[0][0][j0:j1], {k: v[j0:j1] for k, v in maps[0][1].items()})}
    window = {0: (maps[0][0][j0:j1, i0:i1], {k: v[j0:j1, i0:i1] for k, v in maps[0][1].items()})}
    for bits in (None, 8):
        want = frame_mod.colour_rows(SCENE, whole, LIMITS, geometry, particles, EXTENT, (NY, NX),
                                     rows=rows, threads=2, bits=bits)[:, i0:i1]
        got = frame_mod.colour_rows(SCENE, window, LIMITS, geometry, particles, EXTENT, (NY, NX),
                                    rows=rows, threads=2, bits=bits, cols=cols)
        assert got.shape == (j1 - j0, i1 - i0, 3) and got.tobytes() == want.tobytes(), bits
    noise = quantize.quantize(np.full((4, 9, 3), 0.5, np.float32), 8, row0=2, col0=5)
    assert np.array_equal(noise, quantize.quantize(np.full((4, 20, 3), 0.5, np.float32), 8,
                                                   row0=2)[:, 5:14])
