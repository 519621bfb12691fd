"""Per-pixel shadows of the brightest lights: which lights get them, and the light-space frame
of their shadow maps.

Transfer lives at vertices; a sun's shadow on a coarse mesh lives at pixels. The lights that
carry a large share of an environment's energy (a sun) are drawn per pixel: their direct light,
``albedo / pi * E_m * max(0, n . d_m) * V(x, d_m)``, with ``V`` looked up in a shadow map
rendered from ``d_m`` each frame (Williams 1978, "Casting curved shadows on curved surfaces"),
compared against the plane of the receiver's triangle at each texel (receiver-plane depth bias:
no acne under a grazing sun; about a texel of light at contacts), four texels filtered bilinearly per
tap (percentage-closer filtering, Reeves, Salesin and Cook 1987), and the light's soft edge from
its angular size (``BrightLights.spread``) as the filter over the disc the light subtends behind
the blockers found around the receiver (Fernando 2005, percentage-closer soft shadows).
Everything else (the other lights, the residual sky, every bounce, the
lights' bounced light included) stays in the baked transfer. The per-vertex paths
(``api.relight``, the read-back, the exports) keep every light in the transfer, where a coarse
mesh holds its shadow only as finely as its vertices. One map covers every caster's bounds, so
its texel grows with the scene (a 100 m ground: about 5 cm).

Conventions: world space, Z up; a light's direction points from the surface towards the light;
energies are linear RGB radiance times solid angle; matrices are ``(4, 4)`` float64 row-major
(``mathutils`` order), acting on column vectors ``(x, y, z, 1)``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "MAX_MAPS",
    "MIN_SHARE",
    "MERGE_ANGLE",
    "SIZE",
    "pixel_lights",
    "light_basis",
    "light_matrices",
    "lookup",
    "texel_sizes",
    "disc_tangent",
    "disc_directions",
    "traced_irradiance",
    "TRACED_RAYS",
]

#: Lights drawn with a shadow map at most (each a map and a sampler).
MAX_MAPS = 4
#: A light gets a shadow map when its luminance is at least this share of the whole
#: environment's (the sunrise HDRI's sun: two texels of 25% and 31%; city's: two of 14% and 8%).
MIN_SHARE = 0.05
#: Lights this close (radians) to a brighter one are drawn with its map, as one light: a sun
#: whose disc falls across two or more cube texels (1.4 degrees at 6 x 64 x 64) is one sun.
MERGE_ANGLE = math.radians(4.0)
#: Shadow map side in texels.
SIZE = 2048
#: Rays a point traces over each light's disc where its direct light is traced instead of drawn
#: (Lighting to Image): the soft edge in 17 levels.
TRACED_RAYS = 16

_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def pixel_lights(
    directions,
    energy,
    spread,
    share: float,
    *,
    limit: int = MAX_MAPS,
    min_share: float = MIN_SHARE,
    merge: float = MERGE_ANGLE,
):
    """The lights drawn per pixel, as groups: lights within ``merge`` radians of a brighter
    one's direction join its group (a sun split across cube texels is one sun: one map), and at
    most ``limit`` groups, the brightest first, each with at least ``min_share`` of the
    environment's luminance, are drawn.

    Parameters
    ----------
    directions, energy : (M, 3) array_like
        The lights (:class:`prt_addon.bases.cube.BrightLights`), towards them; radiance times
        solid angle.
    spread : (M,) array_like or None
        Their angular sizes (RMS radians; None: points).
    share : float
        The lights' share of the environment's luminance (``BrightLights.share``), which gives
        the environment's total.

    Returns
    -------
    members : (M,) ndarray of bool
        The lights drawn per pixel (the vertex stage leaves them out).
    groups : tuple of ndarrays
        ``(directions (G, 3), energies (G, 3), spreads (G,))``: each group as one light, its
        luminance-weighted mean direction, summed energy and RMS angle about that direction
        (its members' own spreads and their offsets), brightest first.
    """
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    e = np.asarray(energy, dtype=np.float64).reshape(-1, 3)
    rms = np.zeros(len(e)) if spread is None else np.asarray(spread, dtype=np.float64).reshape(-1)
    lum = e @ _LUMINANCE
    members = np.zeros(len(e), dtype=bool)
    none = (members, (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)))
    total_lights = float(lum.sum())
    if len(lum) == 0 or not (share > 0.0) or not np.isfinite(total_lights) or total_lights <= 0.0:
        return none
    total = total_lights / float(share)
    group = np.full(len(e), -1)
    seeds = []
    for i in np.argsort(-lum, kind="stable"):
        if group[i] < 0:
            group[(group < 0) & (d @ d[i] >= math.cos(merge))] = len(seeds)
            seeds.append(i)
    found = []
    for g in range(len(seeds)):
        inside = np.flatnonzero(group == g)
        weight = lum[inside] / max(float(lum[inside].sum()), 1e-300)
        mean = (weight[:, None] * d[inside]).sum(axis=0)
        mean /= np.linalg.norm(mean)
        angle = np.arccos(np.clip(d[inside] @ mean, -1.0, 1.0))
        found.append((float(lum[inside].sum()), inside, mean, e[inside].sum(axis=0),
                      math.sqrt(float(weight @ (rms[inside] ** 2 + angle**2)))))  # fmt: skip
    kept = [f for f in found if f[0] >= float(min_share) * total][: max(0, int(limit))]
    if not kept:
        return none
    for f in kept:
        members[f[1]] = True
    return members, (
        np.array([f[2] for f in kept]),
        np.array([f[3] for f in kept]),
        np.array([f[4] for f in kept]),
    )


def light_basis(direction) -> np.ndarray:
    """``(3, 3)`` rows ``u, v, d``: a right-handed orthonormal frame whose third axis is the
    (normalised) light direction ``d``; ValueError for a zero or non-finite direction."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(d))
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"a light direction must be a finite non-zero vector, got {direction!r}")
    d = d / norm
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(helper, d)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(d, u), d])


