"""OpenImageIO under the image formats (float maps, TIFF and JPEG frames and tiles): the module
on first use, alpha kept straight, one encode, header and region reads, and ``RowsOut``, an
output written row by row to a temporary name and renamed when whole (pipeline.atomic).

Row 0 of every array is the first scanline of the file (the top of an image), so array row j
is image row j everywhere (docs/conventions.md).
"""
from __future__ import annotations

import numpy as np

from ..atomic import naming
from ..errors import InputError, io_error


def openimageio():
    """The OpenImageIO module, imported on first use (importing pipeline stays cheap)."""
    import OpenImageIO as oiio
    return oiio


def straight_alpha():
    """Open/write configuration: alpha stays straight (unassociated), as PNG stores it, so an
    RGBA array round-trips exactly (OpenImageIO would otherwise premultiply on read)."""
    config = openimageio().ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    return config


def encode(path, spec, pixels, name=None) -> None:
    """Encode ``pixels`` with OpenImageIO as described by ``spec`` into ``path`` (the format from
    its suffix). Not atomic by itself: callers write to a temporary name (pipeline.atomic) or
    into a folder published whole. ``name`` is the path to show in an error (the real target)."""
    oiio = openimageio()
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), spec):
        raise io_error(name or path, f"cannot write: {oiio.geterror()}")
    ok = out.write_image(np.ascontiguousarray(pixels))
    out.close()
    if not ok:
        raise io_error(name or path, f"write failed: {oiio.geterror()}")


class RowsOut:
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


def spec_of(path):
    """An image file's ImageSpec (size, channels, attributes), from its header."""
    oiio = openimageio()
    inp = oiio.ImageInput.open(str(path), straight_alpha())
    if inp is None:
        raise InputError(f"cannot open: {oiio.geterror()}", where=str(path))
    spec = inp.spec()
    inp.close()
    return spec


def read_region(path, rows, fmt):
    """(spec, (j1-j0, nx, nc) array) of scanlines [j0, j1), for scanline and tiled files alike
    (through an ImageBuf, so a tiled file reads only the tiles the stripe touches)."""
    oiio = openimageio()
    spec = spec_of(path)
    j0, j1 = (0, spec.height) if rows is None else rows
    if not 0 <= j0 < j1 <= spec.height:
        raise InputError(f"rows [{j0}, {j1}) outside the image's {spec.height} rows", where=str(path))
    buf = oiio.ImageBuf(str(path), 0, 0, straight_alpha())
    roi = oiio.ROI(spec.x, spec.x + spec.width, spec.y + j0, spec.y + j1, 0, 1, 0, spec.nchannels)
    pixels = buf.get_pixels(fmt, roi)
    if pixels is None or buf.has_error:
        raise InputError(f"read failed: {buf.geterror()}", where=str(path))
    return spec, np.asarray(pixels).reshape(j1 - j0, spec.width, spec.nchannels)


def image_size(path) -> tuple[int, int, int]:
    """(ny, nx, nchannels) of an image file, from its header only."""
    spec = spec_of(path)
    return spec.height, spec.width, spec.nchannels
