"""Viewport costs: the per-frame work of an HDRI turn, PRT draw time against Blender's built-in
shader on the same batch, and transfer upload time. Writes benchmarks/results/viewport.md.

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
from gpu_extras.batch import batch_for_shader

module = next(m.__name__ for m in addon_utils.modules() if m.__name__.endswith(".prt"))
prt_draw = importlib.import_module(module + ".gpu_shaders.prt_draw")
display = importlib.import_module(module + ".gpu_shaders.display")
context = importlib.import_module(module + ".gpu_shaders.context")
sh = importlib.import_module(module + ".prt_addon.sh")


def grid(n):
    """An n x n vertex grid in the camera's view, (n-1)^2 * 2 triangles."""
    xs = np.linspace(-0.9, 0.9, n, dtype=np.float32)
    x, y = np.meshgrid(xs, xs)
    pos = np.stack([x.ravel(), y.ravel(), np.zeros(n * n, np.float32)], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return pos, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)


def timed_draws(draw, size=512, repeat=3):
    offscreen = gpu.types.GPUOffScreen(size, size, format="RGBA8")
    best = float("inf")
    try:
        with offscreen.bind():
            framebuffer = gpu.state.active_framebuffer_get()
            for _ in range(repeat + 1):  # the first run warms up (shader, upload)
                framebuffer.clear(color=(0, 0, 0, 0), depth=1.0)
                start = time.perf_counter()
                draw()
                framebuffer.read_color(0, 0, 1, 1, 4, 0, "UBYTE")  # waits for the draw to finish
                best = min(best, time.perf_counter() - start)
    finally:
        offscreen.free()
    return best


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
            prt_draw.lighting_block(np.eye(4), lighting)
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
        albedo = np.full((len(pos), 3), 0.8, np.float32)
        start = time.perf_counter()
        mesh = prt_draw.build("grid", pos, tris, albedo, transfer, 4, np.eye(4))
        upload = time.perf_counter() - start
        block = prt_draw.lighting_block(np.eye(4), rng.normal(size=(25, 3)))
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
    lines += [
        "",
        "Upload covers building the batch (positions, vertex index, albedo, triangles) and the transfer",
        "texture. A turn of the HDRI re-uploads only the uniform buffer, never the mesh data.",
        "",
    ]
    print(write("viewport.md", "\n".join(lines)))


main()
