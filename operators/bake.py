"""Bake and Delete Bake. The UI bake runs in a worker thread while Blender stays usable: the
scene is read when it starts, events pass through, the status bar shows a progress bar with
the time left, and Esc stops it in any phase (nothing is changed then)."""

import bpy

from .. import api
from ..properties import bake_settings

#: The bake running in this session (one at a time), for the status bar and the polls.
_running: dict = {}


def bake_running() -> bool:
    return "job" in _running


def _draw_status(header, context):
    """The status bar while a bake runs: a progress bar with the phase and the time left."""
    job = _running.get("job")
    layout = header.layout
    if job is None:
        return
    layout.progress(factor=job.progress.overall, type="BAR", text=job.status_line())


def _mesh_objects(context, target: str) -> list:
    if target == "ALL":
        return [
            o for o in context.view_layer.objects if o.type == "MESH" and o.visible_get() and o.prt.use_prt
        ]
    return [o for o in context.selected_objects if o.type == "MESH"]


def _refuse_edit_mode(cls, context) -> bool:
    if context.mode.startswith("EDIT"):
        cls.poll_message_set("Leave Edit Mode (Tab) first")
        return True
    return False


class PRT_OT_bake(bpy.types.Operator):
    """Bake how light reaches every vertex of the selected (or all) meshes, with the scene's bake settings, so they can be relit under any turn of the HDRI"""

    bl_idname = "prt.bake"
    bl_label = "Bake PRT"
    # UNDO without REGISTER: Ctrl-Z undoes a bake, but Adjust Last Operation (F9) cannot re-run it.
    bl_options = {"UNDO"}

    target: bpy.props.EnumProperty(
        name="Objects",
        items=[
            ("SELECTED", "Selected", "The selected mesh objects"),
            ("ALL", "All", "Every visible mesh object with Use PRT on"),
        ],
        default="SELECTED",
    )

    _job = None
    _timer = None

    @classmethod
    def poll(cls, context):
        if bake_running():
            cls.poll_message_set("A bake is running (Esc stops it)")
            return False
        if _refuse_edit_mode(cls, context):
            return False
        why = api.can_bake(context.scene)
        if why is not None:
            cls.poll_message_set(why)
            return False
        return True

    def _objects(self, context):
        if self.target == "SELECTED":
            skipped = [o.name for o in context.selected_objects if o.type != "MESH"]
            if skipped:
                self.report({"WARNING"}, f"Skipped {', '.join(skipped)} (not meshes)")
        return [o.name for o in _mesh_objects(context, self.target)]

    def _finish(self, bake):
        """Run ``bake()`` (the bake, or storing a finished one) and report what it did."""
        try:
            report = bake()
        except api.Cancelled:
            self.report({"WARNING"}, "Bake stopped; nothing was changed")
            return {"CANCELLED"}
        except (RuntimeError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        except KeyboardInterrupt:
            # Ctrl-C in `blender -b` is not Esc: it is an error, so bpy.ops raises in the calling
            # script and stops it (bpy.ops turns any exception of an operator into a RuntimeError,
            # so a clear error report is what reaches the script). Nothing was changed.
            self.report({"ERROR"}, "Bake interrupted by Ctrl-C; nothing was changed")
            return {"CANCELLED"}
        for warning in report["warnings"]:
            self.report({"WARNING"}, warning)
        for note in report["notes"]:
            self.report({"INFO"}, note)
        chosen = ", ".join(
            f"{name} {entry['method'].replace('_', ' ').title()} ({entry['samples']} rays)"
            for name, entry in report["objects"].items()
        )
        self.report(
            {"INFO"},
            f"Baked {chosen or 'nothing'}: {report['lmax'] + 1} SH bands,"
            f" {report['rays'] / 1e6:.1f} M rays in {report['time_s']:.1f} s",
        )
        return {"FINISHED"}

    def execute(self, context):
        """Synchronous bake (scripts, background mode)."""
        objects = self._objects(context)
        return self._finish(lambda: api.bake(objects, **bake_settings(context.scene)))

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        try:
            self._job = api.start_bake(self._objects(context), **bake_settings(context.scene))
        except (RuntimeError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        _running["job"] = self._job
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.modal_handler_add(self)
        context.workspace.status_text_set(_draw_status)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = self._job
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel()
            return {"RUNNING_MODAL"}
        if event.type == "TIMER" and event.timer is self._timer:
            if context.workspace is not None:
                context.workspace.status_text_set(_draw_status)  # redraws the progress bar
            if job.done:
                context.window_manager.event_timer_remove(self._timer)
                _running.clear()
                if context.workspace is not None:
                    context.workspace.status_text_set(None)
                return self._finish(lambda: api.finish_bake(job))
        # Everything else goes on to Blender: the scene was read when the bake started, and a
        # change made meanwhile leaves the stored result stale (its status says why).
        return {"PASS_THROUGH"}


class PRT_OT_delete_bake(bpy.types.Operator):
    """Remove the PRT bake (transfer attributes, companion mesh, record) of the selected or all objects"""

    bl_idname = "prt.delete_bake"
    bl_label = "Delete PRT Bake"
    bl_options = {"REGISTER", "UNDO"}

    target: bpy.props.EnumProperty(
        name="Objects",
        items=[
            ("SELECTED", "Selected", "The selected objects"),
            ("ALL", "All", "Every object of the scene"),
        ],
        default="SELECTED",
    )

    @classmethod
    def poll(cls, context):
        if bake_running():
            cls.poll_message_set("A bake is running (Esc stops it)")
            return False
        return not _refuse_edit_mode(cls, context)

    def execute(self, context):
        objects = context.scene.objects if self.target == "ALL" else context.selected_objects
        removed = [o.name for o in objects if o.type == "MESH" and api.delete_bake(o)]
        if not removed:
            self.report({"INFO"}, "No baked objects to delete")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Deleted the bake of {', '.join(removed)}")
        return {"FINISHED"}


classes = (PRT_OT_bake, PRT_OT_delete_bake)


def register():
    pass


def unregister():
    _running.clear()
