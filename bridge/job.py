"""A bake job: prepare (main thread), run (any thread, no Blender data), finish (main thread).

:class:`BakeJob` takes a :class:`prt_addon.request.Request`, reads the scene and the World into
arrays when it is made, runs :func:`prt_addon.pipeline.run` in :meth:`~BakeJob.run` (the modal
operator's worker thread, or the caller's), and stores the engine's encoded blocks and records
in :meth:`~BakeJob.finish`. Nothing is written before every object's transfer is computed, so a
cancelled or failed bake leaves every mesh as it was. ``cancel()`` may be called from any
thread (Esc in the UI); a real Ctrl-C in ``blender -b`` is not a cancel: it propagates from
:meth:`~BakeJob.run` and stops the script.
"""

from __future__ import annotations

import dataclasses
import threading

import bpy
import numpy as np

from ..prt_addon import pipeline, raytrace, records
from ..prt_addon.progress import Cancelled, Progress
from . import base_color_bake, storage, world
from . import scene as bridge_scene
from .interrupt import ctrl_c_raises

__all__ = ["BakeJob", "Cancelled", "make_tracer", "object_names"]


def make_tracer(backend: str):
    """``make_tracer(points, triangles)`` for a resolved backend ('EMBREE' or 'BVH')."""
    if backend == "EMBREE":
        return raytrace.EmbreeOccluder
    from .bvh import BVHOccluder

    return BVHOccluder


def object_names(objects) -> list[str]:
    """The names of the mesh objects to bake (by name or datablock, duplicates dropped);
    ValueError naming an object that is missing, no mesh, hidden or in Edit Mode."""
    if isinstance(objects, (str, bpy.types.Object)):
        objects = [objects]
    names = []
    for item in objects:
        obj = bpy.data.objects.get(item) if isinstance(item, str) else item
        if obj is None:
            raise ValueError(f"no object named {item!r}")
        if obj.type != "MESH":
            raise ValueError(
                f"object {obj.name!r} is a {obj.type.lower()}, not a mesh; only meshes can be baked"
            )
        if not obj.visible_get():
            raise ValueError(f"object {obj.name!r} is hidden; show it to bake it")
        if obj.mode == "EDIT":
            raise ValueError(f"object {obj.name!r} is in Edit Mode; leave Edit Mode (Tab) to bake it")
        if obj.name not in names:
            names.append(obj.name)
    if not names:
        raise ValueError("no objects to bake")
    return names


def detail_of(gathered, name: str, refinement) -> storage.Detail:
    """A refined object's :class:`bridge.storage.Detail`, from the scene the bake gathered."""
    lo, hi = gathered.ranges[name]
    first = gathered.triangles[:, 0] if len(gathered.triangles) else np.zeros(0, dtype=np.int64)
    mine = (first >= lo) & (first < hi)
    loops = np.asarray(gathered.triangle_loops)[mine]
    mirrored = bool(np.linalg.det(np.asarray(gathered.frames[name])[:3, :3]) < 0)
    return storage.Detail(refinement, loops, mirrored)


def _sites(outcome, name: str, encoded) -> int:
    """How many vertices (or split sites) the object had when the bake gathered it."""
    refinement = (outcome.refinements or {}).get(name)
    return encoded.n_vertices if refinement is None else int(refinement.original)


