"""All-frequency transfer: what it costs and how its choices measure, on the benchmark scene.

Scene: ``tools/scenes.py:suzanne_on_plane`` (Suzanne, 7,958 vertices, on the ground plane) under
city (a hard sun). Measured, ratios in one run:

- bake time against SH at the same error target (Auto's 2%), shadowed and Auto (interreflected),
  interleaved, best of 3, with each bake's error against Cycles;
- the CPU cost of a new rotation in ``api.relight`` (the transfer already read) and storage;
- sampling choices against Cycles' DIRECT pass (``tests/data/cycles/city_*.npz``, 512 samples):
  rays through texel centres or jittered, 1 or 4 rays per texel, a 32 or 64 grid, SPLIT or HAAR;
- smoothness over a slow full turn (0.5 degree steps): the largest change of a vertex between
  two frames, over the sun's direct light at that vertex, for the bilinear filter and for
  nearest texels.

Writes ``benchmarks/results/allfreq.md``. Command: ``./dev bench allfreq``.
"""

from __future__ import annotations

import os
import sys
import time
import warnings

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenes  # noqa: E402  (tools/, on sys.path through common)
from bl_ext.prt_source.prt import api  # noqa: E402
from common import bundled_hdris, machine, write  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REFS = os.path.join(ROOT, "tests", "data", "cycles")


def rmse(estimate, reference):
    return float(np.sqrt(((estimate - reference) ** 2).sum() / (reference**2).sum()))


def best_of(count, fn):
    times = []
    for _ in range(count):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


#: The issue's goal: the all-frequency bake within this many times the SH bake.
BAKE_RATIO_GOAL = 1.5


