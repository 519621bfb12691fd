"""GPU side of the add-on: create-info shaders (GLSL in ``*.glsl`` beside this file), a GPU
context for background mode, offscreen drawing and the viewport draw handler.

Registration adds the 3D viewport draw handler and four app handlers: ``load_pre`` removes the
draw handler and drops cached per-object GPU data before another file loads, ``load_post`` adds
the draw handler again, ``depsgraph_update_post`` and ``frame_change_post`` drop the cached data
of objects whose deformed geometry or materials changed. Shaders are compiled on first use and freed on unregister. Nothing
touches the GPU until the first draw.
"""

import bpy

from ..bridge import drawing
from . import display, prt_draw, shaders, viewport

__all__ = ["register", "unregister"]


@bpy.app.handlers.persistent
def _free_gpu_resources(*_args):
    # Per-file data (batches, textures) goes; compiled shaders belong to the session and stay
    # until unregister (recompiling them on every file load bought nothing and, measured on
    # Blender 5.3's OpenGL backend, sometimes left the next draw empty).
    viewport.remove_handler()
    viewport.free()
    prt_draw.free_frame_textures()


@bpy.app.handlers.persistent
def _restore_draw_handler(*_args):
    viewport.add_handler()


@bpy.app.handlers.persistent
def _data_changed(_scene, depsgraph=None):
    """Drop cached GPU data whose inputs changed: an object's deformed geometry (shape keys,
    Armature, modifiers), or any material or image (the colours drawn)."""
    if depsgraph is None:
        return
    names, materials = set(), set()
    for update in depsgraph.updates:
        # (not node trees: turning the HDRI writes the World's Mapping node on every step)
        if isinstance(update.id, bpy.types.Image):
            viewport.forget()  # an image may colour any material
            drawing.clear()
            return
        if isinstance(update.id, bpy.types.Material):
            materials.add(update.id.original.name)
        elif isinstance(update.id, bpy.types.Object) and update.is_updated_geometry:
            names.add(update.id.original.name)
    if materials:  # only the objects that use them
        drawing.clear()
        for name in viewport.cached_objects():
            obj = bpy.data.objects.get(name)
            if obj is not None and any(
                s.material is not None and s.material.name in materials for s in obj.material_slots
            ):
                names.add(name)
    viewport.forget(names)


@bpy.app.handlers.persistent
def _frame_changed(scene, _depsgraph=None):
    """A new frame may deform animated objects: drop the cached data of those whose deformation
    is animated (a static modifier keeps its data, so a turntable does not rebuild it)."""
    cached = set(viewport.cached_objects())
    viewport.forget(
        {
            o.name
            for o in scene.objects
            if o.name in cached and o.type == "MESH" and o.prt.is_baked and drawing.animated_deformation(o)
        }
    )


_APP_HANDLERS = (
    ("load_pre", "_free_gpu_resources"),
    ("load_post", "_restore_draw_handler"),
    ("depsgraph_update_post", "_data_changed"),
    ("frame_change_post", "_frame_changed"),
)


def register():
    for kind, name in _APP_HANDLERS:
        handlers, fn = getattr(bpy.app.handlers, kind), globals()[name]
        if fn not in handlers:
            handlers.append(fn)
    viewport.add_handler()


def unregister():
    for kind, name in _APP_HANDLERS:
        handlers, fn = getattr(bpy.app.handlers, kind), globals()[name]
        while fn in handlers:
            handlers.remove(fn)
    viewport.remove_handler()
    viewport.free()
    display.unregister()
    prt_draw.free_frame_textures()
    shaders.free_all()
