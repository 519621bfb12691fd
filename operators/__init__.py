"""Operators (``bpy.ops.prt.*``). Each ``execute`` reads its settings, calls one function of
:mod:`..api` or the bridge, and reports; errors go to the status bar, not a traceback."""

import bpy
from bpy_extras.io_utils import ExportHelper

from .. import api
from ..bridge.job import BakeJob, Cancelled
from ..properties import preferences, requested_backend
from ..prt_addon import raytrace


class PRT_OT_system_info(bpy.types.Operator):
    """Report which ray-casting backend baking will use and which GPU backend draws"""

    bl_idname = "prt.system_info"
    bl_label = "PRT System Info"
    bl_options = {"REGISTER"}

    def execute(self, context):
        try:
            details = api.info()
            baking = raytrace.describe_backend(requested_backend(context.scene))
        except (RuntimeError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Baking uses {baking}; drawing uses {details['gpu_backend']}")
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
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Wrote {self.filepath}")
        return {"FINISHED"}


class PRT_OT_bake(bpy.types.Operator):
    """Bake PRT transfer for the selected (or all) mesh objects with the scene's PRT bake settings"""

    bl_idname = "prt.bake"
    bl_label = "Bake PRT Transfer"
    bl_options = {"REGISTER", "UNDO"}

    target: bpy.props.EnumProperty(
        name="Objects",
        items=[
            ("SELECTED", "Selected", "The selected mesh objects"),
            ("ALL", "All", "Every visible mesh object"),
        ],
        default="SELECTED",
    )

    _job = None
    _thread = None
    _timer = None

    def _objects(self, context):
        if self.target == "ALL":
            return [
                o.name
                for o in context.view_layer.objects
                if o.type == "MESH" and o.visible_get() and o.prt.use_prt
            ]
        skipped = [o.name for o in context.selected_objects if o.type != "MESH"]
        if skipped:
            self.report({"WARNING"}, f"Skipped {', '.join(skipped)} (not meshes)")
        return [o.name for o in context.selected_objects if o.type == "MESH"]

    def _make_job(self, context):
        settings = context.scene.prt
        prefs = preferences()
        return BakeJob(
            context,
            self._objects(context),
            mode=settings.bake_mode,
            lmax=None if settings.bake_auto_lmax else settings.bake_lmax,
            samples=None if settings.bake_auto_samples else settings.bake_samples,
            bounces=settings.bake_bounces,
            target=settings.bake_target,
            refine={"AUTO": "AUTO", "ON": True, "OFF": False}[settings.bake_refine_sources],
            basis=settings.bake_basis,
            backend=requested_backend(context.scene),
            threads=(prefs.threads or None) if prefs is not None else None,
            print_progress=bpy.app.background,
        )

    def _finish(self, context, job):
        try:
            report = job.finish(context)
        except Cancelled:
            self.report({"WARNING"}, "Bake cancelled; nothing was changed")
            return {"CANCELLED"}
        except (RuntimeError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        for warning in report["warnings"]:
            self.report({"WARNING"}, warning)
        for note in report["notes"]:
            self.report({"INFO"}, note)
        chosen = ", ".join(
            f"{name} {entry['mode'].lower()} ({entry['samples']} samples)"
            for name, entry in report["objects"].items()
        )
        self.report(
            {"INFO"},
            f"Baked {chosen}; lmax {report['lmax']}, "
            f"{report['rays'] / 1e6:.1f} M rays in {report['time_s']:.1f} s",
        )
        return {"FINISHED"}

    def execute(self, context):
        """Synchronous bake (scripts, background mode)."""
        try:
            job = self._make_job(context)
        except (RuntimeError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        try:
            job.run()
        except KeyboardInterrupt:
            # Ctrl-C in `blender -b` is not Esc: it is an error, so bpy.ops raises in the calling
            # script and stops it (bpy.ops turns any exception of an operator into a RuntimeError,
            # so a clear error report is what reaches the script). Nothing was changed.
            self.report({"ERROR"}, "Bake interrupted by Ctrl-C; nothing was changed")
            return {"CANCELLED"}
        return self._finish(context, job)

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        import threading

        try:
            self._job = self._make_job(context)
        except (RuntimeError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self._thread = threading.Thread(target=self._job.run, name="PRT bake", daemon=True)
        self._thread.start()
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC":
            job.cancel()
        if event.type == "TIMER":
            wm = context.window_manager
            wm.progress_update(int(100 * job.progress.overall))
            context.workspace.status_text_set(job.status_line())
            if not self._thread.is_alive():
                wm.event_timer_remove(self._timer)
                wm.progress_end()
                context.workspace.status_text_set(None)
                return self._finish(context, job)
        return {"RUNNING_MODAL"}  # the scene must not change under a running bake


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


_classes = (PRT_OT_system_info, PRT_OT_render_preview, PRT_OT_bake, PRT_OT_rotate_environment)
register, unregister = bpy.utils.register_classes_factory(_classes)
