"""Speed against error: PRT bake settings against Cycles, the Pareto front, and where Auto lands.

Scene: tools/scenes.py suzanne_on_plane (Suzanne, 7,958 vertices, on a ground plane, albedo 0.8).
Reference: the committed Cycles vertex bakes (tests/data/cycles, 512 samples) of Suzanne under
forest, city (a hard sun) and sunset, at Mapping rotations 0 and 1 rad; the render a user sees
is DIRECT+INDIRECT ("full"), so every setting is scored against it, and each mode also against
the pass it models (unshadowed and shadowed: DIRECT).

Each fixed setting (mode, lmax, samples) is one `api.bake` of Suzanne (the plane occludes and
reflects), timed whole, then relit under each HDRI and rotation (the transfer does not depend on
the light). Auto is `api.bake(method='AUTO', lmax=None, samples=None)` with the HDRI in the World,
timed whole (pilot included), and compared with the fastest fixed setting that reaches its error.

Metrics (as benchmarks/accuracy_cycles.py): relative RMSE over vertices and the 99th percentile
of per-vertex relative error, over both rotations.

Also: Cycles vertex bakes at equal error (time to bake) and the time to show a new HDRI
rotation (PRT relight against a Cycles re-bake); Embree against the BVH fallback, threads 1 and 2.

Writes benchmarks/results/pareto.md and pareto.png. Run: ./dev run benchmarks/pareto.py
(about 10 min on 2 cores; PRT_PARETO_QUICK=1 runs a small grid for a smoke test).
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenes  # noqa: E402  (tools/, on sys.path through common)
from bl_ext.prt_source.prt import api  # noqa: E402
from bl_ext.prt_source.prt.prt_addon import envmap  # noqa: E402
from common import RESULTS, bundled_hdris, machine, write  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REFS = os.path.join(ROOT, "tests", "data", "cycles")
HDRIS = ("forest", "city", "sunset")
ROTATIONS = (0.0, 1.0)
QUICK = os.environ.get("PRT_PARETO_QUICK") == "1"
GRID = {
    "UNSHADOWED": {"lmax": (2, 4, 6, 8), "samples": (0,)},
    "SHADOWED": {"lmax": (2, 4, 6, 8, 10), "samples": (64, 256, 1024, 4096)},
    "INTERREFLECTED": {"lmax": (2, 4, 6, 8, 10), "samples": (64, 256, 1024, 4096)},
    "ALL_FREQUENCY": {"lmax": (2, 4, 6), "samples": (0,)},
    "ALL_FREQUENCY_INTERREFLECTED": {"lmax": (4, 6), "samples": (64, 256, 1024)},
}
if QUICK:
    GRID = {mode: {"lmax": grid["lmax"][:1], "samples": grid["samples"][:1]} for mode, grid in GRID.items()}
MODE_PASS = {
    "UNSHADOWED": "direct",
    "SHADOWED": "direct",
    "INTERREFLECTED": "full",
    "ALL_FREQUENCY": "direct",
    "ALL_FREQUENCY_INTERREFLECTED": "full",
}


def metrics(prt, cycles):
    rmse = math.sqrt(((prt - cycles) ** 2).sum() / (cycles**2).sum())
    scale = np.abs(cycles).sum(axis=1)
    rel = np.abs(prt - cycles).sum(axis=1) / np.maximum(scale, 0.05 * scale.mean())
    return rmse, float(np.percentile(rel, 99))


def combined(pairs):
    """RMSE over both rotations (root mean square of the two), and the larger p99."""
    return math.sqrt(sum(r * r for r, _ in pairs) / len(pairs)), max(p for _, p in pairs)


def relight(obj, path, rotation):
    """The baked object relit under the map at ``path`` turned by ``rotation`` (any method)."""
    return api.relight(obj, environment=path, rotation=rotation).astype(np.float64)


def pareto_front(points):
    """Indices of the points no other point beats in both time and error, by time."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], float("inf")
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def main() -> None:
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    monkey, _plane = scenes.suzanne_on_plane(bpy)
    obj = bpy.data.objects[monkey]
    maps = bundled_hdris()
    refs = {}
    for name in HDRIS:
        for rotation in ROTATIONS:
            data = np.load(os.path.join(REFS, f"{name}_{rotation:.1f}.npz"))
            refs[name, rotation] = {
                "direct": data["direct"].astype(np.float64),
                "full": data["global"].astype(np.float64)
                if "global" in data.files
                else data["full"].astype(np.float64),
            }
    warnings.simplefilter("ignore", envmap.EnvmapWarning)
    api.bake([monkey], method="SHADOWED", lmax=2, samples=16)  # warm-up: imports, first Embree scene

    rows = []  # (mode, lmax, samples, seconds, {hdri: (full rmse, full p99, own rmse, own p99)})
    for mode, grid in GRID.items():
        for lmax in grid["lmax"]:
            for samples in grid["samples"]:
                start = time.perf_counter()
                api.bake([monkey], method=mode, lmax=lmax, samples=max(samples, 1))
                seconds = time.perf_counter() - start
                scores = {}
                for name in HDRIS:
                    full, own = [], []
                    for rotation in ROTATIONS:
                        lit = relight(obj, maps[name], rotation)
                        full.append(metrics(lit, refs[name, rotation]["full"]))
                        own.append(metrics(lit, refs[name, rotation][MODE_PASS[mode]]))
                    scores[name] = (*combined(full), *combined(own))
                rows.append((mode, lmax, samples, seconds, scores))
                print(f"pareto: {mode.lower()} lmax {lmax} samples {samples}: {seconds:.2f} s", flush=True)

    autos = {}
    for name in HDRIS:
        scenes.environment_world(bpy, maps[name])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", envmap.EnvmapWarning)
            start = time.perf_counter()
            report = api.bake([monkey])  # mode='AUTO', lmax=None, samples=None
            seconds = time.perf_counter() - start
        full = [metrics(relight(obj, maps[name], r), refs[name, r]["full"]) for r in ROTATIONS]
        entry = report["objects"][monkey]
        autos[name] = (
            entry["method"],
            entry["lmax"],
            entry["samples"],
            seconds,
            combined(full),
            dict(
                entry["reasons"],
                lmax=report["lmax_reason"],
                pilot=f"{report['pilot_s']:.2f} s of the {seconds:.2f} s",
            ),
        )
        print(
            f"pareto: auto under {name}: {entry['method'].lower()} lmax {entry['lmax']} {entry['samples']} samples, {seconds:.2f} s",
            flush=True,
        )

    # Auto against the fastest fixed setting at its error, re-timed interleaved (best of 3 each):
    # the grid's single timings above vary by 10 to 15% on this shared machine.
    duels = {}
    for name in HDRIS:
        rmse = autos[name][4][0]
        reaching = [r for r in rows if r[4][name][0] <= rmse]
        if not reaching:
            continue
        best = min(reaching, key=lambda r: r[3])
        scenes.environment_world(bpy, maps[name])
        auto_times, fixed_times = [], []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", envmap.EnvmapWarning)
            for _ in range(3 if not QUICK else 1):
                start = time.perf_counter()
                api.bake([monkey])
                auto_times.append(time.perf_counter() - start)
                start = time.perf_counter()
                api.bake([monkey], method=best[0], lmax=best[1], samples=max(best[2], 1))
                fixed_times.append(time.perf_counter() - start)
        duels[name] = (min(auto_times), min(fixed_times), best)
        print(
            f"pareto: auto vs fixed under {name}: {min(auto_times):.2f} s vs {min(fixed_times):.2f} s",
            flush=True,
        )

    # Cycles at equal error, and a new rotation: PRT relight against a Cycles re-bake.
    scenes.environment_world(bpy, maps["forest"])
    cycles_rows = []
    # Best of 2 for each Cycles bake and for the PRT Auto bake it is set against, alternating.
    auto_best = float("inf")
    for cycles_samples in (8, 16, 32, 64, 128, 256) if not QUICK else (4,):
        took = float("inf")
        for _ in range(2 if not QUICK else 1):
            start = time.perf_counter()
            colors = scenes.cycles_vertex_bake(bpy, monkey, {"COLOR", "DIRECT", "INDIRECT"}, cycles_samples)
            took = min(took, time.perf_counter() - start)
            if cycles_samples >= 128 or QUICK:  # the Cycles bakes that bracket Auto's error
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", envmap.EnvmapWarning)
                    start = time.perf_counter()
                    api.bake([monkey])
                    auto_best = min(auto_best, time.perf_counter() - start)
        cycles_rows.append(
            (cycles_samples, took, metrics(colors.astype(np.float64), refs["forest", 0.0]["full"]))
        )
    api.bake([monkey], method="INTERREFLECTED", lmax=autos["forest"][1], samples=max(autos["forest"][2], 1))
    start = time.perf_counter()
    for _ in range(20):
        api.relight(monkey, rotation=0.3)
    relight_s = (time.perf_counter() - start) / 20
    turn_s = viewport_turn_seconds(monkey)

    # Backends and threads, one setting.
    backend_rows = []
    for backend, threads in (("EMBREE", 2), ("EMBREE", 1), ("BVH", 1)):
        start = time.perf_counter()
        api.bake(
            [monkey],
            method="SHADOWED",
            lmax=6,
            samples=256 if not QUICK else 16,
            backend=backend,
            threads=threads,
        )
        backend_rows.append((backend, threads, time.perf_counter() - start))

    write_report(rows, autos, duels, cycles_rows, auto_best, relight_s, turn_s, backend_rows)


