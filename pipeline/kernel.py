"""The SPH kernels of core/kernel.h, evaluated by the C core (core/kernel.c), for the Python side.

One definition: the raster's projected kernel and the neighbour sums of
``pipeline.snapshot.derived`` both come from core/kernel.h (docs/conventions.md). With h the
support radius and q = r/h, W(r, h) = w(q) / h³; the default, GADGET's cubic spline, is
w(q) = 8/π {1 − 6q² + 6q³ (q ≤ ½); 2(1 − q)³ (½ < q ≤ 1); 0 (q > 1)}, so 4π ∫₀¹ w(q) q² dq = 1.
The others (``NAMES``; core/kernel.h has their formulas) are those of Dehnen & Aly 2012, Table 1,
with the same support convention. ``w`` and ``dwdq`` are in units of h (W h³ and dW/dq h³,
dimensionless); q ≥ 0, float64. A kernel is given by name (``NAMES``, or a code's own name such
as SWIFT's "Wendland C2", see ``kernel_id``) or by its core id.
"""
from __future__ import annotations

import numpy as np

from . import _core
from .errors import InputError

CUBIC_SPLINE = 0            # KERNEL_CUBIC_SPLINE of core/kernel.h (its kernel ids)
#: kernel names, index = the core's kernel id (core/kernel.h, its enum in this order)
NAMES = ("cubic", "quartic", "quintic", "wendland2", "wendland4", "wendland6")
#: other spellings: SWIFT's HydroScheme "Kernel function", GADGET-4's compile options, D&A's names
ALIASES = {
    "cubic spline": "cubic", "cubic spline (m4)": "cubic", "m4": "cubic",
    "cubic_spline_kernel": "cubic",
    "quartic spline": "quartic", "quartic spline (m5)": "quartic", "m5": "quartic",
    "quintic spline": "quintic", "quintic spline (m6)": "quintic", "m6": "quintic",
    "wendland c2": "wendland2", "wendland-c2": "wendland2", "wendland_c2_kernel": "wendland2",
    "wendland c4": "wendland4", "wendland-c4": "wendland4", "wendland_c4_kernel": "wendland4",
    "wendland c6": "wendland6", "wendland-c6": "wendland6", "wendland_c6_kernel": "wendland6",
}


def kernel_name(kernel, where: str = "kernel") -> str:
    """The pipeline name (one of ``NAMES``) of a kernel given by name, alias or core id;
    ``None`` gives the default, ``"cubic"``. Anything else is an InputError naming ``where``."""
    if kernel is None:
        return NAMES[CUBIC_SPLINE]
    if isinstance(kernel, (int, np.integer)) and not isinstance(kernel, bool):
        if 0 <= int(kernel) < len(NAMES):
            return NAMES[int(kernel)]
    elif isinstance(kernel, str):
        key = " ".join(kernel.strip().lower().split())
        key = ALIASES.get(key, key)
        if key in NAMES:
            return key
    raise InputError(f"unknown SPH kernel; choose one of {list(NAMES)}", where=where, value=kernel)


def of_snapshot(snap, override=None, where: str = "--kernel") -> str:
    """The kernel a frame of ``snap`` is rendered with: ``override`` (scene/config/CLI) if given,
    else the snapshot's own (``snap.kernel``, from the file's metadata), else the cubic spline."""
    if override is not None:
        return kernel_name(override, where)
    return kernel_name(getattr(snap, "kernel", None), f"{getattr(snap, 'path', 'snapshot')}: kernel")


def kernel_id(kernel, where: str = "kernel") -> int:
    """The core's id (core/kernel.h) of a kernel given as for ``kernel_name``."""
    return NAMES.index(kernel_name(kernel, where))


def w_dwdq(q, kernel=CUBIC_SPLINE, derivative: bool = True):
    """(w, dw/dq) of the 3D kernel at ``q`` (any shape; dw/dq is None unless ``derivative``);
    ``kernel``: a name or core id (``kernel_id``)."""
    if isinstance(kernel, str):
        kernel = kernel_id(kernel)
    q = np.ascontiguousarray(q, dtype=np.float64)
    w = np.empty_like(q)
    dw = np.empty_like(q) if derivative else None
    code = _core.lib().gaepsi_kernel_eval(
        int(kernel), _core.ptr(q, "const double *"), q.size, _core.ptr(w, "double *"),
        _core.ptr(dw, "double *") if derivative else _core.ffi.NULL)
    if code != 0:   # the entry's only refusal for arrays built here: an id core/kernel.h lacks
        raise InputError("unknown kernel id (core/kernel.h)", where="kernel", value=kernel)
    return w, dw


def w(q, kernel=CUBIC_SPLINE):
    """w(q) = W(r, h) h³ of the 3D kernel at ``q`` = r/h (any shape)."""
    return w_dwdq(q, kernel, derivative=False)[0]
