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
import threading
import zlib
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .errors import InputError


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
        raise OSError(f"{name or path}: cannot write: {oiio.geterror()}")
    ok = out.write_image(np.ascontiguousarray(pixels))
    out.close()
    if not ok:
        raise OSError(f"{name or path}: write failed: {oiio.geterror()}")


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
        if not self._out.close():
            self.abort()
            raise OSError(f"{self.path}: write failed")
        self._ctx.__exit__(None, None, None)

    def abort(self) -> None:
        try:
            self._out.close()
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
            raise OSError(f"{path}: cannot write: {oiio.geterror()}")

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
            raise OSError(f"{self.path}: write failed: {self._out.geterror()}")
        self.rows += n



# --- PNG encoding of small 8-bit images (pyramid tiles) -----------------------------------------
# Rows unfiltered, one deflate stream at level 1, from libdeflate where the system has it (about
# twice zlib's speed at level 1 on our tiles, bench/results/pyramid.json), else zlib.


@functools.lru_cache(maxsize=1)
def _libdeflate():
    import ctypes
    import ctypes.util
    for name in ("libdeflate.so.0", ctypes.util.find_library("deflate")):
        if not name:
            continue
        try:
            lib = ctypes.CDLL(name)
        except OSError:
            continue
        lib.libdeflate_alloc_compressor.restype = ctypes.c_void_p
        lib.libdeflate_alloc_compressor.argtypes = [ctypes.c_int]
        lib.libdeflate_zlib_compress.restype = ctypes.c_size_t
        lib.libdeflate_zlib_compress.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t,
                                                 ctypes.c_void_p, ctypes.c_size_t]
        lib.libdeflate_zlib_compress_bound.restype = ctypes.c_size_t
        lib.libdeflate_zlib_compress_bound.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
        return lib
    return None


_COMPRESSORS = threading.local()   # a libdeflate compressor is not shared between threads


def _deflate(raw: np.ndarray) -> bytes:
    """zlib stream (RFC 1950) of a contiguous uint8 array at level 1."""
    lib = _libdeflate()
    if lib is None:
        return zlib.compress(memoryview(raw).cast("B"), 1)
    comp = getattr(_COMPRESSORS, "c", None)
    if comp is None:
        comp = _COMPRESSORS.c = lib.libdeflate_alloc_compressor(1)
    bound = lib.libdeflate_zlib_compress_bound(comp, raw.nbytes)
    out = np.empty(bound, np.uint8)
    n = lib.libdeflate_zlib_compress(comp, raw.ctypes.data, raw.nbytes, out.ctypes.data, bound)
    if n == 0:
        return zlib.compress(memoryview(raw).cast("B"), 1)
    return out[:n].tobytes()


def png_bytes(pixels: np.ndarray) -> bytes:
    """A PNG file of an (h, w, 1|2|3|4) uint8 image (grey, grey+alpha, RGB, RGBA; alpha
    straight), rows unfiltered, deflated at level 1."""
    h, w, c = pixels.shape
    raw = np.empty((h, 1 + w * c), np.uint8)
    raw[:, 0] = 0                                                    # filter type None
    raw[:, 1:] = pixels.reshape(h, w * c)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xffffffff))

    colour = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, colour, 0, 0, 0))
            + chunk(b"IDAT", _deflate(raw)) + chunk(b"IEND", b""))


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
    ny, nx, nc = pixels.shape
    spec = oiio.ImageSpec(nx, ny, nc, fmt)
    spec.attribute("oiio:UnassociatedAlpha", 1)
    if Path(path).suffix.lower() in (".tif", ".tiff"):
        spec.attribute("compression", "zip")
    with atomic_path(path) as tmp:
        encode(tmp, spec, pixels, name=path)


def quantize(pixels, bits: int = 8, row0: int = 0, threads: int | None = None):
    """Float pixels in [0, 1] -> uint8/uint16 as ``write_image`` stores them (NaN -> 0).

    8 bits: dithered (core/composite.h, gaepsi_quantize8): triangular noise of ±1 step from a hash
    of each pixel's global coordinates (row ``row0 + j`` of the frame), added before rounding,
    so smooth dark gradients show no contour bands and the bytes do not depend on the stripe
    split or thread count. 16 bits: rounded, undithered."""
    if bits == 8:
        from . import _core
        src = np.ascontiguousarray(pixels, dtype=np.float32)
        out = np.empty(src.shape, np.uint8)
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
    appears (atomically) at ``close()``. PNG: zlib level 1, no row filter (bench/scene_bench.py)."""

    def __init__(self, path, height: int, width: int, channels: int = 3, bits: int = 8,
                 threads: int | None = None):
        oiio = _oiio()
        if bits not in (8, 16):
            raise InputError("bits must be 8 or 16", where=str(path), value=bits)
        self.path, self.height, self.width, self.bits = Path(path), height, width, bits
        self.threads, self.rows = threads, 0
        spec = oiio.ImageSpec(width, height, channels, oiio.UINT8 if bits == 8 else oiio.UINT16)
        spec.attribute("oiio:UnassociatedAlpha", 1)
        if self.path.suffix.lower() in (".tif", ".tiff"):
            spec.attribute("compression", "zip")
        else:
            spec.attribute("png:compressionLevel", 1)
            spec.attribute("png:filter", 0x08)           # PNG_FILTER_NONE
        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        self._out = oiio.ImageOutput.create(str(self._tmp))
        if self._out is None or not self._out.open(str(self._tmp), spec):
            self._ctx.__exit__(OSError, OSError(), None)
            raise OSError(f"{path}: cannot write: {oiio.geterror()}")

    def write_rows(self, pixels) -> None:
        pixels = np.asarray(pixels)
        n = pixels.shape[0]
        if self.rows + n > self.height or pixels.shape[1] != self.width:
            raise InputError(f"stripe {pixels.shape} beyond the {self.height}x{self.width} frame",
                             where=f"{self.path}: row {self.rows}")
        if pixels.dtype.kind == "f":
            pixels = quantize(pixels, self.bits, row0=self.rows, threads=self.threads)
        if not self._out.write_scanlines(self.rows, self.rows + n, 0, np.ascontiguousarray(pixels)):
            raise OSError(f"{self.path}: write failed: {self._out.geterror()}")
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
    stripe read decodes from the top again. Only one stripe is in memory at a time."""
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
