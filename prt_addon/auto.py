"""Automatic bake settings: per object, what the scene needs a bake to model and why.

A short pilot on a subset of each object's vertices, and on an object with fewer vertices than
:data:`PILOT_VERTICES` on points spread over its faces by area as well (a 4-vertex ground's
shadow falls between its corners), with two independent shadowed pilots of 64 and 128 rays at
the highest order considered, measures, under the scene's lighting turned through
several rotations (the artist will turn it), how much each part of light transport changes the
lit result, and keeps only what changes it measurably at the user's error target. What an
object needs is a set of effects (:mod:`prt_addon.effects`); the pipeline bakes it with the
cheapest method that models them (:func:`prt_addon.methods.cheapest`) and :func:`settle` gives
that method's rays and bounces:

- shadows: relative RMS change of the irradiance between the unshadowed closed form and the
  shadowed transfer; needed from ``target / 4`` (below it the object is convex with nothing near
  it);
- bounces (where shadows matter): the share of the irradiance the first interreflection bounce
  adds (one low-sample interreflected pilot of the whole scene), over the object and over its
  shaded part (the pilot points that shadowing darkens by :data:`SHADED_SHARE` or more: a large
  ground is mostly lit, and the light bounced off an object onto it shows in its shade), the
  larger; needed above ``bounce_threshold``, and the bake adds bounces while each adds more
  than that share;
- sharp light (where shadows matter): the share of the lighting's energy in its brightest
  texels (:func:`peak_share`);
- every other registered effect by its own measure (a method package's, such as the glossy
  method's specular reflection);
- lmax and samples share the error budget in quadrature (see :func:`measure`): the smallest
  order whose truncation changes the lit pilot by at most ``target / sqrt(2)``, and the ray
  count whose noise (measured from the two pilots, extrapolated as ``n^-1/2``) fits in the rest
  (a multiple of 32 rays).

References: Sloan, Kautz, Snyder 2002 (shadowed and interreflected transfer); the error model is
ours. Conventions as in :mod:`prt_addon.transfer` (Z up, linear radiance, ``l(l+1)+m``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import bases, effects, sh, transfer
from .progress import scaled
from .reasons import Reason, texts

__all__ = [
    "Choice",
    "Needs",
    "Measurement",
    "measure",
    "settle",
    "shadow_needs",
    "decide_samples",
    "peak_share",
    "pilot_lighting",
    "coarse_bounce_sources",
    "triangle_extents",
    "near_receiver",
    "refinement_effect",
    "relative_rms",
    "ROTATIONS",
    "SHADOWS",
    "BOUNCES",
    "SHARP_LIGHT",
]

# Thresholds of the automatic choices: each has one name and one value, used by every caller.

#: Default relative error target of the automatic choices (lmax, samples, method).
DEFAULT_TARGET = 0.02
#: Shadowing that changes the lit result by less than this share of the target is not needed.
UNSHADOWED_SHARE = 0.25
#: A first bounce that adds more than this share of the target is needed; bounces are then
#: added while each adds more than this share of the target (1% of the light at 2%).
BOUNCE_SHARE = 0.5
#: Split coarse bounce sources when splitting changes the lit result by this share of the target.
REFINE_EFFECT_SHARE = 0.25
#: An occluder whose triangles near an interreflected object are this many times larger
#: (median longest edge) is a coarse bounce source...
COARSE_SOURCE_RATIO = 8.0
#: ...and is split until they are at most this many times larger, in at most MAX_SPLITS per edge.
REFINE_RATIO = 4.0
MAX_SPLITS = 8
#: The orders Auto chooses lmax from.
LMAX_RANGE = (2, 10)
#: Granularity of the chosen ray count (the hemisphere sets take any count; no more rays than needed).
SAMPLE_STEP = 32
#: Range of the chosen ray count.
MIN_SAMPLES, MAX_SAMPLES = 64, 4096
#: Vertices per object in the pilots, and the pilots' rays per vertex.
PILOT_VERTICES = 768
PILOT_SAMPLES = 64
PILOT_BOUNCE_SAMPLES = 64
#: The seed of the points a pilot spreads by area over an object with fewer vertices.
AREA_SEED = 23
#: A pilot point is in the shade where shadowing darkens it by this share or more, and an
#: object's shade is judged on its own where it has at least SHADED_POINTS such points.
SHADED_SHARE = 0.1
SHADED_POINTS = 16
#: Order of the interreflection pilot (at most the bake's).
BOUNCE_PILOT_LMAX = 4
#: Lighting whose PEAK_LIGHTS brightest cube texels (above the sky level) hold at least
#: PEAK_SHARE of its energy has a concentrated peak (a sun, a lamp): its shadows are sharp.
PEAK_LIGHTS = 8
PEAK_SHARE = 0.15
#: Rotations of the lighting about Z the pilot judges under (the artist will turn the HDRI).
ROTATIONS = (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi)


def peak_share(image) -> float:
    """Share of an environment's energy in its :data:`PEAK_LIGHTS` brightest cube texels, above
    the sky level (:func:`prt_addon.bases.cube.bright_lights`); 0 without an environment."""
    if image is None:
        return 0.0
    from .bases import cube

    return cube.bright_lights(image, PEAK_LIGHTS)[0].share


def _sharp_light(probe: effects.Probe, name: str) -> effects.Measured:
    """Whether the lighting's shadows are sharp: the same for every object of a bake."""
    if "peak_share" not in probe.cache:
        probe.cache["peak_share"] = peak_share(probe.environment)
    share = probe.cache["peak_share"]
    values = {"share": share, "limit": PEAK_SHARE, "lights": PEAK_LIGHTS}
    peaked = share >= PEAK_SHARE
    reason = Reason("lighting_peaked" if peaked else "lighting_smooth", values)
    return effects.Measured(peaked, [reason], {"peak_share": share})


