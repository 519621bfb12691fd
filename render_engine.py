"""The "PRT" render engine: F12, Render Animation and the viewport's Rendered mode draw the
baked objects relit, exactly as ``api.render`` does.

``render`` draws the frame offscreen through :func:`api.render_frame` (Blender gives Python
engines a GPU context with ``bl_use_gpu_context``) and hands the scene-linear pixels to
Blender, so colour management, the compositor and file output apply as for any engine.
``view_draw`` draws the same objects into the 3D view in Rendered mode through the viewport's
code. The HDRI's rotation of the frame being rendered is read from the evaluated scene: a
keyframed ``Scene.prt.env_rotation`` (whose setter writes the World's Mapping node, also on the
evaluated copy of each frame) or a keyframed Mapping node turns the light frame by frame.
Film > Transparent draws nothing behind the objects (alpha 0 there), in both, as Cycles and
EEVEE do.
"""

from __future__ import annotations

import bpy
import numpy as np

from . import api
from .bridge import world
from .gpu_shaders import display, viewport

__all__ = ["PRT_RenderEngine", "frame_rotation", "register", "unregister"]


def frame_rotation(depsgraph) -> float:
    """Rotation to add to the original World's Mapping node for the frame ``depsgraph`` holds.

    Where the World has a Mapping node, its evaluated Z rotation (animation applied) minus the
    original's; without one, the evaluated ``Scene.prt.env_rotation``.
    """
    evaluated, original = depsgraph.scene_eval, depsgraph.scene
    z_eval, z_orig = world.mapping_rotation(evaluated), world.mapping_rotation(original)
    if z_eval is None or z_orig is None:
        return float(evaluated.prt.env_rotation_fallback)
    return float(z_eval - z_orig)


def render_size(scene) -> tuple[int, int]:
    """The output size in pixels: the resolution times its percentage, as Blender renders it."""
    r = scene.render
    scale = r.resolution_percentage / 100.0
    return max(1, int(r.resolution_x * scale)), max(1, int(r.resolution_y * scale))


def _drawn_objects(depsgraph) -> list:
    """The original objects a render of ``depsgraph`` draws: baked meshes visible in the render."""
    chosen = []
    for instance in depsgraph.object_instances:
        if instance.is_instance:
            continue  # instanced copies are not baked objects
        obj = instance.object.original
        if obj.type == "MESH" and obj.prt.is_baked and obj.prt.use_prt:
            chosen.append(obj)
    return chosen


class PRT_RenderEngine(bpy.types.RenderEngine):
    """Precomputed radiance transfer: baked objects relit under the World's HDRI"""

    bl_idname = "PRT"
    bl_label = "PRT"
    bl_use_gpu_context = True  # render() draws offscreen on the GPU
    bl_use_preview = False
    bl_use_eevee_viewport = True  # Material Preview stays EEVEE's
    bl_use_postprocess = True

    def render(self, depsgraph):
        scene = depsgraph.scene
        width, height = render_size(scene)
        camera = scene.camera if self.camera_override is None else self.camera_override.original
        result = self.begin_result(0, 0, width, height)
        try:
            if camera is None:
                self.error_set(f"Scene {scene.name!r} has no camera")
                return
            try:
                pixels = api.render_frame(
                    scene,
                    depsgraph,
                    _drawn_objects(depsgraph),
                    camera,
                    width,
                    height,
                    rotation=frame_rotation(depsgraph),
                )
            except (RuntimeError, ValueError, OSError) as exc:
                self.error_set(str(exc))
                return
            rect = np.ascontiguousarray(pixels[::-1], dtype=np.float32).reshape(-1, 4)  # bottom row first
            result.layers[0].passes["Combined"].rect.foreach_set(rect.ravel())
        finally:
            self.end_result(result)

    def view_update(self, context, depsgraph):
        pass  # view_draw reads everything it needs each frame (the viewport caches per bake)

    def view_draw(self, context, depsgraph):
        import gpu

        region = context.region_data
        framebuffer = gpu.state.active_framebuffer_get()
        framebuffer.clear(color=(0.0, 0.0, 0.0, 1.0), depth=1.0)
        scene = context.scene
        lut = display.texture_for(scene) if scene.prt.display_view_transform else None
        viewport.draw_scene(
            context,
            np.array(region.perspective_matrix, dtype=np.float32),
            rotation=viewport.scene_rotation(scene),
            display_lut=lut,
            eye=viewport.view_eye(region),
            background="NONE" if scene.render.film_transparent else None,
        )


def _panels():
    """Blender's panels that work with any engine, shown for PRT too (output, colour management)."""
    wanted = []
    for name in dir(bpy.types):
        panel = getattr(bpy.types, name)
        engines = getattr(panel, "COMPAT_ENGINES", None)
        if isinstance(engines, set) and "BLENDER_RENDER" in engines:
            wanted.append(panel)
    return wanted


def register():
    bpy.utils.register_class(PRT_RenderEngine)
    for panel in _panels():
        panel.COMPAT_ENGINES.add("PRT")


def unregister():
    for panel in _panels():
        panel.COMPAT_ENGINES.discard("PRT")
    bpy.utils.unregister_class(PRT_RenderEngine)
