"""Deep Zoom pyramids from stripes: geometry, tile contents, premultiplied levels, bounded memory,
bad input, the CLI stage."""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from pipeline import cli
from pipeline.errors import InputError
from pipeline.formats.png import png_bytes
from pipeline.formats.image import write_image
from pipeline.pyramid import DZI_NS, DeepZoom, DeepZoomWriter, downsample2, files_dir, level_size, read_tile


def reference_levels(img):
    """Whole-image pyramid computed in memory, the independent reference."""
    levels = [img]
    while levels[-1].shape[:2] != (1, 1):
        levels.append(downsample2(levels[-1]))
    return levels[::-1]          # index = Deep Zoom level


def write_in_stripes(path, img, heights, **kw):
    with DeepZoomWriter(path, img.shape[1], img.shape[0], **kw) as dz:
        j = 0
        for n in heights:
            dz.write_rows(img[j:j + n])
            j += n
        assert j == img.shape[0]
    return dz


@pytest.mark.parametrize("shape,tile,overlap,heights", [
    ((517, 1031, 4), 64, 2, [1, 7, 100, 3, 200, 206]),
    ((517, 1031, 4), 64, 2, [517]),                  # many tile rows in one push
    ((517, 1031, 3), 64, 3, [130, 387]),             # each push ending inside a tile row
    ((300, 200, 3), 254, 1, [300]),
    ((33, 1, 3), 8, 1, [5] * 6 + [3]),
    ((1, 1, 4), 254, 1, [1]),
])
def test_tiles_equal_the_whole_image_pyramid(tmp_path, shape, tile, overlap, heights):
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, shape, dtype=np.uint8)
    dz = write_in_stripes(tmp_path / "a.dzi", img, heights, tile_size=tile, overlap=overlap)
    ref = reference_levels(img)
    assert dz.max_level == len(ref) - 1 == math.ceil(math.log2(max(shape[:2])))
    assert ref[0].shape[:2] == (1, 1)
    pyr = DeepZoom(tmp_path / "a.dzi")
    assert (pyr.width, pyr.height, pyr.tile_size, pyr.overlap) == (shape[1], shape[0], tile, overlap)
    count = 0
    for k, level in enumerate(ref):
        h, w = level.shape[:2]
        assert level_size(shape[1], shape[0], k) == (w, h)
        names = sorted(p.name for p in (files_dir(tmp_path / "a.dzi") / str(k)).iterdir())
        assert len(names) == math.ceil(w / tile) * math.ceil(h / tile)
        for row in range(math.ceil(h / tile)):
            for col in range(math.ceil(w / tile)):
                got = read_tile(pyr.tile_path(k, col, row))
                top, left = max(0, row * tile - overlap), max(0, col * tile - overlap)
                want = level[top:min(h, (row + 1) * tile + overlap), left:min(w, (col + 1) * tile + overlap)]
                np.testing.assert_array_equal(got, want, err_msg=f"level {k} tile {col}_{row}")
                count += 1
    assert dz.tiles_written == count


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_tile_files_are_png_bytes_of_their_tile_for_any_threads_and_split(tmp_path, channels):
    """A tile row is encoded by one core call (gaepsi_png_tile_row): each file must be exactly
    png_bytes of its tile, whatever the thread count and stripe split."""
    rng = np.random.default_rng(3)
    # smooth + noisy halves: long runs (match codes) and incompressible bytes (stored blocks)
    img = np.repeat(rng.integers(0, 256, (203, 1, channels), dtype=np.uint8), 297, axis=1)
    img[:, 150:] = rng.integers(0, 256, (203, 147, channels), dtype=np.uint8)
    ref = reference_levels(img)
    trees = []
    for name, threads, heights in (("a", 1, [203]), ("b", 3, [1, 60, 2, 140])):
        write_in_stripes(tmp_path / f"{name}.dzi", img, heights, tile_size=64, overlap=2,
                         threads=threads)
        root = files_dir(tmp_path / f"{name}.dzi")
        trees.append({p.relative_to(root): p.read_bytes() for p in root.rglob("*.png")})
    assert trees[0] == trees[1]
    assert len(trees[0]) == sum(math.ceil(lv.shape[0] / 64) * math.ceil(lv.shape[1] / 64) for lv in ref)
    for k, level in enumerate(ref):
        h, w = level.shape[:2]
        for row in range(math.ceil(h / 64)):
            for col in range(math.ceil(w / 64)):
                top, left = max(0, row * 64 - 2), max(0, col * 64 - 2)
                want = level[top:min(h, (row + 1) * 64 + 2), left:min(w, (col + 1) * 64 + 2)]
                assert trees[0][Path(str(k), f"{col}_{row}.png")] == png_bytes(want), (k, col, row)


