"""The first phases of a bake: the plan (every object's method and settings, with reasons), the
bounce sources an interreflecting method gathers from, and the up-front GPU check.

:func:`plan` takes what the user fixed in the :class:`~prt_addon.request.Request` and lets
Auto's pilots (:mod:`prt_addon.auto`) choose the rest: per object the effects it needs, the
cheapest method that models them (:func:`prt_addon.methods.cheapest`), its rays and bounces.
Objects of one method and settings are computed together (:class:`Group`); a method whose
``scope`` is 'SCENE' computes all its objects in one pass.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from . import auto, effects, methods, refine, transfer
from .reasons import Reason
from .request import AUTO, Request

__all__ = [
    "Group",
    "BakePlan",
    "Decision",
    "TracerFactory",
    "choose",
    "plan",
    "bounce_sources",
    "check_gpu_budget",
]

#: ``make_tracer(points, triangles) -> tracer`` with ``occluded`` and ``intersect`` (the bridge
#: chooses Embree or Blender's BVH).
TracerFactory = Callable[[np.ndarray, np.ndarray], object]


@dataclasses.dataclass
class Group:
    """Objects computed together by one method with one set of settings."""

    method: str
    names: list
    settings: methods.Settings
    reasons: dict  # name -> {topic: [Reason]}


@dataclasses.dataclass
class BakePlan:
    lmax: int
    lmax_reason: list  # of Reason
    groups: list  # of Group
    choices: dict | None  # name -> auto.Choice when Auto's pilots ran
    lighting: np.ndarray | None  # (n, 3) SH lighting the pilots judge under


def _settings(request: Request, method, lmax: int, samples: int, bounces) -> methods.Settings:
    """The compute settings of one group (the one place they are made)."""
    return methods.Settings(
        lmax=lmax,
        samples=samples,
        bounces=bounces,
        bounce_threshold=auto.BOUNCE_SHARE * request.target,
        threads=request.threads,
        options=method.check_options(request.options),
        environment=request.environment,
        target=request.target,
        memory=request.memory,
    )


def _fixed_lmax(request: Request) -> tuple[int | None, list]:
    """lmax and its reason when no pilot chooses it."""
    if request.lmax is not None:
        return int(request.lmax), [Reason("user")]
    if request.needs_choice:
        return None, []
    method = methods.get(request.method)
    return method.default_lmax(request.environment, request.environment_name, request.target)


def _needs_pilot_lighting(request: Request) -> bool:
    """Whether a pilot runs: Auto's, or the bounce-source pilot of an interreflecting method."""
    return request.needs_choice or (request.method != AUTO and methods.get(request.method).interreflects)


@dataclasses.dataclass
class Decision:
    """What Auto's pilots chose: one order for the whole bake, and a :class:`prt_addon.auto.Choice`
    per object."""

    lmax: int
    lmax_reason: list  # of Reason
    choices: dict  # name -> auto.Choice


def choose(
    scene,
    names,
    lighting,
    *,
    tracer,
    method: str = AUTO,
    lmax: int | None = None,
    samples: int | None = None,
    bounces: int | None = None,
    target: float = auto.DEFAULT_TARGET,
    environment=None,
    forced: dict | None = None,
    threads: int | None = None,
    progress=None,
) -> Decision:
    """Per object the method (``method`` 'AUTO': the cheapest that models what the pilots say it
    needs, :func:`prt_addon.methods.cheapest`), its rays and bounces, and the bake's lmax where
    ``lmax`` is None; ``lighting``: :func:`prt_addon.auto.pilot_lighting`."""
    automatic = method == AUTO
    measured = auto.measure(
        scene,
        names,
        lighting,
        occluded=tracer.occluded,
        intersect=tracer.intersect,
        automatic=automatic,
        lmax=lmax,
        target=target,
        environment=environment,
        forced=forced,
        threads=threads,
        progress=progress,
    )
    weights = {effect.name: effect.weight for effect in effects.items()}
    choices = {}
    for name in names:
        need = measured.needs[name]
        chosen = methods.cheapest(need.effects, weights) if automatic else methods.get(method)
        choice = auto.settle(
            need, chosen, automatic=automatic, samples=samples, bounces=bounces, target=target
        )
        if measured.lmax > chosen.max_lmax:
            values = {"lmax": chosen.max_lmax, "top": chosen.max_lmax, "method": chosen.label}
            choice.reasons["lmax"] = [Reason(chosen.max_lmax_reason, values)]
        choices[name] = choice
    return Decision(measured.lmax, measured.lmax_reason, choices)


