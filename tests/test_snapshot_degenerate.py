"""Deriving SmoothingLength and Density on degenerate positions (issue 16, item 5): a clear
InputError naming the particle, or the right answer, in bounded time (no quadratic stall)."""
from __future__ import annotations

import time

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.snapshot import derived
from test_snapshot_derived import brute_neighbour_number as neighbour_number

FAST = 5.0   # s of wall time for a few thousand particles (each case took 30 s before)


def lattice(side, per_point, box=1.0):
    g = (np.arange(side) + 0.25) * box / side
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    return np.repeat(pts, per_point, axis=0)


def timed(fn, *args, **kw):
    start = time.perf_counter()
    try:
        return fn(*args, **kw), time.perf_counter() - start
    except InputError as err:
        return err, time.perf_counter() - start


@pytest.mark.parametrize("box", [1.0, None])
def test_piled_particles_are_refused_fast(box):
    x = lattice(2, 500)                                   # 4000 particles on 8 points
    err, took = timed(derived.smoothing_length, x, np.ones(len(x)), box)
    assert isinstance(err, InputError) and took < FAST
    assert err.where == "Coordinates[0]" and "500 particles share this position" in str(err)
    # unequal masses: a light particle on a heavy one has no h (its weights reach N_ngb at once)
    y = np.random.default_rng(1).random((3000, 3))
    y[7] = y[2900]
    m = np.ones(len(y))
    m[2900] = 10.0
    err, took = timed(derived.smoothing_length, y, m, 1.0)
    assert isinstance(err, InputError) and err.where == "Coordinates[7]" and took < FAST


def test_a_few_particles_on_one_point_get_the_right_h():
    """Three per point keep their own weight (32) below N_ngb = 33: h is defined and found."""
    x = lattice(6, 3)
    m = np.ones(len(x))
    h, took = timed(derived.smoothing_length, x, m, 1.0)
    assert not isinstance(h, InputError) and took < FAST
    assert np.all(h > 0) and np.ptp(h) < 1e-9 * h[0]
    assert neighbour_number(x, m, h, [0, 5, len(x) - 1], 1.0) == pytest.approx(derived.N_NGB, rel=1e-6)
    # and the density of a pile sums its members (the tree holds one point per position)
    rho, took = timed(derived.density, lattice(2, 500), np.ones(4000), np.full(4000, 0.3), 1.0)
    assert took < FAST and np.allclose(rho, 500 * 8 / np.pi / 0.3 ** 3, rtol=1e-12)


@pytest.mark.parametrize("box", [1e-300, 5e-324, 1e300, -1.0, np.nan, np.inf])
def test_degenerate_boxes_are_refused(box):
    x = np.random.default_rng(0).random((4000, 3)) * (abs(box) if np.isfinite(box) and box > 0 else 1)
    for fn, args in ((derived.smoothing_length, (x, 1.0, box)),
                     (derived.density, (x, 1.0, np.full(len(x), 0.1), box))):
        err, took = timed(fn, *args)
        assert isinstance(err, InputError) and err.where == "BoxSize" and took < FAST


@pytest.mark.parametrize("span", [1e-300, 1e200])
def test_open_positions_of_degenerate_span_are_refused(span):
    x = np.random.default_rng(0).random((2000, 3)) * span
    err, took = timed(derived.smoothing_length, x, 1.0, None)
    assert isinstance(err, InputError) and err.where == "Coordinates" and took < FAST


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_coordinates_and_masses_are_named(bad):
    x = np.random.default_rng(0).random((500, 3))
    x[17, 1] = bad
    for fn, args in ((derived.smoothing_length, (x, 1.0, 1.0)),
                     (derived.density, (x, 1.0, np.full(500, 0.2), 1.0))):
        err, _ = timed(fn, *args)
        assert isinstance(err, InputError) and err.where == "Coordinates[17]"
    m = np.ones(500)
    m[3] = bad
    err, _ = timed(derived.smoothing_length, np.random.default_rng(0).random((500, 3)), m, 1.0)
    assert isinstance(err, InputError) and err.where == "Masses[3]"


def test_an_isolated_particle_gets_its_h_beyond_every_neighbour():
    """Far from a clump (open boundaries) the root lies beyond the farthest particle."""
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(0, 1, (3000, 3)), [[1e4, 0, 0]]])
    m = np.ones(len(x))
    h, took = timed(derived.smoothing_length, x, m, None)
    assert not isinstance(h, InputError) and took < FAST
    assert h[-1] > 1e4 - 10
    assert neighbour_number(x, m, h, [0, len(x) - 1], None) == pytest.approx(derived.N_NGB, rel=1e-6)


def test_too_few_particles_within_half_a_periodic_box():
    x = lattice(2, 3)                                     # 24 particles, 3 per point
    err, _ = timed(derived.smoothing_length, x, 1.0, 1.0)
    assert isinstance(err, InputError) and "within half the box" in str(err)


def test_smoothing_lengths_that_span_the_box_are_refused_in_bounded_time():
    x = np.random.default_rng(4).random((3000, 3))
    h = np.full(len(x), 0.05)
    h[11] = 0.6                                           # beyond half the periodic box
    err, _ = timed(derived.density, x, 1.0, h, 1.0)
    assert isinstance(err, InputError) and err.where == "SmoothingLength[11]"
    h[11] = np.inf
    err, _ = timed(derived.density, x, 1.0, h, None)
    assert isinstance(err, InputError) and err.where == "SmoothingLength[11]"
    # open boundaries: an h holding every particle, for all of them, is an O(n²) sum: refused
    err, took = timed(derived.density, x, 1.0, np.full(len(x), 10.0), None)
    assert isinstance(err, InputError) and "neighbours" in str(err) and took < 4 * FAST
