"""Progress and cancellation shared by every phase of a bake.

One :class:`Progress` object travels with a bake through all its phases (Auto's pilots, the
bounce-source pilot, the transfer computation, encoding). Engine loops call it as
``progress(done, total)`` after each batch; when the bake was cancelled (:meth:`Progress.cancel`,
from any thread, e.g. Esc in the UI) that call raises :class:`Cancelled`. A real
``KeyboardInterrupt`` (Ctrl-C in ``blender -b``) is never turned into a cancel: it propagates
and stops the script.

Plain callables are accepted wherever a progress object is: ``progress(done, total)`` returning
True cancels (raising :class:`Cancelled` in the engine loop that called it).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

__all__ = ["Cancelled", "Progress", "report", "scaled", "PHASES"]

#: The phases of a bake, in order, and the words the status line uses for them.
PHASES = {
    "plan": "choosing settings",
    "adapt": "adding detail",
    "refine": "checking bounce sources",
    "compute": "baking",
    "encode": "encoding",
}
#: Each phase's share of a progress bar over the whole bake (typical shares of the time).
WEIGHTS = {"plan": 0.12, "adapt": 0.08, "refine": 0.05, "compute": 0.7, "encode": 0.05}


class Cancelled(Exception):
    """The bake was cancelled (Esc in the UI, :meth:`Progress.cancel` from a script)."""


def scaled(progress, lo: float, hi: float):
    """A progress callable that maps a loop's ``(done, total)`` onto ``[lo, hi]`` of ``progress``
    (for a phase made of several loops, such as Auto's pilots); None stays None."""
    if progress is None:
        return None
    units = 10_000

    def call(done: int, total: int):
        return progress(round(units * (lo + (hi - lo) * done / max(1, total))), units)

    return call


def report(progress, done: int, total: int) -> None:
    """Tell ``progress`` (a :class:`Progress`, a plain callable or None) how far a loop is.

    Raises :class:`Cancelled` when the bake was cancelled (a plain callable cancels by
    returning True).
    """
    if progress is not None and progress(done, total):
        raise Cancelled("bake cancelled")


class Progress:
    """Thread-safe progress of a bake: the current phase, its fraction, and a cancel flag.

    Parameters
    ----------
    on_update : callable, optional
        ``on_update(progress)`` after every update (called on the thread doing the work; it
        must not touch Blender data).
    """

    def __init__(self, on_update: Callable[[Progress], None] | None = None):
        self._cancel = threading.Event()
        self._lock = threading.Lock()
        self._on_update = on_update
        self.phase = "plan"
        self.fraction = 0.0  # of the current phase
        self.started = time.perf_counter()
        self.phase_started = self.started

    # -- cancelling ------------------------------------------------------------------------
    def cancel(self) -> None:
        """Ask the bake to stop at its next progress report (any thread)."""
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    def check(self) -> None:
        """Raise :class:`Cancelled` if the bake was cancelled."""
        if self._cancel.is_set():
            raise Cancelled("bake cancelled")

    # -- phases ----------------------------------------------------------------------------
    def begin(self, phase: str) -> None:
        """Start a phase (one of :data:`PHASES`); its fraction restarts at 0."""
        if phase not in PHASES:
            raise ValueError(f"unknown bake phase {phase!r}; known: {', '.join(PHASES)}")
        self.check()
        with self._lock:
            self.phase = phase
            self.fraction = 0.0
            self.phase_started = time.perf_counter()
        self._notify()

    def __call__(self, done: int, total: int) -> bool:
        with self._lock:
            self.fraction = min(1.0, done / max(1, total))
        self._notify()
        self.check()
        return False

    def _notify(self) -> None:
        if self._on_update is not None:
            self._on_update(self)

    @property
    def overall(self) -> float:
        """Fraction of the whole bake, phases weighted by :data:`WEIGHTS` (for a progress bar)."""
        done = sum(WEIGHTS[p] for p in PHASES if list(PHASES).index(p) < list(PHASES).index(self.phase))
        return min(1.0, done + WEIGHTS[self.phase] * self.fraction)

    # -- words -----------------------------------------------------------------------------
    def seconds_left(self) -> float | None:
        """Estimated seconds left in the compute phase (None before it has started)."""
        if self.phase != "compute" or self.fraction <= 0.0:
            return None
        elapsed = time.perf_counter() - self.phase_started
        return elapsed * (1.0 - self.fraction) / self.fraction

    def status_line(self) -> str:
        """``'Bake: baking 45%, about 12 s left (Esc to cancel)'``."""
        left = self.seconds_left()
        eta = f", about {left:.0f} s left" if left is not None else ""
        return f"Bake: {PHASES[self.phase]} {100 * self.fraction:.0f}%{eta} (Esc to cancel)"
