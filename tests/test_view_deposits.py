"""The core's deposits (core/view.c) against the numpy transcription they replaced, bit for bit:
every lattice of test_view, slabs and regions, particles on faces and corners, bad smoothing
lengths, split and unordered indices, every kernel; and the refusal of absurd smoothing
lengths, naming the particle."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.geometry import make_view
from pipeline.view import Region, depth_fraction

MATRICES = [None, "3,1,0;2,1,0;0,2,1", "5,6,2;3,-7,3;2,7,0", "3,1,0;1,0,0;0,0,1",
            "1,1,0;0,0,1;0,1,0", "3,-5,2;7,-6,3;7,1,1"]


def reference_images(view, pos, h, good):
    """pipeline.view's numpy _images (until the core took them over)."""
    remap = view.remap
    L = np.asarray(remap.sides, dtype=np.float64)
    hh = np.where(good, h, 0.0)
    near = good & (np.any(pos - hh[:, None] < 0.0, axis=1) | np.any(pos + hh[:, None] > L, axis=1))
    far, cand = np.flatnonzero(~near), np.flatnonzero(near)
    perm, S = list(remap.perm), view._qr_lattice
    Lq = np.asarray(remap.qr_sides, dtype=np.float64)
    c = np.empty((len(cand), 3))
    c[:, perm] = pos[cand]
    src, hc = cand, hh[cand]
    ns = np.zeros((len(cand), 3), dtype=np.int64)
    for axis in (2, 1, 0):
        s = S[axis, axis]
        lo = np.floor((-hc - c[:, axis]) / s).astype(np.int64)
        hi = np.ceil((Lq[axis] + hc - c[:, axis]) / s).astype(np.int64)
        count = hi - lo + 1
        rep = np.repeat(np.arange(len(src)), count)
        starts = np.cumsum(count) - count
        step = lo[rep] + (np.arange(len(rep)) - starts[rep])
        c = c[rep]
        c += step[:, None] * S[:, axis]
        ns = ns[rep]
        ns[:, axis] = step
        src, hc = src[rep], hc[rep]
        ok = (c[:, axis] > -hc) & (c[:, axis] < Lq[axis] + hc)
        c, ns, src, hc = c[ok], ns[ok], src[ok], hc[ok]
    position = np.empty_like(c)
    position[:] = c[:, perm]
    own = ~np.any(ns != 0, axis=1)
    position[own] = pos[src[own]]
    src = np.concatenate([far, src])
    ns = np.concatenate([np.zeros((len(far), 3), np.int64), ns])
    position = np.concatenate([pos[far], position])
    order = np.argsort(src, kind="stable")
    return src[order], ns[order], position[order]


def reference_slots(src, is_image):
    img = is_image.astype(np.int64)
    run = np.cumsum(img)
    first = np.r_[True, src[1:] != src[:-1]]
    base = np.maximum.accumulate(np.where(first, run - img, 0))
    return np.where(is_image, run - base, 0)


def reference_deposits(view, pos, h, index=None, total=None, kernel="cubic"):
    """pipeline.view's numpy View.deposits: (source, position, weight, slot, key)."""
    n = len(pos)
    index = np.arange(n, dtype=np.int64) if index is None else np.asarray(index, np.int64)
    total = n if total is None else int(total)
    good = np.isfinite(h) & (h > 0)
    if view.periodic:
        src, shift_n, position = reference_images(view, pos, h, good)
    else:
        src, shift_n, position = np.arange(n), np.zeros((n, 3), np.int64), pos
    hs, gs = h[src], good[src]
    slot = reference_slots(src, np.any(shift_n != 0, axis=1)) if len(src) else src
    (x0, x1), (y0, y1), (z0, z1) = view.frame_box
    if view.column:
        z_shift = shift_n @ view._qr_lattice[view.remap.perm[2], :]
        keep = ~gs | (np.abs(z_shift) <= 1e-12 * view.remap.box)
        weight = np.ones(len(src))
    else:
        with np.errstate(invalid="ignore", divide="ignore"):
            weight = np.where(gs, depth_fraction(position[:, 2], np.where(gs, hs, 1.0), z0, z1,
                                                 kernel), 1.0)
        keep = weight > 0
    reach = np.where(gs, hs, 0.0)
    keep &= ((position[:, 0] + reach > x0) & (position[:, 0] - reach < x1)
             & (position[:, 1] + reach > y0) & (position[:, 1] - reach < y1)) | ~gs
    src, position, weight, slot = src[keep], position[keep], weight[keep], slot[keep]
    key = slot.astype(np.int64) * total + index[src]
    order = np.argsort(key, kind="stable")
    return src[order], position[order], weight[order], slot[order], key[order]


