"""Image files through OpenImageIO: float maps (EXR/TIFF) and display frames (PNG/TIFF).

* Float maps: several named channels of one (ny, nx) plane, written as tiled, ZIP-compressed
  OpenEXR (``.exr``) or TIFF (``.tif``) in float32, readable by ``oiiotool``. Channel names are
  free strings such as ``"PartType0.mass"``; extra metadata goes in string attributes.
* Frames: (ny, nx, 3|4) arrays, uint8 / uint16, or float in [0, 1] converted to the bit depth.

Row 0 of every array is the first scanline of the file (the top of a PNG), so array row j is
image row j everywhere (docs/conventions.md). All writes are atomic (pipeline.atomic).
"""
from __future__ import annotations

import functools
import struct
import zlib
from pathlib import Path

import numpy as np

from .atomic import atomic_path, naming
from .errors import InputError, io_error


def passive_openmp() -> None:
    """Let the C core's idle OpenMP threads sleep instead of spinning (OMP_WAIT_POLICY=passive,
    unless the environment says otherwise): the per-pixel stages alternate short parallel C
    steps with serial Python and file work, and spinning threads would bill that time as CPU.
    Call before the core is first loaded (the stage commands do)."""
    import os
    os.environ.setdefault("OMP_WAIT_POLICY", "passive")


def _oiio():
    import OpenImageIO as oiio
    return oiio


def _straight_alpha():
    """Open/write configuration: alpha stays straight (unassociated), as PNG stores it, so an
    RGBA array round-trips exactly (OpenImageIO would otherwise premultiply on read)."""
    config = _oiio().ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    return config


def encode(path, spec, pixels, name=None) -> None:
    """Encode ``pixels`` with OpenImageIO as described by ``spec`` into ``path`` (the format from
    its suffix). Not atomic by itself: callers write to a temporary name (pipeline.atomic) or
    into a folder published whole. ``name`` is the path to show in an error (the real target)."""
    oiio = _oiio()
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), spec):
        raise io_error(name or path, f"cannot write: {oiio.geterror()}")
    ok = out.write_image(np.ascontiguousarray(pixels))
    out.close()
    if not ok:
        raise io_error(name or path, f"write failed: {oiio.geterror()}")


# Maps are uncompressed scanline EXR by default: decoding ZIP, or 64² tiles, cost more than
# shading the pixels (docs/stages.md, raster; bench/results/scene_bench.json).
MAPS_COMPRESSION = "none"


class _RowsOut:
    """What MapWriter and FrameWriter share: an OpenImageIO output written row by row to a temp
    name (atomic_path), renamed on close only once every row is there, removed on abort."""

    def close(self) -> None:
        if self.rows != self.height:
            self.abort()
            raise InputError(f"only {self.rows} of {self.height} rows were written",
                             where=str(self.path))
        try:
            with naming(self.path):
                ok = self._out.close()
        except OSError:
            self.abort()
            raise
        if not ok:
            self.abort()
            raise io_error(self.path, "write failed")
        self._ctx.__exit__(None, None, None)

    def abort(self) -> None:
        try:
            self._out.close()
        except OSError:
            pass                    # (a full disk again, flushing what is discarded anyway)
        finally:
            self._ctx.__exit__(OSError, OSError(), None)


