"""What leaves the add-on: baked lighting as a colour attribute or an image in a UV map (for
glTF and game engines), the clay preview, and the system report."""

import os

import bpy
from bpy_extras.io_utils import ExportHelper

from .. import api
from ..properties import requested_backend


class PRT_OT_export_colors(bpy.types.Operator):
    """Store the relit lighting of the selected baked objects at the current HDRI rotation in a color attribute, which the glTF and FBX exporters and game engines read"""

    bl_idname = "prt.export_colors"
    bl_label = "Lighting to Color Attribute"
    bl_options = {"REGISTER", "UNDO"}

    name: bpy.props.StringProperty(name="Name", default="PRT Radiance", description="The color attribute")
    kind: bpy.props.EnumProperty(
        name="Type",
        items=[
            (
                "BYTE",
                "Byte (sRGB)",
                "8-bit sRGB colors, what game engines and glTF viewers expect; above 1 clips",
            ),
            ("FLOAT", "Float", "Linear floating-point radiance, unclipped"),
        ],
        default="BYTE",
    )

    @classmethod
    def poll(cls, context):
        if context.mode.startswith("EDIT"):
            cls.poll_message_set("Leave Edit Mode (Tab) first")
            return False
        if not any(o.type == "MESH" and o.prt.is_baked for o in context.selected_objects):
            cls.poll_message_set("Select a baked object")
            return False
        return True

    def execute(self, context):
        done = []
        for obj in context.selected_objects:
            if obj.type != "MESH" or not obj.prt.is_baked:
                continue
            try:
                api.export_colors(obj, name=self.name, kind=self.kind)
            except (ValueError, RuntimeError, OSError) as exc:
                self.report({"ERROR"}, str(exc))
                return {"CANCELLED"}
            done.append(obj.name)
        self.report({"INFO"}, f"Lighting stored in {self.name!r} of {', '.join(done)}")
        return {"FINISHED"}


class PRT_OT_export_image(bpy.types.Operator):
    """Bake the relit lighting of the selected baked objects at the current HDRI rotation into an image in a UV map (their second UV map, or one Lightmap Pack makes), for game engines"""

    bl_idname = "prt.export_image"
    bl_label = "Lighting to Image"
    bl_options = {"REGISTER", "UNDO"}

    size: bpy.props.EnumProperty(
        name="Size",
        items=[(str(n), f"{n} x {n}", f"An image of {n} x {n} texels") for n in api.IMAGE_SIZES],
        default="1024",
    )
    uv_map: bpy.props.StringProperty(
        name="UV Map",
        description="The UV map to bake into; empty: the second UV map, else one made by Lightmap Pack",
    )
    filepath: bpy.props.StringProperty(
        name="File",
        description="Also save the image there (.exr linear, .png 8-bit); empty: only the image in the file",
        subtype="FILE_PATH",
    )

    @classmethod
    def poll(cls, context):
        return PRT_OT_export_colors.poll(context)

    def execute(self, context):
        done, failed = [], []
        for obj in context.selected_objects:
            if obj.type != "MESH" or not obj.prt.is_baked:
                continue
            path = None
            if self.filepath:
                stem, ext = os.path.splitext(bpy.path.abspath(self.filepath))
                path = (
                    f"{stem}_{bpy.path.clean_name(obj.name)}{ext or '.exr'}"
                    if len(context.selected_objects) > 1
                    else (stem + (ext or ".exr"))
                )
            try:
                result = api.export_image(obj, size=int(self.size), uv_map=self.uv_map or None, path=path)
            except (ValueError, RuntimeError, OSError) as exc:  # that object is left as it was
                failed.append(str(exc))
                continue
            done.append(f"{result['image']!r} ({result['uv_map']})")
        if not done:
            self.report({"ERROR"}, "; ".join(failed) or "no baked object is selected")
            return {"CANCELLED"}
        if failed:  # the others' images stay, in one undo step
            self.report(
                {"WARNING"}, f"Lighting baked into {', '.join(done)}; not exported: {'; '.join(failed)}"
            )
        else:
            self.report({"INFO"}, f"Lighting baked into {', '.join(done)}")
        return {"FINISHED"}


class PRT_OT_render_preview(bpy.types.Operator, ExportHelper):
    """Render the scene camera's view through the add-on's clay shader to a PNG file (a check of the GPU path)"""

    bl_idname = "prt.render_preview"
    bl_label = "Render Clay Preview"
    bl_options = {"REGISTER"}

    filename_ext = ".png"
    filter_glob: bpy.props.StringProperty(default="*.png", options={"HIDDEN"})
    width: bpy.props.IntProperty(name="Width", default=512, min=1, max=16384)
    height: bpy.props.IntProperty(name="Height", default=512, min=1, max=16384)

    def execute(self, context):
        try:
            api.render_preview(width=self.width, height=self.height, path=self.filepath)
        except (RuntimeError, ValueError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Wrote {self.filepath}")
        return {"FINISHED"}


class PRT_OT_system_info(bpy.types.Operator):
    """Report which ray-casting backend baking uses and which GPU backend draws"""

    bl_idname = "prt.system_info"
    bl_label = "System Info"
    bl_options = {"REGISTER"}

    def execute(self, context):
        try:
            details = api.info(requested_backend(context.scene))
        except (RuntimeError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report(
            {"INFO"},
            f"Baking uses {details['ray_backend_description']}; drawing uses {details['gpu_backend']}",
        )
        return {"FINISHED"}


classes = (PRT_OT_export_colors, PRT_OT_export_image, PRT_OT_render_preview, PRT_OT_system_info)
