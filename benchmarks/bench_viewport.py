"""Viewport costs: the per-frame work of an HDRI turn, PRT draw time against Blender's built-in
shader on the same batch, and transfer upload time; the all-frequency shader against SH on the
same grids (the glossy shader: benchmarks/glossy_viewport.py). Writes benchmarks/results/viewport.md.

Run inside headless Blender: ./dev bench (or ./dev run benchmarks/bench_viewport.py). The GPU
here is Mesa's CPU rasterizer (llvmpipe); draw times on a real GPU are far lower.
"""

from __future__ import annotations

import importlib
import time

import addon_utils
import bpy
import gpu
import mathutils
import numpy as np
from common import machine, write
from gpu_bench import draw_data, grid, timed_draws
from gpu_extras.batch import batch_for_shader

module = next(m.__name__ for m in addon_utils.modules() if m.__name__.endswith(".prt"))
prt_draw = importlib.import_module(module + ".gpu_shaders.prt_draw")
display = importlib.import_module(module + ".gpu_shaders.display")
context = importlib.import_module(module + ".gpu_shaders.context")
drawing = importlib.import_module(module + ".bridge.drawing")
engine = importlib.import_module(module + ".prt_addon")
sh, methods = engine.sh, engine.methods
cube_bits = importlib.import_module(module + ".prt_addon.methods.allfreq.cube_bits")
cube = importlib.import_module(module + ".prt_addon.bases.cube")
shadows = importlib.import_module(module + ".gpu_shaders.shadows")
shadowmap = importlib.import_module(module + ".prt_addon.shadowmap")


def all_frequency_values(n_vertices, rng):
    """Half the grid's texels visible at random, residual and bounce SH at lmax 6 (what an
    interreflected all-frequency bake of that size stores)."""
    words = rng.integers(0, 2**32, size=(n_vertices, 192), dtype=np.uint32, endpoint=False)
    residual = rng.normal(size=(n_vertices, 49)).astype(np.float32) * 0.1
    # the whole 6 x 32 x 32 grid (a bake without the World's lights: the compact layout stores
    # fewer bits than this)
    options = methods.get("ALL_FREQUENCY").check_options({"cube_size": 32})
    return cube_bits.AFValues(words, residual, residual.copy(), 32, 6, 6, options)


def sun_lighting(rng):
    """A lighting with a sun: the lights and residual of a synthetic map."""
    image = np.full((128, 256, 3), 0.5)
    image[30:33, 60:63] = 3e4
    options = methods.get("ALL_FREQUENCY").check_options({"cube_size": 32})
    return methods.get("ALL_FREQUENCY_INTERREFLECTED").project(image, 6, options)


