"""PNG (core/png.c): one encoder for every PNG we write (frames and pyramid tiles) — Sub filter,
Huffman-only deflate with runs — and a fast decoder of our own PNGs (libdeflate).

The rows go in groups of about PNG_GROUP_BYTES, each group one IDAT chunk whose bytes depend on
its rows only, so a frame written stripe by stripe equals the whole image's bytes for any split
and thread count. 8 or 16 bits, 1-4 channels (grey, grey+alpha, RGB, RGBA), alpha straight.
"""
from __future__ import annotations

import functools
import struct
import zlib
from pathlib import Path

import numpy as np

from ..errors import InputError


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
        from .. import _core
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
        from .. import _core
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


def group_stripes(path, stripe: int):
    """Rows of one of our PNGs (with GROUPS_CHUNK), ``stripe`` at a time, each group inflated
    by libdeflate on its own and unfiltered by the core; None (nothing read) where the file is
    not such a PNG or libdeflate is missing: the caller then decodes it the usual way."""
    import ctypes
    from .. import _core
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


class PngOut:
    """PngStream behind the OpenImageIO output calls RowsOut and FrameWriter make."""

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
