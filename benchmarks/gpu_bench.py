"""Helpers of the GPU benchmarks (inside headless Blender with the add-on enabled): synthetic
grids, what the bridge hands the GPU side for them, and timed offscreen draws."""

from __future__ import annotations

import importlib
import time

import addon_utils
import gpu
import numpy as np

module = next(m.__name__ for m in addon_utils.modules() if m.__name__.endswith(".prt"))
drawing = importlib.import_module(module + ".bridge.drawing")
methods = importlib.import_module(module + ".prt_addon.methods")


def grid(n):
    """An n x n vertex grid in the camera's view, (n-1)^2 * 2 triangles."""
    xs = np.linspace(-0.9, 0.9, n, dtype=np.float32)
    x, y = np.meshgrid(xs, xs)
    pos = np.stack([x.ravel(), y.ravel(), np.zeros(n * n, np.float32)], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return pos, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)


def draw_data(name, pos, tris, method, values, lmax, options=None):
    """What the bridge hands the GPU side for a baked object, for a synthetic mesh."""
    normals = np.tile(np.array([0.0, 0.0, 1.0], np.float32), (len(pos), 1))
    albedo = np.full((len(pos), 3), 0.8, np.float32)
    payload = methods.get(method).gpu_payload(values)
    return drawing.DrawData(
        name,
        method,
        lmax,
        dict(options or {}),
        pos,
        normals,
        tris,
        albedo,
        np.eye(4, dtype=np.float32),
        payload,
    )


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
