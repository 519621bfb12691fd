"""GPU side of the add-on: create-info shaders (GLSL in ``*.glsl`` beside this file), a GPU
context for background mode, and offscreen drawing.

Registration adds only a ``load_pre`` handler that drops cached GPU resources when another file
is loaded; nothing touches the GPU until the first draw.
"""

import bpy

from . import shaders

__all__ = ["register", "unregister"]


@bpy.app.handlers.persistent
def _free_gpu_resources(*_args):
    shaders.free_all()


def register():
    if _free_gpu_resources not in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.append(_free_gpu_resources)


def unregister():
    while _free_gpu_resources in bpy.app.handlers.load_pre:
        bpy.app.handlers.load_pre.remove(_free_gpu_resources)
    shaders.free_all()
