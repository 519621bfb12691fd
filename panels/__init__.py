"""Panels: the 3D View sidebar tab "PRT"."""

import bpy

from ..properties import requested_backend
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
            layout.label(text=raytrace.describe_backend(requested_backend(context.scene)), icon="INFO")
        except ValueError as exc:
            layout.label(text=str(exc), icon="ERROR")
        layout.prop(settings, "exposure")
        layout.operator("prt.render_preview", icon="RENDER_STILL")
        layout.operator("prt.system_info", icon="QUESTION")


_status_cache: dict = {}

#: Icon of each bake status in the panels.
STATUS_ICONS = {"BAKED": "CHECKMARK", "STALE": "ERROR", "NOT_BAKED": "BLANK1"}


@bpy.app.handlers.persistent
def _forget_status(*_args):
    _status_cache.clear()


def object_status(context, obj) -> tuple[str, str]:
    """Bake status of an object for the UI, cached until the depsgraph changes.

    The scene's geometry is gathered once per change for all objects (not once per object).
    """
    from .. import baking

    if obj.name not in _status_cache:
        geometry = _status_cache.get(None)
        if geometry is None or obj.name not in geometry.ranges:
            meshes = {o.name for o in context.view_layer.objects if o is not None and o.type == "MESH"}
            geometry = baking.gather_scene(context.evaluated_depsgraph_get(), include=meshes)
            _status_cache[None] = geometry
        _status_cache[obj.name] = baking.status(obj, context.evaluated_depsgraph_get(), geometry)
    return _status_cache[obj.name]


class PRT_PT_bake(bpy.types.Panel):
    """Bake PRT transfer"""

    bl_idname = "PRT_PT_bake"
    bl_label = "Bake"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRT"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.prt
        layout.prop(settings, "bake_mode")
        row = layout.row(align=True)
        row.prop(settings, "bake_auto_lmax")
        sub = row.row(align=True)
        sub.enabled = not settings.bake_auto_lmax
        sub.prop(settings, "bake_lmax")
        row = layout.row(align=True)
        row.prop(settings, "bake_auto_samples")
        sub = row.row(align=True)
        sub.enabled = not settings.bake_auto_samples
        sub.prop(settings, "bake_samples")
        if settings.bake_mode in ("INTERREFLECTED", "AUTO"):
            layout.prop(settings, "bake_bounces")
            layout.prop(settings, "bake_refine_sources")
        if settings.bake_mode == "AUTO" or settings.bake_auto_lmax or settings.bake_auto_samples:
            layout.prop(settings, "bake_target")
        row = layout.row(align=True)
        row.operator("prt.bake", text="Bake Selected").target = "SELECTED"
        row.operator("prt.bake", text="Bake All").target = "ALL"
        obj = context.active_object
        if obj is not None and obj.type == "MESH":
            state, reason = object_status(context, obj)
            icon = STATUS_ICONS[state]
            layout.label(text=f"{obj.name}: {state.replace('_', ' ').lower()}", icon=icon)
            layout.label(text=reason)


def _megabytes(obj) -> str:
    from .. import baking

    return f"{baking.transfer_bytes(obj) / 1e6:.2f} MB"


class PRT_PT_environment(bpy.types.Panel):
    """The lighting environment PRT relights with"""

    bl_idname = "PRT_PT_environment"
    bl_label = "Environment"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRT"

    def draw(self, context):
        from .. import environment

        layout = self.layout
        settings = context.scene.prt
        found = environment.world_environment(context.scene)
        if found is None:
            layout.label(text="World has no Environment Texture", icon="ERROR")
        else:
            layout.label(text=f"World: {found[0].name}", icon="WORLD")
        row = layout.row(align=True)
        row.prop(settings, "env_rotation")
        row.operator("prt.rotate_environment", text="", icon="DRIVER_ROTATIONAL_DIFFERENCE")
        layout.prop(settings, "exposure")


class PRT_PT_display(bpy.types.Panel):
    """How baked objects are drawn in the viewport"""

    bl_idname = "PRT_PT_display"
    bl_label = "Display"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRT"

    def draw(self, context):
        layout = self.layout
        layout.prop(context.scene.prt, "display_relight")
        layout.prop(context.scene.prt, "display_view_transform")
        layout.prop(context.scene.prt, "display_background")
        baked = [o for o in context.view_layer.objects if o.type == "MESH"]
        for obj in baked[:20]:
            state, _reason = object_status(context, obj)
            icon = STATUS_ICONS[state]
            detail = (
                f"{obj.prt.baked_mode.lower()}, lmax {obj.prt.baked_lmax}, {_megabytes(obj)}"
                if obj.prt.is_baked
                else ""
            )
            layout.label(text=f"{obj.name}: {state.replace('_', ' ').lower()} {detail}", icon=icon)


class PRT_PT_object(bpy.types.Panel):
    """PRT bake of the active object"""

    bl_idname = "PRT_PT_object"
    bl_label = "PRT"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.type == "MESH"

    def draw(self, context):
        layout = self.layout
        obj = context.object
        layout.prop(obj.prt, "use_prt")
        state, reason = object_status(context, obj)
        layout.label(text=f"Status: {state.replace('_', ' ').lower()}", icon="INFO")
        layout.label(text=reason)
        if obj.prt.is_baked:
            col = layout.column(align=True)
            col.label(
                text=f"Mode {obj.prt.baked_mode.lower()}, lmax {obj.prt.baked_lmax}, {obj.prt.baked_samples} samples"
            )
            col.label(
                text=f"Storage: {obj.prt.baked_storage.lower()} ({_megabytes(obj)}), backend {obj.prt.baked_backend}"
            )
            col.label(text=obj.prt.lmax_reason)
            for reason in filter(None, obj.prt.bake_reasons.split("; ")):
                col.label(text=reason)


_classes = (PRT_PT_system, PRT_PT_environment, PRT_PT_bake, PRT_PT_display, PRT_PT_object)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(_classes)


def register():
    _register_classes()
    bpy.app.handlers.depsgraph_update_post.append(_forget_status)
    bpy.app.handlers.load_post.append(_forget_status)


def unregister():
    for handlers in (bpy.app.handlers.depsgraph_update_post, bpy.app.handlers.load_post):
        while _forget_status in handlers:
            handlers.remove(_forget_status)
    _status_cache.clear()
    _unregister_classes()