#: The effects Auto's pilots measure, and sharp light (measured from the lighting itself).
SHADOWS = effects.register(effects.Effect("shadows", "shadows", weight=4.0, topic="method"))
BOUNCES = effects.register(
    effects.Effect("bounces", "bounced light", weight=2.0, topic="method", after=frozenset({"shadows"}))
)
SHARP_LIGHT = effects.register(
    effects.Effect(
        "sharp_light",
        "sharp shadows",
        weight=1.0,
        topic="lighting",
        after=frozenset({"shadows"}),
        measure=_sharp_light,
    )
)


@dataclasses.dataclass
class Needs:
    """What one object needs, measured: the effects, the reasons per topic and the numbers
    (``measures``), and what :func:`settle` sizes the rays by."""

    effects: set
    reasons: dict  # topic -> [Reason]
    measures: dict  # 'truncation_error' (at the bake's lmax), 'shadow_effect', ...
    noise: float | None = None  # relative noise of the pilot at PILOT_SAMPLES rays


@dataclasses.dataclass
class Measurement:
    """The pilots' result for a whole bake: one SH order for all objects, and their needs."""

    lmax: int
    lmax_reason: list  # of Reason
    needs: dict  # name -> Needs


@dataclasses.dataclass
class Choice:
    """What one object gets, and why: ``reasons`` maps a topic ('method', 'samples',
    'bounces', and the effects' topics) to its :class:`~prt_addon.reasons.Reason` list."""

    method: str
    samples: int
    bounces: int | None  # None: automatic (while a bounce adds more than the threshold)
    reasons: dict[str, list[Reason]]
    measures: dict[str, float]

    def text(self, topic: str) -> str:
        """The reasons of one topic in words."""
        return texts(self.reasons.get(topic, []))


def relative_rms(difference: np.ndarray, reference: np.ndarray) -> float:
    """``||difference|| / ||reference||`` over every entry (0 when the reference is 0)."""
    norm = float(np.linalg.norm(reference))
    return float(np.linalg.norm(difference)) / norm if norm > 0 else 0.0


def _lightings(coeffs: np.ndarray, lmax: int) -> np.ndarray:
    """(R, n, 3) the lighting turned by each of :data:`ROTATIONS`."""
    n = sh.n_coeffs(lmax)
    base = np.zeros((n, 3))
    m = min(n, len(coeffs))
    base[:m] = np.asarray(coeffs, dtype=np.float64).reshape(len(coeffs), -1)[:m]
    return np.stack([sh.rotation_matrix_z(angle, lmax) @ base for angle in ROTATIONS])


def _lit(values: np.ndarray, lightings: np.ndarray) -> np.ndarray:
    """Irradiance (R, V, 3) of transfer ``(V, n)`` or ``(V, n, C)`` under each lighting."""
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 2:
        return np.einsum("vk,rkc->rvc", values, lightings)
    if values.shape[2] == 1:
        return np.einsum("vk,rkc->rvc", values[:, :, 0], lightings)
    return np.einsum("vkc,rkc->rvc", values, lightings)


