"""The bake pipeline on arrays: plan, refine, compute, encode, records.

One function, :func:`run`, takes a scene (:class:`prt_addon.scene.SceneArrays`) and a
:class:`~prt_addon.request.Request` and returns an :class:`Outcome` with every object's
transfer encoded for storage and its bake record. It never sees Blender data, so the bridge can
run it in a worker thread. Its phases:

plan
    Settings per object: what the user fixed, and what Auto's pilots choose for the rest
    (:mod:`prt_addon.planning`, :mod:`prt_addon.auto`): the transfer method, lmax, rays,
    bounces, each with its reasons.
adapt
    Each baked object refined where its light varies across its triangles (on a copy: the
    artist's mesh stays), within its vertex budget and smallest edge (:mod:`prt_addon.adaptive`).
refine
    For methods that gather bounced light from the vertices their rays hit
    (``TransferMethod.interreflects``), coarse occluders near the object are split for the bake
    only (:mod:`prt_addon.refine`), when a pilot says it matters (``refine='AUTO'``); and where
    the scene has emissive faces, the light they shed on each baked object, kept where it is
    more than the bounce threshold (:mod:`prt_addon.emission`).
compute
    Each group of objects through its method (:mod:`prt_addon.methods`).
encode
    Each object's transfer through its method's codec (:mod:`prt_addon.codecs`), and its record
    (:mod:`prt_addon.records`: what was baked, with what, why, and what makes it stale).

One :class:`prt_addon.progress.Progress` carries progress and the cancel flag through every
phase; cancelling raises :class:`prt_addon.progress.Cancelled` from the next progress report.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from . import adaptive, emission, frames, methods, raytrace, records
from .auto import BOUNCE_SHARE
from .planning import BakePlan, Group, TracerFactory, bounce_sources, check_gpu_budget, plan
from .progress import Progress, report, scaled
from .request import AUTO, Request, request_methods

__all__ = [
    "AUTO",
    "Request",
    "request_methods",
    "Group",
    "BakePlan",
    "Outcome",
    "TracerFactory",
    "run",
    "plan",
    "bounce_sources",
    "compute",
    "encode",
]


@dataclasses.dataclass
class Outcome:
    """Everything a bake produced; the bridge stores ``encoded`` and ``records`` and reports
    the rest (:func:`prt_addon.records.report`)."""

    plan: BakePlan
    results: dict  # name -> methods.Transfer
    encoded: dict  # name -> codecs.Encoded
    notes: list  # of Reason: what the bake did that the report should say
    warnings: list  # of Reason: what the user should fix
    seconds: float
    pilot_seconds: float
    #: name -> the other objects its reach test's rays hit (empty: it only shadows itself)
    reached: dict = dataclasses.field(default_factory=dict)
    #: name -> its bake record (storage left for the bridge)
    records: dict = dataclasses.field(default_factory=dict)
    #: name -> its :class:`prt_addon.adaptive.Refinement` (the objects given detail)
    refinements: dict = dataclasses.field(default_factory=dict)
    #: name -> ``(V, 3)`` float32 irradiance the scene's emitters shed on its vertices (the
    #: objects they light by more than the bounce threshold; :mod:`prt_addon.emission`)
    emitted: dict = dataclasses.field(default_factory=dict)


def _owners(scene, mask) -> str:
    """The objects whose triangles ``mask`` holds (their names, or 'instances')."""
    first = scene.triangles[np.asarray(mask, dtype=bool), 0] if len(scene.triangles) else np.zeros(0)
    names = {name for name, (lo, hi) in scene.ranges.items() if np.any((first >= lo) & (first < hi))}
    return ", ".join(sorted(names)) or "instances"


def compute(scene, bounce_scene, bake_plan: BakePlan, tracer, bounce_tracer, progress=None) -> dict:
    """``{name: Transfer}`` for every group of the plan; bounce-gathering methods run on
    ``bounce_scene`` (the scene with coarse sources split) with ``bounce_tracer``."""

    def where(group):
        method = methods.get(group.method)
        return (bounce_scene, bounce_tracer) if method.interreflects else (scene, tracer)

    work = [methods.get(g.method).work(where(g)[0], g.names, g.settings) for g in bake_plan.groups]
    total = max(1, sum(work))
    results = {}
    base = 0
    for group, units in zip(bake_plan.groups, work, strict=True):
        group_scene, group_tracer = where(group)
        method = methods.get(group.method)
        share = scaled(progress, base / total, (base + units) / total)
        results.update(
            method.compute(
                group_scene,
                group.names,
                group.settings,
                tracer=group_tracer or raytrace.NoHits(),
                progress=share,
            )
        )
        base += units
    return results


def encode(results: dict, progress=None) -> dict:
    """``{name: Encoded}``: each object's transfer through its method's codec."""
    encoded = {}
    for k, (name, result) in enumerate(results.items()):
        encoded[name] = methods.get(result.method).encode(result)
        report(progress, k + 1, len(results))
    return encoded


def run(
    scene,
    request: Request,
    make_tracer: TracerFactory,
    progress: Progress | None = None,
    *,
    backend: str = "EMBREE",
) -> Outcome:
    """Plan, refine, compute and encode a bake (see the module docstring). No Blender data.

    ``backend`` names what ``make_tracer`` makes (for the records). The encoded blocks may be
    views of ``results[name].values``; a caller that only stores them may let the values go.

    Raises
    ------
    prt_addon.progress.Cancelled
        When ``progress`` was cancelled (nothing is returned; nothing was stored).
    ValueError
        For objects without vertices, or transfer the viewport could not draw.
    """
    progress = progress or Progress()
    started = time.perf_counter()
    empty = [name for name in request.names if name not in scene.ranges]
    if empty:
        raise ValueError(f"object {empty[0]!r} has no vertices to bake")
    tracer = None
    if request.method == AUTO or methods.get(request.method).rays is not None:
        tracer = make_tracer(scene.points, scene.triangles) if len(scene.triangles) else raytrace.NoHits()

    progress.begin("plan")
    plan_start = time.perf_counter()
    bake_plan = plan(scene, request, tracer, progress)
    check_gpu_budget(scene, bake_plan, request.gpu_limits)
    pilot_seconds = time.perf_counter() - plan_start if bake_plan.choices else 0.0

    progress.begin("adapt")
    if request.adaptive is not False and tracer is None:  # the probe casts rays of its own
        tracer = make_tracer(scene.points, scene.triangles) if len(scene.triangles) else raytrace.NoHits()
    refinements, detail, detail_warnings = adaptive.adapt(
        scene, bake_plan, request, tracer, progress, slow=backend == "BVH"
    )
    for group in bake_plan.groups:
        for name in group.names:
            if name in detail:
                group.reasons.setdefault(name, {})["detail"] = detail[name]
    gathered = scene  # what the records' fingerprints are of: staleness compares the artist's mesh
    if refinements:  # the refined surfaces are the same surfaces: traced anew for their triangles
        scene = adaptive.apply(scene, refinements)
        tracer = make_tracer(scene.points, scene.triangles)
        check_gpu_budget(scene, bake_plan, request.gpu_limits)

    progress.begin("refine")
    receivers = [n for g in bake_plan.groups if methods.get(g.method).interreflects for n in g.names]
    bounce_scene, bounce_tracer, notes, warnings = scene, tracer, [], []
    emitters = emission.emitters(scene)
    if receivers:
        bounce_scene, bounce_tracer, notes, warnings, refine_seconds = bounce_sources(
            scene, receivers, request, tracer, make_tracer, bake_plan.lighting,
            scaled(progress, 0.0, 0.5) if emitters else progress,
            refined=[name for name, r in refinements.items() if r.added > 0],
        )  # fmt: skip
        pilot_seconds += refine_seconds
    emitted = {}
    if emitters:  # the light the scene's emitters shed on the baked objects (it does not turn)
        if tracer is None or isinstance(tracer, raytrace.NoHits):
            tracer = make_tracer(scene.points, scene.triangles) if len(scene.triangles) else raytrace.NoHits()
        emitted, shed_reasons = emission.shed(
            scene,
            [name for group in bake_plan.groups for name in group.names],
            tracer.intersect,
            threshold=BOUNCE_SHARE * float(request.target),
            environment=request.environment,
            names_of=lambda mask: _owners(scene, mask),
            threads=request.threads,
            progress=scaled(progress, 0.5 if receivers else 0.0, 1.0),
        )
        for group in bake_plan.groups:
            for name in group.names:
                group.reasons.setdefault(name, {})["emission"] = shed_reasons[name]

    progress.begin("compute")
    results = compute(scene, bounce_scene, bake_plan, tracer, bounce_tracer, progress)
    progress.begin("encode")
    encoded = encode(results, progress)
    seconds = time.perf_counter() - started
    # which other objects reach each baked one (a lone object may move unbaked)
    reached = {name: frames.others_in_reach(gathered, name, make_tracer) for name in results}
    outcome = Outcome(
        bake_plan, results, encoded, notes, warnings + detail_warnings, seconds, pilot_seconds, reached,
        refinements=refinements, emitted=emitted,
    )  # fmt: skip
    outcome.records = {name: records.make(outcome, gathered, name, backend=backend) for name in results}
    return outcome
