"""The Blender bridge: Blender data in, arrays out, and back. Nothing here computes transfer.

Modules
-------
materials
    The one albedo source (Principled Base Color or viewport colour) for bakes, relighting
    and the clay preview.
scene
    Evaluated meshes of the depsgraph as :class:`prt_addon.scene.SceneArrays`, and per-object
    mesh arrays for drawing.
world
    The one walker of the World's nodes (Environment Texture, Mapping, Background), the
    environment image as an array, and the bounded image and projection caches.
storage
    Where a bake lives: the engine's bake record (:mod:`prt_addon.records`) as JSON, the
    attribute blocks, and the one function that decides which mesh holds them.
job
    A bake job of a :class:`prt_addon.request.Request`: prepare (main thread), run (a worker
    thread over ``prt_addon.pipeline``), finish (main thread: store and report).
bvh
    ``mathutils.bvhtree`` as the fallback ray backend.
drawing
    What the viewport and ``api.render`` draw for a baked object: arrays and the method's GPU
    payload, never GPU objects.

Data flows down: ``api`` and the operators call the bridge and ``gpu_shaders``; the bridge calls
the engine (``prt_addon``); nothing here imports ``api``.
"""

import bpy

from . import drawing, world


@bpy.app.handlers.persistent
def _clear_caches(*_args):
    world.clear()
    drawing.clear()


def register():
    """Clear the bridge's caches when a file loads (images and projections of the last file)."""
    if _clear_caches not in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.append(_clear_caches)


def unregister():
    while _clear_caches in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_clear_caches)
    world.clear()
    drawing.clear()
