"""A bake job: prepare (main thread), run (any thread, no Blender data), finish (main thread).

:class:`BakeJob` reads the scene and the World into arrays when it is made, runs
:func:`prt_addon.pipeline.run` in :meth:`~BakeJob.run` (the modal operator calls it from a worker
thread; scripts call it directly), and stores the results in :meth:`~BakeJob.finish`. Nothing is
written before every object's transfer is computed, so a cancelled or failed bake leaves every
mesh as it was. ``cancel()`` may be called from any thread (Esc in the UI); a real Ctrl-C in
``blender -b`` is not a cancel: it propagates from :meth:`~BakeJob.run` and stops the script.
"""

from __future__ import annotations

import os

import bpy

from ..prt_addon import auto, frames, methods, pipeline, raytrace
from ..prt_addon.progress import Cancelled, Progress
from ..prt_addon.reasons import texts, to_dicts
from . import scene as bridge_scene
from . import storage, world
from .interrupt import ctrl_c_raises

__all__ = ["BakeJob", "Cancelled", "make_tracer"]


def make_tracer(backend: str):
    """``make_tracer(points, triangles)`` for a resolved backend ('EMBREE' or 'BVH')."""
    if backend == "EMBREE":
        return raytrace.EmbreeOccluder
    from .bvh import BVHOccluder

    return BVHOccluder


def _objects(objects) -> list[str]:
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


def _bounces(mode: str, bounces) -> int | None:
    """The request's bounce count: 0 with an interreflecting or automatic mode is automatic."""
    if bounces is None or int(bounces) < 0:
        raise ValueError(f"bounces must be 0 (automatic for interreflection) or more, got {bounces!r}")
    interreflects = mode == pipeline.AUTO or (mode in methods.names() and methods.get(mode).interreflects)
    if int(bounces) > 0 and not interreflects:
        raise ValueError("bounces > 0 needs mode='INTERREFLECTED' (or 'AUTO')")
    return None if interreflects and int(bounces) == 0 else int(bounces)


