"""Reflections of the World per pixel: the prefiltered environment (:mod:`prt_addon.prefilter`)
looked up along the reflection vector, shadowed by the vertex's visibility in that direction.
``R`` below is that vector turned toward the normal to the lobe's mean direction
(:func:`lookup_reflect`; at grazing views the GGX lobe's peak is off the mirror direction).

A material's lookups are at its own roughness ``r``; the SH lobe of its row is at
``f = max(r, brdf.min_roughness(glossy lmax))``, the sharpest the band limit holds.

- **The lookup alone** (``alone``: ``r`` below ``SHARP_ROUGHNESS`` or below ``f``: a mirror,
  chrome, a visor, brushed metal): per vertex and per pixel the specular radiance toward the
  eye is

      E_r(mu_o) v(R) PF(R, r)  +  s lobe_f . (T_b L),   s = (1 - v_d(r)) / (1 - v_d(f))

  with ``T_b`` the transfer matrix of what blocked directions bring alone (the occluders'
  reflected light, per colour channel where it is coloured), relit through the lobe at ``f``:
  the scene in a sharp reflection is blurred to what SH holds, the World is not. ``s``
  (:func:`blocked_scale`; 1 where ``r = f``) is the blocked share of the lobe at ``r`` over that
  of the lobe at ``f`` (``v_d``: the taps' share of directions, unweighted): the wider lobe
  gathers the occluders' light over more of their extent than the sharp one is shadowed by, and
  the two parts must cover the sharp lobe once. Per pixel (the
  shader) the first term is ``E_r(mu_p) v_d PF(R_p, r) - [(v_d - v(R)) E_r(mu_o) PF(R, r)]``,
  the bracket the vertices' interpolated and ``v_d`` the taps unweighted (the share of the
  lobe's directions): at a vertex the share of its light, the detail a pixel's own reflection
  adds shadowed by the geometry alone (the light-weighted share belongs to the vertex's ``R``).
- **The lookup over the SH lobe** (rougher): per vertex the SH path ``lobe_f . (T L)`` (``T``:
  all the vertex's light); per pixel the lookup adds the World finer than the vertices: at the
  pixel's reflection vector ``R_p``, ``v_d [E_r(mu_p) PF(R_p, r)] - [v_d E_r(mu_o) PF(R, r)]``,
  the second bracket the vertices' own lookups interpolated (zero at a vertex).

``E_r``: the lobe's directional albedo at ``r`` (Fresnel and compensation included); ``PF``: the
environment prefiltered by GGX at that roughness, looked up at ``R`` turned with the HDRI (the
split sum; Green et al. 2006 evaluate view-dependent transfer as such lookups); ``v(R)``: the
share of the lobe's light that reaches the vertex, from its visibility bits on a
``6 x grid x grid`` cube grid (:mod:`..allfreq.visibility`, one ray a texel): the bits at
:data:`RINGS` rings of :data:`RING` taps about ``R`` (each ring at the angle that splits the GGX
lobe's weight in equal parts, at least half a texel), each bilinear between the texel centres
about it (within its face), averaged over the taps above the vertex's horizon weighted by the
World's luminance there (prefiltered at :data:`WEIGHT_SHARE` of the roughness). Where the
lobe's bright part is the blocked part (a sky seen past an ear) the share of its light is what
shadows the reflection, not the share of its directions.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from ... import prefilter
from ... import principled as brdf
from ...bases import cube
from ..allfreq import visibility

__all__ = [
    "GRID",
    "ROUGH_GRID",
    "RINGS",
    "RING",
    "WEIGHT_SHARE",
    "LIGHTING_ROWS",
    "tap_directions",
    "weight_roughness",
    "lobe_visibility",
    "blocked_scale",
    "blocked_scales",
    "lookup_reflect",
    "BLOCKED_SCALE_MAX",
    "trace",
    "specular",
    "reflections",
    "gpu_defines",
    "gpu_lighting",
]

#: Face size of the visibility grid where any material draws the World by the lookup alone (6 x
#: 32 x 32 bits, 192 words): at 16 a box's edge seen in a roughness-0.15 reflection is 10% off the
#: brute force, at 32 3%.
GRID = 32
#: The grid where no material does (48 words): its bits only shadow what the lookups add finer
#: than the vertices.
ROUGH_GRID = 16
#: Rings of taps about the reflection vector the visibility is averaged over: ring ``i`` at the
#: angle holding ``(i + 1/2) / RINGS`` of the GGX lobe's weight (the normal and view along ``R``,
#: as the prefiltering's lobe).
RINGS = 4
#: Taps a ring (odd rings turned by half a step).
RING = 6
#: The taps are weighted by the World prefiltered at the level nearest this share of the
#: material's roughness (at least the first blurred level). Measured on gold Suzanne at roughness
#: 0.4 against Cycles (glossy_cycles.md; shares 0.3 to 0.7 within 0.2% of each other), relative
#: RMSE per camera, the seven unweighted taps of before to these: forest 10.5 / 13.7% to
#: 8.2 / 11.6%, sunset 11.9 / 15.1% to 7.6 / 9.3%, city 10.0 / 11.3% to 9.6 / 11.0%.
WEIGHT_SHARE = 0.4
#: Rec. 709 luminance of linear RGB: what the taps' weights read of the World.
LUMINANCE = brdf.LUMINANCE
#: Lighting rows a bake with sharp materials adds on the GPU (:func:`gpu_lighting`).
LIGHTING_ROWS = 4 + len(prefilter.ROUGHNESS_LEVELS)


def tap_directions(reflect, roughness, n: int = GRID) -> np.ndarray:
    """``(V, RINGS * RING, 3)`` unit directions about each ``reflect`` ``(V, 3)``: ring ``i`` at
    the angle ``2 atan(alpha sqrt(q / (1 - q)))``, ``q = (i + 1/2) / RINGS`` (the GGX half
    vector's ``tan^2`` has the distribution ``t / (alpha^2 + t)``; the reflection turns twice as
    far), at least half a texel of the grid (``pi / (4 n)``); azimuths from a frame fixed by the
    direction alone."""
    r = np.asarray(reflect, dtype=np.float64)
    r = r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-30)
    helper = np.where(np.abs(r[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(helper, r)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)
    b = np.cross(r, t)
    alpha = brdf.alpha(np.broadcast_to(np.asarray(roughness, dtype=np.float64), (len(r),)))
    q = (np.arange(RINGS) + 0.5) / RINGS
    radius = np.maximum(2.0 * np.arctan(alpha[:, None] * np.sqrt(q / (1.0 - q))), math.pi / (4.0 * n))
    angle = 2.0 * math.pi * (np.arange(RING)[None, :] + 0.5 * (np.arange(RINGS)[:, None] % 2)) / RING
    rad = radius[:, :, None, None]  # (V, RINGS, 1, 1)
    ring = np.cos(rad) * r[:, None, None, :] + np.sin(rad) * (
        np.cos(angle)[None, :, :, None] * t[:, None, None, :]
        + np.sin(angle)[None, :, :, None] * b[:, None, None, :]
    )
    return ring.reshape(len(r), RINGS * RING, 3)


def weight_roughness(roughness) -> np.ndarray:
    """The roughness of the prefiltered level the taps are weighted by: the level nearest
    :data:`WEIGHT_SHARE` of ``roughness`` among the blurred ones (:data:`prefilter.ROUGHNESS_LEVELS`
    from the second), exactly a level's so that a lookup reads that level alone."""
    grid = np.asarray(prefilter.ROUGHNESS_LEVELS[1:], dtype=np.float64)
    want = WEIGHT_SHARE * np.asarray(roughness, dtype=np.float64)
    return grid[np.argmin(np.abs(want[..., None] - grid), axis=-1)]