def test_descriptor_is_deep_zoom_xml(tmp_path):
    write_in_stripes(tmp_path / "d.dzi", np.zeros((10, 20, 3), np.uint8), [10], tile_size=254, overlap=1)
    root = ET.parse(tmp_path / "d.dzi").getroot()
    assert root.tag == f"{{{DZI_NS}}}Image"
    assert (root.get("TileSize"), root.get("Overlap"), root.get("Format")) == ("254", "1", "png")
    size = root.find(f"{{{DZI_NS}}}Size")
    assert (size.get("Width"), size.get("Height")) == ("20", "10")


def test_levels_are_premultiplied_means():
    # an opaque blue pixel, a fully transparent red one, and two half-transparent green ones
    block = np.array([[[0, 0, 255, 255], [255, 0, 0, 0]],
                      [[0, 200, 0, 128], [0, 200, 0, 128]]], np.uint8)
    out = downsample2(block)[0, 0].astype(int)
    assert out[3] == round((255 + 0 + 128 + 128) / 4)
    # colour = alpha-weighted: red has no weight, so no red at all; not darkened toward black
    assert out[0] == 0
    assert out[2] == round(255 * 255 / (255 + 256))
    assert out[1] == round(200 * 256 / (255 + 256))
    # opaque RGB: plain means; an odd edge averages only the pixels it has
    rgb = np.array([[[10, 20, 30], [30, 40, 50], [100, 100, 100]]], np.uint8)
    np.testing.assert_array_equal(downsample2(rgb), [[[20, 30, 40], [100, 100, 100]]])
    # 1-3 channels on larger rows (the RGB path is its own vectorised loop): (a+b+c+d+2) >> 2
    for c in (1, 2, 3):
        img = np.random.default_rng(c).integers(0, 256, (7, 101, c), dtype=np.uint8)
        pad = np.pad(img, ((0, 1), (0, 1), (0, 0)), mode="edge").astype(int)
        want = (pad[0::2, 0::2] + pad[0::2, 1::2] + pad[1::2, 0::2] + pad[1::2, 1::2] + 2) >> 2
        np.testing.assert_array_equal(downsample2(img, threads=2), want)


def test_memory_stays_a_few_tile_rows(tmp_path):
    """Each level buffers at most its tile row (+ overlap) and one stripe, never the frame."""
    width, height, stripe, tile = 3000, 2000, 64, 128
    row = np.full((stripe, width, 3), 77, np.uint8)
    dz = DeepZoomWriter(tmp_path / "m.dzi", width, height, tile_size=tile, overlap=1)
    peak = 0
    for j in range(0, height, stripe):
        dz.write_rows(row[:min(stripe, height - j)])
        peak = max(peak, sum(lv.held for lv in dz._levels))
    dz.close()
    assert peak <= 2 * width * 3 * (tile + 2 + stripe)
    assert peak < width * height * 3 / 5


def test_bad_rows_are_refused_and_nothing_is_left(tmp_path):
    dz = DeepZoomWriter(tmp_path / "b.dzi", 8, 4)
    with pytest.raises(InputError, match="rows, 8"):
        dz.write_rows(np.zeros((2, 9, 3), np.uint8))
    with pytest.raises(InputError, match="uint8"):
        dz.write_rows(np.zeros((2, 8, 3), np.float32))
    dz.write_rows(np.zeros((2, 8, 3), np.uint8))
    with pytest.raises(InputError, match="channels"):
        dz.write_rows(np.zeros((1, 8, 4), np.uint8))
    with pytest.raises(InputError, match="more than the 4 rows"):
        dz.write_rows(np.zeros((3, 8, 3), np.uint8))
    with pytest.raises(InputError, match="only 2 of 4 rows"):
        dz.close()
    assert list(tmp_path.iterdir()) == []          # no descriptor, no tiles, no temporary folder
    with pytest.raises(InputError, match="overlap"):
        DeepZoomWriter(tmp_path / "c.dzi", 8, 4, tile_size=4, overlap=4)
    with pytest.raises(InputError, match=".dzi"):
        DeepZoomWriter(tmp_path / "c.png", 8, 4)