class MapWriter(_RowsOut):
    """Named float planes of one (ny, nx) image written band by band, top to bottom, as one
    float32 EXR/TIFF (``write_maps``' format): ``write_rows(j0, {name: (rows, nx)})``. Scanline
    by default; ``tile`` > 0 writes tiles of that size (then bands are whole tile rows, the last
    one may end at the image's bottom). Only the band is in memory; the file appears
    (atomically) at ``close()``."""

    def __init__(self, path, names, shape, attributes: dict | None = None, tile: int = 0,
                 compression: str | None = None):
        oiio = _oiio()
        self.path, self.names, self.tile = Path(path), list(names), tile
        self.height, self.width = shape
        self.rows = 0
        if not self.names:
            raise InputError("no channels to write", where=str(path))
        spec = oiio.ImageSpec(self.width, self.height, len(self.names), oiio.FLOAT)
        spec.channelnames = tuple(self.names)
        if tile:
            spec.tile_width = spec.tile_height = tile
        spec.attribute("compression", compression or MAPS_COMPRESSION)
        for key, value in (attributes or {}).items():
            spec.attribute(str(key), str(value))
        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        self._out = oiio.ImageOutput.create(str(self._tmp))
        if self._out is None or not self._out.open(str(self._tmp), spec):
            self._ctx.__exit__(OSError, OSError(), None)
            raise io_error(path, f"cannot write: {oiio.geterror()}")

    def band_rows(self, bytes_per_row: float, budget: int = 64 << 20) -> int:
        """Rows per band near ``budget`` bytes (a multiple of the tile size)."""
        t = self.tile or 1
        return max(t, int(budget // max(1.0, bytes_per_row)) // t * t)

    def write_rows(self, j0: int, channels: dict) -> None:

        n = len(channels[self.names[0]])
        if j0 != self.rows or (self.tile and j0 + n != self.height and n % self.tile):
            raise InputError(f"band [{j0}, {j0 + n}) out of order or not whole tile rows",
                             where=str(self.path))
        data = np.empty((n, self.width, len(self.names)), dtype=np.float32)
        for k, name in enumerate(self.names):
            plane = channels[name]
            if np.shape(plane) != (n, self.width):
                raise InputError(f"channel shape {np.shape(plane)} differs from {(n, self.width)}",
                                 where=f"{self.path}: channel {name}")
            data[:, :, k] = plane
        ok = (self._out.write_tiles(0, self.width, j0, j0 + n, 0, 1, data) if self.tile else
              self._out.write_scanlines(j0, j0 + n, 0, data))
        if not ok:
            raise io_error(self.path, f"write failed: {self._out.geterror()}")
        self.rows += n



# --- PNG encoding (core/png.c): Sub filter, Huffman-only deflate with runs --------------------
# One encoder for every PNG we write (frames and pyramid tiles). The rows go in groups of about
# PNG_GROUP_BYTES, each group one IDAT chunk whose bytes depend on its rows only, so a frame
# written stripe by stripe equals the whole image's bytes for any split and thread count.

PNG_GROUP_BYTES = 256 << 10
_PNG_COLOUR = {1: 0, 2: 4, 3: 2, 4: 6}          # grey, grey+alpha, RGB, RGBA


# A private ancillary chunk (ignored by other readers) saying that every IDAT chunk between the
# first (the zlib header) and the last (the final block and Adler-32) is one group of this many
# rows that inflates on its own: what lets ``iter_stripes`` decode our frames group by group.
GROUPS_CHUNK = b"gaGp"


def _chunk(f, kind: bytes, data) -> None:
    f.write(struct.pack(">I", len(data)) + kind)
    f.write(data)
    f.write(struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)) & 0xffffffff))


