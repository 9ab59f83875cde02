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

import math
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
    """Level K of a stripe: keeps the rank's own rows [first_row, end_row), drops the halo; of
    each column window (``StripePyramid.open_window``) its own columns."""

    def __init__(self, pyr: "StripePyramid", start: int):
        k = pyr.local_levels
        width, height = level_size(pyr.width, pyr.height, pyr.max_level - k)
        self.width = width
        self.first_row = pyr.a >> k
        self.end_row = min(height, -(-pyr.b // (1 << k)))
        self.received = start
        self.cols = (0, width, 0)          # own columns [c0, c1) of the rows pushed, from column c
        self.rows = np.zeros((self.end_row - self.first_row, width, pyr.channels), np.uint8)

    def window(self, start: int, ca: int, cb: int, cs: int) -> None:
        """The next pushes are level-K rows from ``start`` of columns from cs, of which
        [ca, cb) are kept (level-K columns)."""
        self.received = start
        self.cols = (ca, min(self.width, cb), cs)

    def push(self, rows: np.ndarray) -> None:
        r0, r1 = self.received, self.received + rows.shape[0]
        self.received = r1
        lo, hi = max(r0, self.first_row), min(r1, self.end_row)
        c0, c1, cs = self.cols
        if lo < hi:
            self.rows[lo - self.first_row:hi - self.first_row, c0:c1] = \
                rows[lo - r0:hi - r0, c0 - cs:c1 - cs]


class StripePyramid:
    """The tiles of one rank's stripe [a, b) of a W × H image, at the K local levels.

    ``write_rows`` takes full-width uint8 rows, top to bottom, of global rows [s, e) with
    s = max(0, a − E), e = min(H, b + E), E = ``halo(overlap, K)``. ``finish()`` drains the tile
    encoder; ``coarse`` is then the rank's (rows, W_K, c) share of level K for rank 0.

    Column windows (huge mode's chunks of rows × columns): with ``windows=True`` the stripe is
    written one window of columns [ca, cb) at a time (``open_window``: ca, cb multiples of
    ``alignment``, or cb = W), each its rows [s, e) of its columns [max(0, ca − E), min(W,
    cb + E)): the E halo columns are the tiles' overlaps, as the halo rows are between stripes,
    so each window writes exactly the tiles whose columns it owns, the same bytes.
    """

    def __init__(self, tiles_dir, width: int, height: int, a: int, b: int, local_levels: int,
                 tile_size: int = 254, overlap: int = 1, format: str = "png", quality: int = 90,
                 channels: int = 3, threads: int | None = None, windows: bool = False):
        self.tiles_dir = Path(tiles_dir)
        self.width, self.height, self.a, self.b = width, height, a, b
        self.local_levels, self.tile_size, self.overlap = local_levels, tile_size, overlap
        self.format, self.quality, self.channels = format, quality, channels
        self.max_level = max_level(width, height)
        self.halo = e = halo(overlap, local_levels)
        self.start, self.end = max(0, a - e), min(height, b + e)
        self.received = self.start
        self._tiles = TileQueue(self.tiles_dir, format, quality, threads or 1)
        self.collector = _Collector(self, self.start >> local_levels)
        for k in range(local_levels):
            (self.tiles_dir / str(self.max_level - k)).mkdir(parents=True, exist_ok=True)
        self.levels, self.window = None, None
        if not windows:
            self.open_window(0, width)

    def open_window(self, ca: int, cb: int) -> None:
        """Start the column window [ca, cb): the next ``write_rows`` are rows [start, end) of its
        columns ``self.columns``; the previous window must be closed."""
        if self.levels is not None:
            raise ValueError("a column window is open: close_window first")
        align = alignment(self.tile_size, self.local_levels)
        if not (0 <= ca < cb <= self.width and ca % align == 0
                and (cb % align == 0 or cb == self.width)):
            raise ValueError(f"column window [{ca}, {cb}) not aligned to {align} in {self.width}")
        e, K = self.halo, self.local_levels
        self.window = (ca, cb)
        self.columns = (max(0, ca - e), min(self.width, cb + e))
        self.received = self.start
        cs, ce = self.columns
        self.collector.window(self.start >> K, ca >> K, -(-cb // (1 << K)), cs >> K)
        self.levels, down = [], self.collector.push
        for k in reversed(range(K)):               # coarsest first: each level sends its rows down
            level = self._level(k, down)
            self.levels.insert(0, level)
            down = level.push

    def _level(self, k: int, down) -> LevelStream:
        """Local level k (full size / 2^k): writes the tile rows holding the stripe's rows and the
        tile columns holding the window's columns."""
        index = self.max_level - k
        width, height = level_size(self.width, self.height, index)
        T = self.tile_size
        first_row = self.a >> k                    # owned rows [first_row, end_row)
        end_row = min(height, -(-self.b // (1 << k)))
        (ca, cb), (cs, ce) = self.window, self.columns
        cols = tile_cols = None
        if (cs, ce) != (0, self.width):
            cols = (cs >> k, min(width, -(-ce // (1 << k))))
            tile_cols = ((ca >> k) // T, -(-min(width, -(-cb // (1 << k))) // T))
        return LevelStream(index, width, height, T, self.overlap, self._tiles.submit_row, down,
                           start=self.start >> k, tile_rows=(first_row // T, -(-end_row // T)),
                           cols=cols, tile_cols=tile_cols)

    def close_window(self) -> None:
        """All the window's rows are in: its levels' last rows go down."""
        if self.received != self.end:
            raise ValueError(f"stripe got rows up to {self.received}, expected {self.end}")
        for level in self.levels:
            level.finish(at_image_end=self.end == self.height)
        self.levels = None

    @property
    def tiles_written(self) -> int:
        return self._tiles.written

    def write_rows(self, rows: np.ndarray) -> None:
        rows = np.ascontiguousarray(rows, dtype=np.uint8)
        if self.levels is None:
            raise ValueError("no column window is open")
        if rows.shape[1] != self.columns[1] - self.columns[0]:
            raise ValueError(f"rows of {rows.shape[1]} columns for the window's {self.columns}")
        self.received += rows.shape[0]
        if self.received > self.end:
            raise ValueError(f"stripe rows beyond {self.end}")
        (self.levels[0] if self.levels else self.collector).push(rows)
        if self._tiles.queued() > 8 * self._tiles.threads:
            self._tiles.collect(block=True)

    def finish(self) -> None:
        if self.levels is not None:
            self.close_window()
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
    order); ``reach``: ``decompose.reach(scene)``. Each record's span of rows and of columns is
    found once (``decompose.spans``, ``column_spans``); a chunk of rows × columns takes the
    records whose spans meet it.

    Chunks (``windows``, ``chunks``): about ``chunk_mb`` of maps and 8-bit pixels each, as
    square as the pyramid's alignment allows (``layout``: column windows are multiples of its
    ``align``, with its ``halo`` columns each side), so a chunk's height no longer depends on
    the frame's width (issue 24 item 2); without ``layout``, or where such a chunk is as wide
    as the frame, whole rows."""

    def __init__(self, scene, frame, rows, particles: dict, reach: dict, accuracy="default",
                 threads: int = 1, chunk_mb: float = 2048.0, layout=None):
        from .decompose import column_spans, spans
        self.scene, self.frame, self.particles, self.reach = scene, frame, particles, reach
        self.a, self.b = rows
        self.accuracy, self.threads, self.chunk_mb = accuracy, threads, chunk_mb
        self.layout = layout
        self.spans = {p: spans(rec, reach[p], frame)[:2] for p, rec in particles.items()}
        self.cspans = {p: column_spans(rec, reach[p], frame) for p, rec in particles.items()}

    def pixel_bytes(self) -> int:
        """Memory of one pixel being rendered: the raster's float64 maps (mass and each mean)
        and its 8-bit RGB (the colour step's float rows are a fixed small block)."""
        maps = sum(1 + len(names) for names in self.scene.raster_quantities().values())
        return 8 * max(1, maps) + 3

    def row_bytes(self) -> int:
        """Memory of one whole row being rendered."""
        return self.frame.shape[1] * self.pixel_bytes()

    def windows(self) -> list:
        """The column windows [(ca, cb)] the stripe is rendered in, left to right: as wide as a
        square chunk of ``chunk_mb`` (rounded down to the layout's alignment, at least one
        alignment), the last one cut by the frame; [(0, nx)] when that is the whole width."""
        nx = self.frame.shape[1]
        side = math.isqrt(max(1, int(self.chunk_mb * 2**20 // self.pixel_bytes())))
        if self.layout is None or side >= nx:
            return [(0, nx)]
        align = self.layout.align
        width = max(align, side // align * align)
        return [(c, min(nx, c + width)) for c in range(0, nx, width)]

    def chunk_shape(self) -> tuple:
        """(rows, columns) of the first chunk (its held columns): the window a particle pays its
        raster set-up in (bench/huge_scaling.py)."""
        cols = self.held(self.windows()[0])
        return self.chunk_rows(cols), cols[1] - cols[0]

    def held(self, window) -> tuple:
        """The columns a window's chunks render: its own and the layout's halo each side."""
        ca, cb = window
        e = self.layout.halo if self.layout is not None else 0
        return max(0, ca - e), min(self.frame.shape[1], cb + e)

    def chunks(self, j0: int, j1: int, cols=None) -> list:
        """Rows [j0, j1) in chunks of about ``chunk_mb`` at the width of columns ``cols``
        (default: the whole frame)."""
        step = self.chunk_rows(cols)
        return [(c, min(j1, c + step)) for c in range(j0, j1, step)]

    def chunk_rows(self, cols=None) -> int:
        """Rows of a chunk of about ``chunk_mb`` at the width of columns ``cols``."""
        c0, c1 = cols or (0, self.frame.shape[1])
        return max(1, int(self.chunk_mb * 2**20 // ((c1 - c0) * self.pixel_bytes())))

    def subset(self, rows, cols=None) -> dict:
        """ptype -> {field: array} of the particles that can touch rows [r0, r1) (and columns
        ``cols``, default all), global order."""
        r0, r1 = rows
        out = {}
        for ptype, rec in self.particles.items():
            lo, hi = self.spans[ptype]
            keep = (lo < r1) & (hi > r0)
            if cols is not None and tuple(cols) != (0, self.frame.shape[1]):
                clo, chi = self.cspans[ptype]
                keep &= (clo < cols[1]) & (chi > cols[0])
            sel = rec[keep]
            fields = {"Coordinates": np.column_stack([sel["x"], sel["y"]])}
            for name in rec.dtype.names[3:]:
                fields[name] = np.ascontiguousarray(sel[name])
            out[ptype] = fields
        return out

    def raster(self, rows, stages, subset=None, cols=None) -> dict:
        """``frame.raster_maps`` of rows [r0, r1) x columns ``cols`` (default all; timed as the
        ``raster`` stage)."""
        from ..frame import raster_maps
        lap = Lap(stages)
        maps = raster_maps(self.scene, subset if subset is not None else self.subset(rows, cols),
                           self.frame.shape, self.frame.extent, self.accuracy, self.threads,
                           rows=rows, kernel=self.frame.kernel, cols=cols)
        lap("raster")
        return maps

    def render(self, stages, limits: dict, cache: dict, tiles_dir, layout: TileLayout,
               keep_rows: bool = False):
        """Render the stripe and its halo into its tiles: (``StripePyramid`` or None for an
        empty stripe, the stripe's own uint8 rows if ``keep_rows`` else None). ``cache``: maps
        by chunk (rows, held columns) from the limits pass, used (and dropped) instead of
        rasterising again. The stripe goes window by window of columns (``windows``), each
        window top to bottom in chunks of rows; each chunk's maps become 8-bit pixels
        (``frame.colour_rows``, block by block, into one reused buffer) that go straight into
        the window's tiles (``StripePyramid.open_window``)."""
        from ..frame import colour_rows
        a, b = self.a, self.b
        ny, nx = self.frame.shape
        own_rows = None
        if b <= a:
            return None, [] if keep_rows else None
        windows = self.windows()
        own = np.zeros((b - a, nx, 3), np.uint8) if keep_rows else None
        pyr = StripePyramid(tiles_dir, nx, ny, a, b, layout.local_levels, layout.tile_size,
                            layout.overlap, layout.format, layout.quality, channels=3,
                            threads=self.threads, windows=True)
        s, e = pyr.start, pyr.end
        lap, buf = Lap(stages), None
        progress = Progress(f"huge stripe rows {s}-{e}", (e - s) * len(windows), "rows", bar=True)
        try:
            for window in windows:
                cols = self.held(window)
                pyr.open_window(*window)
                w = cols[1] - cols[0]
                for rows in self.chunks(s, a, cols) + self.chunks(a, b, cols) \
                        + self.chunks(b, e, cols):
                    progress.update(rows[1] - rows[0])
                    lap.reset()
                    subset = self.subset(rows, cols)
                    lap("select")
                    maps = cache.pop((rows, cols), None) or self.raster(rows, stages, subset, cols)
                    lap.reset()
                    n = rows[1] - rows[0]
                    if buf is None or buf.size < n * w * 3:
                        buf = np.empty(n * w * 3, np.uint8)
                    pixels = colour_rows(self.scene, maps, limits, self.frame.geometry, subset,
                                         self.frame.extent, self.frame.shape, rows=rows,
                                         threads=self.threads, step=lap, bits=8,
                                         out=buf[:n * w * 3].reshape(n, w, 3), cols=cols)
                    del maps, subset
                    pyr.write_rows(pixels)
                    if own is not None:
                        lo, hi = max(rows[0], a), min(rows[1], b)
                        ca, cb = window
                        if lo < hi:
                            own[lo - a:hi - a, ca:cb] = \
                                pixels[lo - rows[0]:hi - rows[0], ca - cols[0]:cb - cols[0]]
                    lap("tiles")
                lap.reset()
                pyr.close_window()
                lap("tiles")
            pyr.finish()
            lap("tiles")
            own_rows = [own] if own is not None else None
        except BaseException:
            pyr.abort()
            raise
        return pyr, own_rows