def plan(scene, request: Request, tracer, progress=None) -> BakePlan:
    """The groups to compute, with every automatic choice and its reasons."""
    lmax, lmax_reason = _fixed_lmax(request)
    top = lmax if lmax is not None else auto.LMAX_RANGE[1]
    lighting = auto.pilot_lighting(request.environment, top) if _needs_pilot_lighting(request) else None
    if not request.needs_choice:
        method = methods.get(request.method)
        settings = _settings(request, method, lmax, request.samples or 0, request.bounces)
        if method.scope == "SCENE":
            groups = [Group(method.name, list(request.names), settings, {})]
        else:
            groups = [Group(method.name, [name], settings, {}) for name in request.names]
        return BakePlan(lmax, lmax_reason, groups, None, lighting)
    decided = choose(
        scene,
        request.names,
        lighting,
        tracer=tracer,
        method=request.method,
        lmax=lmax,
        samples=request.samples,
        bounces=request.bounces,
        target=request.target,
        environment=request.environment,
        forced=request.forced_effects,
        threads=request.threads,
        progress=progress,
    )
    if lmax is None:
        lmax, lmax_reason = decided.lmax, decided.lmax_reason
    return BakePlan(lmax, lmax_reason, _groups(decided.choices, request, lmax), decided.choices, lighting)


def _groups(choices: dict, request: Request, lmax: int) -> list:
    """Per-object groups, and one group per scene-scope method (at the largest ray count)."""
    groups = []
    scene_wide: dict[str, list] = {}
    for name in request.names:
        choice = choices[name]
        method = methods.get(choice.method)
        if method.scope == "SCENE":
            scene_wide.setdefault(choice.method, []).append(name)
            continue
        settings = _settings(request, method, lmax, choice.samples, choice.bounces)
        groups.append(Group(choice.method, [name], settings, {name: choice.reasons}))
    for method_name, names in scene_wide.items():
        samples = max(choices[name].samples for name in names)
        for name in names:  # one pass for all of them, at the largest count any needs
            if choices[name].samples < samples:
                choices[name].reasons["samples"].append(Reason("samples_shared", {"samples": samples}))
        settings = _settings(request, methods.get(method_name), lmax, samples, request.bounces)
        groups.append(Group(method_name, names, settings, {name: choices[name].reasons for name in names}))
    return groups


def _split_counts(scene, pairs) -> tuple[dict, np.ndarray]:
    """Splits per edge for each coarse source (the most any of its triangles takes), and per
    triangle: a source's triangles near its receiver (their boxes within the receiver's extent
    of its box, as :func:`auto.coarse_bounce_sources` looks) each until its longest edge is at
    most :data:`auto.REFINE_RATIO` times the receiver's, the others not at all (a refined
    ground's fine triangles under an object, or its far ones, need no split)."""
    p = np.asarray(scene.points, dtype=np.float64)
    tris = np.asarray(scene.triangles, dtype=np.int64)
    splits = np.ones(len(tris), dtype=np.int64)
    by_source: dict = {}
    if not len(tris):
        return by_source, splits
    longest, bounds = auto.triangle_extents(p, tris)
    first = tris[:, 0]
    for pair in pairs:
        lo, hi = scene.ranges[pair["source"]]
        r_lo, r_hi = scene.ranges[pair["receiver"]]
        mine = auto.near_receiver(bounds, p[r_lo:r_hi]) & (first >= lo) & (first < hi)
        wanted = np.ceil(longest[mine] / (auto.REFINE_RATIO * pair["receiver_edge"])).astype(np.int64)
        splits[mine] = np.maximum(splits[mine], np.clip(wanted, 1, auto.MAX_SPLITS))
        most = int(splits[mine].max()) if mine.any() else 1
        by_source[pair["source"]] = max(by_source.get(pair["source"], 1), most)
    return by_source, splits


def _refined(scene, splits):
    """The scene with its triangles split ``splits`` times per edge, every per-triangle surface
    input carried (rows copied)."""
    keys = list(scene.surface)
    columns = [np.asarray(scene.surface[k], dtype=np.float64).reshape(len(scene.triangles), -1) for k in keys]
    points, normals, triangles, stacked = refine.subdivide(
        scene.points, scene.normals, scene.triangles, np.concatenate(columns, axis=1), splits
    )
    edges = np.cumsum([c.shape[1] for c in columns])[:-1]
    surface = dict(zip(keys, np.split(stacked, edges, axis=1), strict=True))
    return scene.replaced(points=points, normals=normals, triangles=triangles, surface=surface)


