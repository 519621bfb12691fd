"""The 3D viewport draw handler: baked objects drawn with the PRT shader, relit live.

GPU resources are cached per object name and rebuilt only when its bake changes
(``Object.prt.bake_serial``, which undo restores too); the object transform is read each frame
(cheap), and turning the environment rebuilds only the small lighting uniform buffer. Nothing
here holds Blender data between draws: objects are looked up by name every frame.
"""

from __future__ import annotations

import bpy
import gpu
import numpy as np

from . import display, prt_draw

__all__ = ["add_handler", "remove_handler", "draw_scene", "free", "handler_count", "cached_objects"]

_handle = None
_meshes: dict[str, tuple[tuple, prt_draw.PRTMesh]] = {}


def _bake_key(obj) -> tuple:
    settings = obj.prt
    mesh = settings.transfer_mesh if settings.baked_storage == "COMPANION" else obj.data
    return (settings.bake_serial, settings.baked_lmax, settings.baked_colored, mesh.name if mesh else None)


def _mesh_for(obj, api):
    key = _bake_key(obj)
    cached = _meshes.get(obj.name)
    if cached is None or cached[0] != key:
        _meshes[obj.name] = (key, api._prt_mesh(obj))
    entry = _meshes[obj.name][1]
    entry.model = np.array(obj.matrix_world, dtype=np.float32)
    return entry


def draw_scene(context, view_projection, *, rotation: float = 0.0, display_lut=None) -> int:
    """Draw every visible baked object of the view layer into the bound framebuffer.

    ``display_lut``: the scene's view-transform table (:func:`display.texture_for`) for a 3D
    view's overlay; None draws scene-linear radiance (as ``api.render``).
    Returns the number of objects drawn. GPU state is restored afterwards.
    """
    from .. import api

    scene = context.scene
    objects = [
        o
        for o in context.view_layer.objects
        if o is not None and o.type == "MESH" and o.prt.is_baked and o.visible_get()
    ]
    names = {o.name for o in objects}
    for stale in [name for name in _meshes if name not in names]:
        del _meshes[stale]  # deleted, hidden or un-baked: free its GPU resources
    if not objects and scene.prt.display_background == "NONE":
        return 0
    saved = (gpu.state.depth_test_get(), gpu.state.depth_mask_get(), gpu.state.blend_get())
    drawn = 0
    try:
        gpu.state.depth_test_set("LESS_EQUAL")
        gpu.state.depth_mask_set(True)
        gpu.state.blend_set("NONE")
        lighting_by_lmax: dict[int, np.ndarray] = {}
        for obj in objects:
            try:
                mesh = _mesh_for(obj, api)
                lmax = obj.prt.baked_lmax
                if lmax not in lighting_by_lmax:
                    lighting_by_lmax[lmax] = api._lighting(obj, None, rotation)
            except (ValueError, OSError):
                continue  # no environment or a broken bake: Blender's own drawing shows the object
            prt_draw.draw(
                mesh,
                prt_draw.lighting_block(view_projection, lighting_by_lmax[lmax], exposure=scene.prt.exposure),
                display_lut=display_lut,
            )
            drawn += 1
        if scene.prt.display_background != "NONE":
            try:
                api._draw_background(
                    scene.prt.display_background,
                    None,
                    rotation,
                    scene.prt.exposure,
                    view_projection,
                    objects,
                    display_lut=display_lut,
                )
            except (ValueError, OSError):
                pass  # no environment to show
    finally:
        gpu.state.depth_test_set(saved[0])
        gpu.state.depth_mask_set(saved[1])
        gpu.state.blend_set(saved[2])
    return drawn


def scene_rotation(scene) -> float:
    """Extra rotation for drawing: 0 when the World's Mapping node holds it, else the fallback."""
    from ..properties import _mapping_node

    return 0.0 if _mapping_node(scene) is not None else scene.prt.env_rotation_fallback


def _draw_callback():
    context = bpy.context
    if not context.scene.prt.display_relight or context.region_data is None:
        return
    view_projection = np.array(context.region_data.perspective_matrix, dtype=np.float32)
    lut = display.texture_for(context.scene) if context.scene.prt.display_view_transform else None
    draw_scene(context, view_projection, rotation=scene_rotation(context.scene), display_lut=lut)


def add_handler() -> None:
    global _handle
    if _handle is None:
        _handle = bpy.types.SpaceView3D.draw_handler_add(_draw_callback, (), "WINDOW", "POST_VIEW")


def remove_handler() -> None:
    global _handle
    if _handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle, "WINDOW")
        _handle = None


def free() -> None:
    """Drop every cached batch and texture (they are freed with their last reference)."""
    from . import background

    _meshes.clear()
    background.free()
    display.free()


def handler_count() -> int:
    return 0 if _handle is None else 1


def cached_objects() -> list[str]:
    return sorted(_meshes)
