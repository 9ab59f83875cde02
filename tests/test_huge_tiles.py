"""Striped pyramids (pipeline.huge.stripe, pipeline.huge.coarse): the tiles that stripes write
separately, plus rank 0's coarse levels, are byte for byte the tiles of one DeepZoomWriter over the whole image."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.huge.decompose import equal_partition, partition
from pipeline.huge.coarse import CoarsePyramid, publish
from pipeline.huge.stripe import StripePyramid, alignment, auto_local_levels
from pipeline.pyramid import DeepZoomWriter, files_dir


def _tiles(dzi):
    root = files_dir(dzi)
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*.png"))}


def _striped(tmp_path, image, stripes, k, tile, overlap, chunk=7, windows=None):
    """Write ``image`` as the ranks would, one stripe after another, in one process; with
    ``windows`` (column boundaries) each stripe window by window of columns."""
    h, w, c = image.shape
    tmp = tmp_path / ".tiles"
    tmp.mkdir()
    coarse = CoarsePyramid(tmp, w, h, k, tile, overlap, "png", 90)
    for a, b in zip(stripes, stripes[1:]):
        sp = StripePyramid(tmp, w, h, a, b, k, tile, overlap, channels=c,
                           windows=windows is not None)
        for ca, cb in zip(windows, windows[1:]) if windows is not None else [(0, w)]:
            if windows is not None:
                sp.open_window(ca, cb)
            c0, c1 = sp.columns
            for j in range(sp.start, sp.end, chunk):       # odd chunk heights on purpose
                sp.write_rows(image[j:min(sp.end, j + chunk), c0:c1])
            if windows is not None:
                sp.close_window()
        sp.finish()
        coarse.write_rows(sp.coarse)
    coarse.close()
    publish(tmp, tmp_path / "striped.dzi", w, h, tile, overlap, "png")
    return tmp_path / "striped.dzi"


@pytest.mark.parametrize("h,w,tile,overlap,k,parts", [
    (333, 201, 16, 1, 2, 3),     # odd sizes at every level, 3 stripes
    (256, 256, 16, 1, 3, 2),     # powers of two
    (300, 90, 8, 2, 3, 4),       # overlap 2, tall narrow
    (100, 120, 16, 1, 0, 3),     # no local levels: everything through rank 0
    (64, 40, 16, 1, 2, 1),       # one stripe
])
def test_striped_tiles_equal_the_single_writer(tmp_path, h, w, tile, overlap, k, parts):
    rng = np.random.default_rng(h * w)
    image = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    with DeepZoomWriter(tmp_path / "single.dzi", w, h, tile, overlap) as dz:
        dz.write_rows(image)
    align = alignment(tile, k)
    nblocks = -(-h // align)
    blocks = equal_partition(nblocks, min(parts, nblocks))
    stripes = [min(h, b * align) for b in blocks]
    striped = _striped(tmp_path, image, stripes, k, tile, overlap)
    single, got = _tiles(tmp_path / "single.dzi"), _tiles(striped)
    assert set(got) == set(single)
    assert all(got[name] == single[name] for name in single)
    assert striped.read_text() == (tmp_path / "single.dzi").read_text()


@pytest.mark.parametrize("h,w,tile,overlap,k,parts,cuts", [
    (333, 201, 16, 1, 2, 3, [0, 64, 128, 201]),      # odd sizes, 3 windows, the last one cut
    (300, 190, 8, 2, 3, 2, [0, 64, 190]),            # overlap 2
    (100, 120, 16, 1, 0, 3, [0, 17, 50, 120]),       # no local levels: any columns
    (64, 300, 16, 1, 2, 1, [0, 64, 128, 192, 256, 300]),
])
def test_column_windows_write_the_single_writers_tiles(tmp_path, h, w, tile, overlap, k, parts,
                                                         cuts):
    """Huge mode's chunks of rows x columns: each stripe written window by window of columns
    (multiples of the alignment, each with its halo columns) gives the tiles, descriptor and
    coarse levels of one DeepZoomWriter, byte for byte."""
    rng = np.random.default_rng(h + w)
    image = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    with DeepZoomWriter(tmp_path / "single.dzi", w, h, tile, overlap) as dz:
        dz.write_rows(image)
    align = alignment(tile, k)
    assert all(c % align == 0 for c in cuts[:-1])
    nblocks = -(-h // align)
    stripes = [min(h, b * align) for b in equal_partition(nblocks, min(parts, nblocks))]
    striped = _striped(tmp_path, image, stripes, k, tile, overlap, windows=cuts)
    single, got = _tiles(tmp_path / "single.dzi"), _tiles(striped)
    assert set(got) == set(single)
    assert all(got[name] == single[name] for name in single)
    assert striped.read_text() == (tmp_path / "single.dzi").read_text()


def test_a_column_window_off_the_alignment_is_refused(tmp_path):
    sp = StripePyramid(tmp_path, 300, 100, 0, 100, 2, 16, 1, windows=True)
    with pytest.raises(ValueError, match="aligned"):
        sp.open_window(10, 64)
    sp.open_window(0, 64)
    with pytest.raises(ValueError, match="columns"):
        sp.write_rows(np.zeros((4, 64, 3), np.uint8))     # the window holds 64 + its halo


def test_unequal_balanced_stripes(tmp_path):
    h, w, tile, k = 520, 77, 16, 2
    image = np.random.default_rng(5).integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    with DeepZoomWriter(tmp_path / "single.dzi", w, h, tile, 1) as dz:
        dz.write_rows(image)
    align = alignment(tile, k)
    costs = [50, 1, 1, 1, 1, 30, 2, 40, 3]           # blocks of 64 rows, the last partial
    stripes = [min(h, b * align) for b in partition(costs, 4)]
    assert len(set(np.diff(stripes))) > 1, "stripes of different heights"
    got = _tiles(_striped(tmp_path, image, stripes, k, tile, 1, chunk=64))
    assert got == _tiles(tmp_path / "single.dzi")


def test_auto_local_levels():
    k = auto_local_levels(60000, 254, 2)
    assert 60000 // (254 << k) >= 4 * 2 > 60000 // (254 << (k + 1))   # the largest such K
    assert auto_local_levels(400, 254, 4) == 0
    assert auto_local_levels(4096, 16, 4) >= 2
    assert auto_local_levels(10**6, 254, 1) == 0