def bounce_sources(
    scene,
    receivers,
    request: Request,
    tracer,
    make_tracer: TracerFactory,
    lighting,
    progress=None,
    *,
    refined=(),
):
    """The scene (and its tracer) that bounced light is gathered from, with notes, warnings and
    the seconds the refinement pilot took.

    Occluders whose triangles near a receiver are over :data:`auto.COARSE_SOURCE_RATIO` times
    the receiver's are split until at most :data:`auto.REFINE_RATIO` times (for the bake only),
    when ``request.refine`` says so; with ``refine=False`` they are named in a warning. The
    objects in ``refined`` were given adaptive detail where their light varies: that detail is
    their bounce source, in place of the uniform split (measured on the adaptive-ground benchmark
    scene: a third of the bake under sunrise, Suzanne within 0.3 points of the split's error
    against Cycles).
    """
    pairs = auto.coarse_bounce_sources(scene.points, scene.triangles, scene.ranges, receivers)
    detailed = set(refined)
    pairs = [pair for pair in pairs if pair["source"] not in detailed]
    if not pairs:
        return scene, tracer, [], [], 0.0
    pair_values = [{**pair, "ratio": pair["source_edge"] / pair["receiver_edge"]} for pair in pairs]
    if request.refine is False:
        return scene, tracer, [], [Reason("coarse_source", values) for values in pair_values], 0.0
    by_source, splits = _split_counts(scene, pairs)
    refined = _refined(scene, splits)
    refined_tracer = make_tracer(refined.points, refined.triangles)
    measured = {}
    pilot_seconds = 0.0
    if request.refine == "AUTO":  # split only where it changes the lit result at the target
        pilot_start = time.perf_counter()
        effect = auto.refinement_effect(
            (scene.points, scene.normals, scene.triangles, scene.albedo),
            (refined.points, refined.normals, refined.triangles, refined.albedo),
            scene.ranges,
            sorted({pair["receiver"] for pair in pairs}),
            lighting,
            coarse_intersect=tracer.intersect,
            fine_intersect=refined_tracer.intersect,
            threads=request.threads,
            progress=progress,
        )
        pilot_seconds = time.perf_counter() - pilot_start
        worst = max(effect, key=effect.get)
        limit = auto.REFINE_EFFECT_SHARE * request.target
        if effect[worst] < limit:
            values = {
                "sources": ", ".join(by_source),
                "object": worst,
                "effect": effect[worst],
                "limit": limit,
                "share": auto.REFINE_EFFECT_SHARE,
            }
            return scene, tracer, [Reason("refine_skipped", values)], [], pilot_seconds
        measured = {"object": worst, "effect": effect[worst]}
    notes = []
    for source, n in by_source.items():
        values = {**next(v for v in pair_values if v["source"] == source), "splits": n, **measured}
        notes.append(Reason("refine_split_measured" if measured else "refine_split", values))
    return refined, refined_tracer, notes, [], pilot_seconds


def check_gpu_budget(scene, bake_plan: BakePlan, limits: tuple[int, int] | None) -> None:
    """Refuse, before any transfer is computed, an object whose transfer the viewport could not
    read: ``ValueError`` naming the object, the limit and the largest lmax that fits.

    ``limits``: ``(part_texels, samplers)``, the texels of one GPU texture and how many a draw
    may read (a larger texture is split into parts, each one of them); None: no check.
    """
    if limits is None:
        return
    part, samplers = limits
    coloured = transfer.coloured(scene.albedo)  # as the interreflected bake tells them
    for group in bake_plan.groups:
        method = methods.get(group.method)
        channels = 3 if method.interreflects and coloured else 1

        def parts(lmax, count, method=method, settings=group.settings, channels=channels):
            textures = method.gpu_textures(count, dataclasses.replace(settings, lmax=lmax), channels)
            return sum(-(-t // part) for t in textures), sum(textures)

        for name in group.names:
            count, lmax = scene.count([name]), group.settings.lmax
            need, texels = parts(lmax, count)
            if need <= samplers:
                continue
            fits = next((l for l in range(lmax - 1, -1, -1) if parts(l, count)[0] <= samplers), None)
            if fits is not None:
                fit_text = f"the largest that fits is lmax {fits}"
            else:
                fit_text = "no lmax fits" + (
                    f"; {method.gpu_resolution} may" if method.gpu_resolution else ""
                )
            raise ValueError(
                f"object {name!r}: at lmax {lmax} its {count:,} vertices need {texels * 16 / 2**30:.1f}"
                f" GiB of GPU texture in {need} textures, over the {samplers} of"
                f" {part * 16 / 2**30:.3g} GiB the viewport reads for one object; {fit_text}"
                " (or split the mesh)"
            )
