"""Fuzz: SmoothingLength and Density derived from degenerate particle sets (issue 16 item 5).

Seeded mutants of a particle set: piles of coincident particles, lattices, tiny, denormal, huge,
negative or non-finite boxes and spans, non-finite coordinates, odd masses and smoothing
lengths. Each call returns finite positive values or raises InputError, within a time bound."""
from __future__ import annotations

import time

import numpy as np
import pytest

from conftest import fuzz_tries
from pipeline.errors import InputError
from pipeline.snapshot import derived

pytestmark = pytest.mark.fuzz
BOUND = 10.0   # s of wall time per call (n <= 2000)
ODD = [0.0, -1.0, np.nan, np.inf, -np.inf, 5e-324, 1e-300, 1e300, 1e-30, 1e30]


def mutant(rng):
    n = int(rng.integers(1, 2000))
    kind = rng.integers(4)
    if kind == 0:                                          # uniform
        x = rng.random((n, 3))
    elif kind == 1:                                        # piles on a few points
        points = rng.random((int(rng.integers(1, 9)), 3))
        x = points[rng.integers(len(points), size=n)]
    elif kind == 2:                                        # a lattice, some points doubled
        side = int(rng.integers(1, 13))
        g = (np.arange(side) + 0.5) / side
        x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        x = x[rng.integers(len(x), size=n)]
    else:                                                  # a clump and outliers
        x = rng.normal(0.5, 10.0 ** rng.uniform(-6, -1), (n, 3))
        x[: max(1, n // 100)] = rng.random((max(1, n // 100), 3))
    scale = 10.0 ** rng.uniform(-320, 307) if rng.random() < 0.2 else 1.0
    x = x * scale
    box = rng.choice([None, 0.0, scale, scale, scale, rng.choice(ODD)])
    if rng.random() < 0.15:
        x[rng.integers(n), rng.integers(3)] = rng.choice([np.nan, np.inf, -np.inf])
    mass = np.ones(n) if rng.random() < 0.5 else rng.uniform(0.5, 2.0, n)
    if rng.random() < 0.15:
        mass[rng.integers(n)] = rng.choice(ODD)
    h = np.full(n, 0.1 * scale) * rng.uniform(0.5, 2.0, n)
    if rng.random() < 0.3:
        with np.errstate(over="ignore", invalid="ignore"):
            h[rng.integers(n, size=int(rng.integers(1, n + 1)))] = rng.choice(ODD) * scale
    return x, mass, (None if box is None else float(box)), h


SLOWEST = [0.0]


def check(fn, *args):
    start = time.perf_counter()
    try:
        out = fn(*args)
    except InputError:
        out = None
    took = time.perf_counter() - start
    SLOWEST[0] = max(SLOWEST[0], took)
    assert took < BOUND, (fn.__name__, took)
    if out is not None:
        assert out.shape == (len(args[0]),) and np.all(np.isfinite(out)) and np.all(out > 0), fn.__name__
    return out


def test_fuzz_derived_smoothing_length_and_density():
    rng = np.random.default_rng(20261217)
    outcomes = {"smoothing_length": [0, 0], "density": [0, 0]}
    for _ in range(fuzz_tries(40)):
        x, mass, box, h = mutant(rng)
        got = check(derived.smoothing_length, x, mass, box)
        outcomes["smoothing_length"][got is None] += 1
        got = check(derived.density, x, mass, h, box)
        outcomes["density"][got is None] += 1
    # both outcomes occur: the mutants reach the refusals and the answers
    print(f"fuzz derived (answered, refused): {outcomes}; slowest call {SLOWEST[0]:.2f} s")
    assert all(ok and refused for ok, refused in outcomes.values()), outcomes
