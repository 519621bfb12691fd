"""Operators (``bpy.ops.prt.*``). Each ``execute`` reads its settings, calls one function of
:mod:`..api` or the bridge, and reports; errors go to the status bar, not a traceback. They are
also in the 3D View's Object menu (Object > PRT), so F3 finds them."""

import bpy

from . import bake, environment, output
from .bake import bake_running
from .environment import rotate_by_drag

__all__ = ["bake_running", "rotate_by_drag", "register", "unregister"]


class PRT_MT_object(bpy.types.Menu):
    """PRT baking and export of the selected objects"""

    bl_idname = "PRT_MT_object"
    bl_label = "PRT"

    def draw(self, context):
        layout = self.layout
        layout.operator("prt.bake", text="Bake Selected").target = "SELECTED"
        layout.operator("prt.bake", text="Bake All").target = "ALL"
        layout.operator("prt.delete_bake", text="Delete Bake").target = "SELECTED"
        layout.separator()
        layout.operator("prt.export_colors")
        layout.operator("prt.export_image")
        layout.operator("prt.load_hdri")


def _object_menu(self, context):
    self.layout.separator()
    self.layout.menu(PRT_MT_object.bl_idname)


_classes = bake.classes + environment.classes + output.classes + (PRT_MT_object,)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(_classes)


def register():
    _register_classes()
    bake.register()
    bpy.types.VIEW3D_MT_object.append(_object_menu)


def unregister():
    bpy.types.VIEW3D_MT_object.remove(_object_menu)
    bake.unregister()
    _unregister_classes()
