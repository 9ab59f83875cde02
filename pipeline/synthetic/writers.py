"""Writing the sequence: snapshots spaced uniformly in scale factor, each written as real GADGET
or HDF5 files through ``pipeline.snapshot.write``, in parallel worker processes.

Each worker process builds and writes whole snapshots; the time-independent pieces are computed
once before the workers fork (``_prepare``), so the result does not depend on the number of
workers (byte for byte). Memory ≈ 0.4 kB per particle per worker process.
"""
from __future__ import annotations

import math
import os
import time as _time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from ..constants import SPECIES_NAME
from ..errors import InputError
from .cosmology import Cosmology
from .model import Universe
from .needs import FORMATS, file_needs
from .physics import Physics


def snapshot_path(out_dir, index, format="gadget2", nfiles=1) -> Path:
    """The path ``pipeline.snapshot.open`` takes for snapshot ``index`` of the sequence."""
    stem = Path(out_dir) / f"snap_{index:03d}"
    return stem.with_name(stem.name + ".hdf5") if format == "hdf5" else stem


# What the forked workers share (set by ``universe`` before the pool starts, cleared after).
_WORKER: dict = {}


def _write_one(job):
    from .. import snapshot as snapio
    index, a = job
    uni, needs, out_dir, fmt, nfiles, options = (
        _WORKER[k] for k in ("universe", "needs", "out", "format", "nfiles", "options"))
    particles, header = uni.snapshot(a, needs)
    path = snapshot_path(out_dir, index, fmt, nfiles)
    snapio.write(path, particles, header, format=fmt, nfiles=nfiles,
                 ids64=uni.id_dtype == np.uint64, **options)
    return index, path, {p: len(b["ParticleIDs"]) for p, b in particles.items()}


def universe(out_dir, needs, n=32, snapshots=8, box=25000.0, seed=1, format="gadget2", nfiles=1,
             z_start=3.0, z_end=0.0, workers=None, cosmology: Cosmology | None = None,
             physics: Physics | None = None, progress=None, byteorder="<",
             hdf5_layout="gadget3") -> list[Path]:
    """Write the seeded sequence ``out_dir/snap_000 …`` and return the paths to open.

    ``needs`` = {ptype or name: [HDF5-convention fields]}; only those (plus Coordinates,
    ParticleIDs, Masses) are generated and written. ``n``³ particles per type, ``box`` the
    comoving side [kpc/h]. Snapshots are spaced uniformly in scale factor from z_start to z_end.
    ``workers`` processes (default: 2 or the CPU count if less) build and write snapshots in
    parallel; results do not depend on it. ``progress`` is called with one line per snapshot
    written. ``byteorder`` ("<" or ">", GADGET formats) and ``hdf5_layout`` ("gadget3" or
    "gadget4") go to ``pipeline.snapshot.write``."""
    _check_args(n=n, snapshots=snapshots, box=box, format=format, nfiles=nfiles,
                z_start=z_start, z_end=z_end)
    if byteorder not in ("<", ">"):
        raise InputError("must be '<' or '>'", where="byteorder", value=byteorder)
    if hdf5_layout not in ("gadget3", "gadget4"):
        raise InputError("must be 'gadget3' or 'gadget4'", where="hdf5_layout", value=hdf5_layout)
    needs = file_needs(needs, format)
    uni = Universe(n=n, box=box, seed=seed, cosmology=cosmology, physics=physics)
    times = uni.times(snapshots, z_start, z_end)
    _prepare(uni, needs)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    options = {"hdf5_layout": hdf5_layout} if format == "hdf5" else {"byteorder": byteorder}
    _WORKER.update(universe=uni, needs=needs, out=Path(out_dir), format=format, nfiles=nfiles,
                   options=options)
    workers = workers or min(2, os.cpu_count() or 1)
    jobs = list(enumerate(times))
    paths: list[Path] = [None] * len(jobs)
    start = _time.perf_counter()
    try:
        if workers > 1 and len(jobs) > 1:
            import multiprocessing
            ctx = multiprocessing.get_context("fork")
            with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
                results = pool.map(_write_one, jobs, chunksize=max(1, len(jobs) // (4 * workers)))
                for result in results:
                    paths[result[0]] = _report(result, times, start, progress)
        else:
            for job in jobs:
                paths[job[0]] = _report(_write_one(job), times, start, progress)
    finally:
        _WORKER.clear()
    return paths


def _prepare(uni: Universe, needs):
    """Compute the shared time-independent pieces once, before the worker processes fork."""
    if 0 in needs or 4 in needs or 5 in needs:
        uni.piece("q_gas")
    if 0 in needs or 4 in needs:
        uni.piece("a_star")
    if 0 in needs or 5 in needs:
        uni.piece("a_bh")
    if 1 in needs:
        uni.piece("q_dm")


def _report(result, times, start, progress):
    index, path, counts = result
    if progress:
        what = ", ".join(f"{SPECIES_NAME[p]} {c}" for p, c in counts.items())
        progress(f"[{index + 1}/{len(times)}] {path.name}  a={times[index]:.4f} "
                 f"z={1 / times[index] - 1:.3f}  {what}  ({_time.perf_counter() - start:.1f} s)")
    return path


def _check_args(n, snapshots, box, format, nfiles, z_start, z_end):
    if not (isinstance(n, (int, np.integer)) and n >= 2):
        raise InputError("n (particles per side) must be an integer >= 2", where="n", value=n)
    if not (isinstance(snapshots, (int, np.integer)) and snapshots >= 1):
        raise InputError("must be an integer >= 1", where="snapshots", value=snapshots)
    if not (math.isfinite(box) and box > 0):
        raise InputError("must be > 0 (kpc/h)", where="box", value=box)
    if format not in FORMATS:
        raise InputError(f"unknown format; one of {FORMATS}", where="format", value=format)
    if not (isinstance(nfiles, (int, np.integer)) and 1 <= nfiles <= n**3):
        raise InputError("must be an integer in [1, n³]", where="nfiles", value=nfiles)
    if not (z_end >= 0 and z_start >= z_end and math.isfinite(z_start)):
        raise InputError("need z_start >= z_end >= 0", where="z_start/z_end", value=(z_start, z_end))
    if snapshots > 1 and z_start == z_end:
        raise InputError("several snapshots need z_start > z_end", where="z_start/z_end",
                         value=(z_start, z_end))
