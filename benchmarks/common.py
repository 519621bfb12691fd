"""Shared helpers of the benchmark scripts (not shipped in the zip)."""

from __future__ import annotations

import os
import platform
import sys
import time
import warnings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(ROOT, "benchmarks", "results")
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tools"))

from bundled import bundled_hdris as _bundled_hdris  # noqa: E402


def bundled_hdris() -> dict[str, str]:
    maps = _bundled_hdris()
    if not maps:
        raise SystemExit("benchmarks need the bpy wheel's HDRIs: run through ./dev bench")
    return maps


def load_hdri(path):
    from prt_addon import envmap

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", envmap.EnvmapWarning)
        return envmap.load(path)


def best_time(fn, *, repeat: int = 7, number: int = 1) -> float:
    """Best of ``repeat`` runs of ``number`` calls, seconds per call."""
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def machine() -> str:
    import numpy

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            cpu = next(line.split(":", 1)[1].strip() for line in handle if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {numpy.__version__}"


def write(name: str, text: str) -> str:
    os.makedirs(RESULTS, exist_ok=True)
    path = os.path.join(RESULTS, name)
    with open(path, "w", encoding="utf-8") as handle:
        handle.write(text)
    return path


# -- frames against Cycles, per 4x4-pixel box (Cycles' per-pixel noise averages out) -----------

#: Pixels a side of the boxes frames are compared over.
BOX = 4


def boxes(image):
    """Mean colour of each BOX x BOX box of an ``(H, W, >=3)`` image, ``(H/BOX, W/BOX, 3)``."""
    import numpy as np

    h, w = image.shape[0] // BOX * BOX, image.shape[1] // BOX * BOX
    return np.asarray(image)[:h, :w, :3].reshape(h // BOX, BOX, w // BOX, BOX, 3).mean(axis=(1, 3))


def full_boxes(mask):
    """Boxes all of whose pixels are in ``mask`` (one pixel in from its outline)."""
    inside = mask.copy()
    inside[1:-1, 1:-1] &= mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    h, w = inside.shape[0] // BOX * BOX, inside.shape[1] // BOX * BOX
    return inside[:h, :w].reshape(h // BOX, BOX, w // BOX, BOX).all(axis=(1, 3))


def box_rmse(prt, cycles, where) -> float:
    """Relative RMSE of the boxes ``where`` (a box mask) of ``prt`` against ``cycles``."""
    import math

    p, c = boxes(prt)[where], boxes(cycles)[where]
    return math.sqrt(((p - c) ** 2).sum() / max((c**2).sum(), 1e-30)) if len(c) else float("nan")


def heat(relative):
    """Per-box relative error as colours (black 0, red 0.1, yellow 0.2, white 0.3), one box a
    BOX x BOX block of pixels (linear RGB, for a PNG writer that encodes sRGB)."""
    import numpy as np

    t = np.clip(relative / 0.3, 0.0, 1.0)
    rgb = np.stack([np.clip(3 * t, 0, 1), np.clip(3 * t - 1, 0, 1), np.clip(3 * t - 2, 0, 1)], axis=-1)
    return np.repeat(np.repeat(rgb**2.2, BOX, axis=0), BOX, axis=1)