def _bits_at(words, n: int, directions) -> np.ndarray:
    """Each vertex's bits ``words`` ``(V, W)`` at ``directions`` ``(V, K, 3)``, bilinear between
    the four texel centres about each (clamped to its face): ``(V, K)`` float64 in [0, 1]."""
    face, _, _, x, y = cube.direction_to_texel(directions, n)
    gx, gy = np.clip(x - 0.5, 0.0, n - 1.0), np.clip(y - 0.5, 0.0, n - 1.0)
    j0 = np.minimum(np.floor(gx).astype(np.int64), n - 2)
    i0 = np.minimum(np.floor(gy).astype(np.int64), n - 2)
    tx, ty = gx - j0, gy - i0
    out = np.zeros(directions.shape[:2])
    for di, dj, w in (
        (0, 0, (1 - tx) * (1 - ty)),
        (0, 1, tx * (1 - ty)),
        (1, 0, (1 - tx) * ty),
        (1, 1, tx * ty),
    ):
        flat = (face * n + i0 + di) * n + j0 + dj  # (V, K)
        picked = np.take_along_axis(words, flat >> 5, axis=1)
        out += w * ((picked >> (flat & 31).astype(np.uint32)) & np.uint32(1))
    return out


def lobe_visibility(words, n: int, reflect, roughness, normals=None, lookup=None) -> np.ndarray:
    """``v(R)`` ``(V,)`` float64 in [0, 1]: each vertex's bits ``words`` ``(V, W)`` (a ``6 x n x
    n`` grid) averaged over :func:`tap_directions` about ``reflect`` ``(V, 3)`` at ``roughness``
    ``(V,)``; with ``normals`` ``(V, 3)`` over the taps above the vertex's horizon only (the
    lobe's albedo ``E`` already leaves out what falls below it; none above: the bits at ``R``);
    with ``lookup(directions (N, 3), roughness (N,)) -> (N, 3)`` (the prefiltered World) each tap
    weighted by the World's luminance there at :func:`weight_roughness` (a black World around
    the lobe: equal weights)."""
    reflect = np.asarray(reflect, dtype=np.float64)
    roughness = np.broadcast_to(np.asarray(roughness, dtype=np.float64), (len(reflect),))
    words = np.asarray(words, dtype=np.uint32)
    taps = tap_directions(reflect, roughness, n)
    bits = _bits_at(words, n, taps)
    weight = np.ones(bits.shape)
    if normals is not None:
        weight *= np.einsum("vkj,vj->vk", taps, np.asarray(normals, dtype=np.float64)) > 0.0
    if lookup is not None:
        shape = taps.shape
        level = np.repeat(weight_roughness(roughness), shape[1])
        light = np.asarray(lookup(taps.reshape(-1, 3), level), dtype=np.float64).reshape(shape) @ LUMINANCE
        lit = weight * np.maximum(light, 0.0)
        weight = np.where(lit.sum(axis=1, keepdims=True) > 0.0, lit, weight)
    total = weight.sum(axis=1)
    out = (weight * bits).sum(axis=1) / np.maximum(total, 1e-300)
    none = total <= 0.0
    if none.any():
        out[none] = _bits_at(words[none], n, reflect[none][:, None, :])[:, 0]
    return out


