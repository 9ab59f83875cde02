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


def _striped(tmp_path, image, stripes, k, tile, overlap, chunk=7):
    """Write ``image`` as the ranks would, one stripe after another, in one process."""
    h, w, c = image.shape
    tmp = tmp_path / ".tiles"
    tmp.mkdir()
    coarse = CoarsePyramid(tmp, w, h, k, tile, overlap, "png", 90)
    for a, b in zip(stripes, stripes[1:]):
        sp = StripePyramid(tmp, w, h, a, b, k, tile, overlap, channels=c)
        for j in range(sp.start, sp.end, chunk):           # odd chunk heights on purpose
            sp.write_rows(image[j:min(sp.end, j + chunk)])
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