def bake_times(monkey) -> list[str]:
    """Interleaved, best of 3; the error of each against Cycles (512 samples) at rotation 0."""
    pairs = (
        ("shadowed", {"method": "SHADOWED", "shadows": "SMOOTH"}, {"method": "ALL_FREQUENCY"}, "direct"),
        ("Auto (interreflected here)", {"shadows": "SMOOTH"}, {}, "full"),
    )
    lines = [
        "## Bake time at the same error target (Auto's 2%), best of 3, interleaved",
        "",
        f"Goal: the all-frequency bake within {BAKE_RATIO_GOAL} times the SH bake. Error: against Cycles at"
        " rotation 0 (DIRECT for shadowed, DIFFUSE for Auto), 512 samples.",
        "",
        "| bake | SH, s | all-frequency, s | ratio | SH rays | all-frequency rays | SH error | all-frequency error |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for label, sh_kwargs, af_kwargs, kind in pairs:
        reference = np.load(os.path.join(REFS, "city_0.0.npz"))[kind].astype(np.float64)
        times = {"sh": [], "af": []}
        rays, errors = {}, {}
        for _ in range(3):
            for key, kwargs in (("sh", sh_kwargs), ("af", af_kwargs)):
                start = time.perf_counter()
                report = api.bake([monkey], adaptive=False, **kwargs)
                times[key].append(time.perf_counter() - start)
                rays[key] = report["rays"]
                errors[key] = rmse(api.relight(monkey).astype(np.float64), reference)
        sh_s, af_s = min(times["sh"]), min(times["af"])
        lines.append(
            f"| {label} | {sh_s:.2f} | {af_s:.2f} | {af_s / sh_s:.2f} | {rays['sh'] / 1e6:.2f} M |"
            f" {rays['af'] / 1e6:.2f} M | {100 * errors['sh']:.2f}% | {100 * errors['af']:.2f}% |"
        )
        print(f"allfreq: {label}: SH {sh_s:.2f} s, all-frequency {af_s:.2f} s", flush=True)
    return lines


def relight_costs(monkey) -> list[str]:
    lines = [
        "",
        "## A new rotation in `api.relight` (CPU, the transfer already read), and storage",
        "",
        "Goal: at most 5 ms of CPU a rotation for 10k vertices (the last column scales the measured time by",
        "10,000 over the vertex count). HAAR turns and bins the map anew each rotation (the resampling is",
        "most of its time).",
        "",
        "| bake | vertices | ms a rotation | per 10k vertices | bytes a vertex |",
        "|---|---:|---:|---:|---:|",
    ]
    for label, kwargs in (
        ("SH Auto", {"shadows": "SMOOTH"}),
        ("all-frequency Auto", {}),
        ("all-frequency, HAAR", {"shadows": "SHARP", "options": {"relight": "HAAR"}}),
    ):
        report = api.bake([monkey], adaptive=False, **kwargs)
        entry = report["objects"][monkey]
        api.relight(monkey, rotation=0.0)  # reads the transfer once
        count = 20
        start = time.perf_counter()
        for k in range(count):
            api.relight(monkey, rotation=0.05 * (k + 1))
        per = (time.perf_counter() - start) / count
        lines.append(
            f"| {label} ({entry['method'].lower()}) | {entry['vertices']:,} | {1e3 * per:.1f} |"
            f" {1e7 * per / entry['vertices']:.1f} | {entry['bytes'] / entry['vertices']:.0f} |"
        )
    return lines


def sampling_choices(monkey) -> list[str]:
    refs = {
        r: np.load(os.path.join(REFS, f"city_{r:.1f}.npz"))["direct"].astype(np.float64) for r in (0.0, 1.0)
    }
    lines = [
        "",
        "## Sampling and relighting choices against Cycles DIRECT (512 samples, its noise about 1.2%)",
        "",
        "| shadowed bake | bake, s | rays | error at rotation 0 | at rotation 1 |",
        "|---|---:|---:|---:|---:|",
    ]
    variants = (
        ("SH, lmax 10, 1024 rays", {"method": "SHADOWED", "lmax": 10, "samples": 1024}),
        (
            "all-frequency, fine rays where the lights turn, the rest from 6 x 8 x 8 (default)",
            {"method": "ALL_FREQUENCY", "lmax": 6},
        ),
        (
            "all-frequency, the rest from 6 x 8 x 8 traced at 16 (`coarse_rays` 16)",
            {"method": "ALL_FREQUENCY", "lmax": 6, "options": {"coarse_rays": 16}},
        ),
        (
            "all-frequency, every texel traced",
            {"method": "ALL_FREQUENCY", "lmax": 6, "options": {"grid_rays": "ALL"}},
        ),
        (
            "all-frequency, the rest from 6 x 4 x 4",
            {"method": "ALL_FREQUENCY", "lmax": 6, "options": {"coarse_size": 4}},
        ),
        (
            "all-frequency, the rest from 6 x 16 x 16",
            {"method": "ALL_FREQUENCY", "lmax": 6, "options": {"coarse_size": 16}},
        ),
        ("all-frequency, jittered rays", {"method": "ALL_FREQUENCY", "lmax": 6, "options": {"jitter": 1.0}}),
        (
            "all-frequency, 4 rays per texel",
            {"method": "ALL_FREQUENCY", "lmax": 6, "options": {"rays_per_texel": 4}},
        ),
        (
            "all-frequency, 6 x 64 x 64 grid",
            {"method": "ALL_FREQUENCY", "lmax": 6, "options": {"cube_size": 64}},
        ),
        ("all-frequency, residual lmax 4", {"method": "ALL_FREQUENCY", "lmax": 4}),
        ("all-frequency, lmax automatic", {"method": "ALL_FREQUENCY"}),
        (
            "all-frequency, HAAR 200 terms",
            {"method": "ALL_FREQUENCY", "lmax": 6, "options": {"relight": "HAAR"}},
        ),
        (
            "all-frequency, HAAR 1000 terms",
            {"method": "ALL_FREQUENCY", "lmax": 6, "options": {"relight": "HAAR", "haar_terms": 1000}},
        ),
        (
            "all-frequency, HAAR terms for the 2% target",
            {"method": "ALL_FREQUENCY", "lmax": 6, "options": {"relight": "HAAR", "haar_terms": "AUTO"}},
        ),
    )
    for label, kwargs in variants:
        start = time.perf_counter()
        rays = api.bake([monkey], adaptive=False, **kwargs)["rays"]
        seconds = time.perf_counter() - start
        errors = [rmse(api.relight(monkey, rotation=r).astype(np.float64), ref) for r, ref in refs.items()]
        lines.append(
            f"| {label} | {seconds:.2f} | {rays / 1e6:.2f} M | {100 * errors[0]:.2f}% | {100 * errors[1]:.2f}% |"
        )
        print(
            f"allfreq: {label}: {seconds:.1f} s, {100 * errors[0]:.2f}% / {100 * errors[1]:.2f}%", flush=True
        )
    return lines


def smoothness(monkey) -> list[str]:
    steps = np.radians(np.arange(0.0, 360.0, 0.5))
    lines = [
        "",
        "## A slow full turn (720 steps of 0.5 degrees): the largest change of a vertex between two frames",
        "",
        "Relative to the range of that vertex's light over the turn (vertices whose range is at least 5% of",
        "the largest): 1 means all of it changed in one step (the sun appeared or vanished: popping); a sun",
        "crossing one fine texel (about 1.4 degrees on the default 6 x 64 x 64 grid) in 0.5 degree steps warrants",
        "about 0.36.",
        "",
        "| filter | worst jump | 99th percentile over vertices |",
        "|---|---:|---:|",
    ]
    for filter_ in ("BILINEAR", "NEAREST"):
        api.bake([monkey], adaptive=False, method="ALL_FREQUENCY", lmax=6, options={"filter": filter_})
        frames = np.array([api.relight(monkey, rotation=a)[:, 0] for a in steps])
        span = frames.max(axis=0) - frames.min(axis=0)
        jumps = np.abs(np.diff(np.concatenate([frames, frames[:1]]), axis=0)).max(axis=0)
        keep = span > 0.05 * span.max()
        ratio = jumps[keep] / span[keep]
        lines.append(f"| {filter_.lower()} | {ratio.max():.2f} | {np.percentile(ratio, 99):.2f} |")
    return lines


def main() -> None:
    warnings.simplefilter("ignore")
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    monkey, _ = scenes.suzanne_on_plane(bpy)
    scenes.environment_world(bpy, bundled_hdris()["city"])
    api.bake([monkey], method="SHADOWED", lmax=2, samples=16)  # warm-up
    lines = [
        "# All-frequency transfer: costs and choices",
        "",
        f"Machine: {machine()}. Command: `./dev bench allfreq`. Scene: Suzanne (7,958 vertices) on the ground",
        "plane under city.exr (a sun of 3.5e4). Every bake with Adaptive Detail off: the errors are per vertex,"
        " against Cycles' bake of the same vertices.",
        "",
    ]
    lines += bake_times(monkey)
    lines += relight_costs(monkey)
    lines += sampling_choices(monkey)
    lines += smoothness(monkey)
    print(write("allfreq.md", "\n".join(lines) + "\n"))


main()