#: At most this scale of the blocked part (:func:`blocked_scale`): where the wide lobe is barely
#: blocked and the sharp one is, the wide lobe's blocked light is too little to stretch further.
#: Measured on gold Suzanne at roughness 0.2 and 0.05 under forest.exr, caps 2, 4 and 8 gave the
#: same figures against Cycles (glossy_cycles' scene).
BLOCKED_SCALE_MAX = 4.0


def blocked_scale(words, n: int, reflect, own, lobe, normals, lobe_reflect=None) -> np.ndarray:
    """``s`` ``(V,)`` float64: ``(1 - v_d(own)) / max(1 - v_d(lobe), 1e-3)``, at most
    :data:`BLOCKED_SCALE_MAX`, with ``v_d`` :func:`lobe_visibility` unweighted over the taps
    above ``normals``' horizon about ``reflect`` ``(V, 3)`` (the lookup's direction at ``own``)
    and ``lobe_reflect`` (at ``lobe``; ``reflect`` when not given); 1 where ``own >= lobe`` (the
    SH lobe is the material's own) or ``own < 0`` (no lookup). ``own``, ``lobe``: ``(V,)`` the
    lookup's roughness and the SH lobe's (the clamped row's)."""
    reflect = np.asarray(reflect, dtype=np.float64)
    lobe_reflect = reflect if lobe_reflect is None else np.asarray(lobe_reflect, dtype=np.float64)
    own = np.broadcast_to(np.asarray(own, dtype=np.float64), (len(reflect),))
    lobe = np.broadcast_to(np.asarray(lobe, dtype=np.float64), (len(reflect),))
    out = np.ones(len(reflect))
    sel = np.flatnonzero((own >= 0.0) & (own < lobe - 1e-6))
    if not len(sel):
        return out
    words = np.asarray(words, dtype=np.uint32)[sel]
    normals = np.asarray(normals, dtype=np.float64)[sel]
    sharp_open = lobe_visibility(words, n, reflect[sel], own[sel], normals)
    wide_open = lobe_visibility(words, n, lobe_reflect[sel], lobe[sel], normals)
    out[sel] = np.minimum((1.0 - sharp_open) / np.maximum(1.0 - wide_open, 1e-3), BLOCKED_SCALE_MAX)
    return out


