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

from ..bridge import drawing, world
from . import display, frame, prt_draw, shadows

__all__ = [
    "add_handler",
    "remove_handler",
    "draw_scene",
    "overlay_wanted",
    "forget",
    "free",
    "handler_count",
    "cached_objects",
]

#: Seconds the viewport trusts an environment image's last pixel checksum (a repainted image is
#: picked up within this time; a frame does not read every pixel).
IMAGE_RECHECK_S = 1.0

_handle = None
_meshes: dict[str, tuple[tuple, prt_draw.PRTMesh]] = {}


def _mesh_for(obj) -> tuple[prt_draw.PRTMesh, drawing.Frame]:
    key = (drawing.bake_key(obj), drawing.colour_key(obj))  # a bake, or an edit of its colours
    cached = _meshes.get(obj.name)
    if cached is None or cached[0] != key:
        _meshes[obj.name] = (key, prt_draw.build(drawing.draw_data(obj)))
    entry = _meshes[obj.name][1]
    placed = drawing.object_frame(obj)  # drawn with the bake's matrix, placed where it is now
    entry.model = placed.baked.astype(np.float32)
    return entry, placed


def draw_scene(
    context,
    view_projection,
    *,
    rotation: float = 0.0,
    display_lut=None,
    eye=(0.0, 0.0, 1.0, 0.0),
    background: str | None = None,
) -> int:
    """Draw every visible baked object of the view layer into the bound framebuffer.

    ``display_lut``: the scene's view-transform table (:func:`display.texture_for`) for a 3D
    view's overlay; None draws scene-linear radiance (as ``api.render``). ``eye``: the viewer,
    as :func:`prt_draw.lighting_block` takes it. ``background``: what is drawn behind the
    objects (default ``Scene.prt.display_background``).
    Returns the number of objects drawn. GPU state is restored afterwards.
    """
    scene = context.scene
    background = scene.prt.display_background if background is None else background
    objects = [
        o
        for o in context.view_layer.objects
        if o is not None and o.type == "MESH" and o.prt.is_baked and o.visible_get()
    ]
    names = {o.name for o in objects}
    for stale in [name for name in _meshes if name not in names]:
        del _meshes[stale]  # deleted, hidden or un-baked: free its GPU resources
    if not objects and background == "NONE":
        return 0
    # One exposure control, Color Management's: in the view transform's table when there is one,
    # applied here to the linear radiance when there is not.
    exposure = 0.0 if display_lut is not None else float(scene.view_settings.exposure)
    saved = (gpu.state.depth_test_get(), gpu.state.depth_mask_get(), gpu.state.blend_get())
    try:
        gpu.state.depth_test_set("LESS_EQUAL")
        gpu.state.depth_mask_set(True)
        gpu.state.blend_set("NONE")
        return frame.draw(
            scene,
            objects,
            view_projection,
            mesh_for=_mesh_for,
            eye=eye,
            rotation=rotation,
            exposure=exposure,
            background=background,
            display_lut=display_lut,
            recheck_after=IMAGE_RECHECK_S,
            skip_broken=True,
        )
    finally:
        gpu.state.depth_test_set(saved[0])
        gpu.state.depth_mask_set(saved[1])
        gpu.state.blend_set(saved[2])


def scene_rotation(scene) -> float:
    """Extra rotation for drawing: 0 when the World's Mapping node holds it, else the fallback."""
    return 0.0 if world.mapping_rotation(scene) is not None else scene.prt.env_rotation_fallback


#: Shading modes the overlay draws in: never over Wireframe or an engine's Rendered view (the
#: PRT engine's Rendered view draws the same objects itself).
OVERLAY_SHADING = frozenset({"SOLID", "MATERIAL"})


def overlay_wanted(space) -> bool:
    """Whether the PRT overlay draws in a 3D view: Solid or Material Preview shading, and the
    view's own switch (``View3DShading.prt_relight``, in the Shading popover) on."""
    if space is None or getattr(space, "type", "VIEW_3D") != "VIEW_3D":
        return False
    return space.shading.type in OVERLAY_SHADING and bool(getattr(space.shading, "prt_relight", True))


def _draw_callback():
    context = bpy.context
    if context.region_data is None or not overlay_wanted(context.space_data):
        return
    region = context.region_data
    view_projection = np.array(region.perspective_matrix, dtype=np.float32)
    lut = display.texture_for(context.scene) if context.scene.prt.display_view_transform else None
    draw_scene(
        context,
        view_projection,
        rotation=scene_rotation(context.scene),
        display_lut=lut,
        eye=view_eye(region),
    )


def view_eye(region_data) -> tuple:
    """The ``eye`` of a 3D view (see :func:`prt_draw.lighting_block`)."""
    inverse = region_data.view_matrix.inverted()
    if region_data.is_perspective:
        return (*inverse.translation, 1.0)
    axis = inverse.to_3x3().col[2].normalized()
    return (*axis, 0.0)


def add_handler() -> None:
    global _handle
    if _handle is None:
        _handle = bpy.types.SpaceView3D.draw_handler_add(_draw_callback, (), "WINDOW", "POST_VIEW")


def remove_handler() -> None:
    global _handle
    if _handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(_handle, "WINDOW")
        _handle = None


def forget(names=None) -> None:
    """Drop the GPU data of the named objects (all when None): their geometry or materials
    changed, so the next draw rebuilds them."""
    for name in list(_meshes) if names is None else [n for n in names if n in _meshes]:
        del _meshes[name]
    shadows.forget()  # the maps' casters may be among them


def free() -> None:
    """Drop every cached batch and texture (they are freed with their last reference)."""
    from . import background

    _meshes.clear()
    background.free()
    display.free()
    shadows.free()


def handler_count() -> int:
    return 0 if _handle is None else 1


def cached_objects() -> list[str]:
    return sorted(_meshes)
