"""Panels: the 3D View sidebar tab "PRT"."""

import bpy

from ..prt_addon import raytrace


class PRT_PT_system(bpy.types.Panel):
    """Ray backend and tools of the PRT add-on"""

    bl_idname = "PRT_PT_system"
    bl_label = "PRT"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRT"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.prt
        layout.prop(settings, "ray_backend")
        try:
            layout.label(text=raytrace.describe_backend(settings.ray_backend), icon="INFO")
        except ValueError as exc:
            layout.label(text=str(exc), icon="ERROR")
        layout.prop(settings, "exposure")
        layout.operator("prt.render_preview", icon="RENDER_STILL")
        layout.operator("prt.system_info", icon="QUESTION")


_classes = (PRT_PT_system,)
register, unregister = bpy.utils.register_classes_factory(_classes)