def _subset(lo: int, hi: int, count: int) -> np.ndarray:
    if hi - lo <= count:
        return np.arange(lo, hi)
    return np.unique(np.linspace(lo, hi - 1, count).round().astype(np.int64))


def _pilot_points(p, nrm, triangles, lo: int, hi: int, count: int):
    """Where an object's pilot looks: ``count`` of its vertices, and where it has fewer, points
    spread over its triangles by area to make up ``count`` (a 4-vertex ground's shadow falls
    between its corners). Returns the vertex indices and the points' positions and unit normals
    (the vertices first)."""
    idx = _subset(lo, hi, count)
    missing = count - len(idx)
    first = triangles[:, 0] if len(triangles) else np.zeros(0, dtype=np.int64)
    mine = triangles[(first >= lo) & (first < hi)]
    if missing <= 0 or not len(mine):
        return idx, p[idx], nrm[idx]
    corners = p[mine]
    areas = 0.5 * np.linalg.norm(
        np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
    )
    if not areas.sum() > 0:
        return idx, p[idx], nrm[idx]
    rng = np.random.default_rng(AREA_SEED)
    which = rng.choice(len(mine), size=missing, p=areas / areas.sum())
    u = rng.dirichlet([1.0, 1.0, 1.0], size=missing)
    at = np.einsum("nk,nkd->nd", u, p[mine[which]])
    normal = np.einsum("nk,nkd->nd", u, nrm[mine[which]])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(length > 1e-12, normal / np.where(length > 1e-12, length, 1.0), 0.0)
    return idx, np.concatenate([p[idx], at]), np.concatenate([nrm[idx], normal])


@dataclasses.dataclass
class _Pilot:
    idx: np.ndarray  # the object's pilot vertices (the first of its points)
    points: np.ndarray  # (P, 3) the pilot points: the vertices, then points spread by area
    normals: np.ndarray  # (P, 3) their normals
    lit_a: np.ndarray  # lit result of the first shadowed pilot
    lit_b: np.ndarray  # of the second, with twice the rays
    best: np.ndarray  # best transfer estimate (all pilot rays together)


def _pilots(p, nrm, triangles, ranges, names, top, lightings, *, occluded, threads, progress) -> dict:
    """Two independent shadowed pilots (``PILOT_SAMPLES`` and twice that) per object, at its
    :func:`_pilot_points`."""
    offset = transfer.default_offset(p)
    pilots = {}
    for k, name in enumerate(names):
        lo, hi = ranges[name]
        idx, points, normals = _pilot_points(p, nrm, triangles, lo, hi, PILOT_VERTICES)
        runs = []
        for j, (count, seed) in enumerate(((PILOT_SAMPLES, 11), (2 * PILOT_SAMPLES, 12))):
            part = (2 * k + j) / (2 * len(names)), (2 * k + j + 1) / (2 * len(names))
            runs.append(
                transfer.transfer_vectors(
                    points,
                    normals,
                    top,
                    samples=count,
                    occluded=occluded,
                    offset=offset,
                    seed=seed,
                    threads=threads,
                    progress=scaled(progress, *part),
                )
            )
        ta, tb = runs
        best = (ta.astype(np.float64) + 2.0 * tb) / 3.0  # the 3n rays together
        pilots[name] = _Pilot(idx, points, normals, _lit(ta, lightings), _lit(tb, lightings), best)
    return pilots


def _truncations(pilots: dict, lightings: np.ndarray, top: int):
    """Per object, the lit pilot at each order and its relative change against order ``top``."""
    truncated, truncation = {}, {}
    for name, pilot in pilots.items():
        truncated[name] = [
            _lit(pilot.best[:, : sh.n_coeffs(order)], lightings[:, : sh.n_coeffs(order)])
            for order in range(top + 1)
        ]
        full = truncated[name][top]
        truncation[name] = [relative_rms(lit - full, full) for lit in truncated[name]]
    return truncated, truncation


