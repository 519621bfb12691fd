"""Ctrl-C during a bake on Blender's main thread: a ``KeyboardInterrupt``, never a cancel.

In ``blender -b`` Blender installs its own SIGINT handler (in C): the first Ctrl-C only sets an
internal break flag that Python code never sees, the second one kills Blender. So that the first
Ctrl-C stops a scripted bake, and the script with it, :func:`ctrl_c_raises` installs Python's own
handler (which raises ``KeyboardInterrupt``) for the duration of the bake and restores Blender's
afterwards. Blender's handler is not a Python object, so it is saved and restored through the C
library's ``signal()``; where that is unavailable, nothing is changed. With the ``bpy`` module
(Python is the host) Python's handler is already in place and this does nothing.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import signal
import sys
import threading

__all__ = ["ctrl_c_raises"]

_SIG_IGN = 1


def _c_signal():
    """The C library's ``signal()`` as a ctypes function, or None (Windows: each C runtime has
    its own handlers, so Blender's cannot be reached from here)."""
    if sys.platform == "win32":
        return None
    try:
        function = ctypes.CDLL(ctypes.util.find_library("c")).signal
    except (OSError, AttributeError, TypeError):
        return None
    function.restype = ctypes.c_size_t
    function.argtypes = [ctypes.c_int, ctypes.c_size_t]
    return function


@contextlib.contextmanager
def ctrl_c_raises():
    """Within the block, Ctrl-C raises ``KeyboardInterrupt`` on the main thread (see the module
    docstring); elsewhere, and where the handler cannot be restored, it changes nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)  # None: a handler installed in C (Blender's)
    c_signal = _c_signal()
    if c_signal is None and previous is None:
        yield  # a C handler that could not be put back: leave it alone
        return
    saved_c = c_signal(signal.SIGINT, _SIG_IGN) if c_signal is not None else None
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        if saved_c is not None:
            c_signal(signal.SIGINT, saved_c)  # whatever was installed in C, exactly as it was
