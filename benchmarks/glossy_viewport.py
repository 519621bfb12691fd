"""Glossy transfer in the viewport: the glossy shader's draw time against the diffuse one on the
same grids at about 100k and 1M vertices, and the CPU cost of a turn of the HDRI with 256
clusters (issue 12's goals: at most 2x the diffuse draw; a turn at most 2 ms). Writes
benchmarks/results/glossy_viewport.md.

Run inside headless Blender: ./dev bench glossy_viewport. The GPU here is Mesa's CPU rasterizer
(llvmpipe), which runs the vertex shader on the CPU: a glossy vertex sums its cluster's vectors
over the lobe (about (vectors + 1) x (glossy lmax + 1)^2 texel reads and 13 to 17 SH evaluations),
where a diffuse one reads (lmax + 1)^2 coefficients.
"""

from __future__ import annotations

import importlib
import time

import numpy as np
from common import machine, write
from gpu_bench import draw_data, grid, module, timed_draws

prt_draw = importlib.import_module(module + ".gpu_shaders.prt_draw")
context = importlib.import_module(module + ".gpu_shaders.context")
methods = importlib.import_module(module + ".prt_addon.methods")
cpca = importlib.import_module(module + ".prt_addon.methods.glossy.cpca")
glossy_cpca = importlib.import_module(module + ".prt_addon.methods.glossy.glossy_cpca")

GOLD = (1.0, 0.766, 0.336, 1.0, 0.4, 1.5, 0.5, 1.0, 1.0, 1.0)  # Base Color + the specular inputs


#: A material row the bake draws diffuse (a region whose specular part is under the target:
#: no specular layer, prt_addon/methods/glossy regions_for).
DIFFUSE_REGION = (0.6, 0.6, 0.6, 0.0, 1.0, 1.5, 0.0, 1.0, 1.0, 1.0)


def glossy_values(
    n_vertices, glossy_lmax, clusters, vectors, rng, diffuse_share=0.0, channels=1, lookups=False
):
    """A synthetic glossy bake: diffuse SH at lmax 6 (scalar), a CPCA model of ``clusters`` x
    ``vectors`` on matrices at ``glossy_lmax``, one gold material; with ``diffuse_share``, that
    share of the vertices a region drawn diffuse (the zero cluster, as the bake stores them);
    ``channels`` 3: matrices per colour channel (a metal beside coloured occluders); ``lookups``:
    the World looked up per pixel over the SH lobe, as a default bake of roughness 0.45 or more
    draws it (random bits on the 16 x 16 grid)."""
    n = (glossy_lmax + 1) ** 2
    model = cpca.CPCA(
        means=rng.normal(size=(clusters, channels * n * n)).astype(np.float32) * 0.01,
        bases=rng.normal(size=(clusters, vectors, channels * n * n)).astype(np.float32) * 0.01,
        cluster=rng.integers(0, clusters, size=n_vertices).astype(np.int32),
        weights=rng.normal(size=(n_vertices, vectors)).astype(np.float32),
    )
    diffuse = rng.normal(size=(n_vertices, 49)).astype(np.float32) * 0.1
    material = np.zeros(n_vertices, np.int32)
    if diffuse_share:
        plain = (
            np.arange(n_vertices) < diffuse_share * n_vertices
        )  # one region of the grid, as artists paint them
        material[plain] = 1
        model = cpca.spread(
            cpca.CPCA(model.means, model.bases, model.cluster[~plain], model.weights[~plain]), ~plain
        )
    rows = np.array([GOLD, DIFFUSE_REGION])
    if not lookups:
        return glossy_cpca.GlossyValues(diffuse, model, material, rows, glossy_lmax)
    words = rng.integers(0, 2**32, size=(n_vertices, 48), dtype=np.uint32)
    return glossy_cpca.GlossyValues(
        diffuse,
        model,
        material,
        rows,
        glossy_lmax,
        sharp=[GOLD[4], -1.0],
        alone=[False, False],
        words=words,
        grid=16,
    )


