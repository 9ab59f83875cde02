"""Huge mode's decomposition: stripes of rows, one per rank, and the particle exchange.

Nothing here knows about colours or tiles; ``pipeline.huge.stripe`` renders on what it gives.

* ``reach`` / ``spans``: how far from its position a particle can touch pixels (its kernel's
  support h, or a drawn point's size), as a span of pixel rows.
* ``partition`` splits image rows into contiguous stripes, one per rank, either of equal height
  or balanced by the number of particles whose kernels touch each block of rows.
* ``exchange`` sends every particle record to each rank whose stripe its kernel touches
  (``MPI_Alltoallv``, counts first) and restores the global particle order on arrival.
* ``decompose`` / ``exchange_records``: the two collective steps of ``pipeline huge``, giving a
  ``Decomposition`` and the records this rank renders.

Rows are in pixel units of the full image plane (docs/conventions.md): a particle at image-plane
``y`` with support radius ``h`` covers the pixel-row interval ``(r - hr, r + hr)`` with
``r = (y - ymin)/dy``, ``hr = h/dy``; it touches the stripe ``[j0, j1)`` iff
``r - hr < j1`` and ``r + hr > j0``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def row_span(y, h, ymin: float, dy: float):
    """(lo, hi): the kernel of each particle spans pixel rows (lo, hi), open, in float64."""
    r = (np.asarray(y, dtype=np.float64) - ymin) / dy
    hr = np.asarray(h, dtype=np.float64) / dy
    return r - hr, r + hr


def touched_blocks(lo, hi, block: int, nblocks: int):
    """Per particle, the first and last block of ``block`` rows its span (lo, hi) touches.

    Returns int64 arrays ``(b0, b1)`` with ``b0 > b1`` for particles that touch no row of the
    image. Block b holds rows [b·block, (b+1)·block); the span touches it iff
    lo < (b+1)·block and hi > b·block.
    """
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    # first block with (b+1)*block > lo  -> b > lo/block - 1 -> b0 = floor(lo/block - 1) + 1
    b0 = np.floor(lo / block).astype(np.int64)
    # last block with b*block < hi -> b < hi/block -> b1 = ceil(hi/block) - 1
    b1 = np.ceil(hi / block).astype(np.int64) - 1
    b0 = np.maximum(b0, 0)
    b1 = np.minimum(b1, nblocks - 1)
    return b0, b1


def coverage_counts(first, last, n: int):
    """How many particles cover each of ``n`` slots, particle k covering ``first[k] .. last[k]``
    inclusive (none where first > last): particles per block, or records each rank receives."""
    ok = first <= last
    diff = np.zeros(n + 1, dtype=np.int64)
    np.add.at(diff, first[ok], 1)
    np.add.at(diff, last[ok] + 1, -1)
    return np.cumsum(diff[:-1])


def partition(costs, nparts: int) -> list[int]:
    """Split blocks 0..len(costs) into ``nparts`` contiguous runs minimising the largest sum.

    Returns block boundaries ``[0, b1, ..., len(costs)]`` (``nparts + 1`` of them). Every run
    gets at least one block when there are enough blocks; a run may be empty otherwise. Binary
    search on the bottleneck with a greedy fill: optimal for contiguous partitions.
    """
    costs = np.asarray(costs, dtype=np.int64)
    n = len(costs)
    if nparts <= 1 or n == 0:
        return [0] + [n] * max(nparts, 1)
    if n <= nparts:
        return [min(k, n) for k in range(nparts + 1)]
    prefix = np.concatenate([[0], np.cumsum(costs)])

    def cuts(limit):
        """Greedy: each run extends while its sum stays <= limit, leaving a block for every later
        run; returns the boundaries or None when nparts runs do not suffice."""
        bounds = [0]
        for k in range(nparts - 1):
            start = bounds[-1]
            # largest end with prefix[end] - prefix[start] <= limit, at least start+1
            end = int(np.searchsorted(prefix, prefix[start] + limit, side="right")) - 1
            end = max(end, start + 1)
            end = min(end, n - (nparts - 1 - k))  # leave one block for each remaining run
            bounds.append(end)
        bounds.append(n)
        if prefix[n] - prefix[bounds[-2]] > limit:
            return None
        return bounds

    lo, hi = int(costs.max()), int(prefix[n])
    while lo < hi:
        mid = (lo + hi) // 2
        if cuts(mid) is None:
            lo = mid + 1
        else:
            hi = mid
    return cuts(lo)


def equal_partition(nblocks: int, nparts: int) -> list[int]:
    """Block boundaries of ``nparts`` runs of (nearly) equal numbers of blocks."""
    return [(k * nblocks) // nparts for k in range(nparts + 1)]


def destinations(lo, hi, ranges):
    """Per particle, the first and last rank whose row range ``ranges[r] = (start, end)`` its
    span (lo, hi) touches (lo < end and hi > start); ``first > last`` where it touches none.
    Ranges must be sorted (starts and ends non-decreasing; neighbours may overlap, as stripes
    with halos do), so the ranks a span touches are contiguous. Empty ranges are skipped."""
    starts = np.array([s for s, _ in ranges], dtype=np.float64)
    ends = np.array([e for _, e in ranges], dtype=np.float64)
    nonempty = np.flatnonzero(ends > starts)
    s, e = starts[nonempty], ends[nonempty]
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    # first range with end > lo ; last range with start < hi
    first = np.searchsorted(e, lo, side="right")
    last = np.searchsorted(s, hi, side="left") - 1
    first_rank = np.where(first < len(nonempty), nonempty[np.minimum(first, len(nonempty) - 1)],
                          len(ranges))
    last_rank = np.where(last >= 0, nonempty[np.maximum(last, 0)], -1)
    return first_rank.astype(np.int64), last_rank.astype(np.int64)


def exchange(comm, records, first, last, order_key: str = "index"):
    """Send record k to every rank in ``first[k] .. last[k]``; return what this rank receives.

    ``records`` is a structured array (one record per particle, any fields); the received records
    are sorted by ``order_key`` (the global particle index carried along), so their order is the
    global particle order whatever the file-to-rank assignment was. Counts go first
    (``Alltoall``), then the records (``Alltoallv`` in units of whole records, so counts stay
    small integers even for billions of bytes).
    """
    from mpi4py import MPI

    size = comm.size
    first = np.asarray(first, dtype=np.int64)
    last = np.asarray(last, dtype=np.int64)
    copies = np.maximum(last - first + 1, 0)
    src = np.repeat(np.arange(len(records), dtype=np.int64), copies)
    starts = np.repeat(np.cumsum(copies) - copies, copies)
    dest = first[src] + (np.arange(len(src), dtype=np.int64) - starts)
    order = np.argsort(dest, kind="stable")
    sendbuf = records[src[order]]
    sendcounts = np.bincount(dest, minlength=size).astype(np.int64)
    recvcounts = np.empty(size, dtype=np.int64)
    comm.Alltoall(sendcounts, recvcounts)
    recvbuf = np.empty(int(recvcounts.sum()), dtype=records.dtype)
    rtype = MPI.BYTE.Create_contiguous(records.dtype.itemsize).Commit()
    try:
        sdispl = np.concatenate([[0], np.cumsum(sendcounts)[:-1]])
        rdispl = np.concatenate([[0], np.cumsum(recvcounts)[:-1]])
        comm.Alltoallv([sendbuf, (sendcounts, sdispl), rtype],
                       [recvbuf, (recvcounts, rdispl), rtype])
    finally:
        rtype.Free()
    del sendbuf
    return recvbuf[np.argsort(recvbuf[order_key], kind="stable")]


def imbalance(counts) -> float:
    """η = max / mean of the per-stripe particle counts (the paper's Table 2); 1 is perfect."""
    counts = np.asarray(counts, dtype=np.float64)
    mean = counts.mean() if len(counts) else 0.0
    return float(counts.max() / mean) if mean > 0 else 1.0


# ---------------------------------------------------------------------------------------------
# pipeline huge: which rows each particle touches, the stripes, the exchange


def reach(scene, accuracy="default") -> dict:
    """ptype -> (uses h, extra pixels, raster accuracy): a particle of the type can touch pixels
    up to pipeline.raster.reach(h) + extra pixels from its position (extra = 1 pixel of safety,
    plus point sizes; raster.reach: h, plus the coarse levels' reach for large kernels)."""
    from ..composite import point_reach
    out = {}
    for layer in scene.layers:
        uses_h, extra, _ = out.get(layer.species, (False, 1.0, accuracy))
        if layer.kind == "sph":
            uses_h = True
        else:
            extra = max(extra, point_reach(layer) + 1.0)
        out[layer.species] = (uses_h, extra, accuracy)
    return out


def _reach_px(rec: np.ndarray, type_reach, frame):
    """Each record's reach in pixels along x and y, and its (column, row) position."""
    from ..raster import reach as raster_reach
    uses_h, extra, accuracy = type_reach
    h = np.asarray(rec["SmoothingLength"], np.float64) if uses_h else 0.0
    x0, _, y0, _ = frame.extent
    more = raster_reach(h, frame.dx, frame.dy, accuracy) - h / min(frame.dx, frame.dy)
    reach_x = h / frame.dx + more + extra
    reach_y = h / frame.dy + more + extra
    return reach_x, reach_y, (rec["x"] - x0) / frame.dx, (rec["y"] - y0) / frame.dy


def spans(rec: np.ndarray, type_reach, frame):
    """(lo, hi) row spans of the records (``index, x, y, fields...`` in the cuboid frame, a
    ``pipeline.frame.Frame``), and the mask of those inside the image's columns."""
    reach_x, reach_y, c, r = _reach_px(rec, type_reach, frame)
    inside = (c + reach_x > 0) & (c - reach_x < frame.shape[1])
    return r - reach_y, r + reach_y, inside


def column_spans(rec: np.ndarray, type_reach, frame):
    """(lo, hi) column spans of the records, as ``spans`` gives their rows: a window of columns
    [c0, c1) takes the records with lo < c1 and hi > c0."""
    reach_x, _, c, _ = _reach_px(rec, type_reach, frame)
    return c - reach_x, c + reach_x


@dataclass(frozen=True)
class Decomposition:
    """The stripes: rank r owns rows [stripes[r], stripes[r+1]) and renders them plus ``halo``
    rows each side (the tiles' overlaps); ``spans``: ptype -> (lo, hi) of this rank's records
    before the exchange (inf/-inf for those outside the image); ``eta_equal``: η had the
    stripes been of equal height (the paper's comparison)."""
    stripes: list
    halo: int
    spans: dict
    eta_equal: float

    def rows(self, rank: int) -> tuple[int, int]:
        return self.stripes[rank], self.stripes[rank + 1]

    def ranges(self, stripes=None) -> list:
        """Each rank's render range: its stripe plus the halo rows."""
        stripes = self.stripes if stripes is None else stripes
        ny = stripes[-1]
        return _halo_ranges(stripes, self.halo, ny)


def _halo_ranges(stripes, halo: int, ny: int) -> list:
    return [(max(0, a - halo), min(ny, b + halo)) if b > a else (a, a)
            for a, b in zip(stripes, stripes[1:])]


def _eta_of(comm, record_spans: dict, ranges) -> float:
    """η of the particles each rank would receive with these render ranges (collective)."""
    from mpi4py import MPI
    counts = np.zeros(comm.size, np.int64)
    for lo, hi in record_spans.values():
        counts += coverage_counts(*destinations(lo, hi, ranges), comm.size)
    total = np.empty_like(counts)
    comm.Allreduce(counts, total, op=MPI.SUM)
    return imbalance(total)


def decompose(comm, stages, records: dict, type_reach: dict, frame, align: int, halo: int,
              balance: str) -> Decomposition:
    """Collective: the stripes, at multiples of ``align`` rows, balanced by ``balance``
    ("particles": particles touching each block of rows, summed over ranks; "equal")."""
    from mpi4py import MPI
    ny = frame.shape[0]
    nblocks = -(-ny // align)
    record_spans = {}
    with stages("exchange"):
        hist = np.zeros(nblocks, np.int64)
        for ptype, rec in records.items():
            lo, hi, inside = spans(rec, type_reach[ptype], frame)
            lo, hi = np.where(inside, lo, np.inf), np.where(inside, hi, -np.inf)
            record_spans[ptype] = (lo, hi)
            hist += coverage_counts(*touched_blocks(lo, hi, align, nblocks), nblocks)
    total = np.empty_like(hist)
    comm.Allreduce(hist, total, op=MPI.SUM)
    blocks = (partition(total, comm.size) if balance == "particles"
              else equal_partition(nblocks, comm.size))
    stripes = [min(ny, b * align) for b in blocks]
    equal = [min(ny, b * align) for b in equal_partition(nblocks, comm.size)]
    eta_equal = _eta_of(comm, record_spans, _halo_ranges(equal, halo, ny))
    return Decomposition(stripes, halo, record_spans, eta_equal)


def exchange_records(comm, records: dict, dec: Decomposition) -> dict:
    """Collective: ptype -> the records whose particles touch this rank's render range, in
    global order."""
    out = {}
    for ptype, rec in records.items():
        lo, hi = dec.spans[ptype]
        first, last = destinations(lo, hi, dec.ranges())
        out[ptype] = exchange(comm, rec, first, last)
    return out
