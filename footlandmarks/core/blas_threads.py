"""Run a registration on one BLAS thread (best effort; no dependency).

Each fit iteration factors a K x K matrix (K = 150 nodes) and makes many small products.
OpenBLAS gives calls of that size (a Cholesky from 128 rows on) to a second thread, and
when the other core is busy (Blender drawing its window, another program) waking that
thread waits for the scheduler: 5-7 ms a call instead of 0.2 ms. On the 2-core VM with one
busy process a 5k case took 1.82 s, 0.94 s on one thread (1.0 s either way when idle, the
landmarks the same to 1e-16 m; docs/method-notes.md, "Speed").

numpy and scipy wheels each bundle their own OpenBLAS. Both are found by their file
(numpy.libs/ and scipy.libs/ on Linux and Windows, .dylibs/ on macOS; on Linux also any
OpenBLAS the process has loaded, such as a distribution's), set through their own C call for
the duration and put back afterwards. Any other BLAS (MKL, Accelerate, reference BLAS) is
left alone, and so is everything when a library cannot be found.
"""
from __future__ import annotations

import contextlib
import ctypes
import glob
import importlib
import os
import threading

# (set, get) per OpenBLAS build: numpy's 64-bit-integer one, scipy's scipy-openblas32, plain
_CALLS = (("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
          ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
          ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
          ("openblas_set_num_threads", "openblas_get_num_threads"))

_lock = threading.Lock()
_depth = 0
_saved: list = []              # [(set, previous count)] while any registration runs
_found = None                  # [(set, get)] once looked up


def _library_files() -> list:
    """The OpenBLAS files numpy and scipy bundle, where their wheels put them, and on Linux
    any other OpenBLAS the process has loaded (a distribution's numpy uses the system one)."""
    files = []
    for name in ("numpy", "scipy"):
        try:
            pkg = os.path.dirname(__import__(name).__file__)
        except Exception:                            # noqa: BLE001 (a broken install: skip)
            continue
        for folder in (os.path.join(os.path.dirname(pkg), name + ".libs"),
                       os.path.join(pkg, ".dylibs"), os.path.join(pkg, ".libs")):
            files += sorted(glob.glob(os.path.join(folder, "*openblas*")))
    try:
        with open("/proc/self/maps") as f:
            files += sorted({ln.split(None, 5)[5].strip() for ln in f
                             if "openblas" in ln and len(ln.split(None, 5)) == 6})
    except OSError:                                  # not Linux
        pass
    unique = {}
    for path in files:
        unique.setdefault(os.path.realpath(path), path)
    return list(unique.values())


def _thread_calls() -> list:
    """[(set, get)] C functions of each bundled OpenBLAS that has them."""
    global _found
    if _found is None:
        found = []                 # published whole: a caller on another thread sees all or none
        try:
            importlib.import_module("scipy.linalg")  # loads scipy's BLAS: the maps show it
        except Exception:                            # noqa: BLE001
            pass
        for path in _library_files():
            try:
                lib = ctypes.CDLL(path)              # the loaded library: the same handle
            except OSError:
                continue
            for set_name, get_name in _CALLS:
                set_fn, get_fn = getattr(lib, set_name, None), getattr(lib, get_name, None)
                if set_fn is not None and get_fn is not None:
                    set_fn.argtypes, set_fn.restype = [ctypes.c_int], None
                    get_fn.argtypes, get_fn.restype = [], ctypes.c_int
                    found.append((set_fn, get_fn))
                    break
        _found = found
    return _found


@contextlib.contextmanager
def one_blas_thread():
    """Within: numpy's and scipy's OpenBLAS use one thread. Nests and may be entered from
    several threads at once: the first in sets, the last out restores."""
    global _depth
    with _lock:
        if _depth == 0:
            for set_fn, get_fn in _thread_calls():
                try:
                    before = int(get_fn())
                    set_fn(1)
                    _saved.append((set_fn, before))
                except Exception:                    # noqa: BLE001 (never fail a fit on this)
                    pass
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                while _saved:
                    set_fn, before = _saved.pop()
                    try:
                        set_fn(before)
                    except Exception:                # noqa: BLE001
                        pass


def blas_thread_counts() -> list:
    """The thread count of each bundled OpenBLAS found (for tests and diagnostics)."""
    return [int(get_fn()) for _, get_fn in _thread_calls()]
