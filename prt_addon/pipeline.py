"""The bake pipeline on arrays: plan, refine, compute, encode.

One function, :func:`run`, takes a scene (:class:`prt_addon.scene.SceneArrays`) and a
:class:`Request` and returns an :class:`Outcome` with every object's transfer encoded for
storage. It never sees Blender data, so the bridge can run it in a worker thread. Its phases:

plan
    Settings per object: what the user fixed, and what Auto's pilots choose for the rest
    (:mod:`prt_addon.auto`): the transfer method, lmax, rays, bounces, each with its reasons.
refine
    For methods that gather bounced light from the vertices their rays hit
    (``TransferMethod.interreflects``), coarse occluders near the object are split for the bake
    only (:mod:`prt_addon.refine`), when a pilot says it matters (``refine='AUTO'``).
compute
    Each group of objects through its method (:mod:`prt_addon.methods`).
encode
    Each object's transfer through its method's codec (:mod:`prt_addon.codecs`).

One :class:`prt_addon.progress.Progress` carries progress and the cancel flag through every
phase; cancelling raises :class:`prt_addon.progress.Cancelled` from the next progress report.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np

from . import auto, bases, brdf, glossy, methods, raytrace, refine, transfer
from .progress import Progress, report, scaled
from .reasons import Reason

__all__ = ["Request", "Group", "BakePlan", "Outcome", "run", "plan", "bounce_sources", "compute", "encode"]

#: Methods a request may ask for: AUTO chooses one per object.
AUTO = "AUTO"


def request_methods() -> list[str]:
    """``'AUTO'`` and every registered method, in the UI's order."""
    return [AUTO] + methods.names()


@dataclasses.dataclass
class Request:
    """What a bake is asked for.

    Attributes
    ----------
    names : list of str
        Objects to bake (keys of ``SceneArrays.ranges``).
    method : str
        'AUTO' or a registered method name.
    lmax, samples : int or None
        None: chosen (Auto's pilot, or the environment's band limit).
    bounces : int or None
        None: added while a bounce adds more than ``auto.BOUNCE_SHARE * target`` of the light.
    target : float
        Relative error target of every automatic choice.
    refine : {'AUTO', True, False}
        Split coarse bounce sources: when a pilot says it matters, always, or never (warn).
    threads : int or None
    environment : (H, W, 3) ndarray or None
        The scene's lighting (equirect linear radiance); None is a uniform white sky.
    environment_name : str
        For reasons ("chosen for forest.exr").
    options : dict
        Methods' own options (e.g. the all-frequency method's ``relight``); each method takes the
        keys it knows (:attr:`prt_addon.methods.TransferMethod.OPTIONS`).
    basis : {'AUTO', 'SH', 'CUBE'}
        Under Auto: shadows in SH or on the all-frequency grid as the lighting needs
        (:func:`prt_addon.auto.decide_lighting`), or always one of them.
    """

    names: list
    method: str = AUTO
    lmax: int | None = None
    samples: int | None = None
    bounces: int | None = None
    target: float = auto.DEFAULT_TARGET
    refine: object = "AUTO"
    threads: int | None = None
    environment: np.ndarray | None = None
    environment_name: str = ""
    options: dict = dataclasses.field(default_factory=dict)
    basis: str = "AUTO"
    #: ``(part_texels, samplers)``: the texels of one GPU texture and how many of them a draw
    #: may read (the bridge sets what its shaders read: ``gpu_shaders.shaders.gpu_limits``);
    #: None: no check.
    gpu_limits: tuple[int, int] | None = None
    #: Bytes an interreflected bake may hold beyond its result; None: about twice the stored
    #: transfer in all (:func:`prt_addon.transfer.interreflected_transfer`).
    memory: int | None = None

    def __post_init__(self):
        known = request_methods()
        if self.method not in known:
            raise ValueError(f"mode must be one of {', '.join(known)}, got {self.method!r}")
        if self.samples is not None and int(self.samples) < 1:
            raise ValueError(f"samples must be a positive integer or None (automatic), got {self.samples!r}")
        if not 0.0 < float(self.target) < 1.0:
            raise ValueError(
                f"the error target must be between 0 and 1 (e.g. 0.02 for 2%), got {self.target!r}"
            )
        if self.bounces is not None and int(self.bounces) < 0:
            raise ValueError(f"bounces must be 0 or more, got {self.bounces!r}")
        if self.memory is not None and int(self.memory) < 0:
            raise ValueError(f"memory must be 0 or more bytes, or None (automatic), got {self.memory!r}")
        if self.lmax is not None and not 0 <= int(self.lmax) <= 30:
            raise ValueError(f"lmax must be between 0 and 30, got {self.lmax!r}")
        if self.refine not in (True, False, "AUTO"):
            raise ValueError(f"refine must be True, False or 'AUTO', got {self.refine!r}")
        if self.basis not in ("AUTO", "SH", "CUBE"):
            raise ValueError(f"basis must be 'AUTO', 'SH' or 'CUBE', got {self.basis!r}")
        if not self.names:
            raise ValueError("no objects to bake")
        known = {key for method in methods.items() for key in method.OPTIONS}
        unknown = sorted(set(self.options) - known)
        if unknown:
            raise ValueError(
                f"unknown option {unknown[0]!r}; the methods' options are {', '.join(sorted(known))}"
            )
        for method in methods.items():
            method.check_options(self.options)  # a bad value is an error now, not after the pilots

    @property
    def needs_environment(self) -> bool:
        """Whether planning reads the environment: a band limit or a pilot to choose, or the
        bounce-source pilot of an interreflecting method."""
        if self.lmax is None or self.needs_choice:
            return True
        method = methods.get(self.method)
        return "environment" in method.needs or (method.interreflects and self.refine == "AUTO")

    @property
    def needs_choice(self) -> bool:
        """Whether Auto's pilots run: for the method, or for the rays of a ray-casting method."""
        return self.method == AUTO or (self.samples is None and methods.get(self.method).uses_samples)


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


