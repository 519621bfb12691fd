"""Drawing into an offscreen float framebuffer and reading it back: the one place that saves,
binds and restores GPU state for it, and the one render-size check."""

from __future__ import annotations

import gpu
import numpy as np

__all__ = ["MAX_SIZE", "check_size", "render"]

#: Largest framebuffer side accepted (GPU textures are limited to 16384 on the hardware we target).
MAX_SIZE = 16384


def check_size(width, height) -> tuple[int, int]:
    """``(width, height)`` as ints; ValueError unless both are within 1..:data:`MAX_SIZE`."""
    width, height = int(width), int(height)
    if not (1 <= width <= MAX_SIZE and 1 <= height <= MAX_SIZE):
        raise ValueError(f"render size must be between 1 and {MAX_SIZE} pixels, got {width}x{height}")
    return width, height


def render(width: int, height: int, draw, *, clear=(0.0, 0.0, 0.0, 0.0), depth: bool = True) -> np.ndarray:
    """Call ``draw()`` with an ``RGBA32F`` offscreen framebuffer bound and read it back.

    The framebuffer is cleared to ``clear`` (depth 1); the depth test is LESS_EQUAL with depth
    writes on (``depth=False``: no depth test), blending off. Depth test, depth mask and blend
    are restored afterwards, also when ``draw`` raises.

    Returns
    -------
    (height, width, 4) ndarray of float32
        As the framebuffer stores it: row 0 is the *bottom* row.
    """
    width, height = check_size(width, height)
    pixels = np.empty((height, width, 4), dtype=np.float32)
    saved = (gpu.state.depth_test_get(), gpu.state.depth_mask_get(), gpu.state.blend_get())
    target = gpu.types.GPUOffScreen(width, height, format="RGBA32F")
    try:
        with target.bind():
            framebuffer = gpu.state.active_framebuffer_get()
            framebuffer.clear(color=tuple(clear), depth=1.0)
            gpu.state.depth_test_set("LESS_EQUAL" if depth else "NONE")
            gpu.state.depth_mask_set(depth)
            gpu.state.blend_set("NONE")
            draw()
            buffer = gpu.types.Buffer("FLOAT", (height, width, 4), pixels)
            framebuffer.read_color(0, 0, width, height, 4, 0, "FLOAT", data=buffer)
    finally:
        gpu.state.depth_test_set(saved[0])
        gpu.state.depth_mask_set(saved[1])
        gpu.state.blend_set(saved[2])
        target.free()
    return pixels