def light_matrices(direction, corners, *, size: int = SIZE) -> tuple[np.ndarray, np.ndarray, float]:
    """The orthographic shadow map of a light over the casters' bounds.

    Parameters
    ----------
    direction : (3,) array_like
        Towards the light.
    corners : (K, 3) array_like
        Points the map must cover (the world-space corners of the casters' bounding boxes).
    size : int
        The map's side in texels (for the texel size returned).

    Returns
    -------
    clip : (4, 4) ndarray
        World to clip space for drawing the map: x, y over the bounds' extent across the light,
        z = 2 depth - 1 with depth 0 nearest the light.
    lookup : (4, 4) ndarray
        World to ``(s, t, depth, 1)``: the map's texture coordinates in [0, 1] and the depth the
        map stores.
    texel : float
        The world size of a texel (the larger of its two sides).
    """
    basis = light_basis(direction)
    pts = np.asarray(corners, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0 or not np.isfinite(pts).all():
        raise ValueError("a shadow map needs finite caster bounds")
    local = pts @ basis.T  # (K, 3): u, v, d
    lo, hi = local.min(axis=0), local.max(axis=0)
    span = np.maximum(hi - lo, 1e-6 * max(1.0, float(np.abs(local).max())))
    pad = 0.5 * span[:2] / max(1, int(size) - 2)  # half a texel beyond the bounds each side
    lo[:2] -= pad
    hi[:2] += pad
    span = np.maximum(hi - lo, span)
    lo[2] -= 0.01 * span[2] + 1e-6  # depths strictly inside (0, 1)
    span[2] *= 1.02
    span[2] += 2e-6
    lookup = np.eye(4)
    lookup[0, :3], lookup[0, 3] = basis[0] / span[0], -lo[0] / span[0]
    lookup[1, :3], lookup[1, 3] = basis[1] / span[1], -lo[1] / span[1]
    far = lo[2] + span[2]  # depth 0 at the side nearest the light (largest d)
    lookup[2, :3], lookup[2, 3] = -basis[2] / span[2], far / span[2]
    to_clip = np.array([[2.0, 0, 0, -1.0], [0, 2.0, 0, -1.0], [0, 0, 2.0, -1.0], [0, 0, 0, 1.0]])
    return to_clip @ lookup, lookup, float(max(span[0], span[1]) / int(size))


def texel_sizes(matrix, size: int = SIZE) -> tuple[float, float]:
    """The world size of a texel along the map's two axes under a ``lookup`` matrix
    (:func:`light_matrices`): the bounds' two spans over ``size``. They differ where the casters'
    bounds are long one way across the light (a ground under a low sun: 20 m one way, 3 m the
    other), and the soft edge's filter is a disc in the world, so it spans a different number of
    texels along each."""
    m = np.asarray(matrix, dtype=np.float64)
    return tuple(float(1.0 / np.linalg.norm(m[axis, :3]) / int(size)) for axis in (0, 1))


def lookup(matrix, points) -> np.ndarray:
    """``(N, 3)`` map coordinates ``(s, t, depth)`` of world points under a ``lookup`` matrix
    (:func:`light_matrices`); the reference the shader's lookup is tested against."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    m = np.asarray(matrix, dtype=np.float64)
    return p @ m[:3, :3].T + m[:3, 3]


def disc_tangent(spread: float) -> float:
    """``tan r`` of the disc of uniform radiance whose RMS angle from its centre is ``spread``
    (radians; ``r = sqrt 2 spread``): how far a light's soft shadow edge reaches per unit of
    distance between blocker and receiver. NaN or negative: 0 (a point light)."""
    r = math.sqrt(2.0) * float(spread) if np.isfinite(spread) and spread > 0 else 0.0
    return math.tan(min(r, 0.5))


def disc_directions(direction, spread: float, count: int = TRACED_RAYS) -> np.ndarray:
    """``(count, 3)`` unit directions spread evenly over the disc of angular radius ``sqrt 2
    spread`` about ``direction`` (a Vogel spiral, equal areas; one direction, the centre, for a
    point light or ``count`` 1)."""
    basis = light_basis(direction)
    r = math.sqrt(2.0) * float(spread) if np.isfinite(spread) and spread > 0 else 0.0
    if r == 0.0 or int(count) <= 1:
        return basis[2][None, :].copy()
    k = np.arange(int(count))
    radius = math.tan(min(r, 0.5)) * np.sqrt((k + 0.5) / int(count))
    angle = k * math.pi * (3.0 - math.sqrt(5.0))
    d = basis[2][None, :] + radius[:, None] * (
        np.cos(angle)[:, None] * basis[0][None, :] + np.sin(angle)[:, None] * basis[1][None, :]
    )
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def traced_irradiance(points, normals, lights, occluded, *, offset: float, rays: int = TRACED_RAYS):
    """The per-pixel lights' direct irradiance at points, by ray tracing instead of a map:
    ``sum_m E_m max(0, n . d_m) V_m`` with ``V_m`` the unblocked share of ``rays`` directions
    over light ``m``'s disc (:func:`disc_directions`).

    Parameters
    ----------
    points, normals : (N, 3) array_like
        World space; normals unit (a zero normal receives nothing).
    lights : tuple
        ``(directions (P, 3), energies (P, 3), spreads (P,))`` as ``GPULighting.pixel_lights``.
    occluded : callable
        ``occluded(origins, directions) -> (M,) bool`` (float32 arrays), e.g. Embree's.
    offset : float
        How far along its normal a ray starts (self-intersection).

    Returns
    -------
    (N, 3) ndarray of float64
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    directions, energies, spreads = (np.asarray(a, dtype=np.float64) for a in lights)
    out = np.zeros((len(p), 3))
    for d, energy, spread in zip(
        directions.reshape(-1, 3), energies.reshape(-1, 3), spreads.ravel(), strict=True
    ):
        d = d / np.linalg.norm(d)
        cosine = n @ d
        lit = np.flatnonzero(np.isfinite(cosine) & (cosine > 0.0) & np.isfinite(p).all(axis=1))
        if not len(lit):
            continue
        disc = disc_directions(d, spread, rays)
        starts = np.repeat(p[lit] + float(offset) * n[lit], len(disc), axis=0).astype(np.float32)
        towards = np.tile(disc, (len(lit), 1)).astype(np.float32)
        blocked = np.asarray(occluded(starts, towards), dtype=bool).reshape(len(lit), len(disc))
        seen = 1.0 - blocked.mean(axis=1)
        out[lit] += (seen * cosine[lit])[:, None] * energy[None, :]
    return out