@dataclasses.dataclass
class Outcome:
    """Everything a bake produced; the bridge stores ``encoded`` and reports the rest."""

    plan: BakePlan
    results: dict  # name -> methods.Transfer
    encoded: dict  # name -> codecs.Encoded
    notes: list  # of Reason: what the bake did that the report should say
    warnings: list  # of Reason: what the user should fix
    seconds: float
    pilot_seconds: float


#: ``make_tracer(points, triangles) -> tracer`` with ``occluded`` and ``intersect`` (the bridge
#: chooses Embree or Blender's BVH).
TracerFactory = Callable[[np.ndarray, np.ndarray], object]


def _fixed_lmax(request: Request) -> tuple[int | None, list]:
    """lmax and its reason when no pilot chooses it."""
    if request.lmax is not None:
        return int(request.lmax), [Reason("user")]
    if request.needs_choice:
        return None, []
    top = getattr(methods.get(request.method), "max_lmax", None)
    if top is not None:  # the grid's residual: its highest order (measured best; the storage is fixed)
        return int(top), [Reason("lmax_residual", {"lmax": int(top), "top": int(top)})]
    if request.environment is None:
        return 4, [Reason("lmax_no_environment", {"lmax": 4})]
    basis = bases.get("SH")
    choice = basis.choose_order(request.environment, request.target, search=auto.LMAX_RANGE[1])
    lmax = max(2, choice.lmax)
    reasons = [
        Reason(
            "lmax_environment",
            {
                "image": request.environment_name,
                "lmax": choice.lmax,
                "what": "irradiance" if choice.kind == "diffuse" else "radiance",
                "error_percent": 100 * choice.error,
                "captured_percent": 100.0 * float(choice.band_fraction[: choice.lmax + 1].sum()),
            },
        )
    ]
    if not choice.reached:
        reasons.append(
            Reason("lmax_environment_missed", {"target_percent": 100 * choice.target, "lmax": lmax})
        )
    return lmax, reasons


def _pilot_lighting(request: Request, lmax: int | None) -> np.ndarray | None:
    """SH lighting for the pilots, to the highest order they consider (only when one runs)."""
    any_bounces = request.method != AUTO and methods.get(request.method).interreflects
    if not (request.needs_choice or any_bounces):
        return None
    top = lmax if lmax is not None else auto.LMAX_RANGE[1]
    basis = bases.get("SH")
    if request.environment is None:
        return basis.uniform(top).coeffs
    return basis.project(request.environment, top).coeffs


def plan(scene, request: Request, tracer, progress=None) -> BakePlan:
    """The groups to compute, with every automatic choice and its reasons."""
    lmax, lmax_reason = _fixed_lmax(request)
    lighting = _pilot_lighting(request, lmax)
    threshold = auto.BOUNCE_SHARE * request.target
    if not request.needs_choice:
        method = methods.get(request.method)
        options = method.check_options(request.options)
        settings = methods.Settings(
            lmax,
            request.samples or 0,
            request.bounces,
            threshold,
            request.threads,
            options,
            request.environment,
            request.target,
            request.memory,
        )
        if method.scope == "SCENE":
            groups = [Group(method.name, list(request.names), settings, {})]
        else:
            groups = [Group(method.name, [name], settings, {}) for name in request.names]
        return BakePlan(lmax, lmax_reason, groups, None, lighting)
    decided = auto.choose(
        scene.points,
        scene.normals,
        scene.triangles,
        scene.albedo,
        scene.ranges,
        request.names,
        lighting,
        occluded=tracer.occluded,
        intersect=tracer.intersect,
        lmax=lmax,
        lmax_range=auto.LMAX_RANGE,
        target=request.target,
        mode=request.method,
        samples=request.samples,
        threads=request.threads,
        progress=progress,
    )
    if lmax is None:
        lmax, lmax_reason = decided.lmax, decided.lmax_reason
    if request.method == AUTO:
        _choose_surface(decided.choices, scene, request, lighting)
        _choose_lighting(decided.choices, request, lmax)
    groups = _groups_from_choices(decided.choices, request, lmax, threshold)
    return BakePlan(lmax, lmax_reason, groups, decided.choices, lighting)


