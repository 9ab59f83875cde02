"""One rank's stripe of a huge still: its rows rendered chunk by chunk (``pipeline.frame``, as
``pipeline render`` renders a whole frame) straight into the stripe's Deep Zoom tiles.

``Stripe`` holds the particles that touch the rank's rows and renders any chunk of them (the
limits pass rasterises with it too). ``StripePyramid`` is the stripe's part of the pyramid:

The full image (W × H) is cut into horizontal stripes, one per rank, at rows that are multiples of
``T·2^K`` (T the tile size, K the number of *local levels*). Then for the K finest levels
(full size and K−1 halvings) every stripe boundary is also a tile-row boundary and a 2 × 2 pair
boundary, so rank r writes exactly the tiles whose rows lie in its stripe, from its own pixels:

* ``StripePyramid`` takes the rank's rows top to bottom, starting ``E = O·2^K`` rows above its
  stripe and ending E rows below it (clipped to the image): those few extra rows, rendered
  bit-identically by the neighbouring ranks too, are the tile overlaps (O pixels at every local
  level), so no halo needs to be exchanged. Each local level is a ``pipeline.pyramid.LevelStream``
  restricted to the stripe's tile rows, and tiles are encoded by ``pipeline.pyramid.TileQueue``,
  so the bytes are those of the single-process pyramid.
* Level K (the first non-local one, 1/4^K of the pixels) is kept for the rank's stripe only and
  sent to rank 0, which feeds the rows of all ranks in order into an ordinary
  ``DeepZoomWriter`` of the level-K image (``pipeline.huge.coarse``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..progress import Progress
from ..pyramid import LevelStream, TileQueue, level_size, max_level


def auto_local_levels(height: int, tile_size: int, ranks: int, max_levels: int = 6,
                      blocks_per_rank: int = 4) -> int:
    """The largest K <= max_levels leaving at least ``blocks_per_rank`` alignment blocks of
    T·2^K rows per rank (freedom to balance); 0 (everything via rank 0) for small images."""
    if ranks <= 1:
        return 0
    k = 0
    while k < max_levels and height // (tile_size << (k + 1)) >= blocks_per_rank * ranks:
        k += 1
    return k


def alignment(tile_size: int, local_levels: int) -> int:
    """Stripe boundaries are multiples of this many rows."""
    return tile_size << local_levels if local_levels > 0 else 1


def halo(overlap: int, local_levels: int) -> int:
    """Rows rendered beyond each side of a stripe so every local tile has its overlap."""
    return overlap << local_levels if local_levels > 0 else 0


@dataclass(frozen=True)
class TileLayout:
    """The pyramid's tiles (``--tile-size``, ``--overlap``, ``--format``, ``--quality``) and
    ``local_levels`` K, the levels every rank writes itself."""
    tile_size: int
    overlap: int
    format: str
    quality: int
    local_levels: int

    @property
    def align(self) -> int:
        return alignment(self.tile_size, self.local_levels)

    @property
    def halo(self) -> int:
        return halo(self.overlap, self.local_levels)


class _Collector:
    """Level K of a stripe: keeps the rank's own rows [first_row, end_row), drops the halo."""

    def __init__(self, pyr: "StripePyramid", start: int):
        k = pyr.local_levels
        width, height = level_size(pyr.width, pyr.height, pyr.max_level - k)
        self.first_row = pyr.a >> k
        self.end_row = min(height, -(-pyr.b // (1 << k)))
        self.received = start
        self.rows = np.zeros((self.end_row - self.first_row, width, pyr.channels), np.uint8)

    def push(self, rows: np.ndarray) -> None:
        r0, r1 = self.received, self.received + rows.shape[0]
        self.received = r1
        lo, hi = max(r0, self.first_row), min(r1, self.end_row)
        if lo < hi:
            self.rows[lo - self.first_row:hi - self.first_row] = rows[lo - r0:hi - r0]


class StripePyramid:
    """The tiles of one rank's stripe [a, b) of a W × H image, at the K local levels.

    ``write_rows`` takes full-width uint8 rows, top to bottom, of global rows [s, e) with
    s = max(0, a − E), e = min(H, b + E), E = ``halo(overlap, K)``. ``finish()`` drains the tile
    encoder; ``coarse`` is then the rank's (rows, W_K, c) share of level K for rank 0.
    """

    def __init__(self, tiles_dir, width: int, height: int, a: int, b: int, local_levels: int,
                 tile_size: int = 254, overlap: int = 1, format: str = "png", quality: int = 90,
                 channels: int = 3, threads: int | None = None):
        self.tiles_dir = Path(tiles_dir)
        self.width, self.height, self.a, self.b = width, height, a, b
        self.local_levels, self.tile_size, self.overlap = local_levels, tile_size, overlap
        self.format, self.quality, self.channels = format, quality, channels
        self.max_level = max_level(width, height)
        e = halo(overlap, local_levels)
        self.start, self.end = max(0, a - e), min(height, b + e)
        self.received = self.start
        self._tiles = TileQueue(self.tiles_dir, format, quality, threads or 1)
        self.collector = _Collector(self, self.start >> local_levels)
        self.levels, down = [], self.collector.push
        for k in reversed(range(local_levels)):    # coarsest first: each level sends its rows down
            level = self._level(k, down)
            (self.tiles_dir / str(level.index)).mkdir(parents=True, exist_ok=True)
            self.levels.insert(0, level)
            down = level.push

    def _level(self, k: int, down) -> LevelStream:
        """Local level k (full size / 2^k): writes the tile rows holding the stripe's rows."""
        index = self.max_level - k
        width, height = level_size(self.width, self.height, index)
        T = self.tile_size
        first_row = self.a >> k                    # owned rows [first_row, end_row)
        end_row = min(height, -(-self.b // (1 << k)))
        return LevelStream(index, width, height, T, self.overlap, self._tiles.submit_row, down,
                           start=self.start >> k, tile_rows=(first_row // T, -(-end_row // T)))

    @property
    def tiles_written(self) -> int:
        return self._tiles.written

    def write_rows(self, rows: np.ndarray) -> None:
        rows = np.ascontiguousarray(rows, dtype=np.uint8)
        self.received += rows.shape[0]
        if self.received > self.end:
            raise ValueError(f"stripe rows beyond {self.end}")
        (self.levels[0] if self.levels else self.collector).push(rows)
        if self._tiles.queued() > 8 * self._tiles.threads:
            self._tiles.collect(block=True)

    def finish(self) -> None:
        if self.received != self.end:
            raise ValueError(f"stripe got rows up to {self.received}, expected {self.end}")
        for level in self.levels:
            level.finish(at_image_end=self.end == self.height)
        self._tiles.collect(block=True)
        self._tiles.shutdown()

    def abort(self) -> None:
        self._tiles.shutdown(cancel=True)

    @property
    def coarse(self) -> np.ndarray:
        return self.collector.rows




class Lap:
    """Charges the wall and CPU seconds (``time.process_time``: this rank's process) since the
    last lap to a stage: ``lap("colour")``; ``reset()`` starts a new lap without charging."""

    def __init__(self, stages):
        self.stages = stages
        self.reset()

    def reset(self) -> None:
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def __call__(self, stage: str) -> None:
        wall, cpu = time.perf_counter(), time.process_time()
        self.stages.add(stage, wall - self.wall, cpu - self.cpu)
        self.wall, self.cpu = wall, cpu


class Stripe:
    """Rows [a, b) of a frame (``pipeline.frame.Frame``) and the particle records that touch
    them or their halo (``decompose.exchange_records``: ``index, x, y, fields...``, global
    order); ``reach``: ``decompose.reach(scene)``. Each record's span of rows is found once
    (``decompose.spans``); a chunk of rows takes the records whose spans meet it."""

    def __init__(self, scene, frame, rows, particles: dict, reach: dict, accuracy="default",
                 threads: int = 1, chunk_mb: float = 2048.0):
        from .decompose import spans
        self.scene, self.frame, self.particles, self.reach = scene, frame, particles, reach
        self.a, self.b = rows
        self.accuracy, self.threads, self.chunk_mb = accuracy, threads, chunk_mb
        self.spans = {p: spans(rec, reach[p], frame)[:2] for p, rec in particles.items()}

    def row_bytes(self) -> int:
        """Memory of one row being rendered: the raster's float64 maps (mass and each mean)
        and its 8-bit RGB (the colour step's float rows are a fixed small block)."""
        maps = sum(1 + len(names) for names in self.scene.raster_quantities().values())
        return self.frame.shape[1] * (8 * max(1, maps) + 3)

    def chunks(self, j0: int, j1: int) -> list:
        """Rows [j0, j1) in chunks of about ``chunk_mb``."""
        step = max(1, int(self.chunk_mb * 2**20 // self.row_bytes()))
        return [(c, min(j1, c + step)) for c in range(j0, j1, step)]

    def subset(self, rows) -> dict:
        """ptype -> {field: array} of the particles that can touch rows [c0, c1), global order."""
        c0, c1 = rows
        out = {}
        for ptype, rec in self.particles.items():
            lo, hi = self.spans[ptype]
            sel = rec[(lo < c1) & (hi > c0)]
            fields = {"Coordinates": np.column_stack([sel["x"], sel["y"]])}
            for name in rec.dtype.names[3:]:
                fields[name] = np.ascontiguousarray(sel[name])
            out[ptype] = fields
        return out

    def raster(self, rows, stages, subset=None) -> dict:
        """``frame.raster_maps`` of rows [c0, c1) (timed as the ``raster`` stage)."""
        from ..frame import raster_maps
        lap = Lap(stages)
        maps = raster_maps(self.scene, subset if subset is not None else self.subset(rows),
                           self.frame.shape, self.frame.extent, self.accuracy, self.threads,
                           rows=rows, kernel=self.frame.kernel)
        lap("raster")
        return maps

    def render(self, stages, limits: dict, cache: dict, tiles_dir, layout: TileLayout,
               keep_rows: bool = False):
        """Render the stripe and its halo into its tiles: (``StripePyramid`` or None for an
        empty stripe, the stripe's own uint8 rows if ``keep_rows`` else None). ``cache``: maps
        by chunk from the limits pass, used (and dropped) instead of rasterising again.
        Each chunk's maps become 8-bit rows (``frame.colour_rows``, block by block, into one
        reused buffer) that go straight into the tiles."""
        from ..frame import colour_rows
        a, b = self.a, self.b
        ny, nx = self.frame.shape
        own_rows = [] if keep_rows else None
        if b <= a:
            return None, own_rows
        pyr = StripePyramid(tiles_dir, nx, ny, a, b, layout.local_levels, layout.tile_size,
                            layout.overlap, layout.format, layout.quality, channels=3,
                            threads=self.threads)
        s, e = pyr.start, pyr.end
        lap, buf = Lap(stages), None
        progress = Progress(f"huge stripe rows {s}-{e}", e - s, "rows", bar=True)
        try:
            for rows in self.chunks(s, a) + self.chunks(a, b) + self.chunks(b, e):
                progress.update(rows[1] - rows[0])
                lap.reset()
                subset = self.subset(rows)
                lap("select")
                maps = cache.pop(rows, None) or self.raster(rows, stages, subset)
                lap.reset()
                n = rows[1] - rows[0]
                if buf is None or buf.shape[0] < n:
                    buf = np.empty((n, nx, 3), np.uint8)
                pixels = colour_rows(self.scene, maps, limits, self.frame.geometry, subset,
                                     self.frame.extent, self.frame.shape, rows=rows,
                                     threads=self.threads, step=lap, bits=8, out=buf[:n])
                del maps, subset
                pyr.write_rows(pixels)
                if own_rows is not None:
                    lo, hi = max(rows[0], a), min(rows[1], b)
                    if lo < hi:
                        own_rows.append(pixels[lo - rows[0]:hi - rows[0]].copy())
                lap("tiles")
            lap.reset()
            pyr.finish()
            lap("tiles")
        except BaseException:
            pyr.abort()
            raise
        return pyr, own_rows
