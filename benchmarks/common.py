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
