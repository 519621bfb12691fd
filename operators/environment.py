"""The HDRI: Load HDRI (file browser for EXR and HDR) and Rotate Environment (drag)."""

import bpy
from bpy_extras.io_utils import ImportHelper

from .. import api


class PRT_OT_load_hdri(bpy.types.Operator, ImportHelper):
    """Light the scene with an EXR or HDR file: the World gets an Environment Texture with a Mapping node, so the rotation reaches Cycles and EEVEE too"""

    bl_idname = "prt.load_hdri"
    bl_label = "Load HDRI"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: bpy.props.StringProperty(default="*.exr;*.hdr", options={"HIDDEN"})

    def execute(self, context):
        try:
            result = api.load_hdri(self.filepath, scene=context.scene)
        except ValueError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        for note in result["notes"]:
            self.report({"WARNING"}, note)
        self.report({"INFO"}, f"The World shows {result['image']}")
        return {"FINISHED"}


def rotate_by_drag(scene, start_angle: float, pixels: float) -> float:
    """The rotation after dragging ``pixels`` horizontally: a full turn per 1000 pixels."""
    scene.prt.env_rotation = start_angle + pixels * (2.0 * 3.141592653589793 / 1000.0)
    return scene.prt.env_rotation


class PRT_OT_rotate_environment(bpy.types.Operator):
    """Turn the environment about Z by dragging the mouse (Esc or right click restores the angle)"""

    bl_idname = "prt.rotate_environment"
    bl_label = "Rotate Environment"
    bl_options = {"REGISTER", "UNDO", "GRAB_CURSOR", "BLOCKING"}

    delta: bpy.props.FloatProperty(name="Angle", description="Rotation to add", subtype="ANGLE")

    _start = 0.0
    _x0 = 0

    def execute(self, context):
        context.scene.prt.env_rotation = context.scene.prt.env_rotation + self.delta
        return {"FINISHED"}

    def invoke(self, context, event):
        self._start = context.scene.prt.env_rotation
        self._x0 = event.mouse_x
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "MOUSEMOVE":
            angle = rotate_by_drag(context.scene, self._start, event.mouse_x - self._x0)
            self.delta = angle - self._start
            if context.area:
                context.area.header_text_set(f"Environment rotation: {angle * 57.29577951308232:.1f}°")
            for area in context.screen.areas if context.screen else ():
                if area.type == "VIEW_3D":
                    area.tag_redraw()
            return {"RUNNING_MODAL"}
        if event.type in {"LEFTMOUSE", "RET", "NUMPAD_ENTER"}:
            if context.area:
                context.area.header_text_set(None)
            return {"FINISHED"}
        if event.type in {"RIGHTMOUSE", "ESC"}:
            context.scene.prt.env_rotation = self._start
            if context.area:
                context.area.header_text_set(None)
            return {"CANCELLED"}
        return {"RUNNING_MODAL"}


classes = (PRT_OT_load_hdri, PRT_OT_rotate_environment)