class BakeJob:
    """One bake of several objects (see the module docstring)."""

    def __init__(self, context, request: pipeline.Request, *, print_progress: bool = False):
        self.backend = raytrace.resolve_backend(request.backend)
        if self.backend == "BVH":
            request = dataclasses.replace(request, threads=1)  # Blender's BVH runs on one
        environment = world.find(context.scene) if request.needs_environment else None
        if environment is not None and environment.image is not None:
            request = dataclasses.replace(
                request,
                environment=world.image_array(environment.image)[1],
                environment_name=environment.image.name,
            )
        self.request = request
        names = request.names
        # Base Color through procedural nodes: Cycles bakes it first, so the bake's albedo (and
        # every later draw) reads it instead of the viewport colour (bridge/base_color_bake.py)
        self._base_colors = base_color_bake.snapshot(names)
        self._made_images: list = []
        # Every mesh at its split sites: a flat-shaded occluder bounces light from its faces'
        # normals, and a bake of some objects sees the others as a bake of all of them does.
        try:
            notes = [base_color_bake.ensure(bpy.data.objects[name], self._made_images) for name in names]
            self.base_color_notes = [note for note in notes if note]
            self.scene = bridge_scene.gather(
                context.evaluated_depsgraph_get(), include=set(names), split=True
            )
            empty = [name for name in names if name not in self.scene.ranges]
            if empty:
                raise ValueError(f"object {empty[0]!r} has no vertices to bake")
        except BaseException:
            self._undo_base_colors()
            raise
        self.progress = Progress(self._printer() if print_progress else None)
        self.outcome = None
        self.error = None
        self.cancelled = False
        self._thread = None

    # -- what the operator and the API show --------------------------------------------------
    @property
    def names(self) -> list[str]:
        return self.request.names

    def cancel(self) -> None:
        self.progress.cancel()

    def status_line(self) -> str:
        return self.progress.status_line()

    def _printer(self):
        printed = {"key": None}

        def show(progress):
            key = (progress.phase, int(10 * progress.fraction))
            if key != printed["key"]:
                printed["key"] = key
                print(progress.status_line(), flush=True)

        return show

    @property
    def done(self) -> bool:
        """Whether :meth:`run` has finished (or was never started in a thread)."""
        return self._thread is None or not self._thread.is_alive()

    def start(self) -> None:
        """:meth:`run` in a worker thread (the UI's bake, which stays responsive)."""
        self._thread = threading.Thread(target=self.run, name="PRT bake", daemon=True)
        self._thread.start()

    def wait(self) -> None:
        if self._thread is not None:
            self._thread.join()

    # -- the three steps ---------------------------------------------------------------------
    def run(self) -> None:
        """The expensive part (engine only; safe in a worker thread). Sets ``outcome``, or
        ``cancelled``, or ``error`` (the exception, with its traceback)."""
        try:
            with ctrl_c_raises():  # on the main thread of `blender -b`, Ctrl-C stops the bake
                self.outcome = pipeline.run(
                    self.scene, self.request, make_tracer(self.backend), self.progress, backend=self.backend
                )
            # The encoded blocks are what is stored: let the computed arrays go before the
            # blocks are written (a million vertices at lmax 20 hold 1.8 GB each way).
            for result in self.outcome.results.values():
                result.values = None
        except Cancelled:
            self.cancelled = True
        except Exception as exc:  # reported to the user by finish(), which re-raises from it
            self.error = exc

    def detail(self, name: str):
        """The :class:`bridge.storage.Detail` of a refined object of this bake, or None."""
        refinement = (self.outcome.refinements or {}).get(name) if self.outcome is not None else None
        return None if refinement is None else detail_of(self.scene, name, refinement)

    @staticmethod
    def _unstorable(outcome, depsgraph) -> dict[str, str]:
        """Objects whose result cannot be stored any more (deleted, in Edit Mode or with other
        vertices since the bake started: the UI bake lets the user work on), with the warning.
        The others are stored; a change of the scene since the start makes them stale."""
        dropped = {}
        for name, encoded in outcome.encoded.items():
            obj = bpy.data.objects.get(name)
            if obj is None or obj.type != "MESH":
                dropped[name] = f"{name} was deleted during the bake; its transfer was not stored"
            elif obj.mode == "EDIT":
                dropped[name] = f"{name} is in Edit Mode; its transfer was not stored (bake it again)"
            elif bridge_scene.site_count(obj.evaluated_get(depsgraph)) != _sites(outcome, name, encoded):
                dropped[name] = f"{name} changed its vertices during the bake; its transfer was not stored"
        return dropped

    def finish(self, context, sink=None) -> dict:
        """Store the results (main thread) and return the report
        (:func:`prt_addon.records.report`).

        ``sink(name, encoded, record, detail, emitted) -> storage``, when given, takes each
        object's encoded transfer, record, refinement (:class:`bridge.storage.Detail` or None)
        and emitted light (``(V, 3)`` or None) instead of its mesh (a farm task's sidecar file, :mod:`bridge.sidecar`); the report's
        ``storage`` is what it returns.

        Raises
        ------
        Cancelled
            When the bake was cancelled (nothing was changed).
        RuntimeError
            When it failed (nothing was changed), chained to the original exception.
        """
        if self.cancelled or self.error is not None:
            self._undo_base_colors()
        if self.cancelled:
            raise Cancelled("bake cancelled; nothing was changed")
        if self.error is not None:
            raise RuntimeError(
                f"bake failed, nothing was changed: {type(self.error).__name__}: {self.error}"
            ) from (self.error)
        outcome = self.outcome
        depsgraph = context.evaluated_depsgraph_get()  # the scene may have changed during the bake
        dropped = self._unstorable(outcome, depsgraph)

        def store(name, encoded, record, detail, emitted):
            return storage.write(bpy.data.objects[name], depsgraph, encoded, record, detail, emitted)

        store = sink or store
        stored = {
            name: store(name, outcome.encoded[name], record, self.detail(name), outcome.emitted.get(name))
            for name, record in outcome.records.items()
            if name not in dropped
        }
        report = records.report(
            outcome,
            self.request,
            backend=self.backend,
            stored=stored,
            warnings=list(self.scene.warnings) + list(dropped.values()),
        )
        report["notes"] += self.base_color_notes
        return report

    def _undo_base_colors(self) -> None:
        """A bake that stored nothing leaves no Cycles bake of a Base Color either."""
        base_color_bake.restore(self._base_colors, self._made_images)
