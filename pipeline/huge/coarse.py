"""The end of a huge still: rank 0's coarse levels from every rank's level-K rows, then the
publication of the pyramid.

Level K (the first level no rank writes itself, 1/4^K of the pixels) of each stripe is sent to
rank 0 (``StripePyramid.coarse``), which feeds the rows of all ranks in order into an ordinary
``DeepZoomWriter`` of the level-K image: its levels are exactly the coarse levels of the full
pyramid (level sizes are ceil(W/2^(N−k)) either way), which rank 0 moves into place.

All ranks write into one temporary tile folder (on a file system every rank sees); rank 0 renames
it to ``NAME_files`` and writes the ``.dzi`` descriptor last, as ``pipeline pyramid`` does.
"""
from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np

from ..atomic import temp_dir, write_marker, write_text
from ..pyramid import DeepZoomWriter, descriptor, files_dir, level_size, max_level

BLOCK_BYTES = 64 << 20   # level-K rows travel to rank 0 in blocks of about this size


class CoarsePyramid:
    """Rank 0's part: the levels 0 … N−K of the full pyramid from the level-K rows of all ranks.

    ``write_rows`` takes level-K rows top to bottom (rank 0's, then rank 1's, ...); ``close``
    moves the finished levels into the shared tile folder.
    """

    def __init__(self, tiles_dir, width: int, height: int, local_levels: int, tile_size: int,
                 overlap: int, format: str, quality: int, threads: int | None = None):
        self.tiles_dir = Path(tiles_dir)
        n = max_level(width, height)
        self.top = n - local_levels
        w, h = level_size(width, height, self.top)
        self.writer = DeepZoomWriter(self.tiles_dir / "coarse.dzi", w, h, tile_size, overlap,
                                     format, quality, threads)
        if self.writer.max_level != self.top:  # level sizes of the level-K image = full pyramid's
            raise AssertionError(f"coarse pyramid has {self.writer.max_level} levels, want {self.top}")

    def write_rows(self, rows) -> None:
        self.writer.write_rows(rows)

    def close(self) -> int:
        self.writer.close()
        coarse = files_dir(self.tiles_dir / "coarse.dzi")
        for level in range(self.top + 1):
            os.replace(coarse / str(level), self.tiles_dir / str(level))
        shutil.rmtree(coarse)
        (self.tiles_dir / "coarse.dzi").unlink()
        return self.writer.tiles_written

    def abort(self) -> None:
        self.writer.abort()


def publish(tiles_tmp, dzi_path, width: int, height: int, tile_size: int, overlap: int,
            format: str) -> None:
    """Rename the finished tile folder into place, then write the descriptor (last)."""
    target = files_dir(dzi_path)
    write_marker(tiles_tmp, checksums=True)     # the frame's checksum manifest (pipeline verify)
    if target.exists():
        shutil.rmtree(target)
    os.replace(tiles_tmp, target)
    write_text(dzi_path, descriptor(width, height, tile_size, overlap, format))


def make_tiles_dir(out) -> str:
    """The temporary tile folder beside ``NAME_files`` (rank 0 makes it, every rank writes)."""
    target = files_dir(out)
    target.parent.mkdir(parents=True, exist_ok=True)
    return str(temp_dir(target))      # the usual folder mode, a name sweep() knows


def _level_k_rows(shape, local_levels: int, a: int, b: int) -> tuple[int, int]:
    """(first, end) level-K rows of the stripe [a, b)."""
    ny, nx = shape
    _, height = level_size(nx, ny, max_level(nx, ny) - local_levels)
    return (a >> local_levels, min(height, -(-b // (1 << local_levels)))) if b > a else (0, 0)


def _block(shape, local_levels: int) -> tuple[int, int]:
    """(rows per block, width) of level K."""
    ny, nx = shape
    width, _ = level_size(nx, ny, max_level(nx, ny) - local_levels)
    return max(1, BLOCK_BYTES // (width * 3)), width


def _blocks_of(comm, r: int, stripes, shape, local_levels: int, pyr):
    """Rank 0: the level-K rows of rank r, block by block (its own, or received)."""
    first, end = _level_k_rows(shape, local_levels, stripes[r], stripes[r + 1])
    step, width = _block(shape, local_levels)
    for j in range(first, end, step):
        n = min(end, j + step) - j
        if r == 0:
            yield pyr.coarse[j - first:j - first + n]
        else:
            buf = np.empty((n, width, 3), np.uint8)
            comm.Recv(buf, source=r, tag=7)
            yield buf


def _send(comm, stripes, shape, local_levels: int, pyr) -> None:
    r = comm.rank
    first, end = _level_k_rows(shape, local_levels, stripes[r], stripes[r + 1])
    step, _ = _block(shape, local_levels)
    for j in range(first, end, step):
        n = min(end, j + step) - j
        comm.Send(np.ascontiguousarray(pyr.coarse[j - first:j - first + n]), dest=0, tag=7)


def coarse_levels(comm, stages, tiles_dir, shape, layout, stripes, pyr, threads=None) -> int:
    """Collective: every rank's level-K rows to rank 0, in rank order, into the coarse pyramid;
    the number of tiles rank 0 wrote (0 elsewhere). A failure anywhere stops every rank."""
    ny, nx = shape
    k = layout.local_levels
    t, c = time.perf_counter(), time.process_time()
    error, written = None, 0
    if comm.rank == 0:
        try:
            coarse = CoarsePyramid(tiles_dir, nx, ny, k, layout.tile_size, layout.overlap,
                                   layout.format, layout.quality, threads)
        except Exception as err:  # noqa: BLE001 -- reported collectively below
            coarse, error = None, f"{type(err).__name__}: {err}"
        for r in range(comm.size):
            for block in _blocks_of(comm, r, stripes, shape, k, pyr):
                if coarse is not None and error is None:
                    try:
                        coarse.write_rows(block)
                    except Exception as err:  # noqa: BLE001 -- keep receiving, then report
                        error = f"{type(err).__name__}: {err}"
        if coarse is not None:
            try:
                if error is None:
                    written = coarse.close()
                else:
                    coarse.abort()
            except Exception as err:  # noqa: BLE001
                error = f"{type(err).__name__}: {err}"
    else:
        _send(comm, stripes, shape, k, pyr)
    stages.add("coarse", time.perf_counter() - t, time.process_time() - c)
    stages.check("coarse", error)
    return written
