"""The SPH kernel of core/kernel.h, evaluated by the C core (core/kernel.c), for the Python side.

One definition: the raster's projected kernel and the neighbour sums of
``pipeline.snapshot.derived`` both come from core/kernel.h (docs/conventions.md). With h the
support radius and q = r/h, W(r, h) = w(q) / h³, w(q) = 8/π {1 − 6q² + 6q³ (q ≤ ½);
2(1 − q)³ (½ < q ≤ 1); 0 (q > 1)}, so 4π ∫₀¹ w(q) q² dq = 1. ``w`` and ``dwdq`` are in units
of h (W h³ and dW/dq h³, dimensionless); q ≥ 0, float64.
"""
from __future__ import annotations

import numpy as np

from . import _core
from .errors import InputError

CUBIC_SPLINE = 0            # KERNEL_CUBIC_SPLINE of core/kernel.h (its kernel ids)


def w_dwdq(q, kernel: int = CUBIC_SPLINE, derivative: bool = True):
    """(w, dw/dq) of the 3D kernel at ``q`` (any shape; dw/dq is None unless ``derivative``)."""
    q = np.ascontiguousarray(q, dtype=np.float64)
    w = np.empty_like(q)
    dw = np.empty_like(q) if derivative else None
    code = _core.lib().gaepsi_kernel_eval(
        int(kernel), _core.ptr(q, "const double *"), q.size, _core.ptr(w, "double *"),
        _core.ptr(dw, "double *") if derivative else _core.ffi.NULL)
    if code != 0:   # the entry's only refusal for arrays built here: an id core/kernel.h lacks
        raise InputError("unknown kernel id (core/kernel.h)", where="kernel", value=kernel)
    return w, dw


def w(q, kernel: int = CUBIC_SPLINE):
    """w(q) = W(r, h) h³ of the 3D kernel at ``q`` = r/h (any shape)."""
    return w_dwdq(q, kernel, derivative=False)[0]
