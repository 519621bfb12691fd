"""All-frequency transfer: what it costs and how its choices measure, on the benchmark scene.

Scene: ``tools/scenes.py:suzanne_on_plane`` (Suzanne, 7,958 vertices, on the ground plane) under
city (a hard sun). Measured, ratios in one run:

- bake time against SH at the same error target (Auto's 2%), shadowed and Auto (interreflected),
  interleaved, best of 2;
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


def bake_times(monkey) -> list[str]:
    pairs = (
        ("shadowed", {"mode": "SHADOWED", "basis": "SH"}, {"mode": "ALL_FREQUENCY"}),
        ("Auto (interreflected here)", {"basis": "SH"}, {}),
    )
    lines = [
        "## Bake time at the same error target (Auto's 2%), best of 2, interleaved",
        "",
        "| bake | SH, s | all-frequency, s | ratio | SH rays | all-frequency rays |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for label, sh_kwargs, af_kwargs in pairs:
        sh_t, af_t = [], []
        for _ in range(2):
            sh_t.append(best_of(1, lambda kw=sh_kwargs: api.bake([monkey], **kw)))
            sh_rays = api.bake([monkey], **sh_kwargs)["rays"]
            af_t.append(best_of(1, lambda kw=af_kwargs: api.bake([monkey], **kw)))
            af_rays = api.bake([monkey], **af_kwargs)["rays"]
        lines.append(
            f"| {label} | {min(sh_t):.2f} | {min(af_t):.2f} | {min(af_t) / min(sh_t):.2f} | {sh_rays / 1e6:.1f} M |"
            f" {af_rays / 1e6:.1f} M |"
        )
    return lines


def relight_costs(monkey) -> list[str]:
    lines = [
        "",
        "## A new rotation in `api.relight` (CPU, the transfer already read), and storage",
        "",
        "| bake | vertices | ms a rotation | bytes a vertex |",
        "|---|---:|---:|---:|",
    ]
    for label, kwargs in (
        ("SH Auto", {"basis": "SH"}),
        ("all-frequency Auto", {}),
        ("all-frequency, HAAR", {"basis": "CUBE", "options": {"relight": "HAAR"}}),
    ):
        report = api.bake([monkey], **kwargs)
        entry = report["objects"][monkey]
        api.relight(monkey, rotation=0.0)  # reads the transfer once
        count = 20
        start = time.perf_counter()
        for k in range(count):
            api.relight(monkey, rotation=0.05 * (k + 1))
        per = (time.perf_counter() - start) / count
        lines.append(
            f"| {label} ({entry['mode'].lower()}) | {entry['vertices']:,} | {1e3 * per:.1f} |"
            f" {entry['bytes'] / entry['vertices']:.0f} |"
        )
    return lines


def sampling_choices(monkey) -> list[str]:
    refs = {
        r: np.load(os.path.join(REFS, f"city_{r:.1f}.npz"))["direct"].astype(np.float64) for r in (0.0, 1.0)
    }
    lines = [
        "",
        "## Sampling and relighting choices against Cycles DIRECT (512 samples, its noise about 1.5%)",
        "",
        "| shadowed bake | bake, s | error at rotation 0 | at rotation 1 |",
        "|---|---:|---:|---:|",
    ]
    variants = (
        ("SH, lmax 10, 1024 rays", {"mode": "SHADOWED", "lmax": 10, "samples": 1024}),
        ("all-frequency, rays through texel centres (default)", {"mode": "ALL_FREQUENCY", "lmax": 6}),
        ("all-frequency, jittered rays", {"mode": "ALL_FREQUENCY", "lmax": 6, "options": {"jitter": 1.0}}),
        (
            "all-frequency, 4 rays per texel",
            {"mode": "ALL_FREQUENCY", "lmax": 6, "options": {"rays_per_texel": 4}},
        ),
        (
            "all-frequency, 6 x 64 x 64 grid",
            {"mode": "ALL_FREQUENCY", "lmax": 6, "options": {"cube_size": 64}},
        ),
        ("all-frequency, residual lmax 4", {"mode": "ALL_FREQUENCY", "lmax": 4}),
        (
            "all-frequency, HAAR 200 terms",
            {"mode": "ALL_FREQUENCY", "lmax": 6, "options": {"relight": "HAAR"}},
        ),
        (
            "all-frequency, HAAR 1000 terms",
            {"mode": "ALL_FREQUENCY", "lmax": 6, "options": {"relight": "HAAR", "haar_terms": 1000}},
        ),
    )
    for label, kwargs in variants:
        start = time.perf_counter()
        api.bake([monkey], **kwargs)
        seconds = time.perf_counter() - start
        errors = [rmse(api.relight(monkey, rotation=r).astype(np.float64), ref) for r, ref in refs.items()]
        lines.append(f"| {label} | {seconds:.1f} | {100 * errors[0]:.2f}% | {100 * errors[1]:.2f}% |")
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
        "crossing one texel (about 2.8 degrees) in 0.5 degree steps warrants about 0.18.",
        "",
        "| filter | worst jump | 99th percentile over vertices |",
        "|---|---:|---:|",
    ]
    for filter_ in ("BILINEAR", "NEAREST"):
        api.bake([monkey], mode="ALL_FREQUENCY", lmax=6, options={"filter": filter_})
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
    api.bake([monkey], mode="SHADOWED", lmax=2, samples=16)  # warm-up
    lines = [
        "# All-frequency transfer: costs and choices",
        "",
        f"Machine: {machine()}. Command: `./dev bench allfreq`. Scene: Suzanne (7,958 vertices) on the ground",
        "plane under city.exr (a sun of 3.5e4).",
        "",
    ]
    lines += bake_times(monkey)
    lines += relight_costs(monkey)
    lines += sampling_choices(monkey)
    lines += smoothness(monkey)
    print(write("allfreq.md", "\n".join(lines) + "\n"))


main()
