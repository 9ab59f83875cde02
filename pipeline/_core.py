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


def passive_openmp() -> None:
    """Let the C core's idle OpenMP threads sleep instead of spinning (OMP_WAIT_POLICY=passive,
    unless the environment says otherwise): the per-pixel stages alternate short parallel C
    steps with serial Python and file work, and spinning threads would bill that time as CPU.
    Call before the core is first loaded (the stage commands do)."""
    import os
    os.environ.setdefault("OMP_WAIT_POLICY", "passive")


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


def check(code: int, what: str) -> None:
    """Turn a negative core return code (enum gaepsi_code, core/common.h) into an exception
    (argument errors are caught earlier)."""
    if code == lib().GAEPSI_OK:
        return
    from .errors import CoreError
    if code == lib().GAEPSI_ENOMEM:
        raise MemoryError(f"{what}: the C core could not allocate memory")
    raise CoreError(f"{what}: the C core returned error {code}")


def ptr(array, ctype: str):
    """A cffi pointer to a C-contiguous numpy array's data (the array must outlive the call)."""
    return ffi.cast(ctype, ffi.from_buffer(array))


def empty(shape) -> np.ndarray:
    """An uninitialised float64 array of ``shape`` for the core to fill, on memory that the
    process reuses once the array and its views are gone (gaepsi_buffer_get in core/pool.h):
    the next frame's maps then cost no fresh pages, which the kernel would zero first."""
    shape = check_shape(shape)
    count = 1
    for v in shape:
        count *= v
    nbytes = max(count, 1) * 8
    raw = lib().gaepsi_buffer_get(nbytes)
    if raw == ffi.NULL:
        raise MemoryError(f"cannot allocate {nbytes} bytes for a {tuple(shape)} map")
    buf = ffi.gc(raw, lib().gaepsi_buffer_put, size=nbytes)
    return np.frombuffer(ffi.buffer(buf, nbytes), dtype=np.float64, count=count).reshape(shape)


def cpus() -> int:
    """The CPUs this process may run on (os.sched_getaffinity)."""
    return len(os.sched_getaffinity(0))


def max_threads() -> int:
    """The most OpenMP threads an entry accepts: the machine's CPUs, and at least 8 (so that the
    determinism tests' thread counts run on small machines too). Far above it libgomp exhausts
    the address space and crashes the process (issue 16)."""
    return min(max(cpus(), 8), lib().GAEPSI_THREADS_MAX)


def default_threads() -> int:
    """Threads to use when the caller does not say: $OMP_NUM_THREADS, else all cores (at most
    max_threads())."""
    env = os.environ.get("OMP_NUM_THREADS")
    if env and env.isdigit() and int(env) > 0:
        return min(int(env), max_threads())
    return cpus()


def threads(value, where: str = "threads") -> int:
    """The one check of a thread count for every core entry: None -> default_threads(), else an
    integer in 1..max_threads(), or an InputError naming ``where``."""
    from .errors import InputError
    if value is None:
        return default_threads()
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputError("threads must be an integer", where=where, value=value)
    if not 1 <= value <= max_threads():
        raise InputError(f"threads must be >= 1 and at most {max_threads()} (this machine has "
                         f"{cpus()} CPUs)", where=where, value=int(value))
    return int(value)


def physical_memory() -> int:
    """Bytes of memory of the machine (0 when unknown)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 0


def as_int(value, where: str) -> int:
    """An integer (an integral float too; never a bool, never a float rounded silently)."""
    from .errors import InputError
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        return int(value)
    raise InputError("must be an integer", where=where, value=value)


def check_shape(shape, where: str = "shape", maps: int = 1, itemsize: int = 8,
                memory: bool = True) -> tuple:
    """The one size check before a core entry allocates: ``shape`` as a tuple of integers > 0
    (no float rounded silently, no bool), its ``maps`` arrays of ``itemsize``-byte values
    computed without overflow and (``memory``) within the machine's memory, else an InputError.
    ``memory=False``: a plane only a window of which is allocated (the caller checks that)."""
    from .errors import InputError
    try:
        dims = tuple(shape)
    except TypeError:
        raise InputError("must be a sequence of integers", where=where, value=shape) from None
    out = []
    for v in dims:
        try:
            v = as_int(v, where)
        except InputError:
            raise InputError("sizes must be integers", where=where, value=shape) from None
        if v <= 0:
            raise InputError("sizes must be > 0", where=where, value=shape)
        out.append(v)
    nbytes = itemsize * max(maps, 1)
    for v in out:                        # Python integers: no overflow
        nbytes *= v
    if nbytes >= 2**62:
        raise InputError(f"{nbytes:.3g} bytes of maps: the size overflows", where=where,
                         value=tuple(out))
    mem = physical_memory() if memory else 0
    if mem and nbytes > mem:
        raise InputError(f"needs {nbytes / 2**30:.3g} GiB of maps, more than this machine's "
                         f"{mem / 2**30:.3g} GiB", where=where, value=tuple(out))
    return tuple(out)