def equal_error_time(cycles_rows, rmse):
    """Cycles bake time at error ``rmse``: interpolated in log-log between the bracketing sample
    counts (Cycles' error falls as a power of its time), else the nearest measured row."""
    rows = sorted(cycles_rows, key=lambda row: row[1])
    for (s0, t0, (e0, _)), (s1, t1, (e1, _)) in zip(rows, rows[1:], strict=False):
        if e0 >= rmse >= e1 and e0 > e1:
            f = math.log(e0 / rmse) / math.log(e0 / e1)
            return math.exp(
                math.log(t0) + f * math.log(t1 / t0)
            ), f"interpolated between {s0} and {s1} samples"
    nearest = min(rows, key=lambda row: abs(row[2][0] - rmse))
    return nearest[1], f"{nearest[0]} samples, the nearest measured error"


def viewport_turn_seconds(name: str) -> float:
    """What the viewport does per frame when the HDRI turns: rotated lighting and its uniform buffer."""
    import importlib

    package = api.__name__.rsplit(".", 1)[0]
    context = importlib.import_module(package + ".gpu_shaders.context")
    prt_draw = importlib.import_module(package + ".gpu_shaders.prt_draw")
    drawing = importlib.import_module(package + ".bridge.drawing")
    context.ensure_gpu_context()
    bake = api.read_bake(name)
    view_projection = np.eye(4, dtype=np.float32)
    scene = bpy.context.scene
    # warm the environment caches, as a running viewport has them
    drawing.lighting_rows(scene, bake["method"], bake["lmax"], recheck_after=1.0)
    start = time.perf_counter()
    for step in range(200):
        rows = drawing.lighting_rows(
            scene, bake["method"], bake["lmax"], rotation=0.01 * step, recheck_after=1.0
        )
        prt_draw.lighting_block(view_projection, rows)
    return (time.perf_counter() - start) / 200


