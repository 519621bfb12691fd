"""Keeping numpy's BLAS to one thread while the baker's own threads run.

OpenBLAS starts one thread per core for a matrix product and spins while it waits; next to our
ray-casting threads that oversubscribes the cores (measured here: two bake threads ran no faster
than one until BLAS was limited to one thread). :func:`single_threaded` finds the OpenBLAS that
numpy loaded (the same symbols threadpoolctl uses: ``openblas_set_num_threads`` and its
``scipy_``/``64_`` variants) and sets one thread for the duration, restoring the old count after.
Where no OpenBLAS is found (Accelerate on macOS, MKL), it does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import glob
import os

__all__ = ["single_threaded", "openblas_threads"]

_PREFIXES = ("scipy_openblas", "openblas")
_SUFFIXES = ("64_", "_64_", "")
_lib = None
_probed = False


def _candidates() -> list[str]:
    import numpy

    base = os.path.dirname(numpy.__file__)
    found = glob.glob(os.path.join(base, "..", "numpy.libs", "*openblas*"))  # Linux wheels
    found += glob.glob(os.path.join(base, ".dylibs", "*openblas*"))  # macOS wheels
    found += glob.glob(os.path.join(base, "..", "numpy.libs", "*.dll")) + glob.glob(
        os.path.join(base, ".libs", "*.dll")
    )
    return found


def _functions():
    global _lib, _probed
    if not _probed:
        _probed = True
        for path in _candidates():
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for prefix in _PREFIXES:
                for suffix in _SUFFIXES:
                    try:
                        setter = getattr(lib, f"{prefix}_set_num_threads{suffix}")
                        getter = getattr(lib, f"{prefix}_get_num_threads{suffix}")
                    except AttributeError:
                        continue
                    setter.argtypes, setter.restype = [ctypes.c_int], None
                    getter.argtypes, getter.restype = [], ctypes.c_int
                    _lib = (getter, setter)
                    return _lib
    return _lib


def openblas_threads() -> int | None:
    """OpenBLAS's current thread count, or None when numpy does not use a findable OpenBLAS."""
    functions = _functions()
    return None if functions is None else int(functions[0]())


@contextlib.contextmanager
def single_threaded():
    """Run the body with numpy's OpenBLAS limited to one thread (a no-op without OpenBLAS)."""
    functions = _functions()
    if functions is None:
        yield
        return
    getter, setter = functions
    previous = int(getter())
    setter(1)
    try:
        yield
    finally:
        setter(previous)