def same(view, pos, h, **kw):
    d = view.deposits(pos, h, **kw)
    want = reference_deposits(view, pos, h, **kw)
    got = (d.source, d.position, d.weight, d.slot, d.key)
    for name, a, b in zip(("source", "position", "weight", "slot", "key"), got, want):
        assert a.shape == b.shape and np.array_equal(a, b), name
        assert a.tobytes() == b.tobytes(), name          # signed zeros too
    return d


def particles(n, box, hmax, seed):
    rng = np.random.default_rng(seed)
    pos = rng.random((n, 3)) * box
    h = rng.uniform(0.01, hmax, n) * box
    return pos, h


@pytest.mark.parametrize("matrix", MATRICES)
def test_bit_for_bit_the_numpy_deposits_for_every_lattice(matrix):
    view = make_view(10.0, matrix=matrix)
    pos, h = particles(3000, 10.0, 0.08, seed=5)
    pos = view.apply(pos)
    pos[:20] = 0.0                                   # on the corner
    pos[20:40, 2] = 0.0                              # on faces
    pos[40:60, 0] = np.nextafter(view.remap.sides[0], 0)
    h[60], h[61], h[62] = np.nan, 0.0, -1.0          # bad: kept whole, no images
    d = same(view, pos, h)
    assert d.images > 100 and len(d.source) > len(pos)


@pytest.mark.parametrize("kernel", ["cubic", "quintic", "wendland6"])
def test_bit_for_bit_with_each_kernel_and_a_region(kernel):
    view = make_view(20.0, matrix="3,1,0;2,1,0;0,2,1",
                     region=Region(center=(10.0, 10.0, 10.0), size=(20.0, 10.0, 1.5)))
    pos, h = particles(2000, 20.0, 0.05, seed=6)
    same(view, view.apply(pos), h, kernel=kernel)


def test_bit_for_bit_for_split_and_unordered_indices():
    view = make_view(20.0, matrix="3,-5,2;7,-6,3;7,1,1")
    pos, h = particles(1500, 20.0, 0.05, seed=7)
    pos = view.apply(pos)
    same(view, pos[500:], h[500:], index=np.arange(500, 1500), total=1500)       # key order
    rng = np.random.default_rng(8)
    same(view, pos, h, index=rng.permutation(1500), total=1500)                # particle order
    same(view, pos[:0], h[:0])                                                  # none


def test_bit_for_bit_without_periodicity():
    view = make_view(0.0, periodic=False, region=Region(center=(0.5, 0.5, 0.5), size=(1, 1, 0.2)))
    pos, h = particles(1000, 1.0, 0.1, seed=9)
    same(view, view.apply(pos), h)


def test_absurd_smoothing_lengths_are_refused_naming_the_particle():
    view = make_view(10.0, matrix="3,-5,2;7,-6,3;7,1,1")
    pos, h = particles(50, 10.0, 0.01, seed=10)
    h[17] = 1e6
    with pytest.raises(InputError) as err:
        view.deposits(view.apply(pos), h)
    assert "SmoothingLength[17]" in str(err.value) and "wrong units" in str(err.value)