class BakeJob:
    """One bake of several objects (see the module docstring)."""

    def __init__(
        self,
        context,
        objects,
        *,
        mode,
        lmax,
        samples,
        bounces,
        backend,
        threads=None,
        print_progress=False,
        target=auto.DEFAULT_TARGET,
        refine="AUTO",
        options=None,
        basis="AUTO",
        gpu_limits=None,
        memory=None,
    ):
        names = _objects(objects)
        self.backend = raytrace.resolve_backend(backend)
        self.request = pipeline.Request(
            names,
            method=mode,
            lmax=None if lmax is None else int(lmax),
            samples=None if samples is None else int(samples),
            bounces=_bounces(mode, bounces),
            target=float(target),
            refine=refine,
            threads=1 if self.backend == "BVH" else threads,
            options=dict(options or {}),
            basis=basis,
            gpu_limits=gpu_limits,
            memory=memory,
        )
        environment = world.find(context.scene) if self.request.needs_environment else None
        if environment is not None and environment.image is not None:
            self.request.environment = world.image_array(environment.image)[1]
            self.request.environment_name = environment.image.name
        # Every mesh at its split sites: a flat-shaded occluder bounces light from its faces'
        # normals, and a bake of some objects sees the others as a bake of all of them does.
        self.scene = bridge_scene.gather(context.evaluated_depsgraph_get(), include=set(names), split=True)
        empty = [name for name in names if name not in self.scene.ranges]
        if empty:
            raise ValueError(f"object {empty[0]!r} has no vertices to bake")
        self.progress = Progress(self._printer() if print_progress else None)
        self.outcome = None
        self.rows = {}
        self.reached = {}
        self.error = None
        self.cancelled = False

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

    # -- the three steps ---------------------------------------------------------------------
    def run(self) -> None:
        """The expensive part (engine only; safe in a worker thread). Sets ``outcome``, or
        ``cancelled``, or ``error`` (the exception, with its traceback)."""
        try:
            with ctrl_c_raises():  # on the main thread of `blender -b`, Ctrl-C stops the bake
                self.outcome = pipeline.run(
                    self.scene, self.request, make_tracer(self.backend), self.progress
                )
                # The encoded blocks are what is stored: let the computed arrays go before the
                # blocks are written (a million vertices at lmax 20 hold 1.8 GB each way).
                self.rows = {name: len(r.values) for name, r in self.outcome.results.items()}
                for result in self.outcome.results.values():
                    result.values = None
                # which other objects reach each baked one (a lone object may move unbaked)
                self.reached = {
                    name: frames.others_in_reach(self.scene, name, make_tracer(self.backend))
                    for name in self.outcome.results
                }
        except Cancelled:
            self.cancelled = True
        except Exception as exc:  # reported to the user by finish(), which re-raises from it
            self.error = exc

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
            elif bridge_scene.site_count(obj.evaluated_get(depsgraph)) != encoded.n_vertices:
                dropped[name] = f"{name} changed its vertices during the bake; its transfer was not stored"
        return dropped

    def finish(self, context, sink=None) -> dict:
        """Store the results (main thread) and return the report.

        ``sink(name, encoded, record) -> storage``, when given, takes each object's encoded
        transfer and record instead of its mesh (a farm task's sidecar file,
        :mod:`bridge.sidecar`); the report's ``storage`` is what it returns.

        Raises
        ------
        Cancelled
            When the bake was cancelled (nothing was changed).
        RuntimeError
            When it failed (nothing was changed), chained to the original exception.
        """
        if self.cancelled:
            raise Cancelled("bake cancelled; nothing was changed")
        if self.error is not None:
            raise RuntimeError(
                f"bake failed, nothing was changed: {type(self.error).__name__}: {self.error}"
            ) from (self.error)
        outcome = self.outcome
        lmax_reason = texts(outcome.plan.lmax_reason)
        groups = {name: group for group in outcome.plan.groups for name in group.names}
        objects = {}
        depsgraph = context.evaluated_depsgraph_get()  # the scene may have changed during the bake
        dropped = self._unstorable(outcome, depsgraph)

        def store(name, encoded, record):
            return storage.write(bpy.data.objects[name], depsgraph, encoded, record)

        store = sink or store
        for name, result in outcome.results.items():
            if name in dropped:
                continue
            reasons = {**groups[name].reasons.get(name, {}), **result.reasons}
            where = store(
                name,
                outcome.encoded[name],
                {
                    "method": result.method,
                    "basis": methods.get(result.method).basis,
                    "lmax": result.lmax,
                    "samples": result.samples,
                    "bounces": result.bounces,
                    "backend": self.backend,
                    "geometry_hash": self.scene.object_fingerprint(name),
                    "scene_hash": self.scene.fingerprint,
                    "frame": [float(x) for x in self.scene.frames[name].ravel()],
                    "local_hash": self.scene.local_hashes[name],
                    "lone": not self.reached.get(name, ["unknown"]),
                    "reached": list(self.reached.get(name, [])),
                    "occluder_hashes": dict(self.scene.object_hashes),
                    "surface_hash": self.scene.object_surface_fingerprint(name)
                    if "specular" in methods.get(result.method).needs
                    else "",
                    "lmax_reason": [r.to_dict() for r in outcome.plan.lmax_reason],
                    "reasons": to_dicts(reasons),
                    "options": dict(
                        result.options if result.options is not None else groups[name].settings.options
                    ),
                },
            )
            choice = outcome.plan.choices.get(name) if outcome.plan.choices else None
            objects[name] = {
                "mode": result.method,
                "lmax": result.lmax,
                "samples": result.samples,
                "bounces": result.bounces,
                "bounce_energy": [round(e, 6) for e in result.bounce_energy],
                "vertices": self.rows[name],
                "storage": where,
                "rays": result.rays,
                "bytes": outcome.encoded[name].nbytes,
                "lmax_reason": lmax_reason,
                "reasons": {topic: texts(items) for topic, items in reasons.items()},
                "measures": dict(choice.measures) if choice else {},
            }
        rays = sum(r.rays for r in outcome.results.values())
        return {
            "objects": objects,
            "mode": self.request.method,
            "lmax": outcome.plan.lmax,
            "lmax_reason": lmax_reason,
            "samples": self.request.samples if self.request.samples is not None else "AUTO",
            "target": self.request.target,
            "backend": self.backend,
            "threads": self.request.threads or os.cpu_count() or 1,
            "time_s": round(outcome.seconds, 4),
            "pilot_s": round(outcome.pilot_seconds, 4),
            "rays": rays,
            "rays_per_second": rays / outcome.seconds if outcome.seconds > 0 and rays else 0.0,
            "warnings": list(self.scene.warnings)
            + list(dropped.values())
            + [w.text() for w in outcome.warnings]
            + [w.text() for r in outcome.results.values() for w in r.warnings],
            "notes": [n.text() for n in outcome.notes],
        }
