"""Where the interreflected bake's time goes, against the shadowed bake of the same rays.

The benchmark scene (Suzanne, two subdivision levels, on a ground plane; forest.exr), lmax 8
and 12, 1024 rays a vertex: the shadowed bake and the interreflected bake with 4 bounces, each
timed unprofiled (best of 3, alternating, the add-on's thread count), at lmax 8 on 1 and on 2
threads, and then once under
cProfile on one thread
(cProfile sees only the calling thread, so the profiled runs use ``threads=1``). Writes
``benchmarks/results/interreflection_profile.md``: the times, their ratio, the thread scaling,
and the functions
that take the most time of the profiled interreflected bake (own time and with callees).

Usage: ./dev bench profile_interreflection
"""

from __future__ import annotations

import cProfile
import io
import os
import pstats
import sys
import time
import warnings

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import scenes  # noqa: E402  (tools/, on sys.path through common)
from bl_ext.prt_source.prt import api  # noqa: E402
from common import bundled_hdris, machine, write  # noqa: E402

LMAX, SAMPLES, BOUNCES = 8, 1024, 4
LMAXES = (8, 12)  # the goal: at most 2x the shadowed bake at both
TOP = 22


def _bake(monkey, mode, threads=None, lmax=LMAX):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        kwargs = {"bounces": BOUNCES} if mode == "INTERREFLECTED" else {}
        return api.bake(
            [monkey], method=mode, lmax=lmax, samples=SAMPLES, refine=False, threads=threads, **kwargs
        )


def _table(stats: pstats.Stats, key: str, total: float) -> list[str]:
    stats.sort_stats(key)
    rows = [
        "| function | calls | own, s | with callees, s | share of the bake |",
        "|---|---:|---:|---:|---:|",
    ]
    width = stats.fcn_list[:TOP] if stats.fcn_list else []
    for func in width:
        cc, nc, tt, ct, _ = stats.stats[func]
        filename, line, name = func
        where = f"{os.path.basename(filename)}:{line} {name}" if line else name
        share = (tt if key == "tottime" else ct) / total
        rows.append(f"| `{where}` | {nc:,} | {tt:.2f} | {ct:.2f} | {100 * share:.0f}% |")
    return rows


def main() -> None:
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    monkey, _ = scenes.suzanne_on_plane(bpy, subdivisions=2)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    _bake(monkey, "SHADOWED")  # warm-up: imports, the first Embree scene
    timings = {}
    for lmax in LMAXES:  # the two bakes alternate, so a slow spell of the machine hits both
        for _ in range(3):
            for mode in ("SHADOWED", "INTERREFLECTED"):
                start = time.perf_counter()
                _bake(monkey, mode, lmax=lmax)
                seconds = time.perf_counter() - start
                timings[mode, lmax] = min(timings.get((mode, lmax), float("inf")), seconds)
    scaling = {}
    for mode in ("SHADOWED", "INTERREFLECTED"):
        for threads in (1, 2):
            best = float("inf")
            for _ in range(2):
                start = time.perf_counter()
                _bake(monkey, mode, threads=threads)
                best = min(best, time.perf_counter() - start)
            scaling[mode, threads] = best
    profiles = {}
    for mode in ("SHADOWED", "INTERREFLECTED"):
        profiler = cProfile.Profile()
        start = time.perf_counter()
        profiler.enable()
        _bake(monkey, mode, threads=1)
        profiler.disable()
        profiles[mode] = (profiler, time.perf_counter() - start)
    vertices = len(bpy.data.objects[monkey].data.vertices)
    lines = [
        "# The interreflected bake, profiled",
        "",
        f"Machine: {machine()}. Command: `./dev bench profile_interreflection`. Suzanne ({vertices:,}"
        f" vertices) on a ground plane, forest.exr, lmax {' and '.join(map(str, LMAXES))}, {SAMPLES} rays"
        " a vertex, bounce-source refinement off (so both bakes trace the same rays from Suzanne). The"
        " shadowed bake asks Embree for any hit, the interreflected one for the nearest hit (the"
        " bounces need the hit point); its bounces are block-dense matrix products.",
        "",
        "| bake | lmax | seconds (best of 3, default threads) | against shadowed |",
        "|---|---:|---:|---:|",
    ]
    for lmax in LMAXES:
        for mode, label in (
            ("SHADOWED", "shadowed"),
            ("INTERREFLECTED", f"interreflected, {BOUNCES} bounces"),
        ):
            seconds = timings[mode, lmax]
            lines.append(f"| {label} | {lmax} | {seconds:.2f} | {seconds / timings['SHADOWED', lmax]:.2f}x |")
    lines += [
        "",
        f"Profiled on one thread at lmax {LMAX}: shadowed {profiles['SHADOWED'][1]:.2f} s,"
        f" interreflected {profiles['INTERREFLECTED'][1]:.2f} s.",
    ]
    lines += [
        "",
        "## Threads (best of 2 each)",
        "",
        "| bake | 1 thread, s | 2 threads, s | speed-up |",
        "|---|---:|---:|---:|",
        *(
            f"| {mode.lower()} | {scaling[mode, 1]:.2f} | {scaling[mode, 2]:.2f} |"
            f" {scaling[mode, 1] / scaling[mode, 2]:.2f}x |"
            for mode in ("SHADOWED", "INTERREFLECTED")
        ),
    ]
    profiler, total = profiles["INTERREFLECTED"]
    stats = pstats.Stats(profiler, stream=io.StringIO())
    lines += [
        "",
        f"## The interreflected bake on one thread: the {TOP} functions with the most time of their own",
        "",
        *_table(stats, "tottime", total),
        "",
        "## The same, by time with callees (the phases and what they call)",
        "",
        *_table(stats, "cumulative", total),
        "",
    ]
    print(write("interreflection_profile.md", "\n".join(lines)))


main()
