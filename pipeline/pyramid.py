"""Deep Zoom (DZI) tile pyramids built from horizontal stripes, and reading regions back.

A Deep Zoom pyramid of a W × H image (what OpenSeadragon opens) is a descriptor ``NAME.dzi``::

    <Image xmlns="http://schemas.microsoft.com/deepzoom/2008" TileSize="254" Overlap="1" Format="png">
      <Size Width="W" Height="H"/></Image>

and the tiles ``NAME_files/<level>/<col>_<row>.<fmt>``. Level N = ceil(log2(max(W, H))) is the
full image, level k is ceil(W / 2^(N-k)) × ceil(H / 2^(N-k)) and level 0 is 1 × 1 px. Tile
(col, row) of a level holds its pixels [col·T − O, (col+1)·T + O) × [row·T − O, (row+1)·T + O)
clipped to the level (T tile size, O overlap), so neighbouring tiles share 2·O pixels.

Level k is made from level k+1 by 2 × 2 means (a partial block on an odd edge averages the
pixels it has) in premultiplied colour: alpha is the mean alpha and colour is the alpha-weighted
mean colour, so transparent pixels do not darken their neighbours. RGB frames are opaque.

``DeepZoomWriter`` never holds the whole image: rows arrive top to bottom in full-width stripes of
any height, each level keeps only the rows of the tile row it is filling (T + 2·O rows, plus one
pending row for the next 2 × 2 step), so memory is O(W × T) for all levels together. A finished
tile row is encoded whole: PNG tiles by one core call per tile row (core/pyramid.c), JPEG tiles
(OpenImageIO) by a small thread pool while the next stripe is read.
"""
from __future__ import annotations

import concurrent.futures
import math
import os
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .atomic import naming, temp_dir, write_marker, write_text
from .errors import InputError
from .formats.png import PNG_GROUP_BYTES, png_bytes
from .formats.oiio import encode, image_size
from .formats.image import iter_stripes, read_image
from .progress import Progress

DZI_NS = "http://schemas.microsoft.com/deepzoom/2008"
FORMATS = ("png", "jpg")


def files_dir(dzi_path) -> Path:
    """The tile folder of a descriptor: ``a/b/NAME.dzi`` -> ``a/b/NAME_files``."""
    dzi_path = Path(dzi_path)
    return dzi_path.with_name(dzi_path.stem + "_files")


def max_level(width: int, height: int) -> int:
    """Index of the full-size level: ceil(log2(max(W, H))) (0 for a 1 × 1 image)."""
    return max(0, math.ceil(math.log2(max(width, height))))


