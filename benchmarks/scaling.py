"""How a bake and its draw grow with the vertex count.

A bumpy terrain (a grid with sine hills, so it shadows itself) of about 10k, 100k and 1M
vertices, lmax 6, 128 rays a vertex: unshadowed, shadowed and interreflected (2 bounces) at
every size, and at 1M interreflected once more keeping every hit (a Bounce Memory of 8 GB, what
the default bound of memory costs in time); shadowed at lmax 20 at 1M; and 2M vertices at lmax 20 (unshadowed: the case is the
draw). Per case: bake time; memory as tracemalloc sees it (numpy reports to it; Embree's own BVH
is not counted): what the gathered scene holds, the gather's peak, and the peak of the rest of
the bake above the scene; the stored transfer, the saved .blend's size, the GPU upload
(building the draw data and textures) and one draw at 512 x 512.

Writes ``benchmarks/results/scaling.md`` and ``scaling.png`` (log-log). Usage: ./dev bench scaling
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
import tracemalloc
import warnings

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import scenes  # noqa: E402  (tools/, on sys.path through common)
from bl_ext.prt_source.prt.bridge import drawing, storage  # noqa: E402
from bl_ext.prt_source.prt.bridge.job import BakeJob  # noqa: E402
from bl_ext.prt_source.prt.gpu_shaders import context as gpu_context  # noqa: E402
from bl_ext.prt_source.prt.gpu_shaders import prt_draw  # noqa: E402
from common import RESULTS, bundled_hdris, machine, write  # noqa: E402
from gpu_bench import timed_draws  # noqa: E402

LMAX, HIGH_LMAX, SAMPLES = 6, 20, 128
# vertices per side: 10k, 100k, 1M, and 2M for the lmax-20 draw
# (PRT_SCALING_SIDES=30,60 PRT_SCALING_DRAW_SIDE=80 for a quick look)
SIDES = tuple(int(x) for x in os.environ.get("PRT_SCALING_SIDES", "100,316,1000").split(","))
DRAW_SIDE = int(os.environ.get("PRT_SCALING_DRAW_SIDE", "1415"))
MODES = ("UNSHADOWED", "SHADOWED", "INTERREFLECTED")


#: Bounce Memory of the row that keeps every hit of the largest interreflected bake (what the
#: default's bound costs in time).
UNBOUNDED = 8 << 30


def cases():
    """``(mode, side, lmax, save, memory)``: what each row of the table bakes (``save``: write a
    .blend; ``memory``: the interreflected bake's Bounce Memory, None the default)."""
    out = [(mode, side, LMAX, True, None) for side in SIDES for mode in MODES]
    out.append(("INTERREFLECTED", SIDES[-1], LMAX, False, UNBOUNDED))
    out.append(("SHADOWED", SIDES[-1], HIGH_LMAX, True, None))
    out.append(("UNSHADOWED", DRAW_SIDE, HIGH_LMAX, False, None))  # 3.6 GB of .blend tell nothing new
    return out


def terrain(side: int):
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=side - 1, y_subdivisions=side - 1, size=1.8)
    obj = bpy.context.object
    co = np.empty(len(obj.data.vertices) * 3, dtype=np.float32)
    obj.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    co[:, 2] = 0.08 * np.sin(9 * co[:, 0]) * np.cos(7 * co[:, 1])
    obj.data.vertices.foreach_set("co", co.ravel())
    obj.data.update()
    bpy.ops.object.shade_smooth()
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    return obj