def test_read_region_assembles_tiles_and_pads_black(tmp_path):
    rng = np.random.default_rng(2)
    img = rng.integers(0, 256, (70, 90, 3), dtype=np.uint8)
    write_in_stripes(tmp_path / "r.dzi", img, [70], tile_size=16, overlap=1)
    pyr = DeepZoom(tmp_path / "r.dzi")
    region = pyr.read_region(pyr.max_level, 10, 100, 60, 80)
    np.testing.assert_array_equal(region[:10, :80], img[60:70, 10:90])
    assert not region[10:].any() and not region[:, 80:].any()
    half = reference_levels(img)[pyr.max_level - 1]
    np.testing.assert_array_equal(pyr.read_region(pyr.max_level - 1, 3, 40, 5, 30), half[5:30, 3:40])


def test_cli_reads_16_bit_frames_in_stripes(tmp_path, capsys):
    ramp = (np.arange(40 * 50 * 3, dtype=np.uint32).reshape(40, 50, 3) * 53 % 65536).astype(np.uint16)
    write_image(tmp_path / "f.png", ramp, bits=16)
    assert cli.main(["pyramid", str(tmp_path / "f.png"), "--out", str(tmp_path / "p" / "f.dzi"),
                     "--tile-size", "32", "--stripe", "7"]) == 0
    pyr = DeepZoom(tmp_path / "p" / "f.dzi")
    expect = np.round(ramp.astype(float) * 255 / 65535).astype(np.uint8)
    np.testing.assert_array_equal(pyr.read_region(pyr.max_level, 0, 50, 0, 40), expect)
    assert "50x40, 7 levels, 10 tiles" in capsys.readouterr().out     # levels 0..6; 4 + 1 + 5 × 1 tiles


def test_cli_missing_frame_is_an_input_error(tmp_path, capsys):
    assert cli.main(["pyramid", str(tmp_path / "nope.png"), "--out", str(tmp_path / "x.dzi")]) == 2
    assert "nope.png: no such frame" in capsys.readouterr().err
    assert not (tmp_path / "x.dzi").exists()


def test_jpeg_tiles_composite_alpha_over_black(tmp_path):
    img = np.zeros((8, 8, 4), np.uint8)
    img[..., 0] = 200
    img[..., 3] = 128
    write_in_stripes(tmp_path / "j.dzi", img, [8], format="jpg", quality=95)
    tile = read_tile(DeepZoom(tmp_path / "j.dzi").tile_path(3, 0, 0))
    assert tile.shape == (8, 8, 3)
    assert abs(int(tile[..., 0].mean()) - 100) <= 3 and tile[..., 1:].max() <= 8


def test_cli_keeps_straight_alpha_of_rgba_frames_and_reads_tiff(tmp_path):
    import OpenImageIO as oiio
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (45, 61, 4), dtype=np.uint8)
    spec = oiio.ImageSpec(61, 45, 4, oiio.UINT8)
    spec.attribute("oiio:UnassociatedAlpha", 1)        # a PNG stores straight alpha
    out = oiio.ImageOutput.create(str(tmp_path / "a.png"))
    out.open(str(tmp_path / "a.png"), spec)
    out.write_image(img)
    out.close()
    assert cli.main(["pyramid", str(tmp_path / "a.png"), "--out", str(tmp_path / "a.dzi"), "--stripe", "4",
                     "--tile-size", "16"]) == 0
    levels = reference_levels(img)
    pyr = DeepZoom(tmp_path / "a.dzi")
    for k in (pyr.max_level, pyr.max_level - 2):
        np.testing.assert_array_equal(read_tile(pyr.tile_path(k, 0, 0)), levels[k][:17, :17])
    write_image(tmp_path / "b.tif", img[..., :3])
    assert cli.main(["pyramid", str(tmp_path / "b.tif"), "--out", str(tmp_path / "b.dzi"), "--stripe", "10"]) == 0
    np.testing.assert_array_equal(DeepZoom(tmp_path / "b.dzi").read_region(6, 0, 61, 0, 45), img[..., :3])
