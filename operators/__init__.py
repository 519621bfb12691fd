"""Operators (``bpy.ops.prt.*``). Each ``execute`` reads its settings, calls one function of
:mod:`..api` or the engine, and reports; errors go to the status bar, not a traceback."""

import bpy
from bpy_extras.io_utils import ExportHelper

from .. import api
from ..prt_addon import raytrace


class PRT_OT_system_info(bpy.types.Operator):
    """Report which ray-casting backend baking will use and which GPU backend draws"""

    bl_idname = "prt.system_info"
    bl_label = "PRT System Info"
    bl_options = {"REGISTER"}

    def execute(self, context):
        try:
            details = api.info()
            baking = raytrace.describe_backend(context.scene.prt.ray_backend)
        except (RuntimeError, ValueError) as exc:
            self.report({"ERROR"}, f"PRT: {exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"PRT: baking uses {baking}; drawing uses {details['gpu_backend']}")
        return {"FINISHED"}


class PRT_OT_render_preview(bpy.types.Operator, ExportHelper):
    """Render the scene camera's view through the PRT add-on's GPU shader to a PNG file"""

    bl_idname = "prt.render_preview"
    bl_label = "Render PRT Preview"
    bl_options = {"REGISTER"}

    filename_ext = ".png"
    filter_glob: bpy.props.StringProperty(default="*.png", options={"HIDDEN"})
    width: bpy.props.IntProperty(name="Width", default=512, min=1, max=16384)
    height: bpy.props.IntProperty(name="Height", default=512, min=1, max=16384)

    def execute(self, context):
        try:
            api.render_preview(width=self.width, height=self.height, path=self.filepath)
        except (RuntimeError, ValueError, OSError) as exc:
            self.report({"ERROR"}, f"PRT: {exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"PRT: wrote {self.filepath}")
        return {"FINISHED"}


_classes = (PRT_OT_system_info, PRT_OT_render_preview)
register, unregister = bpy.utils.register_classes_factory(_classes)