def _choose_lmax(truncation: dict, lmax_range, share: float) -> tuple[int, list]:
    """The smallest order whose truncation error fits ``share`` for every object."""
    low, top = int(lmax_range[0]), int(lmax_range[1])
    per_object = {
        name: next((o for o in range(low, top + 1) if errors[o] <= share), top)
        for name, errors in truncation.items()
    }
    chosen = max(per_object.values())
    worst = max(per_object, key=lambda name: truncation[name][chosen])
    reasons = [
        Reason(
            "lmax_pilot",
            {
                "lmax": chosen,
                "error": truncation[worst][chosen],
                "object": worst,
                "top": top,
                "budget": share,
            },
        )
    ]
    if chosen == top and truncation[worst][top - 1] > share:
        reasons.append(Reason("lmax_top", {"top": top}))
    return chosen, reasons


def _shadow_and_noise(pilots: dict, truncated: dict, nrm, lightings, lmax: int) -> tuple[dict, dict]:
    """Per pilot: how much shadowing changes the lit result at ``lmax``, and the noise of the
    first pilot (two independent estimates with variance ~ 1/n differ by sqrt(1.5) x)."""
    lit_k = lightings[:, : sh.n_coeffs(lmax)]
    shadow_effect, noise = {}, {}
    for name, pilot in pilots.items():
        unshadowed = _lit(transfer.unshadowed_exact(pilot.normals, lmax), lit_k)
        shadow_effect[name] = relative_rms(truncated[name][lmax] - unshadowed, unshadowed)
        noise[name] = relative_rms(pilot.lit_b - pilot.lit_a, pilot.lit_b) / math.sqrt(1.5)
    return shadow_effect, noise


def _bounce_shares(
    p, nrm, triangles, albedo, pilots, candidates, lightings, lmax, *, intersect, threads, progress
):
    """Share of each candidate's irradiance the first bounce adds (one interreflection pilot
    of the whole scene, at a low order: diffuse bounce light is smooth), at its pilot points:
    its vertices and the points spread by area (receivers only: the bounce is gathered from the
    scene's vertices)."""
    terms: list = []
    bounce_lmax = min(lmax, BOUNCE_PILOT_LMAX)
    kb = sh.n_coeffs(bounce_lmax)
    extra, rows, start = [], {}, len(p)
    for name in candidates:
        pilot = pilots[name]
        spread = len(pilot.points) - len(pilot.idx)
        rows[name] = np.concatenate([pilot.idx, start + np.arange(spread)])
        extra.append((pilot.points[len(pilot.idx) :], pilot.normals[len(pilot.idx) :]))
        start += spread
    receivers = np.concatenate([p, *(e[0] for e in extra)])
    receiver_normals = np.concatenate([nrm, *(e[1] for e in extra)])
    transfer.interreflected_transfer(
        receivers,
        receiver_normals,
        triangles,
        albedo,
        bounce_lmax,
        intersect=intersect,
        samples=PILOT_BOUNCE_SAMPLES,
        bounces=1,
        offset=transfer.default_offset(p),
        n_sets=4,
        threads=threads,
        bounce_terms=terms,
        progress=progress,
    )
    shares = {}
    for name in candidates:
        idx = rows[name]
        direct = _lit(terms[0][idx], lightings[:, :kb])
        first = _lit(terms[1][idx], lightings[:, :kb]) if len(terms) > 1 else np.zeros_like(direct)
        unshadowed = _lit(transfer.unshadowed_exact(receiver_normals[idx], bounce_lmax), lightings[:, :kb])
        darkened = 1.0 - direct.sum(axis=-1) / np.maximum(unshadowed.sum(axis=-1), 1e-30)  # (rotations, P)
        shaded = darkened >= SHADED_SHARE
        share = relative_rms(first, direct)
        if shaded.sum() >= SHADED_POINTS:  # where it is shaded, bounced light shows most
            share = max(share, relative_rms(first[shaded], direct[shaded]))
        shares[name] = share
    return shares


def shadow_needs(effect: float, bounce: float | None, target: float) -> tuple[frozenset, Reason]:
    """Whether an object needs shadows and bounces, from the measured shadow effect and bounce
    share: the effects and the reason (topic 'method')."""
    limit = UNSHADOWED_SHARE * target
    if effect < limit:
        values = {"effect": effect, "limit": limit, "share": UNSHADOWED_SHARE}
        return frozenset(), Reason("shadows_negligible", values)
    threshold = BOUNCE_SHARE * target
    values = {"effect": effect, "bounce": bounce, "threshold": threshold}
    if bounce > threshold:
        return frozenset({"shadows", "bounces"}), Reason("shadows_and_bounces", values)
    return frozenset({"shadows"}), Reason("shadows_no_bounces", values)


