"""All-frequency against SH through full turns of the HDRI, against committed Cycles bakes.

Scene: ``tools/scenes.py:suzanne_on_plane`` (Suzanne, 7,958 vertices, on the ground plane, grey
0.8). References: Cycles DIFFUSE {COLOR, DIRECT, INDIRECT} vertex bakes of
``tests/data/cycles/sweep/`` (``tools/cycles_references.py --sweep``): 16 rotations of the sun
maps (city, sunrise, interior, night) at 512 samples, 8 of the smooth ones (forest, courtyard,
studio) at 256; each file records its sample count.

For each map, Suzanne is baked once per setting with the World at rotation 0 and relit at every
reference rotation (``api.relight(rotation=)``, the Mapping node's sense):

- SH Auto: ``api.bake(shadows='SMOOTH')`` (Auto as before the all-frequency method);
- Auto: ``api.bake()`` (the default: all-frequency where the lighting has a peak);
- all-frequency forced (``shadows='SHARP'``), relit SPLIT and HAAR (``options={'relight': ...}``,
  200 terms and 'AUTO' terms for the error target).

Error: relative RMSE per vertex against Cycles (Cycles' own noise: 256 samples differ from 1024
by 1.8 to 2.0% on this scene, so about 1.7% at 256 and 1.2% at 512 by ``n^-1/2``).
Writes ``benchmarks/results/rotation_sweep.md`` and ``rotation_sweep.png``.
Command: ``./dev bench rotation_sweep``.
"""

from __future__ import annotations

import glob
import os
import platform
import sys
import time
import warnings

import bpy
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tools"))
import bundled  # noqa: E402
import scenes  # noqa: E402
from bl_ext.prt_source.prt import api  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REFS = os.path.join(ROOT, "tests", "data", "cycles", "sweep")
OUT = os.path.join(ROOT, "benchmarks", "results")
SUN_MAPS = ("city", "sunrise", "interior", "night")
SMOOTH_MAPS = ("forest", "courtyard", "studio")
QUICK = os.environ.get("PRT_BENCH_QUICK") == "1"

SETTINGS = {
    "SH Auto": {"shadows": "SMOOTH"},
    "Auto": {},
    "all-frequency (SPLIT)": {"shadows": "SHARP"},
    "all-frequency (HAAR)": {"shadows": "SHARP", "options": {"relight": "HAAR"}},
    "all-frequency (HAAR, terms for the target)": {
        "shadows": "SHARP",
        "options": {"relight": "HAAR", "haar_terms": "AUTO"},
    },
}
#: The issue's goals: all-frequency Auto's worst error on the sun maps, and no worse than SH on
#: the smooth maps (within Cycles' noise, 0.2 points).
SUN_GOAL = 0.035
SMOOTH_SLACK = 0.002


def references(name: str) -> list[tuple[float, np.ndarray]]:
    rows = []
    for path in sorted(glob.glob(os.path.join(REFS, f"{name}_*of*.npz"))):
        data = np.load(path)
        rows.append((float(data["rotation"]), data["full"].astype(np.float64)))
    return rows[::4] if QUICK else rows


def reference_samples(name: str) -> int:
    paths = sorted(glob.glob(os.path.join(REFS, f"{name}_*of*.npz")))
    return int(np.load(paths[0])["samples"]) if paths else 0


def relative_rmse(estimate: np.ndarray, reference: np.ndarray) -> float:
    return float(np.sqrt(((estimate - reference) ** 2).sum() / (reference**2).sum()))


def sweep(name: str, monkey: str) -> dict:
    refs = references(name)
    scenes.environment_world(bpy, bundled.bundled_hdris()[name])
    results = {}
    for label, kwargs in SETTINGS.items():
        start = time.perf_counter()
        report = api.bake([monkey], **kwargs)
        seconds = time.perf_counter() - start
        entry = report["objects"][monkey]
        errors = [relative_rmse(api.relight(monkey, rotation=angle), ref) for angle, ref in refs]
        start = time.perf_counter()
        for angle, _ in refs[:8]:
            api.relight(monkey, rotation=angle + 0.01)
        relight_s = (time.perf_counter() - start) / min(8, len(refs))
        results[label] = {
            "method": entry["method"],
            "lmax": entry["lmax"],
            "bake_s": seconds,
            "relight_s": relight_s,
            "bytes_per_vertex": entry["bytes"] / entry["vertices"],
            "errors": errors,
            "angles": [angle for angle, _ in refs],
            "reason": entry["reasons"].get("lighting", ""),
        }
        print(
            f"sweep: {name} {label}: {entry['method'].lower()} lmax {entry['lmax']}, bake {seconds:.1f} s,"
            f" worst {100 * max(errors):.1f}%, median {100 * float(np.median(errors)):.1f}%",
            flush=True,
        )
    return results


