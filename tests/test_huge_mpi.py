"""Huge mode's MPI plumbing: partitions, destinations, the particle exchange (pipeline.huge.decompose)
and the collective error check (pipeline.huge.driver), the last two under a real ``mpiexec -n 4``.

Run as a script under mpiexec (``python tests/test_huge_mpi.py exchange``) this file is also the
MPI worker of the tests below, so what runs on the ranks sits beside what checks it.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve()
ROOT = HERE.parent.parent
MPIEXEC = ROOT / ".venv" / "bin" / "mpiexec"


def mpiexec():
    exe = str(MPIEXEC) if MPIEXEC.exists() else shutil.which("mpiexec")
    if exe is None:
        pytest.skip("mpiexec is not installed (pip install mpich into the venv)")
    return exe


def run_mpi(n, *args, timeout=120):
    return subprocess.run([mpiexec(), "-n", str(n), sys.executable, str(HERE), *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


# ---------------------------------------------------------------- serial pieces

def test_partition_is_optimal_and_contiguous():
    from pipeline.huge.decompose import partition
    rng = np.random.default_rng(3)
    for _ in range(50):
        costs = rng.integers(0, 100, size=rng.integers(1, 14))
        for parts in (1, 2, 3, 4):
            b = partition(costs, parts)
            assert b[0] == 0 and b[-1] == len(costs) and len(b) == parts + 1
            assert all(x <= y for x, y in zip(b, b[1:]))
            if len(costs) >= parts:
                assert all(x < y for x, y in zip(b, b[1:])), "every run gets a block"
            worst = max(int(costs[x:y].sum()) for x, y in zip(b, b[1:]))
            # brute force over all contiguous splits with non-empty runs
            best = _brute_bottleneck(list(costs), parts)
            assert worst == best


def _brute_bottleneck(costs, parts):
    import itertools
    n = len(costs)
    if n < parts:
        return max(costs)
    best = None
    for cut in itertools.combinations(range(1, n), parts - 1):
        b = (0, *cut, n)
        worst = max(sum(costs[x:y]) for x, y in zip(b, b[1:]))
        best = worst if best is None else min(best, worst)
    return best


def test_destinations_follow_the_open_interval_rule():
    from pipeline.huge.decompose import destinations
    stripes = [0, 10, 20, 20, 30]            # rank 2's stripe is empty
    ranges = list(zip(stripes, stripes[1:]))
    lo = np.array([-5.0, 0.5, 9.9, 10.0, 25.0, -3.0, 40.0, 19.5, 30.0])
    hi = np.array([-4.0, 1.5, 10.1, 15.0, 26.0, 97.0, 42.0, 20.0, 31.0])
    first, last = destinations(lo, hi, ranges)
    touched = [list(range(f, l + 1)) for f, l in zip(first, last)]
    # a span touching rows up to exactly 10.0 does not reach row 10; one starting at 10.0 does
    assert touched == [[], [0], [0, 1], [1], [3], [0, 1, 2, 3], [], [1], []]
    for k in range(len(lo)):  # the rule, pixel row by pixel row
        for r in range(4):
            j0, j1 = stripes[r], stripes[r + 1]
            hit = j1 > j0 and lo[k] < j1 and hi[k] > j0
            assert hit == (r in touched[k]) or (j0 == j1), (k, r)


def test_destinations_of_overlapping_ranges_and_counts():
    from pipeline.huge.decompose import coverage_counts, destinations
    ranges = [(0, 12), (8, 22), (18, 30)]      # stripes of 10 rows with 2-row halos
    lo = np.array([0.0, 9.0, 11.5, 21.9, 25.0, 40.0])
    hi = lo + 0.5
    first, last = destinations(lo, hi, ranges)
    expect = [[r for r, (s, e) in enumerate(ranges) if lo[k] < e and hi[k] > s]
              for k in range(len(lo))]
    assert [list(range(f, l + 1)) for f, l in zip(first, last)] == expect
    assert list(coverage_counts(first, last, 3)) == [sum(r in x for x in expect) for r in range(3)]


def test_block_histogram_counts_each_touched_block():
    from pipeline.huge.decompose import coverage_counts, touched_blocks
    lo = np.array([-1.0, 3.0, 9.99, 20.0, 35.0])
    hi = np.array([0.5, 12.0, 10.0, 20.5, 50.0])
    b0, b1 = touched_blocks(lo, hi, 10, 3)
    assert list(zip(b0, b1)) == [(0, 0), (0, 1), (0, 0), (2, 2), (3, 2)]
    assert list(coverage_counts(b0, b1, 3)) == [3, 1, 1]


def test_imbalance():
    from pipeline.huge.decompose import imbalance
    assert imbalance([10, 10, 10]) == 1.0
    assert imbalance([30, 10, 20]) == pytest.approx(1.5)
    assert imbalance([0, 0]) == 1.0


# ---------------------------------------------------------------- under mpiexec

@pytest.mark.mpi
@pytest.mark.parametrize("n", [1, 2, 4])
def test_exchange_delivers_exactly_the_touching_particles_in_global_order(n, tmp_path):
    out = tmp_path / "out.json"
    res = run_mpi(n, "exchange", str(out))
    assert res.returncode == 0, res.stderr
    got = json.loads(out.read_text())
    assert got["ok"] is True, got


@pytest.mark.mpi
def test_a_failing_rank_stops_every_rank_with_its_message():
    res = run_mpi(4, "fail", timeout=60)
    assert res.returncode != 0
    # every rank raised the failing rank's error, so all four report it
    assert res.stdout.count("rank 2, stage read: file_2: bad particle 17") == 4, res.stdout


@pytest.mark.mpi
def test_a_rank_that_dies_does_not_leave_the_others_waiting():
    """A rank killed outright (no Python error to share) while the others wait in a collective:
    the MPI launcher ends the job, non-zero, instead of hanging."""
    res = run_mpi(3, "die", timeout=60)
    assert res.returncode != 0
    assert "survived" not in res.stdout


# ---------------------------------------------------------------- the MPI worker

def _worker_exchange(out):
    from mpi4py import MPI
    from pipeline.huge.decompose import destinations, exchange, row_span
    comm = MPI.COMM_WORLD
    rng = np.random.default_rng(11)
    total = 5000
    y = rng.uniform(-20, 120, total)
    h = rng.lognormal(0, 1.5, total)
    # rank r holds an arbitrary, interleaved subset of the particles (like files read out of order)
    owner = rng.integers(0, comm.size, total)
    mine = np.flatnonzero(owner == comm.rank)
    dtype = np.dtype([("index", np.int64), ("y", np.float64), ("h", np.float32)])
    rec = np.empty(len(mine), dtype)
    rec["index"], rec["y"], rec["h"] = mine, y[mine], h[mine]
    stripes = [(k * 100) // comm.size for k in range(comm.size + 1)]
    lo, hi = row_span(rec["y"], rec["h"], 0.0, 1.0)
    first, last = destinations(lo, hi, list(zip(stripes, stripes[1:])))
    got = exchange(comm, rec, first, last)
    j0, j1 = stripes[comm.rank], stripes[comm.rank + 1]
    glo, ghi = row_span(y, h.astype(np.float32), 0.0, 1.0)
    expect = np.flatnonzero((glo < j1) & (ghi > j0))
    ok = (np.array_equal(got["index"], expect) and np.array_equal(got["y"], y[expect])
          and np.array_equal(got["h"], h[expect].astype(np.float32)))
    oks = comm.gather(bool(ok))
    if comm.rank == 0:
        Path(out).write_text(json.dumps({"ok": all(oks)}))


def _worker_fail():
    from mpi4py import MPI
    from pipeline.errors import InputError
    from pipeline.huge.driver import RankFailed, Stages
    comm = MPI.COMM_WORLD
    stages = Stages(comm)
    try:
        with stages("read"):
            if comm.rank == 2:
                raise InputError("bad particle 17", where="file_2")
        with stages("remap"):
            pass
    except RankFailed as err:
        print(err, flush=True)
        sys.exit(2)


def _worker_die():
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    if comm.rank == 1:
        os._exit(9)
    comm.allgather(comm.rank)
    print("survived", flush=True)


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    if sys.argv[1] == "exchange":
        _worker_exchange(sys.argv[2])
    elif sys.argv[1] == "fail":
        _worker_fail()
    elif sys.argv[1] == "die":
        _worker_die()
