"""Loads the C core (core/build/libgaepsi.so) through cffi in ABI mode.

The interface is declared once, in the headers: every ``core/*.h`` holds its public
declarations between the lines ``/* CDEF BEGIN */`` and ``/* CDEF END */`` (plain C that cffi's
``cdef`` parses: no ``#include``, no macros). This module gathers those blocks, so adding a C unit
needs no edit here.

Which library is loaded:
  * ``GAEPSI_CORE_LIB=/path/libgaepsi.so`` -- exactly that file;
  * ``GAEPSI_CORE=asan`` -- the sanitizer build ``core/build/asan/libgaepsi.so`` (run Python with
    ``LD_PRELOAD=$(cc -print-file-name=libasan.so)``; ``make test-asan`` does this);
  * otherwise ``core/build/libgaepsi.so``.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import cffi
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CORE_DIR = ROOT / "core"
_CDEF = re.compile(r"/\* CDEF BEGIN \*/(.*?)/\* CDEF END \*/", re.S)

ffi = cffi.FFI()
_lib = None


def _library_path() -> Path:
    if os.environ.get("GAEPSI_CORE_LIB"):
        return Path(os.environ["GAEPSI_CORE_LIB"])
    build = os.environ.get("GAEPSI_CORE", "")
    sub = f"{build}/" if build in ("asan", "asan-v3") else ""
    return CORE_DIR / "build" / sub / "libgaepsi.so"


def _declarations() -> str:
    parts = []
    for header in sorted(CORE_DIR.glob("*.h")):
        parts.extend(_CDEF.findall(header.read_text()))
    return "\n".join(parts)


def lib():
    """The loaded core library (loaded on first use, so importing pipeline modules is cheap)."""
    global _lib
    if _lib is None:
        path = _library_path()
        if not path.exists():
            raise RuntimeError(f"{path}: the C core is not built; run `make -C {CORE_DIR}`"
                               " (or `make` at the project root)")
        ffi.cdef(_declarations())
        _lib = ffi.dlopen(str(path))
    return _lib


EINPUT = -3   # GAEPSI_EINPUT (core/common.h): a value in the input arrays is out of range


def check(code: int, what: str) -> None:
    """Turn a negative core return code into an exception (argument errors are caught earlier)."""
    if code == 0:
        return
    from .errors import CoreError
    if code == -2:
        raise MemoryError(f"{what}: the C core could not allocate memory")
    raise CoreError(f"{what}: the C core returned error {code}")


def ptr(array, ctype: str):
    """A cffi pointer to a C-contiguous numpy array's data (the array must outlive the call)."""
    return ffi.cast(ctype, ffi.from_buffer(array))


def empty(shape) -> np.ndarray:
    """An uninitialised float64 array of ``shape`` for the core to fill, on memory that the
    process reuses once the array and its views are gone (gaepsi_buffer_get in core/raster.h):
    the next frame's maps then cost no fresh pages, which the kernel would zero first."""
    count = int(np.prod(shape, dtype=np.int64))
    nbytes = max(count, 1) * 8
    raw = lib().gaepsi_buffer_get(nbytes)
    if raw == ffi.NULL:
        raise MemoryError(f"cannot allocate {nbytes} bytes for a {tuple(shape)} map")
    buf = ffi.gc(raw, lib().gaepsi_buffer_put, size=nbytes)
    return np.frombuffer(ffi.buffer(buf, nbytes), dtype=np.float64, count=count).reshape(shape)


def default_threads() -> int:
    """Threads to use when the caller does not say: $OMP_NUM_THREADS, else all cores."""
    env = os.environ.get("OMP_NUM_THREADS")
    if env and env.isdigit() and int(env) > 0:
        return int(env)
    return len(os.sched_getaffinity(0))
