"""A GPU context for background Blender.

In background mode (``blender -b`` or the ``bpy`` module) Blender creates no GPU context until
something renders, and every ``gpu`` drawing call raises "GPU functions for drawing are not
available in background mode". Blender 5.3 has ``gpu.init()`` for this (50 ms); on older
versions rendering one 8x8 frame with the Workbench engine creates the context (about a second
on a CPU rasterizer). Either way it then stays for the life of the process, across file loads
and factory resets.

The frame is rendered from a temporary scene with a temporary camera that are removed again, so
the user's scenes, cameras and render settings are untouched.
"""

from __future__ import annotations

import bpy
import gpu

__all__ = ["ensure_gpu_context", "gpu_available", "backend_description"]

_TEMP_NAME = "PRT GPU context"


def gpu_available() -> bool:
    """True when ``gpu`` drawing calls work in this process now."""
    try:
        offscreen = gpu.types.GPUOffScreen(1, 1)
    except Exception:  # SystemError / RuntimeError: no GPU context (background mode)
        return False
    offscreen.free()
    return True


def ensure_gpu_context() -> None:
    """Make ``gpu`` usable; a no-op when it already is (always in the UI).

    Raises
    ------
    RuntimeError
        When no GPU context can be created (for example, no OpenGL or Vulkan driver).
    """
    if not bpy.app.background or gpu_available():
        return  # the UI always has a GPU context
    if hasattr(gpu, "init"):  # Blender 5.3+
        try:
            gpu.init()
        except SystemError:
            pass  # fall through to the Workbench render, which reports the failure
        if gpu_available():
            return
    scene = bpy.data.scenes.new(_TEMP_NAME)
    cam_data = bpy.data.cameras.new(_TEMP_NAME)
    cam = bpy.data.objects.new(_TEMP_NAME, cam_data)
    error = None
    try:
        scene.collection.objects.link(cam)
        scene.camera = cam
        scene.render.engine = "BLENDER_WORKBENCH"
        scene.render.resolution_x = 8
        scene.render.resolution_y = 8
        scene.render.resolution_percentage = 100
        bpy.ops.render.render(scene=scene.name)
    except Exception as exc:  # the render itself failed: report below
        error = exc
    finally:
        bpy.data.objects.remove(cam)
        bpy.data.cameras.remove(cam_data)
        bpy.data.scenes.remove(scene)
    if not gpu_available():
        detail = f": {error}" if error else ""
        raise RuntimeError(
            "could not create a GPU context in background mode (a Workbench render did not "
            f"start one{detail}); an OpenGL 4.3 or Vulkan 1.2 driver such as Mesa's llvmpipe "
            "is needed"
        )


def backend_description() -> str:
    """The GPU backend and renderer in one line, e.g. ``'OPENGL: llvmpipe (LLVM 15.0.6, 256 bits)'``.

    Call after :func:`ensure_gpu_context` in background mode.
    """
    return f"{gpu.platform.backend_type_get()}: {gpu.platform.renderer_get()}"
