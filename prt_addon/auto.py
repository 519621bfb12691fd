"""Automatic bake settings: per object, the transfer a scene needs and why.

A short pilot on a subset of each object's vertices (two independent shadowed pilots of 64 and
128 rays at the highest order considered) measures, under the scene's lighting turned through
several rotations (the artist will turn it), how much each modelling step changes the lit
result, and keeps only what changes it measurably at the user's error target:

- shadowing: relative RMS change of the irradiance between the unshadowed closed form and the
  shadowed transfer; below ``target / 4`` the object is baked UNSHADOWED (a convex object with
  nothing near it);
- bounces: the share of the irradiance the first interreflection bounce adds (one low-sample
  interreflected pilot of the whole scene); above ``bounce_threshold`` the object is baked
  INTERREFLECTED, and the bake adds bounces while each adds more than that share;
- lmax and samples share the error budget in quadrature (see :func:`choose`): the smallest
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

from . import sh, transfer

__all__ = [
    "Choice",
    "Plan",
    "choose",
    "coarse_bounce_sources",
    "refinement_effect",
    "relative_rms",
    "ROTATIONS",
]

#: Granularity of the chosen ray count (the hemisphere sets take any count; no more rays than needed).
SAMPLE_STEP = 32

#: Order of the interreflection pilot (at most the bake's).
BOUNCE_PILOT_LMAX = 4

#: Rotations of the lighting about Z the pilot judges under (the artist will turn the HDRI).
ROTATIONS = (0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi)


@dataclasses.dataclass
class Choice:
    """What one object gets, and why (each reason is one sentence for the report and the UI)."""

    mode: str
    samples: int
    bounces: int | None  # None: automatic (while a bounce adds more than the threshold)
    reasons: dict[str, str]
    measures: dict[str, float]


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


@dataclasses.dataclass
class Plan:
    """The choices for a whole bake: one SH order for all objects, and one :class:`Choice` each."""

    lmax: int
    lmax_reason: str
    choices: dict  # name -> Choice


def choose(
    points,
    normals,
    triangles,
    albedo,
    ranges: dict,
    names,
    coeffs,
    *,
    occluded,
    intersect,
    lmax: int | None = None,
    target: float = 0.02,
    bounce_threshold: float | None = None,
    mode: str = "AUTO",
    samples: int | None = None,
    lmax_range: tuple[int, int] = (2, 10),
    min_samples: int = 64,
    max_samples: int = 4096,
    pilot_vertices: int = 768,
    pilot_samples: int = 64,
    pilot_bounce_samples: int = 64,
    threads: int | None = None,
) -> Plan:
    """Choose lmax, and per object mode, samples and bounces.

    The error budget: the lit result's truncation error (lmax) and its Monte Carlo noise
    (samples) add in quadrature to at most ``target``; each gets ``target / sqrt(2)`` unless one
    needs less. Both are measured on the pilot: two independent shadowed pilots of
    ``pilot_samples`` and twice that many rays at the highest order of ``lmax_range``.

    - lmax: the smallest order whose truncation of the pilot's lit result differs from the
      highest order's by at most the budget (the largest over objects);
    - samples: the noise at ``pilot_samples`` rays is the pilots' difference divided by
      sqrt(1.5) (independent estimates with variance ~ 1/n); the count that brings it under the
      rest of the budget, assuming noise ~ n^-1/2, rounded up to a multiple of
      :data:`SAMPLE_STEP`.

    Parameters
    ----------
    points, normals : (P, 3) array_like
        Every vertex of the scene (world space), as traced.
    triangles : (T, 3) array_like of int
    albedo : (T, 3) array_like
        Per-triangle diffuse albedo (for the bounce pilot).
    ranges : dict
        ``name -> (lo, hi)`` vertex range of each object in ``points``.
    names : iterable of str
        The objects to decide for.
    coeffs : (n, 3) array_like
        The scene's lighting in SH (linear radiance), at least to the highest order considered
        (truncated or zero-padded otherwise).
    occluded, intersect : callable
        The scene's occlusion and nearest-hit queries (see :mod:`prt_addon.transfer`).
    lmax : int, optional
        A fixed order (None chooses it in ``lmax_range``).
    target : float
        Relative error target (RMS of the lit result), e.g. 0.02.
    bounce_threshold : float, optional
        Share of the irradiance a bounce must add to be baked; default ``target / 2``.
    mode : {'AUTO', 'UNSHADOWED', 'SHADOWED', 'INTERREFLECTED'}
        'AUTO' chooses the mode too; otherwise only what is left to choose is chosen.
    samples : int, optional
        Fixed rays per vertex; None chooses them.
    min_samples, max_samples : int
        Range of the chosen sample count.
    pilot_vertices : int
        Vertices per object in the pilot (evenly spread over its vertex order).
    pilot_samples, pilot_bounce_samples : int
        Rays per vertex of the shadowed pilots and of the interreflection pilot.
    threads : int, optional

    Returns
    -------
    Plan
    """
    if not 0.0 < target < 1.0:
        raise ValueError(f"the error target must be between 0 and 1, got {target!r}")
    threshold = 0.5 * target if bounce_threshold is None else float(bounce_threshold)
    p = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    top = int(lmax) if lmax is not None else int(lmax_range[1])
    lightings = _lightings(coeffs, top)
    offset = transfer.default_offset(p)
    share = target / math.sqrt(2.0)

    def shadowed(idx, n, seed):
        return transfer.transfer_vectors(
            p[idx], nrm[idx], top, samples=n, occluded=occluded, offset=offset, seed=seed, threads=threads
        )

    pilots = {}  # name -> (subset, lit pilot A, lit pilot B (2x rays), best transfer estimate)
    for name in names:
        lo, hi = ranges[name]
        idx = _subset(lo, hi, pilot_vertices)
        if mode == "UNSHADOWED":
            t = transfer.unshadowed_exact(nrm[idx], top)
            pilots[name] = (idx, None, None, t)
            continue
        ta = shadowed(idx, pilot_samples, seed=11)
        tb = shadowed(idx, 2 * pilot_samples, seed=12)
        best = (ta.astype(np.float64) + 2.0 * tb) / 3.0  # the 3n rays together
        pilots[name] = (idx, _lit(ta, lightings), _lit(tb, lightings), best)

    # lmax: truncation error of each object's lit pilot against the highest order.
    truncation: dict[str, list[float]] = {}
    truncated: dict[str, list[np.ndarray]] = {}  # lit pilot at each order
    for name, (_, _, _, best) in pilots.items():
        truncated[name] = [
            _lit(best[:, : sh.n_coeffs(order)], lightings[:, : sh.n_coeffs(order)])
            for order in range(top + 1)
        ]
        full = truncated[name][top]
        truncation[name] = [relative_rms(lit - full, full) for lit in truncated[name]]
    if lmax is not None:
        chosen_lmax = int(lmax)
        lmax_reason = "set by the user"
    else:
        low = int(lmax_range[0])
        per_object = {
            name: next((o for o in range(low, top + 1) if errors[o] <= share), top)
            for name, errors in truncation.items()
        }
        chosen_lmax = max(per_object.values())
        worst = max(per_object, key=lambda name: truncation[name][chosen_lmax])
        lmax_reason = (
            f"lmax {chosen_lmax}: truncating the lit transfer there changes it by at most"
            f" {100 * truncation[worst][chosen_lmax]:.2f}% ({worst}) against lmax {top}, within"
            f" {100 * share:.2f}% (the target over sqrt 2)"
        )
        if chosen_lmax == top and truncation[worst][top - 1] > share:
            lmax_reason += f"; lmax {top} is the highest considered"
    k = sh.n_coeffs(chosen_lmax)
    lit_k = lightings[:, :k]

    shadow_effect: dict[str, float] = {}
    noise: dict[str, float] = {}
    for name, (idx, lit_a, lit_b, _) in pilots.items():
        if lit_a is None:
            continue
        a = truncated[name][chosen_lmax]
        unshadowed = _lit(transfer.unshadowed_exact(nrm[idx], chosen_lmax), lit_k)
        shadow_effect[name] = relative_rms(a - unshadowed, unshadowed)
        noise[name] = relative_rms(lit_b - lit_a, lit_b) / math.sqrt(1.5)

    # One interreflection pilot for the whole scene, when any object may need bounces.
    bounce_share: dict[str, float] = {}
    candidates = [name for name in names if mode == "AUTO" and shadow_effect.get(name, 0.0) >= 0.25 * target]
    if candidates:
        terms: list = []
        # Diffuse bounce light is smooth: its share is judged at a low order (cheaper pilot).
        bounce_lmax = min(chosen_lmax, BOUNCE_PILOT_LMAX)
        kb = sh.n_coeffs(bounce_lmax)
        transfer.interreflected_transfer(
            p,
            nrm,
            triangles,
            albedo,
            bounce_lmax,
            intersect=intersect,
            samples=pilot_bounce_samples,
            bounces=1,
            offset=offset,
            n_sets=4,
            threads=threads,
            bounce_terms=terms,
        )
        for name in candidates:
            idx = pilots[name][0]
            direct = _lit(terms[0][idx], lightings[:, :kb])
            first = _lit(terms[1][idx], lightings[:, :kb]) if len(terms) > 1 else np.zeros_like(direct)
            bounce_share[name] = relative_rms(first, direct)

    choices: dict[str, Choice] = {}
    for name in names:
        reasons: dict[str, str] = {}
        measures: dict[str, float] = {"truncation_error": truncation[name][chosen_lmax]}
        effect = shadow_effect.get(name)
        if effect is not None:
            measures["shadow_effect"] = effect
        chosen = mode
        if mode == "AUTO":
            if effect < 0.25 * target:
                chosen = "UNSHADOWED"
                reasons["mode"] = (
                    f"shadowing changes its lighting by {100 * effect:.2f}% (under {100 * 0.25 * target:.2f}%,"
                    " a quarter of the target): convex with nothing near it, so the closed form suffices"
                )
            else:
                bounce = bounce_share[name]
                measures["bounce_share"] = bounce
                if bounce > threshold:
                    chosen = "INTERREFLECTED"
                    reasons["mode"] = (
                        f"shadowing changes its lighting by {100 * effect:.1f}% and the first bounce adds"
                        f" {100 * bounce:.1f}% (over {100 * threshold:.1f}%)"
                    )
                else:
                    chosen = "SHADOWED"
                    reasons["mode"] = (
                        f"shadowing changes its lighting by {100 * effect:.1f}%; the first bounce adds only"
                        f" {100 * bounce:.2f}% (under {100 * threshold:.1f}%)"
                    )
        else:
            reasons["mode"] = "set by the user"
        if chosen == "UNSHADOWED":
            n = 0
            reasons["samples"] = "none: the closed form casts no rays"
        elif samples is not None:
            n = int(samples)
            reasons["samples"] = "set by the user"
        else:
            budget = math.sqrt(max(target**2 - truncation[name][chosen_lmax] ** 2, share**2 / 2.0))
            measured = noise[name]
            measures["noise_at_pilot"] = measured
            needed = pilot_samples * (measured / budget) ** 2
            step = SAMPLE_STEP
            n = int(min(max_samples, max(min_samples, step * math.ceil(needed / step))))
            expected = measured * math.sqrt(pilot_samples / n)
            measures["expected_noise"] = expected
            reasons["samples"] = (
                f"noise {100 * measured:.2f}% at {pilot_samples} rays (two independent pilots);"
                f" {n} rays bring it to about {100 * expected:.2f}%"
                + (
                    f", within the {100 * budget:.2f}% left of the target"
                    if expected <= budget * 1.001
                    else ", the most allowed"
                )
            )
        bounces = None if chosen == "INTERREFLECTED" else 0
        if chosen == "INTERREFLECTED":
            reasons["bounces"] = f"added while a bounce adds more than {100 * threshold:.1f}% of the light"
        else:
            reasons["bounces"] = "none"
        choices[name] = Choice(chosen, n, bounces, reasons, measures)
    return Plan(chosen_lmax, lmax_reason, choices)


def coarse_bounce_sources(points, triangles, ranges: dict, receivers, *, ratio: float = 8.0) -> list[dict]:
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
    a, b, c = p[tris[:, 0]], p[tris[:, 1]], p[tris[:, 2]]
    longest = np.max(
        [np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1)], axis=0
    )
    tri_lo = np.minimum(np.minimum(a, b), c)
    tri_hi = np.maximum(np.maximum(a, b), c)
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
        box_lo, box_hi = p[lo:hi].min(axis=0), p[lo:hi].max(axis=0)
        reach = float(np.linalg.norm(box_hi - box_lo))
        own_edge = float(np.median(longest[mine]))
        near = np.all((tri_hi >= box_lo - reach) & (tri_lo <= box_hi + reach), axis=1)  # boxes overlap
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
    pilot_vertices: int = 768,
    threads: int | None = None,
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
    for key, (points, normals, triangles, albedo), intersect in (
        ("coarse", coarse, coarse_intersect),
        ("fine", fine, fine_intersect),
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
