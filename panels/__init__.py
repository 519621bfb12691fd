"""Panels: the 3D View sidebar tab "PRT". Panels read cached status and stored records; they
never compute transfer."""

import textwrap

import bpy

from ..bridge import scene as bridge_scene
from ..bridge import storage, world
from ..prt_addon import methods, records

_status_cache: dict = {}

#: Icon of each bake status in the panels.
STATUS_ICONS = {"BAKED": "CHECKMARK", "STALE": "ERROR", "NOT_BAKED": "BLANK1"}
#: Words of each bake status in the panels.
STATUS_TEXT = {"BAKED": "Baked", "STALE": "Stale", "NOT_BAKED": "Not Baked"}


@bpy.app.handlers.persistent
def _forget_status(*_args):
    _status_cache.clear()


def object_status(context, obj) -> tuple[str, str]:
    """Bake status of an object for the UI, cached until the depsgraph changes.

    The scene's geometry is gathered once per change for all objects (not once per object).
    """
    if obj.name not in _status_cache:
        arrays = _status_cache.get(None)
        if arrays is None or obj.name not in arrays.ranges:
            objects = [o for o in context.view_layer.objects if o is not None and o.type == "MESH"]
            depsgraph = context.evaluated_depsgraph_get()
            arrays = bridge_scene.gather(
                depsgraph,
                include={o.name for o in objects},
                split=storage.split_names(objects),
                probe={o.name for o in objects if o.prt.is_baked},
            )
            _status_cache[None] = arrays
        _status_cache[obj.name] = storage.status(obj, arrays)
    return _status_cache[obj.name]


#: Approximate width of a UI character in pixels at a resolution scale of 1 (for wrapping).
CHAR_PIXELS = 7.0


def wrapped(layout, context, text: str, *, icon: str = "NONE") -> None:
    """``text`` as labels wrapped to the width of the panel's region (first line with ``icon``)."""
    region = getattr(context, "region", None)
    preferences = getattr(context, "preferences", None)
    scale = preferences.system.ui_scale if preferences is not None else 0.0
    scale = scale if scale > 0 else 1.0  # 0 in background mode
    width = region.width if region is not None and region.width > 1 else 300
    chars = max(16, int(width / (CHAR_PIXELS * scale)) - 2)
    column = layout.column(align=True)
    for k, line in enumerate(textwrap.wrap(text, chars) or [""]):
        column.label(text=line, icon=icon if k == 0 else "NONE")


class PRT_PT_bake(bpy.types.Panel):
    """Bake PRT transfer"""

    bl_idname = "PRT_PT_bake"
    bl_label = "Bake"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRT"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.scene.prt
        layout.prop(settings, "bake_method")
        automatic = settings.bake_method in ("AUTO", "")
        if automatic:
            layout.prop(settings, "bake_shadows")
        if automatic or settings.bake_auto_lmax or settings.bake_auto_samples:
            layout.prop(settings, "bake_target_percent")
        col = layout.column(heading="Lighting Detail")
        row = col.row(align=True)
        row.prop(settings, "bake_auto_lmax", text="Auto")
        sub = row.row(align=True)
        sub.enabled = not settings.bake_auto_lmax
        sub.prop(settings, "bake_lmax", text="")
        col = layout.column(heading="Rays")
        row = col.row(align=True)
        row.prop(settings, "bake_auto_samples", text="Auto")
        sub = row.row(align=True)
        sub.enabled = not settings.bake_auto_samples
        sub.prop(settings, "bake_samples", text="")
        if automatic or methods.get(settings.bake_method).interreflects:
            layout.prop(settings, "bake_bounces")
            layout.prop(settings, "bake_refine_sources")
        layout.prop(settings, "bake_adaptive")
        col = layout.column(align=True)
        row = col.row(align=True)
        row.scale_y = 1.4
        row.operator("prt.bake", text="Bake Selected", icon="RENDER_STILL").target = "SELECTED"
        row.operator("prt.bake", text="Bake All").target = "ALL"
        col.operator("prt.delete_bake", text="Delete Bake", icon="TRASH").target = "SELECTED"
        obj = context.active_object
        if obj is not None and obj.type == "MESH":
            state, reason = object_status(context, obj)
            layout.label(text=f"{obj.name}: {STATUS_TEXT[state]}", icon=STATUS_ICONS[state])
            wrapped(layout, context, reason)


def _megabytes(obj, record=None) -> str:
    """What the bake stores, and for a compressed one (glossy CPCA) what it was before."""
    text = f"{storage.transfer_bytes(obj) / 1e6:.2f} MB"
    before = (record.options or {}).get("matrices_mb") if record is not None else None
    if before is not None:
        text += f", from {before:.2f} MB of transfer matrices before compression"
    return text