def blocked_scales(values, terms, normals) -> np.ndarray:
    """:func:`blocked_scale` of a glossy bake's vertices (``values``:
    :class:`.glossy_cpca.GlossyValues`) whose World is the lookup alone and that face the view
    (``terms``: :func:`.matrices.view_terms`'s), 1 elsewhere, each lobe's taps about its
    :func:`lookup_reflect`: ``(V,)`` float64."""
    if values.words is None:
        return np.ones(len(values))
    own = values.sharp[values.material].astype(np.float64)
    own[~(values.alone[values.material] & (terms["mu"] > 0.0))] = -1.0  # no scale: as no lookup
    rows = values.materials[values.material].astype(np.float64)
    lobe = rows[:, 4].copy()
    out = np.ones(len(values))
    sel = np.flatnonzero((own >= 0.0) & (own < lobe - 1e-6))
    if not len(sel):
        return out
    normals = np.asarray(normals, dtype=np.float64)[sel]
    reflect, mu = terms["reflect"][sel], terms["mu"][sel]
    out[sel] = blocked_scale(
        values.words[sel], values.grid, lookup_reflect(rows[sel], own[sel], mu, reflect, normals),
        own[sel], lobe[sel], normals, lookup_reflect(rows[sel], lobe[sel], mu, reflect, normals),
    )  # fmt: skip
    return out


