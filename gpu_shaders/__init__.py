"""GPU side of the add-on: create-info shaders (GLSL in ``*.glsl`` beside this file), a GPU
context for background mode, offscreen drawing and the viewport draw handler.

Registration adds the 3D viewport draw handler and two app handlers: ``load_pre`` removes the
draw handler and drops cached per-object GPU data before another file loads, ``load_post`` adds
the draw handler again. Shaders are compiled on first use and freed on unregister. Nothing
touches the GPU until the first draw.
"""

import bpy

from . import display, shaders, viewport

__all__ = ["register", "unregister"]


@bpy.app.handlers.persistent
def _free_gpu_resources(*_args):
    # Per-file data (batches, textures) goes; compiled shaders belong to the session and stay
    # until unregister (recompiling them on every file load bought nothing and, measured on
    # Blender 5.3's OpenGL backend, sometimes left the next draw empty).
    viewport.remove_handler()
    viewport.free()


@bpy.app.handlers.persistent
def _restore_draw_handler(*_args):
    viewport.add_handler()


def register():
    if _free_gpu_resources not in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.append(_free_gpu_resources)
    if _restore_draw_handler not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(_restore_draw_handler)
    viewport.add_handler()


def unregister():
    for handlers, fn in (
        (bpy.app.handlers.load_pre, _free_gpu_resources),
        (bpy.app.handlers.load_post, _restore_draw_handler),
    ):
        while fn in handlers:
            handlers.remove(fn)
    viewport.remove_handler()
    viewport.free()
    display.unregister()
    shaders.free_all()
