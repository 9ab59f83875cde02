"""8/16-bit quantisation of float pixels in [0, 1], the one rule for every image written (frames
by the composite stage, render and huge stripes; pyramid tiles from them): 8 bits dithered by the
frame's global row (core/composite.h), 16 bits rounded.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError


def quantize(pixels, bits: int = 8, row0: int = 0, threads: int | None = None, out=None,
             col0: int = 0):
    """Float pixels in [0, 1] -> uint8/uint16 as ``write_image`` stores them (NaN -> 0);
    ``out``: with 8 bits, a C-contiguous uint8 array of the pixels' shape to fill.

    8 bits: dithered (core/composite.h, gaepsi_quantize8): triangular noise of ±1 step from a hash
    of each pixel's global coordinates (row ``row0 + j``, column ``col0 + i`` of the frame), added
    before rounding, so smooth dark gradients show no contour bands and the bytes do not depend
    on the split into stripes or windows or the thread count. 16 bits: rounded, undithered."""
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
                                            int(col0), 1, _core.ptr(out, "uint8_t *"),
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