def object_materials(scene, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The material rows an object's triangles use (Base Color then the specular inputs, as
    :meth:`prt_addon.brdf.Principled.from_row` reads them) and each row's share of its area:
    ``(M, 10)``, ``(M,)`` float64."""
    lo, hi = scene.ranges[name]
    tris = np.asarray(scene.triangles)
    mine = (tris[:, 0] >= lo) & (tris[:, 0] < hi)
    specular = scene.surface.get("specular")
    if specular is None or not mine.any():
        return np.zeros((0, 10)), np.zeros(0)
    rows = np.concatenate([scene.surface["albedo"][mine], np.asarray(specular)[mine]], axis=1)
    p = np.asarray(scene.points, dtype=np.float64)
    t = tris[mine]
    area = 0.5 * np.linalg.norm(np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]), axis=1)
    # One row per lobe (brdf.lobe_rows: a textured Base Color gives every triangle its own
    # colour), its diffuse albedo the area-weighted mean of the triangles it stands for.
    keys = brdf.lobe_rows(rows)
    unique, inverse = np.unique(np.round(keys, 6), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    share = np.bincount(inverse, weights=area, minlength=len(unique))
    weight = np.where(share > 0, share, 1.0)
    for k in range(3):
        unique[:, k] = np.bincount(inverse, weights=area * rows[:, k], minlength=len(unique)) / weight
    return unique, share / max(share.sum(), 1e-30)


def _choose_surface(choices: dict, scene, request: Request, lighting) -> None:
    """Diffuse or glossy transfer per object (:func:`prt_addon.auto.decide_surface`), when a
    glossy method is registered and the scene carries specular inputs."""
    if lighting is None or "specular" not in scene.surface:
        return
    if request.environment is not None:  # the lobes need a few bands even where the bake needs fewer
        lighting = bases.get("SH").project(request.environment, glossy.EFFECT_LMAX).coeffs
    for name, choice in choices.items():
        rows, weights = object_materials(scene, name)
        if not len(rows):
            continue
        mode, reason, measures = auto.decide_surface(choice.mode, rows, weights, lighting, request.target)
        if mode not in methods.names():
            continue
        if mode != choice.mode:
            choice.reasons["bounces"] = [
                Reason("bounces_auto", {"threshold": auto.BOUNCE_SHARE * request.target})
            ]
            choice.bounces = None
            if not choice.samples:  # an unshadowed choice casts no rays; glossy needs them
                choice.samples = auto.MIN_SAMPLES
                choice.reasons["samples"] = [Reason("samples_at_least", {"samples": auto.MIN_SAMPLES})]
        choice.mode = mode
        choice.reasons["surface"] = [reason]
        choice.measures.update(measures)


def _choose_lighting(choices: dict, request: Request, lmax: int) -> None:
    """SH or the all-frequency grid per object (:func:`prt_addon.auto.decide_lighting`)."""
    share = auto.peak_share(request.environment) if request.basis == "AUTO" else 0.0
    for choice in choices.values():
        mode, reason = auto.decide_lighting(choice.mode, share, request.basis)
        if reason is None:
            continue
        choice.mode = mode
        choice.reasons["lighting"] = [reason]
        choice.measures["peak_share"] = share
        top = getattr(methods.get(mode), "max_lmax", None)
        if top is not None and lmax > top:
            choice.reasons["lighting"].append(Reason("lmax_residual", {"lmax": top, "top": top}))


def _groups_from_choices(choices: dict, request: Request, lmax: int, threshold: float) -> list:
    """Per-object groups, and one group per scene-scope method (at the largest ray count)."""
    groups = []
    scene_wide: dict[str, list] = {}
    for name in request.names:
        choice = choices[name]
        if methods.get(choice.mode).scope == "SCENE":
            scene_wide.setdefault(choice.mode, []).append(name)
            continue
        options = methods.get(choice.mode).check_options(request.options)
        settings = methods.Settings(
            lmax,
            choice.samples,
            choice.bounces or 0,
            threshold,
            request.threads,
            options,
            request.environment,
            request.target,
            request.memory,
        )
        groups.append(Group(choice.mode, [name], settings, {name: choice.reasons}))
    for mode, names in scene_wide.items():
        samples = max(choices[name].samples for name in names)
        for name in names:  # one pass for all of them, at the largest count any needs
            if choices[name].samples < samples:
                choices[name].reasons["samples"].append(Reason("samples_shared", {"samples": samples}))
            if request.bounces is not None:
                choices[name].reasons["bounces"] = [Reason("user_bounces", {"bounces": request.bounces})]
        options = methods.get(mode).check_options(request.options)
        settings = methods.Settings(
            lmax,
            samples,
            request.bounces,
            threshold,
            request.threads,
            options,
            request.environment,
            request.target,
            request.memory,
        )
        groups.append(Group(mode, names, settings, {name: choices[name].reasons for name in names}))
    return groups


def _split_counts(scene, pairs) -> tuple[dict, np.ndarray]:
    """Splits per edge for each coarse source, and per triangle."""
    by_source: dict = {}
    for pair in pairs:
        n = math.ceil(pair["source_edge"] / (auto.REFINE_RATIO * pair["receiver_edge"]))
        by_source[pair["source"]] = max(by_source.get(pair["source"], 1), min(auto.MAX_SPLITS, n))
    splits = np.ones(len(scene.triangles), dtype=np.int64)
    first = scene.triangles[:, 0]
    for source, n in by_source.items():
        lo, hi = scene.ranges[source]
        splits[(first >= lo) & (first < hi)] = n
    return by_source, splits


def bounce_sources(
    scene, receivers, request: Request, tracer, make_tracer: TracerFactory, lighting, progress=None
):
    """The scene (and its tracer) that bounced light is gathered from, with notes, warnings and
    the seconds the refinement pilot took.

    Occluders whose triangles near a receiver are over :data:`auto.COARSE_SOURCE_RATIO` times
    the receiver's are split until at most :data:`auto.REFINE_RATIO` times (for the bake only),
    when ``request.refine`` says so; with ``refine=False`` they are named in a warning.
    """
    pairs = auto.coarse_bounce_sources(scene.points, scene.triangles, scene.ranges, receivers)
    if not pairs:
        return scene, tracer, [], [], 0.0
    pair_values = [{**pair, "ratio": pair["source_edge"] / pair["receiver_edge"]} for pair in pairs]
    if request.refine is False:
        return scene, tracer, [], [Reason("coarse_source", values) for values in pair_values], 0.0
    by_source, splits = _split_counts(scene, pairs)
    # every per-triangle surface input goes through the split as one stacked array (rows copied)
    keys = list(scene.surface)
    columns = [np.asarray(scene.surface[k], dtype=np.float64).reshape(len(scene.triangles), -1) for k in keys]
    points, normals, triangles, stacked = refine.subdivide(
        scene.points, scene.normals, scene.triangles, np.concatenate(columns, axis=1), splits
    )
    edges = np.cumsum([c.shape[1] for c in columns])[:-1]
    surface = dict(zip(keys, np.split(stacked, edges, axis=1), strict=True))
    albedo = surface["albedo"]
    refined = scene.replaced(points=points, normals=normals, triangles=triangles, surface=surface)
    refined_tracer = make_tracer(points, triangles)
    measured = {}
    pilot_seconds = 0.0
    if request.refine == "AUTO":  # split only where it changes the lit result at the target
        pilot_start = time.perf_counter()
        effect = auto.refinement_effect(
            (scene.points, scene.normals, scene.triangles, scene.albedo),
            (points, normals, triangles, albedo),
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
        part = scaled(progress, base / total, (base + units) / total)
        results.update(
            method.compute(
                group_scene,
                group.names,
                group.settings,
                tracer=group_tracer or raytrace.NoHits(),
                progress=part,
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


def run(scene, request: Request, make_tracer: TracerFactory, progress: Progress | None = None) -> Outcome:
    """Plan, refine, compute and encode a bake (see the module docstring). No Blender data.

    Raises
    ------
    prt_addon.progress.Cancelled
        When ``progress`` was cancelled (nothing is returned; nothing was stored).
    ValueError
        For objects without vertices.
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

    progress.begin("refine")
    receivers = [n for g in bake_plan.groups if methods.get(g.method).interreflects for n in g.names]
    bounce_scene, bounce_tracer, notes, warnings = scene, tracer, [], []
    if receivers:
        bounce_scene, bounce_tracer, notes, warnings, refine_seconds = bounce_sources(
            scene, receivers, request, tracer, make_tracer, bake_plan.lighting, progress
        )
        pilot_seconds += refine_seconds

    progress.begin("compute")
    results = compute(scene, bounce_scene, bake_plan, tracer, bounce_tracer, progress)
    progress.begin("encode")
    encoded = encode(results, progress)
    return Outcome(bake_plan, results, encoded, notes, warnings, time.perf_counter() - started, pilot_seconds)
