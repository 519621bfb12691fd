"""PRT transfer against Cycles vertex bakes (the committed references in tests/data/cycles).

Scene: tools/scenes.py suzanne_on_plane (Suzanne, 2 subdivision levels, 7,958 vertices, on a
ground plane, grey albedo 0.8). Each mode is baked once at lmax 8 (lower lmax by truncating the
same transfer, which is exactly what a bake at that lmax gives) and relit under each HDRI and
rotation; the comparison is per vertex against Cycles DIFFUSE {COLOR, DIRECT} (unshadowed,
shadowed) or {COLOR, DIRECT, INDIRECT} (interreflected).

Metrics: relative RMSE over vertices (RGB), and the 99th percentile of per-vertex relative error
``|prt - cycles| / max(|cycles|, 0.05 mean |cycles|)`` (sums over RGB; the floor keeps fully
occluded vertices from dividing by zero). Writes benchmarks/results/cycles_accuracy.md.
Run: ./dev run benchmarks/accuracy_cycles.py
"""

from __future__ import annotations

import glob
import math
import os
import sys
import time

import bpy
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools"))
import bundled  # noqa: E402
import scenes  # noqa: E402
from bl_ext.prt_source.prt import api  # noqa: E402
from bl_ext.prt_source.prt.prt_addon import envmap, sh  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REFS = os.path.join(ROOT, "tests", "data", "cycles")


def metrics(prt, cycles):
    rmse = math.sqrt(((prt - cycles) ** 2).sum() / (cycles**2).sum())
    scale = np.abs(cycles).sum(axis=1)
    rel = np.abs(prt - cycles).sum(axis=1) / np.maximum(scale, 0.05 * scale.mean())
    return rmse, float(np.percentile(rel, 99))


def relight_truncated(values, coeffs, rotation, lmax, albedo):
    n = sh.n_coeffs(lmax)
    lighting = sh.rotation_matrix(sh.mapping_node_rotation(rotation), lmax) @ coeffs[:n]
    if values.ndim == 3:
        e = np.einsum("vkc,kc->vc", values[:, :n].astype(np.float64), lighting)
    else:
        e = values[:, :n].astype(np.float64) @ lighting
    return np.maximum(albedo / np.pi * e, 0.0)


def main(samples: int = 1024) -> None:
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    monkey, _ = scenes.suzanne_on_plane(bpy)
    obj = bpy.data.objects[monkey]
    maps = bundled.bundled_hdris()
    refs = sorted(glob.glob(os.path.join(REFS, "*.npz")))
    baked = {}
    for mode in ("UNSHADOWED", "SHADOWED", "INTERREFLECTED"):
        start = time.perf_counter()
        report = api.bake([monkey], method=mode, lmax=8, samples=samples)
        baked[mode] = (api.read_bake(obj)["values"], time.perf_counter() - start, report)
    albedo = api.read_bake(obj)["albedo"]
    lines = [
        "# PRT against Cycles vertex bakes",
        "",
        f"Suzanne (7,958 vertices) on a plane, albedo 0.8; PRT {samples} rays per vertex, Cycles "
        f"{int(np.load(refs[0])['samples'])} samples. Command: `./dev run benchmarks/accuracy_cycles.py`.",
        "Relative RMSE / 99th percentile of per-vertex relative error, in %.",
        "",
        "Bake times here (lmax 8): "
        + ", ".join(
            f"{mode.lower()} {seconds:.1f} s ({r['rays'] / 1e6:.1f} M rays)"
            for mode, (_, seconds, r) in baked.items()
        )
        + ".",
        "",
        "| HDRI | rotation | mode | lmax 2 | lmax 4 | lmax 6 | lmax 8 |",
        "|---|---:|---|---|---|---|---|",
    ]
    for path in refs:
        name, rotation = os.path.basename(path)[:-4].rsplit("_", 1)
        rotation = float(rotation)
        ref = np.load(path)
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", envmap.EnvmapWarning)
            coeffs = sh.project_equirect(envmap.load(maps[name]), 8)
        for mode, (values, _, _) in baked.items():
            target = ref["full" if mode == "INTERREFLECTED" else "direct"].astype(np.float64)
            cells = []
            for lmax in (2, 4, 6, 8):
                rmse, p99 = metrics(relight_truncated(values, coeffs, rotation, lmax, albedo), target)
                cells.append(f"{100 * rmse:.1f} / {100 * p99:.0f}")
            lines.append(f"| {name} | {rotation:.1f} | {mode.lower()} | " + " | ".join(cells) + " |")
    # Time to a given error: Cycles at fewer samples against the same reference, and PRT.
    reference = np.load(os.path.join(REFS, "forest_0.0.npz"))["direct"].astype(np.float64)
    scenes.environment_world(bpy, maps["forest"])
    values, seconds, report = baked["SHADOWED"]
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", envmap.EnvmapWarning)
        coeffs = sh.project_equirect(envmap.load(maps["forest"]), 8)
    prt_error = metrics(relight_truncated(values, coeffs, 0.0, 8, albedo), reference)[0]
    start = time.perf_counter()
    for _ in range(20):
        api.relight(monkey)
    relight_ms = (time.perf_counter() - start) / 20 * 1e3
    lines += [
        "",
        "## Time to an error (forest, rotation 0, shadowed / Cycles DIRECT, against the reference above)",
        "",
        "| method | time, s | relative RMSE |",
        "|---|---:|---:|",
        f"| PRT bake, shadowed, lmax 8, {samples} rays per vertex | {seconds:.2f} | {100 * prt_error:.1f}% |",
    ]
    for cycles_samples in (16, 32, 64, 128):
        start = time.perf_counter()
        colors = scenes.cycles_vertex_bake(bpy, monkey, {"COLOR", "DIRECT"}, cycles_samples)
        took = time.perf_counter() - start
        lines.append(
            f"| Cycles vertex bake, {cycles_samples} samples | {took:.2f} | {100 * metrics(colors, reference)[0]:.1f}% |"
        )
    lines += [
        "",
        f"A new HDRI rotation: PRT `api.relight` {relight_ms:.1f} ms (7,958 vertices, lmax 8) against a full Cycles",
        "re-bake (the rows above).",
    ]
    path = os.path.join(ROOT, "benchmarks", "results", "cycles_accuracy.md")
    with open(path, "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines) + "\n")
    print(path)


main(int(os.environ.get("PRT_SAMPLES", "1024")))
