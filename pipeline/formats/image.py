"""Display images: 8- or 16-bit frames and tiles, (ny, nx, 1|3|4) arrays (uint8 / uint16, or
float in [0, 1] quantised by ``pipeline.quantize``), as PNG (``formats.png``) or TIFF (ZIP,
through OpenImageIO); written whole (``write_image``) or stripe by stripe (``FrameWriter``),
read whole, by rows, or stripe by stripe from one open file (``iter_stripes``). Writes are
atomic (pipeline.atomic).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic import atomic_path, naming
from ..errors import InputError, io_error
from ..quantize import quantize
from .oiio import RowsOut, encode, openimageio, read_region, spec_of, straight_alpha
from .png import PngOut, group_stripes, png_bytes


def write_image(path, pixels, bits: int = 8) -> None:
    """Write an (ny, nx, 3|4) frame as PNG or TIFF (format from the suffix), 8 or 16 bits; float
    pixels are quantised by ``quantize`` (8 bits: dithered)."""
    oiio = openimageio()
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


class FrameWriter(RowsOut):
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
            oiio = openimageio()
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
                self._out = PngOut(self._tmp, height, width, channels, bits, threads)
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


def read_image(path, rows: tuple[int, int] | None = None):
    """Read a frame as an (ny, nx, nchannels) array in its file's integer type (uint8/uint16)."""
    oiio = openimageio()
    spec = spec_of(path)
    fmt = oiio.UINT16 if spec.format == oiio.UINT16 else oiio.UINT8
    return read_region(path, rows, fmt)[1]


def iter_stripes(path, stripe: int):
    """Yield a frame's rows top to bottom, ``stripe`` rows at a time, as (rows, nx, nc) arrays
    in the file's integer type, from ONE open file read sequentially. Use this, not repeated
    ``read_image(rows=...)``, to walk a whole PNG: PNG has no random access, so each separate
    stripe read decodes from the top again. Only one stripe is in memory at a time. Our own PNGs
    (``PngStream``) are inflated group by group through libdeflate where the system has it."""
    ours = group_stripes(path, stripe)
    if ours is not None:
        yield from ours
        return
    oiio = openimageio()
    inp = oiio.ImageInput.open(str(path), straight_alpha())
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