class PRT_PT_environment(bpy.types.Panel):
    """The lighting environment PRT relights with"""

    bl_idname = "PRT_PT_environment"
    bl_label = "Environment"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRT"

    def draw(self, context):
        layout = self.layout
        settings = context.scene.prt
        found = world.find(context.scene)
        if found is None or found.image is None:
            layout.label(text="The World has no HDRI", icon="ERROR")
        else:
            layout.label(text=found.image.name, icon="WORLD")
            if not found.rotation_reaches_render:
                wrapped(
                    layout,
                    context,
                    "No Mapping node: the rotation turns PRT only, not Cycles or EEVEE (Load HDRI adds one)",
                    icon="INFO",
                )
            for note in found.ignored:
                wrapped(layout, context, f"Ignored: {note}", icon="INFO")
        layout.operator("prt.load_hdri", icon="FILEBROWSER")
        row = layout.row(align=True)
        row.prop(settings, "env_rotation")
        row.operator("prt.rotate_environment", text="", icon="DRIVER_ROTATIONAL_DIFFERENCE")


class PRT_UL_meshes(bpy.types.UIList):
    """Every mesh of the scene with its bake status and stored size"""

    bl_idname = "PRT_UL_meshes"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index=0):
        state, _reason = object_status(context, item)
        row = layout.row(align=True)
        row.label(text=item.name, icon="MESH_DATA")
        record = _record(item) if state != "NOT_BAKED" else None
        detail = (
            f"{STATUS_TEXT[state]}, {_megabytes(item, record)}" if record is not None else STATUS_TEXT[state]
        )
        row.label(text=detail, icon=STATUS_ICONS[state])

    def filter_items(self, context, data, propname):
        objects = getattr(data, propname)
        flags = [self.bitflag_filter_item if o.type == "MESH" else 0 for o in objects]
        return flags, []


class PRT_PT_display(bpy.types.Panel):
    """How baked objects are drawn"""

    bl_idname = "PRT_PT_display"
    bl_label = "Display"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRT"

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        space = context.space_data
        if space is not None and space.type == "VIEW_3D":
            layout.prop(space.shading, "prt_relight", text="Relight in This View")
        layout.prop(scene.prt, "display_view_transform")
        layout.prop(scene.prt, "display_background")
        layout.prop(scene.prt, "render_samples")
        layout.template_list("PRT_UL_meshes", "", scene, "objects", scene.prt, "active_mesh_index", rows=4)
        objects = scene.objects
        if 0 <= scene.prt.active_mesh_index < len(objects):
            obj = objects[scene.prt.active_mesh_index]
            if obj.type == "MESH":
                state, reason = object_status(context, obj)
                record = _record(obj)
                if record is not None:
                    wrapped(layout, context, records.summary(record))
                wrapped(layout, context, reason)


def _shading_popover(self, context):
    """The per-view switch in the 3D View's Overlays popover."""
    space = context.space_data
    if space is not None and space.type == "VIEW_3D" and hasattr(space.shading, "prt_relight"):
        self.layout.prop(space.shading, "prt_relight")


def _record(obj):
    try:
        return storage.read_record(obj)
    except ValueError:
        return None  # a newer add-on's record: the status line says so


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
        col = layout.column(align=True)
        col.use_property_split = True
        col.enabled = context.scene.prt.bake_adaptive != "OFF"
        col.prop(obj.prt, "use_detail")
        sub = col.column(align=True)
        sub.enabled = obj.prt.use_detail
        sub.prop(obj.prt, "detail_budget")
        sub.prop(obj.prt, "smallest_edge")
        state, reason = object_status(context, obj)
        layout.label(text=f"Status: {STATUS_TEXT[state]}", icon=STATUS_ICONS[state])
        wrapped(layout, context, reason)
        record = _record(obj)
        if record is not None:
            col = layout.column(align=True)
            col.label(text=records.summary(record))
            col.label(
                text=f"Storage: {record.storage.lower()} ({_megabytes(obj, record)}), backend {record.backend}"
            )
            for line in record.reason_text():
                wrapped(col, context, line)
            for topic in record.reasons:
                for line in record.reason_text(topic):
                    wrapped(col, context, f"{topic.replace('_', ' ').capitalize()}: {line}")


_classes = (PRT_PT_environment, PRT_PT_bake, PRT_UL_meshes, PRT_PT_display, PRT_PT_object)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(_classes)


def register():
    _register_classes()
    bpy.types.VIEW3D_PT_shading.append(_shading_popover)
    bpy.app.handlers.depsgraph_update_post.append(_forget_status)
    bpy.app.handlers.load_post.append(_forget_status)


def unregister():
    for handlers in (bpy.app.handlers.depsgraph_update_post, bpy.app.handlers.load_post):
        while _forget_status in handlers:
            handlers.remove(_forget_status)
    _status_cache.clear()
    bpy.types.VIEW3D_PT_shading.remove(_shading_popover)
    _unregister_classes()