def main() -> None:
    context.ensure_gpu_context()
    rng = np.random.default_rng(0)
    glossy = methods.get("GLOSSY")
    image = np.full((64, 128, 3), 0.5)
    image[10:14, 30:34] = 50.0
    lines = [
        "# Glossy transfer in the viewport",
        "",
        f"Machine: {machine()}; GPU: {context.backend_description()}. Command: `./dev bench glossy_viewport`.",
        "Synthetic bakes on a vertex grid: glossy with 256 clusters x 16 vectors at glossy lmax 4 (and 6",
        "at 100k), its diffuse part at lmax 6; diffuse: SH scalar transfer at lmax 6, the same as the",
        "glossy bake's diffuse part. Best of 2 draws after a warm-up (1M vertices: 1 draw). The last",
        "columns: the same glossy lmax 4 bake with 90% of its vertices a region drawn diffuse (their",
        "shader path is the diffuse one), and with the World looked up per pixel over the SH lobe (what",
        "a default bake draws, its visibility bits on the 16 x 16 grid).",
        "",
        "## Draw time",
        "",
        "| vertices | diffuse draw, ms | glossy lmax 4 draw, ms | ratio | glossy lmax 6 draw, ms | ratio | glossy upload, s | lmax 4, 90% diffuse regions, ms | ratio | lmax 4, the World per pixel, ms | ratio |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    worst = 0.0
    for n, sizes, repeat in ((317, (4, 6), 2), (1000, (4,), 1)):
        pos, tris = grid(n)
        diffuse = prt_draw.build(
            draw_data("sh", pos, tris, "SHADOWED", rng.normal(size=(len(pos), 49)).astype(np.float32), 6)
        )
        block = prt_draw.lighting_block(np.eye(4), np.pad(rng.normal(size=(49, 3)), ((0, 0), (0, 1))))
        times = {"diffuse": timed_draws(lambda m=diffuse, b=block: prt_draw.draw(m, b), repeat=repeat)}
        upload = 0.0
        for glossy_lmax in sizes:
            start = time.perf_counter()
            values = glossy_values(len(pos), glossy_lmax, 256, 16, rng)
            options = {"glossy_lmax": glossy_lmax}
            mesh = prt_draw.build(draw_data("glossy", pos, tris, "GLOSSY", values, 6, options))
            upload = time.perf_counter() - start
            lighting = glossy.project(image, 6, options)
            frame = prt_draw.lighting_block(
                np.eye(4), glossy.gpu_lighting(lighting, 0.3, 6, options), eye=(0.3, -2.0, 2.0, 1.0)
            )
            times[glossy_lmax] = timed_draws(lambda m=mesh, b=frame: prt_draw.draw(m, b), repeat=repeat)
        if n == 317:  # most of the object drawn diffuse: what the glossy draw costs then
            values = glossy_values(len(pos), 4, 256, 16, rng, diffuse_share=0.9)
            options = {"glossy_lmax": 4}
            mesh = prt_draw.build(draw_data("glossy", pos, tris, "GLOSSY", values, 6, options))
            lighting = glossy.project(image, 6, options)
            frame = prt_draw.lighting_block(
                np.eye(4), glossy.gpu_lighting(lighting, 0.3, 6, options), eye=(0.3, -2.0, 2.0, 1.0)
            )
            times["regions"] = timed_draws(lambda m=mesh, b=frame: prt_draw.draw(m, b), repeat=repeat)
            values = glossy_values(len(pos), 4, 256, 16, rng, lookups=True)
            options = {"glossy_lmax": 4, "sharp": True}
            mesh = prt_draw.build(draw_data("glossy", pos, tris, "GLOSSY", values, 6, options))
            lighting = glossy.project(image, 6, options)
            frame = prt_draw.lighting_block(
                np.eye(4), glossy.gpu_lighting(lighting, 0.3, 6, options), eye=(0.3, -2.0, 2.0, 1.0)
            )
            times["lookups"] = timed_draws(lambda m=mesh, b=frame: prt_draw.draw(m, b), repeat=repeat)
        cells = []
        for glossy_lmax in (4, 6):
            if glossy_lmax in times:
                ratio = times[glossy_lmax] / times["diffuse"]
                worst = max(worst, ratio)
                cells += [f"{1e3 * times[glossy_lmax]:.1f}", f"{ratio:.2f}"]
            else:
                cells += ["-", "-"]
        regions = (
            f" | {1e3 * times['regions']:.1f} | {times['regions'] / times['diffuse']:.2f}"
            if "regions" in times
            else " | - | -"
        )
        regions += (
            f" | {1e3 * times['lookups']:.1f} | {times['lookups'] / times['diffuse']:.2f}"
            if "lookups" in times
            else " | - | -"
        )
        lines.append(
            f"| {len(pos):,} | {1e3 * times['diffuse']:.1f} | "
            + " | ".join(cells)
            + f" | {upload:.2f}{regions} |"
        )
        print(lines[-1], flush=True)
    lines += [
        "",
        f"Goal: at most 2x the diffuse draw: {'met' if worst <= 2.0 else 'missed'} on this GPU (worst ratio"
        f" {worst:.1f}).",
        "",
        "## A turn of the HDRI for a glossy object",
        "",
        "Rotated SH, each cluster's mean and vectors applied to it on the CPU (one GEMM, or one a",
        "colour channel), the per-object texture of those products uploaded; 40 turns after one.",
        "",
        "| glossy lmax | clusters x vectors | matrices | ms per turn | goal (2 ms) |",
        "|---:|---|---|---:|---|",
    ]
    pos, tris = grid(64)
    cases = [(lmax, vectors, 1) for lmax in (2, 3, 4, 6) for vectors in (8, 16)]
    cases += [(6, 24, 1), (4, 16, 3), (6, 24, 3)]  # Auto's largest; per colour channel
    for glossy_lmax, vectors, channels in cases:
        for _ in (0,):
            values = glossy_values(len(pos), glossy_lmax, 256, vectors, rng, channels=channels)
            options = {"glossy_lmax": glossy_lmax}
            mesh = prt_draw.build(draw_data("glossy", pos, tris, "GLOSSY", values, 6, options))
            lighting = glossy.project(image, 6, options)

            def turn(angle, m=mesh, options=options, lighting=lighting):
                frame = prt_draw.lighting_block(np.eye(4), glossy.gpu_lighting(lighting, angle, 6, options))
                prt_draw.object_textures(m, frame)  # the object's cluster products for this turn

            turn(0.0)  # warm-up
            count = 40
            start = time.perf_counter()
            for i in range(count):
                turn(0.01 * (i + 1))
            ms = 1e3 * (time.perf_counter() - start) / count
            lines.append(
                f"| {glossy_lmax} | 256 x {vectors} | {'per channel' if channels == 3 else 'one'} |"
                f" {ms:.2f} | {'met' if ms <= 2.0 else 'missed'} |"
            )
            print(lines[-1], flush=True)
    print(write("glossy_viewport.md", "\n".join(lines) + "\n"))


main()