def all_frequency_draws(rng) -> list[str]:
    """The all-frequency shader (interreflected, lmax 6, 32 lights) against SH at lmax 8 and 10
    (what Auto bakes under a sun in SH) on the same grids, and the per-turn CPU cost."""
    lighting = sun_lighting(rng)
    af = methods.get("ALL_FREQUENCY_INTERREFLECTED")
    shadow_size = shadowmap.SIZE
    out = [
        "",
        "## All-frequency against SH (the same grids; all-frequency interreflected, lmax 6, the lights of a",
        "sun map; SH scalar transfer at lmax 8 and 10)",
        "",
        "| vertices | all-frequency draw, ms | SH lmax 8 draw, ms | SH lmax 10 draw, ms | ratio to lmax 8 | ratio to lmax 10 | all-frequency upload, s | with the sun per pixel: maps drawn, ms | with the sun per pixel: maps kept, ms |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for n in (317, 1000):
        pos, tris = grid(n)
        start = time.perf_counter()
        values = all_frequency_values(len(pos), rng)
        af_mesh = prt_draw.build(draw_data("af", pos, tris, af.name, values, 6, values.options))
        upload = time.perf_counter() - start
        af_lighting = af.gpu_lighting(lighting, 0.3, 6, af_mesh.options)
        af_block = prt_draw.lighting_block(np.eye(4), af_lighting)
        times = {"af": timed_draws(lambda m=af_mesh, b=af_block: prt_draw.draw(m, b))}
        # the sun per pixel (gpu_shaders/shadows.py): its map drawn each frame (the HDRI turning),
        # or kept (the view orbiting); the grid is its own caster
        caster = [shadows.Caster(af_mesh.batch, af_mesh.model, np.eye(4), af_mesh.corners)]

        def with_maps(m=af_mesh, b=af_block, lights=af_lighting.pixel_lights, casters=caster):
            shadows.forget()
            prt_draw.draw(m, b, shadows=shadows.render(*lights, casters))

        times["maps"] = timed_draws(with_maps)
        kept = shadows.render(*af_lighting.pixel_lights, caster)
        times["kept"] = timed_draws(lambda m=af_mesh, b=af_block, k=kept: prt_draw.draw(m, b, shadows=k))
        shadows.forget()
        for lmax in (8, 10):
            k = sh.n_coeffs(lmax)
            mesh = prt_draw.build(
                draw_data(
                    "sh", pos, tris, "SHADOWED", rng.normal(size=(len(pos), k)).astype(np.float32), lmax
                )
            )
            block = prt_draw.lighting_block(np.eye(4), np.pad(rng.normal(size=(k, 3)), ((0, 0), (0, 1))))
            times[lmax] = timed_draws(lambda m=mesh, b=block: prt_draw.draw(m, b))
        out.append(
            f"| {len(pos):,} | {1e3 * times['af']:.1f} | {1e3 * times[8]:.1f} | {1e3 * times[10]:.1f} |"
            f" {times['af'] / times[8]:.2f} | {times['af'] / times[10]:.2f} | {upload:.2f} |"
            f" {1e3 * times['maps']:.1f} | {1e3 * times['kept']:.1f} |"
        )
    count = 200
    start = time.perf_counter()
    for i in range(count):
        prt_draw.lighting_block(np.eye(4), af.gpu_lighting(lighting, 0.01 * i, 6, af_mesh.options))
    out += [
        "",
        f"A turn of the HDRI for the all-frequency shader (rotated lights, their filter taps and SH, a new uniform"
        f" buffer): {1e3 * (time.perf_counter() - start) / count:.2f} ms of CPU. With the sun per pixel"
        f" (`shadow_maps`, the default) a frame also draws its {shadow_size} x {shadow_size} map from every"
        " caster when the HDRI turns or a caster moves, and reads it per pixel in every frame.",
    ]
    return out


def main() -> None:
    context.ensure_gpu_context()
    lines = [
        "# Viewport costs",
        "",
        f"Machine: {machine()}; GPU: {context.backend_description()}. Command: `./dev bench`.",
        "",
        "## Per-frame cost of turning the HDRI (rotation matrix about Z, rotate the coefficients, new uniform buffer)",
        "",
        "| lmax | ms per turn |",
        "|---:|---:|",
    ]
    rng = np.random.default_rng(0)
    for lmax in (4, 8):
        coeffs = rng.normal(size=(sh.n_coeffs(lmax), 3))
        count = 200
        start = time.perf_counter()
        for i in range(count):
            lighting = sh.rotation_matrix_z(0.01 * i, lmax) @ coeffs
            prt_draw.lighting_block(np.eye(4), np.pad(lighting, ((0, 0), (0, 1))))
        lines.append(f"| {lmax} | {1e3 * (time.perf_counter() - start) / count:.3f} |")
    lines += [
        "",
        "## Draw time on the same batch: PRT shader (lmax 4, scalar) against Blender's built-in UNIFORM_COLOR",
        "",
        "| vertices | triangles | transfer upload, s | PRT draw, ms | PRT draw through the view transform, ms | built-in draw, ms | ratio | ratio with the view transform |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    builtin = gpu.shader.from_builtin("UNIFORM_COLOR")
    lut = display.texture_for(bpy.context.scene, build=True)  # what the 3D view draws with
    for n in (317, 1000):  # about 100k and 1M vertices
        pos, tris = grid(n)
        transfer = rng.normal(size=(len(pos), 25)).astype(np.float32) * 0.1
        start = time.perf_counter()
        mesh = prt_draw.build(draw_data("grid", pos, tris, "SHADOWED", transfer, 4))
        upload = time.perf_counter() - start
        block = prt_draw.lighting_block(np.eye(4), np.pad(rng.normal(size=(25, 3)), ((0, 0), (0, 1))))
        plain = batch_for_shader(builtin, "TRIS", {"pos": pos}, indices=tris)

        def draw_builtin(plain=plain):
            builtin.bind()
            builtin.uniform_float("color", (0.8, 0.8, 0.8, 1.0))
            with gpu.matrix.push_pop():
                gpu.matrix.load_identity()
                with gpu.matrix.push_pop_projection():
                    gpu.matrix.load_projection_matrix(mathutils.Matrix.Identity(4))
                    plain.draw(builtin)

        t_prt = timed_draws(lambda mesh=mesh, block=block: prt_draw.draw(mesh, block))
        t_lut = timed_draws(lambda mesh=mesh, block=block: prt_draw.draw(mesh, block, display_lut=lut))
        t_builtin = timed_draws(draw_builtin)
        lines.append(
            f"| {len(pos):,} | {len(tris):,} | {upload:.2f} | {1e3 * t_prt:.1f} | {1e3 * t_lut:.1f} |"
            f" {1e3 * t_builtin:.1f} | {t_prt / t_builtin:.2f} | {t_lut / t_builtin:.2f} |"
        )
    lines += all_frequency_draws(rng)
    lines += [
        "",
        "Upload covers building the batch (positions, vertex index, albedo, triangles) and the transfer",
        "texture. A turn of the HDRI re-uploads only the uniform buffer, never the mesh data.",
        "",
    ]
    print(write("viewport.md", "\n".join(lines)))


main()