def write_report(rows, autos, duels, cycles_rows, auto_seconds, relight_s, turn_s, backend_rows):
    """``auto_seconds``: the forest Auto bake timed beside the Cycles bakes (best of 2)."""
    lines = [
        "# Speed against error: PRT bake settings against Cycles",
        "",
        f"Machine: {machine()}; Blender {bpy.app.version_string}. Command: `./dev run benchmarks/pareto.py`.",
        "Suzanne (7,958 vertices) on a plane, albedo 0.8; errors against Cycles DIRECT+INDIRECT vertex bakes",
        "(512 samples, about 1.25% noise of their own) of the same scene, over Mapping rotations 0 and 1 rad.",
        "Relative RMSE / 99th percentile of per-vertex relative error, in %. Bake time: the whole `api.bake` call.",
        "",
    ]
    for name in HDRIS:
        points = [(r[3], r[4][name][0]) for r in rows]
        front = set(pareto_front(points))
        lines += [
            f"## {name}",
            "",
            "| mode | lmax | samples | bake, s | vs full render | vs its own pass | front |",
            "|---|---:|---:|---:|---:|---:|:-:|",
        ]
        for i, (mode, lmax, samples, seconds, scores) in enumerate(rows):
            s = scores[name]
            lines.append(
                f"| {mode.lower()} | {lmax} | {samples or '-'} | {seconds:.2f} | {100 * s[0]:.1f} / {100 * s[1]:.0f} |"
                f" {100 * s[2]:.1f} / {100 * s[3]:.0f} | {'*' if i in front else ''} |"
            )
        mode, lmax, samples, seconds, (rmse, p99), reasons = autos[name]
        reaching = [r for r in rows if r[4][name][0] <= rmse]
        best = min(reaching, key=lambda r: r[3]) if reaching else None
        lines += [
            "",
            f"Auto: {mode.lower()}, lmax {lmax}, {samples} samples, {seconds:.2f} s (pilot included), "
            f"{100 * rmse:.1f}% / {100 * p99:.0f}%.",
        ]
        if best is not None:
            lines.append(
                f"Fastest fixed setting at that error or better: {best[0].lower()} lmax {best[1]}"
                f" {best[2] or '-'} samples, {best[3]:.2f} s ({100 * best[4][name][0]:.1f}%): Auto takes"
                f" {seconds / best[3]:.2f} times its time."
            )
        else:
            lines.append("No fixed setting of the grid reaches Auto's error.")
        lines += [f"- {key}: {text}" for key, text in reasons.items()] + [""]
    # Headline table.
    lines += [
        "## Headline",
        "",
        "Auto against the fastest fixed setting of the grid whose error is at most Auto's, both re-timed"
        " in the same run, interleaved, best of 3 (the goal: Auto within 1.5 times).",
        "",
        "| HDRI | Auto setting | Auto error | Auto time, s | fastest fixed setting at that error | its error | its time, s | ratio |",
        "|---|---|---:|---:|---|---:|---:|---:|",
    ]
    for name in HDRIS:
        mode, lmax, samples, _, (rmse, _), _ = autos[name]
        if name not in duels:
            lines.append(
                f"| {name} | {mode.lower()} lmax {lmax}, {samples} samples | {100 * rmse:.1f}% | | none reaches it | | | |"
            )
            continue
        auto_s, fixed_s, best = duels[name]
        lines.append(
            f"| {name} | {mode.lower()} lmax {lmax}, {samples} samples | {100 * rmse:.1f}% | {auto_s:.2f} |"
            f" {best[0].lower()} lmax {best[1]}, {best[2] or '-'} samples | {100 * best[4][name][0]:.1f}% |"
            f" {fixed_s:.2f} | {auto_s / fixed_s:.2f} |"
        )
    lines += [
        "",
        "## PRT against what a Blender user would do instead (forest, rotation 0)",
        "",
        "| method | samples | time, s | relative RMSE vs the 512-sample reference |",
        "|---|---:|---:|---:|",
    ]
    for cycles_samples, took, (rmse, _) in cycles_rows:
        lines.append(
            f"| Cycles vertex bake (DIRECT+INDIRECT) | {cycles_samples} | {took:.2f} | {100 * rmse:.1f}% |"
        )
    mode, lmax, samples, _, (rmse, _), _ = autos["forest"]
    seconds = auto_seconds
    lines.append(
        f"| PRT Auto bake ({mode.lower()}, lmax {lmax}) | {samples} | {seconds:.2f} | {100 * rmse:.1f}% |"
    )
    cycles_time, how = equal_error_time(cycles_rows, rmse)
    lines += [
        "",
        f"Cycles at Auto's error: {cycles_time:.2f} s ({how}), against {seconds:.2f} s for the PRT bake:"
        f" PRT reaches it {cycles_time / seconds:.1f} times faster (the goal: at least 4 times).",
        "",
        f"A new HDRI rotation: PRT `api.relight` (CPU, 7,958 vertices, lmax {lmax}, colour transfer) takes"
        f" {1e3 * relight_s:.1f} ms; Cycles must re-bake, {cycles_time:.2f} s at the same error: "
        f"{cycles_time / relight_s:,.0f} times longer. In the viewport a turn is new rotated lighting and"
        f" its uniform buffer: {1e3 * turn_s:.3f} ms of CPU, {cycles_time / turn_s:,.0f} times less than the"
        " re-bake (the draw itself is the same for both).",
        "",
        "## Ray backends and threads (shadowed, lmax 6, 256 samples, whole `api.bake`)",
        "",
        "| backend | threads | bake, s |",
        "|---|---:|---:|",
    ]
    lines += [f"| {backend} | {threads} | {took:.2f} |" for backend, threads, took in backend_rows]
    embree2 = backend_rows[0][2]
    lines += [
        "",
        f"Embree with 2 threads is {backend_rows[2][2] / embree2:.1f} times faster than the BVH fallback and"
        f" {backend_rows[1][2] / embree2:.2f} times faster than Embree on 1 thread, in this run.",
        "",
        "![Error against bake time](pareto.png)",
        "",
    ]
    path = write("pareto.md", "\n".join(lines))
    plot(rows, autos, os.path.join(RESULTS, "pareto.png"))
    print(path)