def level_size(width: int, height: int, level: int) -> tuple[int, int]:
    """(width, height) of pyramid level ``level`` of a W × H image."""
    shift = max_level(width, height) - level
    return -(-width // (1 << shift)), -(-height // (1 << shift))


def downsample2(rows: np.ndarray, threads: int | None = 1) -> np.ndarray:
    """2 × 2 premultiplied means of (n, w, c) uint8 rows -> (ceil(n/2), ceil(w/2), c) uint8
    (core/pyramid.c, gaepsi_downsample2).

    An odd last row (the last row of an odd level) or column is averaged with itself,
    i.e. a partial block is the mean of the pixels it has. With 4 channels the colour is
    alpha-weighted (premultiplied), alpha is the plain mean.
    """
    from . import _core
    rows = np.ascontiguousarray(rows, dtype=np.uint8)
    n, w, c = rows.shape
    out = np.empty(((n + 1) // 2, (w + 1) // 2, c), np.uint8)
    code = _core.lib().gaepsi_downsample2(_core.ptr(rows, "uint8_t *"), n, w, c,
                                          _core.ptr(out, "uint8_t *"), threads or 1)
    _core.check(code, "gaepsi_downsample2")
    return out


def write_tile(path, tile: np.ndarray, format: str, quality: int = 90) -> None:
    """Encode one (h, w, c) uint8 tile (straight alpha) to ``path``: ``png`` (``formats.png.png_bytes``:
    Sub-filtered rows, Huffman-coded, core/png.c), or ``jpg`` at ``quality`` (OpenImageIO) with alpha
    composited over black."""
    if format == "png":
        Path(path).write_bytes(png_bytes(np.ascontiguousarray(tile, dtype=np.uint8)))
        return
    import OpenImageIO as oiio
    if tile.shape[2] in (2, 4):
        alpha = tile[..., -1:].astype(np.uint16)
        tile = ((tile[..., :-1] * alpha + 127) // 255).astype(np.uint8)
    spec = oiio.ImageSpec(tile.shape[1], tile.shape[0], tile.shape[2], oiio.UINT8)
    spec.attribute("Compression", f"jpeg:{quality}")
    encode(path, spec, tile)


class TileQueue:
    """Tiles ``folder/<level>/<col>_<row>.<format>``, given a tile row at a time (``submit_row``).

    PNG: the whole row's tile files are encoded by one core call (core/pyramid.c,
    gaepsi_png_tile_row: ``png_bytes``' bytes for each tile, tiles in parallel on ``threads``)
    and written here. JPEG: each tile by ``write_tile`` (OpenImageIO), in a pool of ``threads``
    threads when there are several."""

    def __init__(self, folder, format: str, quality: int, threads: int):
        self.folder, self.format, self.quality = Path(folder), format, quality
        self.threads = threads
        self.written = 0
        # JPEG: tiles encoded in a pool of ``threads`` threads, or here for one thread
        self._pool = (concurrent.futures.ThreadPoolExecutor(threads)
                      if format != "png" and threads > 1 else None)
        self._futures: list[concurrent.futures.Future] = []
        self._buf = np.empty(0, np.uint8)

    def submit_row(self, level: int, row: int, pixels: np.ndarray, lefts, rights,
                   col0: int = 0) -> None:
        """Tiles (col0 + k, row) of ``level``: columns [lefts[k], rights[k]) of ``pixels``
        ((n, width, c) uint8, C-contiguous; a buffer the caller reuses once this returns)."""
        folder = self.folder / str(level)
        if self.format != "png" and self._pool is None:
            for col, (left, right) in enumerate(zip(lefts, rights), col0):
                write_tile(folder / f"{col}_{row}.{self.format}", pixels[:, left:right],
                           self.format, self.quality)
            self.written += len(lefts)
            return
        if self._pool is not None:
            for col, (left, right) in enumerate(zip(lefts, rights), col0):
                path = folder / f"{col}_{row}.{self.format}"
                self._futures.append(self._pool.submit(     # a copy: the rows' buffer is reused
                    write_tile, path, pixels[:, left:right].copy(), self.format, self.quality))
            return
        from . import _core
        lib = _core.lib()
        n, _, c = pixels.shape
        lefts = np.asarray(lefts, np.int64)
        rights = np.asarray(rights, np.int64)
        widths = rights - lefts
        bounds = np.array([lib.gaepsi_png_file_bound(n, int(w), c, PNG_GROUP_BYTES)
                           for w in np.unique(widths)], np.int64)
        bound = dict(zip(np.unique(widths).tolist(), bounds.tolist()))
        room = np.array([bound[w] for w in widths.tolist()], np.int64)
        offsets = np.concatenate([[0], np.cumsum(room)[:-1]]).astype(np.int64)
        total = int(room.sum())
        if self._buf.size < total:
            self._buf = np.empty(total, np.uint8)
        sizes = np.empty(len(lefts), np.int64)
        code = lib.gaepsi_png_tile_row(
            _core.ptr(pixels, "uint8_t *"), n, pixels.shape[1], c, _core.ptr(lefts, "int64_t *"),
            _core.ptr(rights, "int64_t *"), len(lefts), PNG_GROUP_BYTES,
            _core.ptr(self._buf, "uint8_t *"), _core.ptr(offsets, "int64_t *"),
            _core.ptr(sizes, "int64_t *"), self.threads)
        _core.check(code, "gaepsi_png_tile_row")
        view = memoryview(self._buf)
        flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0)
        for col, (at, size) in enumerate(zip(offsets.tolist(), sizes.tolist()), col0):
            fd = os.open(folder / f"{col}_{row}.png", flags, 0o666)    # no file object: cheaper
            try:
                while size:
                    n = os.write(fd, view[at:at + size])
                    at, size = at + n, size - n
            finally:
                os.close(fd)
        self.written += len(lefts)

    def queued(self) -> int:
        return len(self._futures)

    def collect(self, block: bool) -> None:
        """Re-raise tile-writing errors; with ``block`` wait for the queue to drain (bounds memory)."""
        if block:
            concurrent.futures.wait(self._futures)
        done = [f for f in self._futures if f.done()]
        self._futures = [f for f in self._futures if not f.done()]
        for f in done:
            f.result()
        self.written += len(done)

    def shutdown(self, cancel: bool = False) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=cancel)


class LevelStream:
    """One pyramid level filled from the top: buffers only the rows of the tile row being filled.

    Level rows arrive in order from row ``start`` on. Each tile row in ``tile_rows`` = [first,
    end) (default: all of the level) is given, once its rows (with overlap) are in, to
    ``emit(index, row, pixels, lefts, rights)``: tile ``col`` is columns [lefts[col],
    rights[col]); ``pixels`` is a view of the pushed rows or of the level's buffer, valid only
    until ``emit`` returns. With ``down``, the arriving rows also go to the next coarser level as
    ``down(downsample2(rows))`` in pairs, an odd row waiting for the next push;
    ``finish(at_image_end=True)`` sends that last odd row down on its own.

    ``cols = (c0, c1)``: the rows hold only the level's columns [c0, c1) (huge mode's column
    windows), and only the tile columns ``tile_cols`` = [first, end) are given, as
    ``emit(..., col0=first)`` with lefts and rights relative to c0; c0 even except at the
    level's edge, so that the next level's columns start at c0 / 2.
    """

    def __init__(self, index: int, width: int, height: int, tile_size: int, overlap: int, emit,
                 down=None, start: int = 0, tile_rows: tuple[int, int] | None = None,
                 cols: tuple[int, int] | None = None, tile_cols: tuple[int, int] | None = None):
        self.index, self.width, self.height = index, width, height
        self.tile_size, self.overlap = tile_size, overlap
        self.emit, self.down = emit, down
        self.tile_row, self.tile_end = tile_rows or (0, -(-height // tile_size))  # next, end
        self.cols, self.tile_cols = cols, tile_cols or (0, -(-width // tile_size))
        self.buf = None          # rows [buf_start, received) at its top: what later tile rows need
        self.buf_start = self.received = start
        self.pending = None      # an unpaired row waiting for the 2 × 2 step to the next level

    @property
    def held(self) -> int:
        """Bytes this level buffers (its row buffer, whatever it holds now)."""
        return 0 if self.buf is None else self.buf.nbytes

    def push(self, rows: np.ndarray) -> None:
        """The next ``rows`` (n, width, c) of the level. Each tile row they complete is given
        to ``emit`` as a view of ``rows`` where it lies inside them, else joined once with the
        rows held from before; only the rows a later tile row needs are kept (copied)."""
        n = rows.shape[0]
        if n == 0:
            return
        T, O = self.tile_size, self.overlap
        held = 0 if self.buf is None else self.received - self.buf_start
        first = self.received - held            # level row of the first row held or given
        end = self.received + n
        joined = None
        while self.tile_row < self.tile_end:
            top = max(0, self.tile_row * T - O)
            bottom = min(self.height, (self.tile_row + 1) * T + O)
            if end < bottom:
                break
            if top >= self.received:             # inside the new rows: a view
                self._emit_row(rows[top - self.received:bottom - self.received])
            else:                                # reaches back into the held rows
                if joined is None:
                    joined = np.concatenate([self.buf[:held], rows]) if held else rows
                self._emit_row(joined[top - first:bottom - first])
            self.tile_row += 1
        self.received = end
        if self.tile_row < self.tile_end:        # keep the rows later tile rows need
            keep = min(end, max(first, self.tile_row * T - O))
            if joined is not None:
                src = joined
            elif keep >= end - n:
                src, first = rows, end - n
            else:
                src = np.concatenate([self.buf[:held], rows])
            kept = src[keep - first:]
            if self.buf is None or self.buf.shape[0] < len(kept):
                self.buf = np.empty((max(len(kept), T + 2 * O),) + rows.shape[1:], np.uint8)
            self.buf[:len(kept)] = kept
            self.buf_start = keep
        else:                                    # nothing more to write here
            self.buf = None
            self.buf_start = self.received
        if self.down is not None:
            self._downsample(rows)

    def _emit_row(self, pixels: np.ndarray) -> None:
        """Give the tile row ``self.tile_row`` (its rows already include the overlap) to ``emit``."""
        T, O = self.tile_size, self.overlap
        cols = range(*self.tile_cols)
        lefts = [max(0, col * T - O) for col in cols]
        rights = [min(self.width, (col + 1) * T + O) for col in cols]
        if self.cols is None:
            self.emit(self.index, self.tile_row, np.ascontiguousarray(pixels), lefts, rights)
            return
        c0 = self.cols[0]
        self.emit(self.index, self.tile_row, np.ascontiguousarray(pixels),
                  [v - c0 for v in lefts], [v - c0 for v in rights], col0=self.tile_cols[0])

    def _downsample(self, rows: np.ndarray) -> None:
        if self.pending is not None:
            rows = np.concatenate([self.pending, rows])
            self.pending = None
        if rows.shape[0] % 2:
            self.pending = rows[-1:].copy()
            rows = rows[:-1]
        if rows.shape[0]:
            self.down(downsample2(rows))

    def finish(self, at_image_end: bool = True) -> None:
        """Called once all rows are in: at the image's bottom the odd last row goes down alone."""
        if self.pending is not None and at_image_end:
            self.down(downsample2(self.pending))
        self.pending = None


class DeepZoomWriter:
    """Write a Deep Zoom pyramid from full-width stripes, top to bottom::

        with DeepZoomWriter("out/frame.dzi", width, height) as dz:
            for j0 in range(0, height, 1024):
                dz.write_rows(stripe)          # (rows, width, 1|3|4) uint8
        # (or call .close() yourself; .abort() discards everything)

    Tiles go to a temporary folder beside the target, renamed to ``NAME_files`` at ``close()``;
    the ``.dzi`` descriptor is written last, so its presence means the pyramid is complete.
    ``format`` is ``png`` (lossless, alpha kept) or ``jpg`` (``quality``; alpha composited over
    black). ``threads`` encode tiles in parallel (default: the CPUs, at most 8).
    """

    def __init__(self, dzi_path, width: int, height: int, tile_size: int = 254, overlap: int = 1,
                 format: str = "png", quality: int = 90, threads: int | None = None):
        self.dzi_path = Path(dzi_path)
        if self.dzi_path.suffix != ".dzi":
            raise InputError("the descriptor must end in .dzi", where=str(dzi_path))
        for name, value in (("width", width), ("height", height), ("tile_size", tile_size)):
            if int(value) != value or value < 1:
                raise InputError(f"{name} must be a positive integer", where=str(dzi_path), value=value)
        if int(overlap) != overlap or not 0 <= overlap < tile_size:
            raise InputError("overlap must be an integer in [0, tile_size)", where=str(dzi_path),
                             value=overlap)
        if format not in FORMATS:
            raise InputError(f"format must be one of {FORMATS}", where=str(dzi_path), value=format)
        self.width, self.height = int(width), int(height)
        self.tile_size, self.overlap, self.format, self.quality = int(tile_size), int(overlap), format, quality
        self.channels = None
        self.rows_written = 0
        self.max_level = max_level(self.width, self.height)
        self.dzi_path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = temp_dir(files_dir(self.dzi_path))     # 0755 (umask), not mkdtemp's 0700
        self._tiles = TileQueue(self._tmp, format, quality, threads or min(8, os.cpu_count() or 1))
        self._levels: list[LevelStream] = []
        for k in range(self.max_level + 1):
            down = self._levels[k - 1].push if k > 0 else None
            self._levels.append(LevelStream(k, *level_size(self.width, self.height, k), self.tile_size,
                                            self.overlap, self._tiles.submit_row, down))
            (self._tmp / str(k)).mkdir()
        self._closed = False

    @property
    def tiles_written(self) -> int:
        return self._tiles.written

    # -- input ---------------------------------------------------------------------------------
    def write_rows(self, rows) -> None:
        """Append the next full-width stripe: (n, width, 1|3|4) or (n, width) uint8."""
        if self._closed:
            raise InputError("write_rows after close()", where=str(self.dzi_path))
        rows = np.asarray(rows)
        if rows.ndim == 2:
            rows = rows[:, :, None]
        if rows.dtype != np.uint8:
            raise InputError(f"rows must be uint8, not {rows.dtype}", where=str(self.dzi_path))
        if rows.ndim != 3 or rows.shape[1] != self.width or rows.shape[2] not in (1, 3, 4):
            raise InputError(f"a stripe must be (rows, {self.width}, 1|3|4), not {rows.shape}",
                             where=str(self.dzi_path))
        if self.channels is None:
            self.channels = rows.shape[2]
        elif rows.shape[2] != self.channels:
            raise InputError(f"stripe has {rows.shape[2]} channels, earlier ones {self.channels}",
                             where=f"{self.dzi_path}: row {self.rows_written}")
        if self.rows_written + rows.shape[0] > self.height:
            raise InputError(f"more than the {self.height} rows declared",
                             where=f"{self.dzi_path}: row {self.rows_written + rows.shape[0]}")
        self.rows_written += rows.shape[0]
        self._levels[-1].push(np.ascontiguousarray(rows))
        self._tiles.collect(block=self._tiles.queued() > 4 * self._tiles.threads)

    # -- output --------------------------------------------------------------------------------
    def close(self) -> None:
        """Finish every level, rename the tiles into place and write the descriptor."""
        if self._closed:
            return
        if self.rows_written != self.height:
            self.abort()
            raise InputError(f"only {self.rows_written} of {self.height} rows were written",
                             where=str(self.dzi_path))
        try:
            for level in reversed(self._levels):
                level.finish()
            self._tiles.collect(block=True)
        except BaseException:
            self.abort()
            raise
        self._tiles.shutdown()
        self._closed = True
        write_marker(self._tmp, checksums=True)     # the frame's checksum manifest (pipeline verify)
        target = files_dir(self.dzi_path)
        if target.exists():
            shutil.rmtree(target)
        os.replace(self._tmp, target)
        write_text(self.dzi_path, descriptor(self.width, self.height, self.tile_size, self.overlap,
                                             self.format))

    def abort(self) -> None:
        """Discard everything written so far (no descriptor, no tile folder)."""
        self._closed = True
        self._tiles.shutdown(cancel=True)
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()


def descriptor(width: int, height: int, tile_size: int, overlap: int, format: str) -> str:
    return (f'<?xml version="1.0" encoding="UTF-8"?>\n<Image xmlns="{DZI_NS}" TileSize="{tile_size}" '
            f'Overlap="{overlap}" Format="{format}">\n  <Size Width="{width}" Height="{height}"/>\n</Image>\n')


class DeepZoom:
    """A Deep Zoom pyramid on disk: its geometry, and regions of any level read from its tiles."""

    def __init__(self, dzi_path):
        self.path = Path(dzi_path)
        if not self.path.is_file():
            raise InputError("no such pyramid descriptor", where=str(dzi_path))
        try:
            root = ET.parse(self.path).getroot()
            size = root.find(f"{{{DZI_NS}}}Size")
            size = root.find("Size") if size is None else size
            self.tile_size = int(root.get("TileSize"))
            self.overlap = int(root.get("Overlap"))
            self.format = root.get("Format")
            self.width, self.height = int(size.get("Width")), int(size.get("Height"))
        except (ET.ParseError, TypeError, ValueError, AttributeError) as err:
            raise InputError(f"not a Deep Zoom descriptor ({err})", where=str(dzi_path)) from None
        self.files = files_dir(self.path)
        self.max_level = max_level(self.width, self.height)

    def level_size(self, level: int) -> tuple[int, int]:
        return level_size(self.width, self.height, level)

    def tile_path(self, level: int, col: int, row: int) -> Path:
        return self.files / str(level) / f"{col}_{row}.{self.format}"

    def read_region(self, level: int, x0: int, x1: int, y0: int, y1: int) -> np.ndarray:
        """Pixels [x0, x1) × [y0, y1) of ``level`` as (y1-y0, x1-x0, 3) uint8 RGB; what lies
        outside the level is black and alpha is composited over black."""
        width, height = self.level_size(level)
        out = np.zeros((y1 - y0, x1 - x0, 3), np.uint8)
        T, O = self.tile_size, self.overlap
        cx0, cx1 = max(0, x0), min(width, x1)
        cy0, cy1 = max(0, y0), min(height, y1)
        if cx0 >= cx1 or cy0 >= cy1:
            return out
        for row in range(cy0 // T, (cy1 - 1) // T + 1):
            for col in range(cx0 // T, (cx1 - 1) // T + 1):
                path = self.tile_path(level, col, row)
                if not path.is_file():
                    raise InputError("tile missing from the pyramid", where=str(path))
                tile = _rgb_over_black(read_tile(path))
                left, top = max(0, col * T - O), max(0, row * T - O)
                ax0, ax1 = max(cx0, col * T), min(cx1, (col + 1) * T)
                ay0, ay1 = max(cy0, row * T), min(cy1, (row + 1) * T)
                out[ay0 - y0:ay1 - y0, ax0 - x0:ax1 - x0] = tile[ay0 - top:ay1 - top, ax0 - left:ax1 - left]
        return out


def read_tile(path) -> np.ndarray:
    """A tile as (h, w, c) uint8, alpha left straight (unassociated), as the writer stored it."""
    return read_image(path)


def _rgb_over_black(pixels: np.ndarray) -> np.ndarray:
    c = pixels.shape[2]
    if c == 3:
        return pixels
    if c == 1:
        return np.repeat(pixels, 3, axis=2)
    colour = pixels[..., :3] if c == 4 else np.repeat(pixels[..., :1], 3, axis=2)
    alpha = pixels[..., -1:].astype(np.uint16)
    return ((colour * alpha + 127) // 255).astype(np.uint8)


def to_uint8(pixels: np.ndarray) -> np.ndarray:
    """A frame stripe as uint8 (16-bit frames rounded to 8 bits)."""
    if pixels.dtype == np.uint8:
        return pixels
    return ((pixels.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)


def build(frame, dzi_path, tile_size: int = 254, overlap: int = 1, format: str = "png",
          quality: int = 90, stripe: int = 256, threads: int | None = None) -> DeepZoomWriter:
    """Cut a frame file (PNG/TIFF, 8 or 16 bit) into a Deep Zoom pyramid, reading it in stripes."""
    if not Path(frame).is_file():
        raise InputError("no such frame", where=str(frame))
    height, width, channels = image_size(frame)
    if channels not in (1, 3, 4):
        raise InputError(f"a frame has 1, 3 or 4 channels, not {channels}", where=str(frame))
    if stripe < 1:
        raise InputError("--stripe must be >= 1", where="--stripe", value=stripe)
    progress = Progress(f"pyramid {dzi_path}", width * height, "px")
    with naming(dzi_path), DeepZoomWriter(dzi_path, width, height, tile_size, overlap, format, quality,
                                          threads) as dz:          # (ENOSPC of a tile names the pyramid)
        for rows in iter_stripes(frame, stripe):
            dz.write_rows(to_uint8(rows))
            progress.update(len(rows) * width)
    progress.done()
    return dz