def decide_samples(noise: float, truncation: float, target: float) -> tuple[int, list, dict]:
    """Rays per vertex whose noise fits the budget the truncation error leaves (quadrature).

    ``noise`` is the relative noise measured at :data:`PILOT_SAMPLES` rays; noise is taken to
    fall as ``n^-1/2``. Returns the count (a multiple of :data:`SAMPLE_STEP` in
    ``[MIN_SAMPLES, MAX_SAMPLES]``), its reasons and measures.
    """
    share = target / math.sqrt(2.0)
    budget = math.sqrt(max(target**2 - truncation**2, share**2 / 2.0))
    needed = PILOT_SAMPLES * (noise / budget) ** 2
    n = int(min(MAX_SAMPLES, max(MIN_SAMPLES, SAMPLE_STEP * math.ceil(needed / SAMPLE_STEP))))
    expected = noise * math.sqrt(PILOT_SAMPLES / n)
    reasons = [
        Reason("samples_noise", {"noise": noise, "pilot": PILOT_SAMPLES, "samples": n, "expected": expected}),
        Reason("samples_within_budget", {"budget": budget})
        if expected <= budget * 1.001
        else Reason("samples_at_most"),
    ]
    return n, reasons, {"noise_at_pilot": noise, "expected_noise": expected}


def pilot_lighting(environment, top: int) -> np.ndarray:
    """``((top+1)^2, 3)`` SH lighting the pilots judge under: the environment's, or a white sky
    without one."""
    basis = bases.get("SH")  # the pilots measure in SH, whatever a method bakes in
    lighting = basis.uniform(top) if environment is None else basis.project(environment, top)
    return lighting.coeffs


def measure(
    scene,
    names,
    coeffs,
    *,
    occluded,
    intersect,
    automatic: bool = True,
    lmax: int | None = None,
    target: float = DEFAULT_TARGET,
    lmax_range: tuple[int, int] = LMAX_RANGE,
    environment=None,
    forced: dict | None = None,
    threads: int | None = None,
    progress=None,
) -> Measurement:
    """Choose lmax and measure per object what it needs (see the module docstring).

    Parameters
    ----------
    scene : prt_addon.scene.SceneArrays
        Every vertex of the scene (world space), as traced; its ``ranges`` name the objects.
    names : iterable of str
        The objects to measure.
    coeffs : (n, 3) array_like
        The scene's lighting in SH (linear radiance), at least to the highest order considered
        (truncated or zero-padded otherwise): :func:`pilot_lighting`.
    occluded, intersect : callable
        The scene's occlusion and nearest-hit queries (see :mod:`prt_addon.transfer`).
    automatic : bool
        Measure every effect (Auto chooses the method); False: only lmax and the noise (the
        method is fixed).
    lmax : int, optional
        A fixed order (None chooses it in ``lmax_range``).
    target : float
        Relative error target (RMS of the lit result), e.g. 0.02.
    environment : (H, W, 3) ndarray, optional
        The lighting as an image, for the effects that measure it.
    forced : dict, optional
        ``effect -> bool``: effects the user fixed (modelled or not), not measured.
    progress : callable, optional
        ``progress(done, total)`` over all pilots (raises ``Cancelled`` when cancelled).
    """
    if not 0.0 < target < 1.0:
        raise ValueError(f"the error target must be between 0 and 1, got {target!r}")
    names = list(names)
    p = np.asarray(scene.points, dtype=np.float64)
    nrm = np.asarray(scene.normals, dtype=np.float64)
    top = int(lmax) if lmax is not None else int(lmax_range[1])
    lightings = _lightings(coeffs, top)
    pilots = _pilots(
        p,
        nrm,
        np.asarray(scene.triangles, dtype=np.int64),
        scene.ranges,
        names,
        top,
        lightings,
        occluded=occluded,
        threads=threads,
        progress=scaled(progress, 0, 0.7),
    )
    truncated, truncation = _truncations(pilots, lightings, top)
    if lmax is not None:
        chosen_lmax, lmax_reason = int(lmax), [Reason("user")]
    else:
        chosen_lmax, lmax_reason = _choose_lmax(truncation, lmax_range, target / math.sqrt(2.0))
    shadow_effect, noise = _shadow_and_noise(pilots, truncated, nrm, lightings, chosen_lmax)
    needs = {
        name: Needs(
            set(),
            {},
            {"truncation_error": truncation[name][chosen_lmax], "shadow_effect": shadow_effect[name]},
            noise[name],
        )
        for name in names
    }
    if automatic:
        candidates = [n for n in names if shadow_effect[n] >= UNSHADOWED_SHARE * target]
        bounce_share = {}
        if candidates:
            bounce_share = _bounce_shares(
                p,
                nrm,
                scene.triangles,
                scene.albedo,
                pilots,
                candidates,
                lightings,
                chosen_lmax,
                intersect=intersect,
                threads=threads,
                progress=scaled(progress, 0.7, 1.0),
            )
        probe = effects.Probe(scene, environment, coeffs, target)
        for name in names:
            _needs_of(
                needs[name], shadow_effect[name], bounce_share.get(name), target, probe, name, forced or {}
            )
    return Measurement(chosen_lmax, lmax_reason, needs)