def plot(all_results: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(all_results)
    fig, axes = plt.subplots(
        2, (len(names) + 1) // 2, figsize=(4 * ((len(names) + 1) // 2), 6.5), squeeze=False
    )
    for ax, name in zip(axes.ravel(), names, strict=False):
        for label, style in (("SH Auto", "o-"), ("Auto", "s-"), ("all-frequency (HAAR)", "^:")):
            row = all_results[name][label]
            ax.plot(
                np.degrees(row["angles"]), 100 * np.array(row["errors"]), style, label=label, markersize=3
            )
        ax.axhline(3.5, color="grey", linewidth=0.8, linestyle="--")
        ax.set_title(name)
        ax.set_xlabel("HDRI rotation (degrees)")
        ax.set_ylabel("error against Cycles (%)")
        ax.set_ylim(bottom=0)
    for ax in axes.ravel()[len(names) :]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def write_report(all_results: dict, path: str) -> None:
    lines = [
        "# All-frequency against SH through full turns of the HDRI",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Blender {bpy.app.version_string}."
        " Command: `./dev bench rotation_sweep`.",
        "Suzanne (7,958 vertices) on the ground plane, grey 0.8. Error: relative RMSE per vertex against Cycles"
        " DIFFUSE {COLOR, DIRECT, INDIRECT} (`tests/data/cycles/sweep/`, the samples per map below; Cycles' own"
        " noise: about 1.7% at 256 samples, 1.2% at 512, from 256 against 1024 differing by 1.8 to 2.0%), at every rotation of the sweep (16 for the sun"
        " maps, 8 for the smooth ones). Bake and relight times are of one run on a shared machine.",
        "",
        "| HDRI (Cycles samples) | setting | baked as | lmax | bake, s | relight, ms | bytes a vertex | worst | median |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, results in all_results.items():
        for label, row in results.items():
            errors = np.array(row["errors"])
            lines.append(
                f"| {name} ({reference_samples(name)}) | {label} | {row['method'].lower()} | {row['lmax']} |"
                f" {row['bake_s']:.2f} | {1000 * row['relight_s']:.1f} | {row['bytes_per_vertex']:.0f} |"
                f" {100 * errors.max():.2f}% | {100 * float(np.median(errors)):.2f}% |"
            )
    lines += ["", "Against the goals (all-frequency Auto, 'Auto' above, against SH Auto):", ""]
    for name, results in all_results.items():
        auto_worst, sh_worst = max(results["Auto"]["errors"]), max(results["SH Auto"]["errors"])
        if name in SUN_MAPS:
            verdict = "met" if auto_worst <= SUN_GOAL else "missed"
            lines.append(
                f"- {name}: worst {100 * auto_worst:.2f}% against SH's {100 * sh_worst:.2f}%; goal at most"
                f" {100 * SUN_GOAL:.1f}%: {verdict}"
            )
        else:
            verdict = "met" if auto_worst <= sh_worst + SMOOTH_SLACK else "missed"
            lines.append(
                f"- {name}: worst {100 * auto_worst:.2f}% against SH's {100 * sh_worst:.2f}%; goal no worse"
                f" than SH (within {100 * SMOOTH_SLACK:.1f} points): {verdict}"
            )
    lines += ["", "Why Auto chose as it did (the lighting reason of each map):", ""]
    for name, results in all_results.items():
        lines.append(f"- {name}: {results['Auto']['reason'] or 'unshadowed'}")
    lines += ["", "![error against rotation](rotation_sweep.png)", ""]
    with open(path, "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines))


def main() -> None:
    warnings.simplefilter("ignore")
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    monkey, _plane = scenes.suzanne_on_plane(bpy)
    maps = [m for m in os.environ.get("PRT_SWEEP_MAPS", "").split(",") if m] or SUN_MAPS + SMOOTH_MAPS
    all_results = {name: sweep(name, monkey) for name in maps if references(name)}
    os.makedirs(OUT, exist_ok=True)
    write_report(all_results, os.path.join(OUT, "rotation_sweep.md"))
    plot(all_results, os.path.join(OUT, "rotation_sweep.png"))
    print("sweep: wrote benchmarks/results/rotation_sweep.md and rotation_sweep.png", flush=True)


main()