def plot(rows, autos, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {
        "UNSHADOWED": "tab:green",
        "SHADOWED": "tab:blue",
        "INTERREFLECTED": "tab:red",
        "ALL_FREQUENCY": "tab:purple",
        "ALL_FREQUENCY_INTERREFLECTED": "tab:orange",
    }
    figure, axes = plt.subplots(1, len(HDRIS), figsize=(5 * len(HDRIS), 4.2), sharey=True)
    for axis, name in zip(np.atleast_1d(axes), HDRIS, strict=True):
        for mode, colour in colours.items():
            chosen = [r for r in rows if r[0] == mode]
            axis.scatter(
                [max(r[3], 1e-3) for r in chosen],
                [100 * r[4][name][0] for r in chosen],
                c=colour,
                s=[12 + 6 * r[1] for r in chosen],
                label=mode.lower(),
                alpha=0.8,
            )
        points = [(max(r[3], 1e-3), 100 * r[4][name][0]) for r in rows]
        front = pareto_front(points)
        axis.plot(
            [points[i][0] for i in front], [points[i][1] for i in front], "k--", lw=1, label="Pareto front"
        )
        _, _, _, seconds, (rmse, _), _ = autos[name]
        axis.scatter(
            [seconds], [100 * rmse], marker="*", s=220, c="gold", edgecolors="k", label="Auto", zorder=5
        )
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.set_title(f"{name} (marker size: lmax)")
        axis.set_xlabel("bake time, s")
        axis.grid(True, which="both", alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("relative RMSE against Cycles, %")
    np.atleast_1d(axes)[0].legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)


main()