def lookup_reflect(rows, roughness, mu, reflect, normals) -> np.ndarray:
    """Where the lookups of material rows ``rows`` ``(V, 10)`` at ``roughness`` ``(V,)`` read
    and their taps centre, ``(V, 3)``: the reflection vectors ``reflect`` ``(V, 3)`` turned
    toward ``normals`` by the lobe's :meth:`~principled.LobeTable.turn_at` the view cosines
    ``mu`` ``(V,)`` (to its mean direction, :attr:`~principled.LobeTable.lookup_angle`;
    :func:`principled.lookup_direction`)."""
    rows = np.array(rows, dtype=np.float64).reshape(-1, 10)
    rows[:, 4] = roughness
    mu = np.asarray(mu, dtype=np.float64).reshape(-1)
    turn = np.zeros(len(rows))
    unique, inverse = np.unique(np.round(rows, 6), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    for k, row in enumerate(unique):
        pick = inverse == k
        turn[pick] = brdf.row_lobe_table(tuple(float(x) for x in row), 0).turn_at(mu[pick])
    return brdf.lookup_direction(normals, reflect, turn)


def trace(points, normals, occluded, *, n: int = GRID, offset=None, progress=None, threads=None):
    """Visibility bits of the vertices on the ``6 x n x n`` grid, one ray a texel above the
    horizon: ``(words (V, W) uint32, rays)``."""
    words, _, rays = visibility.cube_visibility(
        points, normals, n=n, lmax=0, occluded=occluded, offset=offset, progress=progress, threads=threads
    )
    return words, rays


def specular(words, n: int, rows, own, reflect, mu, lookup, normals=None) -> np.ndarray:
    """``E_r(mu_o) v(R) PF(R, r)`` ``(V, 3)`` float64 for vertices of material rows ``rows``
    ``(V, 10)`` and lookup roughness ``own`` ``(V,)`` (``r``), reflection vectors ``reflect``
    ``(V, 3)`` (world; turned to the lobe's mean direction, :func:`lookup_reflect`, where
    ``normals`` are given), view cosines ``mu`` ``(V,)``; ``lookup(directions, roughness)`` gives
    ``PF`` (turned with the HDRI), and the World that weighs :func:`lobe_visibility`'s taps.
    Vertices facing away (``mu <= 0``) or without a lookup (``own < 0``) get 0."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 10)
    own = np.asarray(own, dtype=np.float64).reshape(-1)
    out = np.zeros((len(rows), 3))
    sel = np.flatnonzero((np.asarray(mu) > 0.0) & (own >= 0.0))
    if not len(sel):
        return out
    sharp_rows = rows[sel].copy()
    sharp_rows[:, 4] = own[sel]
    mu_s = np.asarray(mu, dtype=np.float64)[sel]
    albedo = np.zeros((len(sel), 3))
    turn = np.zeros(len(sel))
    unique, inverse = np.unique(np.round(sharp_rows, 6), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    for k, row in enumerate(unique):
        pick = inverse == k
        key = tuple(float(x) for x in row)
        albedo[pick] = directional_albedo(key, mu_s[pick])
        turn[pick] = brdf.row_lobe_table(key, 0).turn_at(mu_s[pick])
    r = np.asarray(reflect, dtype=np.float64)[sel]
    if normals is not None:  # the lobe's mean direction, off the mirror one at grazing views
        r = brdf.lookup_direction(np.asarray(normals, dtype=np.float64)[sel], r, turn)
    v = lobe_visibility(
        words[sel], n, r, own[sel], None if normals is None else np.asarray(normals)[sel], lookup
    )
    out[sel] = v[:, None] * albedo * lookup(r, own[sel])
    return out


def directional_albedo(row: tuple, mu) -> np.ndarray:
    """``E(mu_o)`` ``(N, 3)`` of a material row at its own roughness (:class:`brdf.LobeTable`'s
    albedo, which does not depend on the band limit)."""
    table = albedo_table(row)
    m = np.clip(np.asarray(mu, dtype=np.float64), brdf.MU_GRID[0], 1.0)
    return np.stack([np.interp(m, brdf.MU_GRID, table[:, c]) for c in range(3)], axis=1)


def albedo_table(row: tuple) -> np.ndarray:
    """``E(mu_o)`` of a material row on :data:`prt_addon.principled.MU_GRID`, ``(M, 3)``
    (:func:`brdf.row_lobe_table`'s, cached there; what the shader's tables hold for a sharp
    material too)."""
    return brdf.row_lobe_table(tuple(float(x) for x in row), 0).albedo


def reflections(values, lighting, rotation, terms, normals) -> np.ndarray:
    """What a glossy bake's lookups add toward the view per vertex: :func:`specular` for the
    vertices whose material's World is the lookup alone, 0 elsewhere, ``(V, 3)`` float64
    (``values``: :class:`.glossy_cpca.GlossyValues`). ``lighting``: the glossy method's lighting
    (its ``prefiltered()`` levels and ``lookup_rotation``); ``terms``: :func:`.matrices.view_terms`'s."""
    out = np.zeros((len(values), 3))
    own = values.sharp[values.material].astype(np.float64)
    rows = values.materials[values.material].astype(np.float64)
    sel = np.flatnonzero((own >= 0.0) & values.alone[values.material])
    if not len(sel):
        return out  # every lookup adds only what is finer than the vertices: nothing per vertex
    turn = lighting.lookup_rotation(rotation)
    levels = lighting.prefiltered()

    def lookup(directions, roughness):
        return prefilter.lookup(levels, directions @ turn.T, roughness)

    normals = np.asarray(normals, dtype=np.float64)[sel]
    out[sel] = specular(
        values.words[sel], values.grid, rows[sel], own[sel], terms["reflect"][sel], terms["mu"][sel],
        lookup, normals,
    )  # fmt: skip
    return out


def gpu_defines(values, first_row: int) -> dict:
    """The shader's defines for sharp materials (``glossy.glsl``): the grid, the texels of a
    vertex's bits, the level count and the first of the :data:`LIGHTING_ROWS` rows."""
    from ..allfreq.cube_bits import bit_texels

    return {
        "GS_SHARP": "1",
        "GS_GRID": str(values.grid),
        "GS_BIT_TEXELS": str(bit_texels(values.words.shape[1])),
        "GS_LEVELS": str(len(prefilter.ROUGHNESS_LEVELS)),
        "GS_ROWS": str(int(first_row)),
        "GS_BLOCKED_MAX": repr(float(BLOCKED_SCALE_MAX)),
    }


def gpu_lighting(lighting, rotation, rows: np.ndarray) -> tuple[dict, tuple]:
    """Fill ``rows`` (:data:`LIGHTING_ROWS` of the lighting block, ``(k, 4)`` float32): the level
    count, the lookup rotation's rows, each level's texel offset, width, height and roughness;
    return the levels' texels (``{'prefiltered_tex': (N, 4)}``) and the key they stay uploaded
    under while only the rotation changes."""
    texels, info = lighting.prefiltered_texels()
    rows[0, 0] = len(info)
    rows[1:4, :3] = lighting.lookup_rotation(rotation)
    rows[4 : 4 + len(info)] = info
    token = lighting.cache.setdefault("token", next(_TOKENS))  # one per environment, never reused
    return {"prefiltered_tex": texels}, ("prefiltered", token, lighting.scale)


_TOKENS = itertools.count()