def _needs_of(need: Needs, effect, bounce, target, probe, name, forced) -> None:
    """Fill one object's needs: shadows and bounces from the pilots, then every other effect by
    its measure (where the effects it comes after are needed); an effect the user fixed
    (``forced``) is taken as fixed instead, a pilot's too."""
    found, reason = shadow_needs(effect, bounce, target)
    need.effects |= found
    need.reasons[SHADOWS.topic] = [reason]
    if found:
        need.measures["bounce_share"] = bounce
    for item in effects.items():
        if not item.after <= need.effects or (item.measure is None and item.name not in forced):
            continue
        result = item.forced(forced[item.name]) if item.name in forced else item.measure(probe, name)
        if result is None:
            continue
        if result.needed:
            need.effects.add(item.name)
        else:
            need.effects.discard(item.name)
        need.reasons[item.topic] = list(result.reasons)
        need.measures.update(result.measures)


def settle(need: Needs, method, *, automatic: bool, samples, bounces, target: float) -> Choice:
    """One object's :class:`Choice` for the ``method`` it is baked with (a
    :class:`prt_addon.methods.TransferMethod`): its rays (none where the method casts a fixed
    count; the user's; sized by the measured noise where shadows matter or the method is fixed;
    else the fewest) and bounces (automatic where it interreflects), with the reasons."""
    reasons = dict(need.reasons)
    measures = dict(need.measures)
    if automatic:
        for missing in sorted(need.effects - set(method.provides)):
            topic = effects.get(missing).topic
            values = {"method": method.label, "effect": effects.get(missing).label}
            reasons.setdefault(topic, []).append(Reason("need_unmet", values))
    else:
        reasons[SHADOWS.topic] = [Reason("user")]
    if not method.uses_samples:
        n, reasons["samples"] = 0, [Reason(method.fixed_rays_reason)]
    elif samples is not None:
        n, reasons["samples"] = int(samples), [Reason("user")]
    elif "shadows" in need.effects or not automatic:
        n, reasons["samples"], extra = decide_samples(need.noise, need.measures["truncation_error"], target)
        measures.update(extra)
    else:  # rays where shadows do not matter: no noise worth measuring
        n, reasons["samples"] = MIN_SAMPLES, [Reason("samples_at_least", {"samples": MIN_SAMPLES})]
    if not method.interreflects:
        chosen_bounces, reasons["bounces"] = 0, [Reason("bounces_none")]
    elif bounces is not None:
        chosen_bounces, reasons["bounces"] = int(bounces), [Reason("user_bounces", {"bounces": bounces})]
    else:
        chosen_bounces = None
        reasons["bounces"] = [Reason("bounces_auto", {"threshold": BOUNCE_SHARE * target})]
    return Choice(method.name, n, chosen_bounces, reasons, measures)


def triangle_extents(points, triangles) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Each triangle's longest edge ``(T,)`` and bounding box ``((T, 3), (T, 3))``."""
    p = np.asarray(points, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.int64)
    a, b, c = p[tris[:, 0]], p[tris[:, 1]], p[tris[:, 2]]
    longest = np.max(
        [np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1)], axis=0
    )
    return longest, (np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c))