class PngStream:
    """A PNG (8 or 16 bits, 1-4 channels, alpha straight) written to an open binary file ``f``
    row by row: ``write(rows)`` with (n, width, channels) uint8/uint16 rows, top to bottom, then
    ``finish()``. Holds less than one group of rows between calls."""

    def __init__(self, f, height: int, width: int, channels: int, bits: int = 8,
                 threads: int | None = None):
        from . import _core
        self.f, self.width, self.channels, self.bits = f, width, channels, bits
        self.dtype = np.dtype(">u2") if bits == 16 else np.dtype(np.uint8)
        self.bpp = channels * self.dtype.itemsize
        self.rowbytes = width * self.bpp
        self.group = max(1, PNG_GROUP_BYTES // (self.rowbytes + 1))
        self.threads = _core.threads(threads)
        self._lib, self._ffi = _core.lib(), _core.ffi
        self._cap = self._lib.gaepsi_png_group_bound(self.group, self.rowbytes)
        self._adler = self._ffi.new("uint32_t *", 1)
        self._buf = np.empty(0, np.uint8)
        self._pending = None
        f.write(b"\x89PNG\r\n\x1a\n")
        _chunk(f, b"IHDR", struct.pack(">IIBBBBB", width, height, bits, _PNG_COLOUR[channels],
                                       0, 0, 0))
        _chunk(f, GROUPS_CHUNK, struct.pack(">I", self.group))
        _chunk(f, b"IDAT", b"\x78\x01")                 # zlib header: deflate, 32 KiB window

    def _encode(self, raw: np.ndarray) -> None:
        """Deflate whole groups of ``raw`` ((n, rowbytes) uint8; the last group may be short)
        and write one IDAT chunk per group."""
        from . import _core
        n = raw.shape[0]
        if n == 0:
            return
        ngroups = -(-n // self.group)
        if self._buf.size < ngroups * self._cap:
            self._buf = np.empty(ngroups * self._cap, np.uint8)
        sizes = np.empty(ngroups, np.int64)
        raw = np.ascontiguousarray(raw)
        code = self._lib.gaepsi_png_idat(_core.ptr(raw, "uint8_t *"), n, self.rowbytes, self.bpp,
                                         self.group, _core.ptr(self._buf, "uint8_t *"),
                                         _core.ptr(sizes, "int64_t *"), self._adler,
                                         self.threads)
        _core.check(code, "gaepsi_png_idat")
        view = memoryview(self._buf)
        for g in range(ngroups):
            _chunk(self.f, b"IDAT", view[g * self._cap:g * self._cap + int(sizes[g])])

    def write(self, rows) -> None:
        rows = np.asarray(rows)
        if rows.ndim == 2:
            rows = rows[:, :, None]
        raw = np.ascontiguousarray(rows, dtype=self.dtype).view(np.uint8).reshape(
            rows.shape[0], self.rowbytes)
        if self._pending is not None:
            need = self.group - len(self._pending)
            head = np.concatenate([self._pending, raw[:need]])
            raw = raw[need:]
            if len(head) < self.group:
                self._pending = head
                return
            self._pending = None
            self._encode(head)
        whole = len(raw) // self.group * self.group
        self._encode(raw[:whole])
        if whole < len(raw):
            self._pending = raw[whole:].copy()

    def finish(self) -> None:
        if self._pending is not None:
            self._encode(self._pending)
            self._pending = None
        _chunk(self.f, b"IDAT", b"\x03\x00" + struct.pack(">I", self._adler[0]))
        _chunk(self.f, b"IEND", b"")


@functools.lru_cache(maxsize=1)
def _libdeflate():
    """The system's libdeflate (ctypes), for inflating our frames' groups fast; None if absent."""
    import ctypes
    import ctypes.util
    for name in ("libdeflate.so.0", ctypes.util.find_library("deflate")):
        try:
            lib = ctypes.CDLL(name) if name else None
        except OSError:
            continue
        if lib is None:
            continue
        lib.libdeflate_alloc_decompressor.restype = ctypes.c_void_p
        lib.libdeflate_deflate_decompress.restype = ctypes.c_int
        lib.libdeflate_deflate_decompress.argtypes = [
            ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p, ctypes.c_size_t,
            ctypes.POINTER(ctypes.c_size_t)]
        return lib
    return None


def _png_group_stripes(path, stripe: int):
    """Rows of one of our PNGs (with GROUPS_CHUNK), ``stripe`` at a time, each group inflated
    by libdeflate on its own and unfiltered by the core; None (nothing read) where the file is
    not such a PNG or libdeflate is missing: the caller then decodes it the usual way."""
    import ctypes
    from . import _core
    lib = _libdeflate()
    if lib is None or Path(path).suffix.lower() != ".png":
        return None
    f = open(path, "rb")

    def chunk():
        head = f.read(8)
        if len(head) != 8:
            raise InputError("truncated PNG chunk", where=str(path))
        n, kind = struct.unpack(">I", head[:4])[0], head[4:]
        data = f.read(n)
        crc = f.read(4)
        if len(data) != n or len(crc) != 4 or \
                struct.unpack(">I", crc)[0] != zlib.crc32(data, zlib.crc32(kind)) & 0xffffffff:
            raise InputError(f"bad or truncated {kind!r} chunk", where=str(path))
        return kind, data

    try:
        if f.read(8) != b"\x89PNG\r\n\x1a\n":
            f.close()
            return None
        kind, ihdr = chunk()
        kind2, groups = chunk()
        if kind != b"IHDR" or kind2 != GROUPS_CHUNK or len(groups) != 4:
            f.close()
            return None
        width, height, bits, colour, _, _, interlace = struct.unpack(">IIBBBBB", ihdr)
        channels = {0: 1, 4: 2, 2: 3, 6: 4}.get(colour)
        group = struct.unpack(">I", groups)[0]
        if channels is None or bits not in (8, 16) or interlace or group < 1 or \
                chunk() != (b"IDAT", b"\x78\x01"):
            f.close()
            return None
    except BaseException:
        f.close()
        raise
    dtype = np.dtype(">u2") if bits == 16 else np.dtype(np.uint8)
    bpp = channels * dtype.itemsize
    rowbytes = width * bpp

    def stripes():
        """Stripes of whole groups (near ``stripe`` rows), each group inflated and unfiltered
        straight into its rows of the stripe."""
        core, ffi = _core.lib(), _core.ffi
        dec = lib.libdeflate_alloc_decompressor()
        filtered = np.empty(group * (rowbytes + 1), np.uint8)
        per = max(1, stripe // group) * group
        prev, done = None, 0
        actual = ctypes.c_size_t()
        try:
            while done < height:
                out = np.empty((min(per, height - done), rowbytes), np.uint8)
                for j in range(0, len(out), group):
                    kind, data = chunk()
                    if kind != b"IDAT":
                        raise InputError(f"{kind!r} chunk inside the image data", where=str(path))
                    n = min(group, len(out) - j)
                    src = np.frombuffer(data + b"\x03\x00", np.uint8)
                    if lib.libdeflate_deflate_decompress(
                            dec, src.ctypes.data, src.size, filtered.ctypes.data,
                            n * (rowbytes + 1), ctypes.byref(actual)) != 0 or \
                            actual.value != n * (rowbytes + 1):
                        raise InputError(f"bad image data at row {done + j}", where=str(path))
                    code = core.gaepsi_png_unfilter(
                        _core.ptr(filtered, "uint8_t *"), n, rowbytes, bpp,
                        ffi.NULL if prev is None else _core.ptr(prev, "uint8_t *"),
                        _core.ptr(out[j:], "uint8_t *"))
                    if code == core.GAEPSI_EINPUT:
                        raise InputError(f"unknown PNG filter near row {done + j}",
                                         where=str(path))
                    _core.check(code, "gaepsi_png_unfilter")
                    prev = out[j + n - 1]
                done += len(out)
                pixels = out.view(dtype).reshape(len(out), width, channels)
                yield pixels if bits == 8 else pixels.astype(np.uint16)
        finally:
            f.close()
            lib.libdeflate_free_decompressor(ctypes.c_void_p(dec))

    return stripes()


def png_bytes(pixels: np.ndarray, threads: int | None = 1) -> bytes:
    """A PNG file of an (h, w, 1|2|3|4) uint8 or uint16 image (grey, grey+alpha, RGB, RGBA;
    alpha straight): ``PngStream``'s bytes."""
    import io
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    h, w, c = pixels.shape
    f = io.BytesIO()
    png = PngStream(f, h, w, c, 16 if pixels.dtype == np.uint16 else 8, threads)
    png.write(pixels)
    png.finish()
    return f.getvalue()


class _PngOut:
    """PngStream behind the OpenImageIO output calls _RowsOut and FrameWriter make."""

    def __init__(self, path, height, width, channels, bits, threads):
        self._f = open(path, "wb")
        self.png = PngStream(self._f, height, width, channels, bits, threads)
        self.finished = False

    def write_scanlines(self, j0, j1, z, pixels) -> bool:
        self.png.write(pixels)
        return True

    def close(self) -> bool:
        if self._f.closed:
            return True
        try:
            self.png.finish()
        finally:
            self._f.close()
        return True

    def geterror(self) -> str:
        return ""


def write_maps(path, channels: dict, attributes: dict | None = None, tile: int = 0,
               compression: str | None = None) -> None:
    """Write named float planes (all the same shape) as one float32 image (``MapWriter``;
    uncompressed scanline EXR by default; ``tile``, ``compression`` e.g. 64, ``zip``)."""
    names = list(channels)
    if not names:
        raise InputError("no channels to write", where=str(path))
    shape = np.shape(channels[names[0]])
    for name in names:
        if np.shape(channels[name]) != shape or len(shape) != 2:
            raise InputError(f"channel shape {np.shape(channels[name])} differs from {shape}",
                             where=f"{path}: channel {name}")
    out = MapWriter(path, names, shape, attributes, tile, compression)
    try:
        rows = out.band_rows(shape[1] * 4 * len(names))
        for j0 in range(0, shape[0], rows):
            out.write_rows(j0, {n: np.asarray(channels[n])[j0:j0 + rows] for n in names})
    except BaseException:
        out.abort()
        raise
    out.close()


def read_maps(path, names=None, rows: tuple[int, int] | None = None):
    """Read float planes by channel name -> (dict name -> (ny, nx) float32 array, attributes).

    ``rows=(j0, j1)`` reads only those scanlines (a stripe), without reading the rest.
    """
    oiio = _oiio()
    spec, pixels = _read_region(path, rows, oiio.FLOAT)
    have = list(spec.channelnames)
    want = have if names is None else list(names)
    for name in want:
        if name not in have:
            raise InputError(f"no channel {name!r}; channels are {have}", where=str(path))
    attrs = {p.name: p.value for p in spec.extra_attribs}
    return {name: np.ascontiguousarray(pixels[:, :, have.index(name)]) for name in want}, attrs


def write_image(path, pixels, bits: int = 8) -> None:
    """Write an (ny, nx, 3|4) frame as PNG or TIFF (format from the suffix), 8 or 16 bits; float
    pixels are quantised by ``quantize`` (8 bits: dithered)."""
    oiio = _oiio()
    pixels = np.asarray(pixels)
    if pixels.ndim != 3 or pixels.shape[2] not in (1, 3, 4):
        raise InputError(f"frame must be (ny, nx, 1|3|4), not {pixels.shape}", where=str(path))
    if bits not in (8, 16):
        raise InputError("bits must be 8 or 16", where=str(path), value=bits)
    dtype, fmt = (np.uint8, oiio.UINT8) if bits == 8 else (np.uint16, oiio.UINT16)
    if pixels.dtype.kind == "f":
        pixels = quantize(pixels, bits)
    elif pixels.dtype != dtype:
        raise InputError(f"integer frame dtype {pixels.dtype} does not match bits={bits}",
                         where=str(path))
    if Path(path).suffix.lower() == ".png":
        with atomic_path(path) as tmp:
            Path(tmp).write_bytes(png_bytes(pixels, threads=None))
        return
    ny, nx, nc = pixels.shape
    spec = oiio.ImageSpec(nx, ny, nc, fmt)
    spec.attribute("oiio:UnassociatedAlpha", 1)
    if Path(path).suffix.lower() in (".tif", ".tiff"):
        spec.attribute("compression", "zip")
    with atomic_path(path) as tmp:
        encode(tmp, spec, pixels, name=path)


def quantize(pixels, bits: int = 8, row0: int = 0, threads: int | None = None, out=None):
    """Float pixels in [0, 1] -> uint8/uint16 as ``write_image`` stores them (NaN -> 0);
    ``out``: with 8 bits, a C-contiguous uint8 array of the pixels' shape to fill.

    8 bits: dithered (core/composite.h, gaepsi_quantize8): triangular noise of ±1 step from a hash
    of each pixel's global coordinates (row ``row0 + j`` of the frame), added before rounding,
    so smooth dark gradients show no contour bands and the bytes do not depend on the stripe
    split or thread count. 16 bits: rounded, undithered."""
    if bits == 8:
        from . import _core
        src = np.ascontiguousarray(pixels, dtype=np.float32)
        if out is None:
            out = np.empty(src.shape, np.uint8)
        elif out.shape != src.shape or out.dtype != np.uint8 or not out.flags.c_contiguous:
            raise InputError(f"out must be C-contiguous uint8 {src.shape}", where="quantize",
                             value=(out.dtype, out.shape))
        nc = src.shape[2] if src.ndim == 3 else 1
        code = _core.lib().gaepsi_quantize8(_core.ptr(src, "float *"), src.shape[0],
                                            src.shape[1] if src.ndim > 1 else 1, nc, int(row0),
                                            1, _core.ptr(out, "uint8_t *"),
                                            _core.threads(threads))
        _core.check(code, "gaepsi_quantize8")
        return out
    dtype = np.uint16
    top = np.iinfo(dtype).max
    out = np.nan_to_num(pixels, nan=0.0)          # a copy; the same steps, in place
    out *= top
    out += 0.5
    np.clip(out, 0, top, out=out)
    return out.astype(dtype)


class FrameWriter(_RowsOut):
    """Write a frame (PNG or TIFF, 8 or 16 bits) stripe by stripe, top to bottom, from float
    (rows, nx, c) arrays in [0, 1]: 8 bits dithered by ``quantize`` with the stripe's global row,
    so the file equals ``write_image`` of the whole frame. Only one stripe is in memory; the file
    appears (atomically) at ``close()``. PNG through ``PngStream`` (core/png.c), TIFF through
    OpenImageIO (ZIP)."""

    def __init__(self, path, height: int, width: int, channels: int = 3, bits: int = 8,
                 threads: int | None = None):
        if bits not in (8, 16):
            raise InputError("bits must be 8 or 16", where=str(path), value=bits)
        self.path, self.height, self.width, self.bits = Path(path), height, width, bits
        self.threads, self.rows = threads, 0
        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        if self.path.suffix.lower() in (".tif", ".tiff"):
            oiio = _oiio()
            spec = oiio.ImageSpec(width, height, channels,
                                  oiio.UINT8 if bits == 8 else oiio.UINT16)
            spec.attribute("oiio:UnassociatedAlpha", 1)
            spec.attribute("compression", "zip")
            self._out = oiio.ImageOutput.create(str(self._tmp))
            if self._out is None or not self._out.open(str(self._tmp), spec):
                self._ctx.__exit__(OSError, OSError(), None)
                raise io_error(path, f"cannot write: {oiio.geterror()}")
        elif self.path.suffix.lower() == ".png":
            try:
                self._out = _PngOut(self._tmp, height, width, channels, bits, threads)
            except BaseException:
                self._ctx.__exit__(OSError, OSError(), None)
                raise
        else:
            self._ctx.__exit__(OSError, OSError(), None)
            raise InputError("a frame is .png or .tif", where=str(path))

    def write_rows(self, pixels) -> None:
        pixels = np.asarray(pixels)
        n = pixels.shape[0]
        if self.rows + n > self.height or pixels.shape[1] != self.width:
            raise InputError(f"stripe {pixels.shape} beyond the {self.height}x{self.width} frame",
                             where=f"{self.path}: row {self.rows}")
        if pixels.dtype.kind == "f":
            pixels = quantize(pixels, self.bits, row0=self.rows, threads=self.threads)
        with naming(self.path):            # (the PNG stream's own writes: ENOSPC names the frame)
            ok = self._out.write_scanlines(self.rows, self.rows + n, 0, np.ascontiguousarray(pixels))
        if not ok:
            raise io_error(self.path, f"write failed: {self._out.geterror()}")
        self.rows += n


class MapReader:
    """Float maps read stripe by stripe from one open file (``write_maps``' tiled EXR/TIFF, or
    a scanline file): ``.stripes(names, height)`` yields (j0, j1, {name: (rows, nx) float32}).
    Stripes are multiples of the tile height, so every tile is decoded once."""

    def __init__(self, path):
        oiio = _oiio()
        self.path = str(path)
        self._in = oiio.ImageInput.open(self.path)
        if self._in is None:
            raise InputError(f"cannot open: {oiio.geterror()}", where=self.path)
        spec = self._in.spec()
        self.spec, self.height, self.width = spec, spec.height, spec.width
        self.channels = list(spec.channelnames)
        self.attributes = {p.name: p.value for p in spec.extra_attribs}
        self.tile = spec.tile_height or 0

    def stripe_rows(self, bytes_per_row: float, budget: int = 64 << 20) -> int:
        rows = max(1, int(budget // max(1.0, bytes_per_row)))
        if self.tile:
            rows = max(self.tile, rows // self.tile * self.tile)
        return rows

    def read(self, j0: int, j1: int, names) -> dict:
        oiio = _oiio()
        for name in names:
            if name not in self.channels:
                raise InputError(f"no channel {name!r}; channels are {self.channels}",
                                 where=self.path)
        idx = [self.channels.index(n) for n in names]
        c0, c1 = min(idx), max(idx) + 1
        s = self.spec
        if self.tile:
            px = self._in.read_tiles(0, 0, s.x, s.x + s.width, s.y + j0, s.y + j1, s.z,
                                     s.z + max(1, s.depth), c0, c1, oiio.FLOAT)
        else:
            px = self._in.read_scanlines(0, 0, s.y + j0, s.y + j1, 0, c0, c1, oiio.FLOAT)
        if px is None:
            raise InputError(f"read failed at rows [{j0}, {j1}): {self._in.geterror()}",
                             where=self.path)
        px = np.asarray(px).reshape(j1 - j0, self.width, c1 - c0)
        return {n: np.ascontiguousarray(px[:, :, i - c0]) for n, i in zip(names, idx)}

    def stripes(self, names, rows: int):
        for j0 in range(0, self.height, rows):
            j1 = min(self.height, j0 + rows)
            yield j0, j1, self.read(j0, j1, names)

    def close(self) -> None:
        self._in.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_image(path, rows: tuple[int, int] | None = None):
    """Read a frame as an (ny, nx, nchannels) array in its file's integer type (uint8/uint16)."""
    oiio = _oiio()
    spec = _spec(path)
    fmt = oiio.UINT16 if spec.format == oiio.UINT16 else oiio.UINT8
    return _read_region(path, rows, fmt)[1]


def iter_stripes(path, stripe: int):
    """Yield a frame's rows top to bottom, ``stripe`` rows at a time, as (rows, nx, nc) arrays
    in the file's integer type, from ONE open file read sequentially. Use this, not repeated
    ``read_image(rows=...)``, to walk a whole PNG: PNG has no random access, so each separate
    stripe read decodes from the top again. Only one stripe is in memory at a time. Our own PNGs
    (``PngStream``) are inflated group by group through libdeflate where the system has it."""
    ours = _png_group_stripes(path, stripe)
    if ours is not None:
        yield from ours
        return
    oiio = _oiio()
    inp = oiio.ImageInput.open(str(path), _straight_alpha())
    if inp is None:
        raise InputError(f"cannot open: {oiio.geterror()}", where=str(path))
    try:
        spec = inp.spec()
        fmt = oiio.UINT16 if spec.format == oiio.UINT16 else oiio.UINT8
        for j0 in range(0, spec.height, stripe):
            j1 = min(spec.height, j0 + stripe)
            pixels = inp.read_scanlines(0, 0, spec.y + j0, spec.y + j1, 0, 0, spec.nchannels, fmt)
            if pixels is None:
                raise InputError(f"read failed at row {j0}: {inp.geterror()}", where=str(path))
            yield np.asarray(pixels).reshape(j1 - j0, spec.width, spec.nchannels)
    finally:
        inp.close()


def _spec(path):
    oiio = _oiio()
    inp = oiio.ImageInput.open(str(path), _straight_alpha())
    if inp is None:
        raise InputError(f"cannot open: {oiio.geterror()}", where=str(path))
    spec = inp.spec()
    inp.close()
    return spec


def _read_region(path, rows, fmt):
    """(spec, (j1-j0, nx, nc) array) of scanlines [j0, j1), for scanline and tiled files alike
    (through an ImageBuf, so a tiled file reads only the tiles the stripe touches)."""
    oiio = _oiio()
    spec = _spec(path)
    j0, j1 = (0, spec.height) if rows is None else rows
    if not 0 <= j0 < j1 <= spec.height:
        raise InputError(f"rows [{j0}, {j1}) outside the image's {spec.height} rows", where=str(path))
    buf = oiio.ImageBuf(str(path), 0, 0, _straight_alpha())
    roi = oiio.ROI(spec.x, spec.x + spec.width, spec.y + j0, spec.y + j1, 0, 1, 0, spec.nchannels)
    pixels = buf.get_pixels(fmt, roi)
    if pixels is None or buf.has_error:
        raise InputError(f"read failed: {buf.geterror()}", where=str(path))
    return spec, np.asarray(pixels).reshape(j1 - j0, spec.width, spec.nchannels)


def image_size(path) -> tuple[int, int, int]:
    """(ny, nx, nchannels) of an image file, from its header only."""
    spec = _spec(path)
    return spec.height, spec.width, spec.nchannels
