"""How a bake and its draw grow with the vertex count.

A bumpy terrain (a grid with sine hills, so it shadows itself) of about 10k, 100k and 1M
vertices, lmax 6, 128 rays a vertex: unshadowed and shadowed at every size, interreflected (2
bounces) at 10k and 100k. Per case: bake time, peak memory the bake allocated (tracemalloc,
which numpy reports to; Embree's own BVH is not counted), the stored transfer, the saved
.blend's size, the GPU upload (building the draw data and textures) and one draw at 512 x 512.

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
from bl_ext.prt_source.prt import api  # noqa: E402
from bl_ext.prt_source.prt.bridge import drawing, storage  # noqa: E402
from bl_ext.prt_source.prt.gpu_shaders import context as gpu_context  # noqa: E402
from bl_ext.prt_source.prt.gpu_shaders import prt_draw  # noqa: E402
from common import RESULTS, bundled_hdris, machine, write  # noqa: E402
from gpu_bench import timed_draws  # noqa: E402

LMAX, SAMPLES = 6, 128
# vertices per side: 10k, 100k, 1M (PRT_SCALING_SIDES=30,60 for a quick look)
SIDES = tuple(int(x) for x in os.environ.get("PRT_SCALING_SIDES", "100,316,1000").split(","))
INTERREFLECTED_UP_TO = 100_000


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


def measure(obj, mode):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        tracemalloc.start()
        kwargs = {"bounces": 2} if mode == "INTERREFLECTED" else {}
        report = api.bake([obj], mode=mode, lmax=LMAX, samples=SAMPLES, refine=False, **kwargs)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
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
        "peak_mb": peak / 1e6,
        "stored_mb": storage.transfer_bytes(obj) / 1e6,
        "blend_mb": blend_mb,
        "upload": upload,
        "draw": draw,
    }


def main() -> None:
    results = {}
    for side in SIDES:
        for mode in ("UNSHADOWED", "SHADOWED", "INTERREFLECTED"):
            if mode == "INTERREFLECTED" and side * side > INTERREFLECTED_UP_TO:
                continue
            obj = terrain(side)
            results[mode, side * side] = measure(obj, mode)
            print(mode, side * side, results[mode, side * side], flush=True)
    lines = [
        "# Scaling with the vertex count",
        "",
        f"Machine: {machine()}. Command: `./dev bench scaling`. A bumpy terrain (sine hills, it shadows"
        f" itself), lmax {LMAX}, {SAMPLES} rays a vertex, bounce-source refinement off; interreflected"
        " with 2 bounces. Peak memory: what the bake allocated in Python and numpy (tracemalloc; Embree's"
        " BVH is not counted). Draw: one 512 x 512 offscreen draw of the object on Mesa's llvmpipe.",
        "",
        "| bake | vertices | bake, s | µs a vertex | peak, MB | stored, MB | peak / stored | .blend, MB |"
        " GPU upload, s | draw, s |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for (mode, n), r in results.items():
        lines.append(
            f"| {mode.lower()} | {n:,} | {r['bake']:.2f} | {1e6 * r['bake'] / n:.1f} | {r['peak_mb']:.0f} |"
            f" {r['stored_mb']:.1f} | {r['peak_mb'] / max(r['stored_mb'], 1e-9):.1f} | {r['blend_mb']:.1f} |"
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
    for mode in ("UNSHADOWED", "SHADOWED", "INTERREFLECTED"):
        ns = sorted(n for m, n in results if m == mode)
        if ns:
            ax.loglog(ns, [results[mode, n]["bake"] for n in ns], "o-", label=f"{mode.lower()} bake")
    ns = sorted(n for m, n in results if m == "SHADOWED")
    ax.loglog(ns, [results["SHADOWED", n]["draw"] for n in ns], "s--", label="draw (shadowed)")
    lo, hi = min(ns), max(ns)
    ax.loglog(
        [lo, hi],
        [results["SHADOWED", lo]["bake"], results["SHADOWED", lo]["bake"] * hi / lo],
        ":",
        color="grey",
        label="linear",
    )
    ax.set_xlabel("vertices")
    ax.set_ylabel("seconds")
    ax.set_title(f"lmax {LMAX}, {SAMPLES} rays a vertex, 2 cores, llvmpipe")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


main()