def near_receiver(bounds, receiver_points) -> np.ndarray:
    """``(T,)`` bool: the triangles whose boxes (:func:`triangle_extents`) overlap the
    receiver's box grown by its own diagonal (the triangles near enough to bounce light onto
    it that their size matters)."""
    box_lo, box_hi = receiver_points.min(axis=0), receiver_points.max(axis=0)
    reach = float(np.linalg.norm(box_hi - box_lo))
    tri_lo, tri_hi = bounds
    return np.all((tri_hi >= box_lo - reach) & (tri_lo <= box_hi + reach), axis=1)


def coarse_bounce_sources(
    points, triangles, ranges: dict, receivers, *, ratio: float = COARSE_SOURCE_RATIO
) -> list[dict]:
    """Objects whose triangles near a receiver are much larger than the receiver's own.

    Interreflection gathers a bounce from the hit triangle's vertices, interpolated, so a coarse
    surface next to a finely tessellated object smears its contact shadow in the light it
    reflects (benchmarks/ground_resolution.py: Suzanne on a 17 x 17-vertex ground, 4.1% against
    Cycles; 65 x 65, 2.9%).

    Parameters
    ----------
    points : (P, 3) array_like
    triangles : (T, 3) array_like of int
    ranges : dict
        ``name -> (lo, hi)`` vertex range of each object.
    receivers : iterable of str
        The interreflected objects.
    ratio : float
        How many times larger (median longest edge) a source's nearby triangles must be.

    Returns
    -------
    list of dict
        ``source``, ``receiver``, ``source_edge``, ``receiver_edge`` (scene units), one per pair.
    """
    p = np.asarray(points, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.int64)
    if len(tris) == 0:
        return []
    longest, bounds = triangle_extents(p, tris)
    owner = np.full(len(tris), -1)
    names = list(ranges)
    for k, name in enumerate(names):
        lo, hi = ranges[name]
        owner[(tris[:, 0] >= lo) & (tris[:, 0] < hi)] = k
    found = []
    for receiver in receivers:
        if receiver not in ranges:
            continue
        mine = owner == names.index(receiver)
        if not mine.any():
            continue
        lo, hi = ranges[receiver]
        own_edge = float(np.median(longest[mine]))
        near = near_receiver(bounds, p[lo:hi])
        for k, source in enumerate(names):
            nearby = near & (owner == k) & ~mine
            if not nearby.any():
                continue
            edge = float(np.median(longest[nearby]))
            if own_edge > 0 and edge > ratio * own_edge:
                found.append(
                    {"source": source, "receiver": receiver, "source_edge": edge, "receiver_edge": own_edge}
                )
    return found


def refinement_effect(
    coarse: tuple,
    fine: tuple,
    ranges: dict,
    receivers,
    coeffs,
    *,
    coarse_intersect,
    fine_intersect,
    lmax: int = 2,
    samples: int = 64,
    pilot_vertices: int = PILOT_VERTICES,
    threads: int | None = None,
    progress=None,
) -> dict[str, float]:
    """How much splitting the bounce sources changes each receiver's lit result.

    ``coarse`` and ``fine`` are ``(points, normals, triangles, albedo)`` of the scene as it is and
    with its coarse sources split (:func:`prt_addon.refine.subdivide`; the first P vertices are
    the same). One low-order, low-sample interreflection pilot with one bounce on each, with the
    same directions; returns, per receiver, the relative RMS change of its lit result (direct plus
    first bounce) under the lighting turned four ways.
    """
    lightings = _lightings(coeffs, lmax)
    offset = transfer.default_offset(np.asarray(coarse[0]))
    lit = {}
    for k, (key, (points, normals, triangles, albedo), intersect) in enumerate(
        (("coarse", coarse, coarse_intersect), ("fine", fine, fine_intersect))
    ):
        total, _ = transfer.interreflected_transfer(
            points,
            normals,
            triangles,
            albedo,
            lmax,
            intersect=intersect,
            samples=samples,
            bounces=1,
            offset=offset,
            n_sets=4,
            threads=threads,
            progress=scaled(progress, k / 2, (k + 1) / 2),
        )
        lit[key] = total
    effect = {}
    for name in receivers:
        lo, hi = ranges[name]
        idx = _subset(lo, hi, pilot_vertices)
        a = _lit(lit["coarse"][idx], lightings)
        b = _lit(lit["fine"][idx], lightings)
        effect[name] = relative_rms(b - a, b)
    return effect