def measure_bake(obj, mode, lmax, memory=None):
    """Bake as ``api.bake`` does (``BakeJob``: gather, run, finish), with tracemalloc measuring
    the gather and the rest apart: the bytes the gathered scene holds, the gather's own peak,
    and the peak of everything after it above what the scene holds."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        tracemalloc.start()
        job = BakeJob(
            bpy.context,
            [obj],
            method=mode,
            lmax=lmax,
            samples=SAMPLES,
            bounces=2 if mode == "INTERREFLECTED" else 0,
            backend="AUTO",
            refine=False,
            memory=memory,
        )
        held, gather_peak = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        job.run()
        report = job.finish(bpy.context)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return report, held, gather_peak, peak - held


def measure(obj, mode, lmax, save, memory=None):
    report, held, gather_peak, bake_peak = measure_bake(obj, mode, lmax, memory)
    blend_mb = float("nan")
    if save:
        with tempfile.TemporaryDirectory() as folder:
            path = os.path.join(folder, "scaling.blend")
            bpy.ops.wm.save_as_mainfile(filepath=path, copy=True, compress=False)
            blend_mb = os.path.getsize(path) / 1e6
    gpu_context.ensure_gpu_context()
    start = time.perf_counter()
    mesh = prt_draw.build(drawing.draw_data(obj))
    upload = time.perf_counter() - start
    rows = drawing.lighting_rows(bpy.context.scene, mesh.method, mesh.lmax, options=mesh.options)
    block = prt_draw.lighting_block(np.eye(4, dtype=np.float32), rows)
    draw = timed_draws(lambda: prt_draw.draw(mesh, block), size=512, repeat=2)
    return {
        "bake": report["time_s"],
        "scene_mb": held / 1e6,
        "gather_peak_mb": gather_peak / 1e6,
        "bake_peak_mb": bake_peak / 1e6,
        "stored_mb": storage.transfer_bytes(obj) / 1e6,
        "blend_mb": blend_mb,
        "upload": upload,
        "draw": draw,
    }


def main() -> None:
    results = {}
    for mode, side, lmax, save, memory in cases():
        obj = terrain(side)
        label = mode.lower() + ("" if memory is None else f", Bounce Memory {memory >> 30} GB")
        key = (label, side * side, lmax)
        results[key] = measure(obj, mode, lmax, save, memory)
        print(*key, results[key], flush=True)
    lines = [
        "# Scaling with the vertex count",
        "",
        f"Machine: {machine()}. Command: `./dev bench scaling`. A bumpy terrain (sine hills, it shadows"
        f" itself), {SAMPLES} rays a vertex, bounce-source refinement off; interreflected with 2"
        " bounces. Memory as tracemalloc sees it (Python and numpy; Embree's BVH is not counted):"
        " scene, what the gathered scene's arrays hold; gather peak, the peak while gathering them"
        " (the evaluated meshes read through foreach_get); bake peak, the peak of everything after"
        " the gather (rays, transfer, encoding, writing the attributes) above what the scene holds."
        " The goal: a bake peak of at most twice the stored transfer. The interreflected bake keeps"
        " its rays' hits while it stays within that, or within 256 MiB beside its result where that"
        " is more (so the 10k and 100k bakes keep them all, as a fixed cost), and traces the rest"
        " again for each bounce; the row with a Bounce Memory of"
        f" {UNBOUNDED >> 30} GB keeps them all at 1M (faster, more memory)."
        " Draw: one 512 x 512 offscreen draw of the object on Mesa's llvmpipe.",
        "",
        "| bake | lmax | vertices | bake, s | µs a vertex | scene, MB | gather peak, MB | bake peak, MB |"
        " stored, MB | bake peak / stored | .blend, MB | GPU upload, s | draw, s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for (mode, n, lmax), r in results.items():
        blend = "-" if r["blend_mb"] != r["blend_mb"] else f"{r['blend_mb']:.1f}"
        lines.append(
            f"| {mode} | {lmax} | {n:,} | {r['bake']:.2f} | {1e6 * r['bake'] / n:.1f} |"
            f" {r['scene_mb']:.0f} | {r['gather_peak_mb']:.0f} | {r['bake_peak_mb']:.0f} | {r['stored_mb']:.1f} |"
            f" {r['bake_peak_mb'] / max(r['stored_mb'], 1e-9):.2f} | {blend} |"
            f" {r['upload']:.2f} | {r['draw']:.3f} |"
        )
    lines += ["", "![bake and draw time against vertices, log-log](scaling.png)", ""]
    print(write("scaling.md", "\n".join(lines)))
    plot(results, os.path.join(RESULTS, "scaling.png"))


def plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for mode in MODES:
        ns = sorted(n for m, n, lmax in results if m == mode.lower() and lmax == LMAX)
        if ns:
            ax.loglog(
                ns, [results[mode.lower(), n, LMAX]["bake"] for n in ns], "o-", label=f"{mode.lower()} bake"
            )
    ns = sorted(n for m, n, lmax in results if m == "shadowed" and lmax == LMAX)
    ax.loglog(ns, [results["shadowed", n, LMAX]["draw"] for n in ns], "s--", label="draw (shadowed)")
    high = sorted((n, r["draw"]) for (m, n, lmax), r in results.items() if lmax == HIGH_LMAX)
    ax.loglog([n for n, _ in high], [d for _, d in high], "^", label=f"draw at lmax {HIGH_LMAX}")
    lo, hi = min(ns), max(ns)
    ax.loglog(
        [lo, hi],
        [results["shadowed", lo, LMAX]["bake"], results["shadowed", lo, LMAX]["bake"] * hi / lo],
        ":",
        color="grey",
        label="linear",
    )
    ax.set_xlabel("vertices")
    ax.set_ylabel("seconds")
    ax.set_title(f"lmax {LMAX} (draws also {HIGH_LMAX}), {SAMPLES} rays a vertex, 2 cores, llvmpipe")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


main()
