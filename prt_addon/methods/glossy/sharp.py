"""Reflections of the World per pixel: the prefiltered environment (:mod:`prt_addon.prefilter`)
looked up along the reflection vector, shadowed by the vertex's visibility in that direction.

A material's lookups are at its own roughness ``r``; the SH lobe of its row is at
``f = max(r, brdf.min_roughness(glossy lmax))``, the sharpest the band limit holds.

- **The lookup alone** (``alone``: ``r`` below ``SHARP_ROUGHNESS`` or below ``f``: a mirror,
  chrome, a visor, brushed metal): per vertex and per pixel the specular radiance toward the
  eye is

      E_r(mu_o) v(R) PF(R, r)  +  lobe_f . (T_b L)

  with ``T_b`` the transfer matrix of what blocked directions bring alone (the occluders'
  reflected light, per colour channel where it is coloured), relit through the lobe at ``f``:
  the scene in a sharp reflection is blurred to what SH holds, the World is not.
- **The lookup over the SH lobe** (rougher): per vertex the SH path ``lobe_f . (T L)`` (``T``:
  all the vertex's light); per pixel the lookup adds the World finer than the vertices: at the
  pixel's reflection vector ``R_p``, ``v(R) [E_r(mu_p) PF(R_p, r)] - [v(R) E_r(mu_o) PF(R, r)]``,
  the second bracket the vertices' own lookups interpolated (zero at a vertex).

``E_r``: the lobe's directional albedo at ``r`` (Fresnel and compensation included); ``PF``: the
environment prefiltered by GGX at that roughness, looked up at ``R`` turned with the HDRI (the
split sum; Green et al. 2006 evaluate view-dependent transfer as such lookups); ``v(R)``: the
share of the lobe's directions that reach the sky, from the vertex's visibility bits on a
``6 x grid x grid`` cube grid (:mod:`..allfreq.visibility`, one ray a texel): the mean of the
bits at ``R`` and at :data:`RING` directions around it above the vertex's horizon, at the lobe's
half-weight radius or half a texel, whichever is wider, each bilinear between the texel centres
about it (within its face).
"""

from __future__ import annotations

import functools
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
    "RING",
    "LIGHTING_ROWS",
    "tap_directions",
    "lobe_visibility",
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
#: Directions around the reflection vector the visibility is averaged over (besides itself).
RING = 6
#: Lighting rows a bake with sharp materials adds on the GPU (:func:`gpu_lighting`).
LIGHTING_ROWS = 4 + len(prefilter.ROUGHNESS_LEVELS)


def tap_directions(reflect, radius) -> np.ndarray:
    """``(V, RING + 1, 3)``: each unit ``reflect`` and :data:`RING` directions at angle ``radius``
    ``(V,)`` around it (azimuths from a frame fixed by the direction alone)."""
    r = np.asarray(reflect, dtype=np.float64)
    r = r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-30)
    helper = np.where(np.abs(r[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(helper, r)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)
    b = np.cross(r, t)
    angle = 2.0 * math.pi * np.arange(RING) / RING
    rad = np.asarray(radius, dtype=np.float64)[:, None, None]
    ring = np.cos(rad) * r[:, None, :] + np.sin(rad) * (
        np.cos(angle)[None, :, None] * t[:, None, :] + np.sin(angle)[None, :, None] * b[:, None, :]
    )
    return np.concatenate([r[:, None, :], ring], axis=1)


def tap_radius(roughness, n: int = GRID) -> np.ndarray:
    """The ring's angle: the lobe's half-weight radius, at least half a texel of the grid
    (``pi / (4 n)``, a face spanning 90 degrees)."""
    return np.maximum(prefilter.lobe_radius(roughness), math.pi / (4.0 * n))


def lobe_visibility(words, n: int, reflect, roughness, normals=None) -> np.ndarray:
    """``v(R)`` ``(V,)`` float64 in [0, 1]: the mean of each vertex's bits ``words`` ``(V, W)``
    (a ``6 x n x n`` grid) over :func:`tap_directions` about ``reflect`` ``(V, 3)``; with
    ``normals`` ``(V, 3)`` over the taps above the vertex's horizon only (the lobe's albedo
    ``E`` already leaves out what falls below it), ``R`` itself always counted."""
    taps = tap_directions(reflect, tap_radius(roughness, n))
    face, _, _, x, y = cube.direction_to_texel(taps, n)
    words = np.asarray(words, dtype=np.uint32)
    # bilinear between the four texel centres about each tap, clamped to its face
    gx, gy = np.clip(x - 0.5, 0.0, n - 1.0), np.clip(y - 0.5, 0.0, n - 1.0)
    j0, i0 = (
        np.minimum(np.floor(gx).astype(np.int64), n - 2),
        np.minimum(np.floor(gy).astype(np.int64), n - 2),
    )
    tx, ty = gx - j0, gy - i0
    out = np.zeros(taps.shape[:2])
    for di, dj, w in (
        (0, 0, (1 - tx) * (1 - ty)),
        (0, 1, tx * (1 - ty)),
        (1, 0, (1 - tx) * ty),
        (1, 1, tx * ty),
    ):
        flat = (face * n + i0 + di) * n + j0 + dj  # (V, K)
        picked = np.take_along_axis(words, flat >> 5, axis=1)
        out += w * ((picked >> (flat & 31).astype(np.uint32)) & np.uint32(1))
    if normals is None:
        return out.mean(axis=1)
    above = np.einsum("vkj,vj->vk", taps, np.asarray(normals, dtype=np.float64)) > 0.0
    above[:, 0] = True
    return (out * above).sum(axis=1) / above.sum(axis=1)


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
    ``(V, 3)`` (world), view cosines ``mu`` ``(V,)``; ``lookup(directions, roughness)`` gives
    ``PF`` (turned with the HDRI). Vertices facing away (``mu <= 0``) or without a lookup
    (``own < 0``) get 0."""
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
    unique, inverse = np.unique(np.round(sharp_rows, 6), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    for k, row in enumerate(unique):
        pick = inverse == k
        albedo[pick] = directional_albedo(tuple(float(x) for x in row), mu_s[pick])
    r = np.asarray(reflect, dtype=np.float64)[sel]
    v = lobe_visibility(words[sel], n, r, own[sel], None if normals is None else np.asarray(normals)[sel])
    out[sel] = v[:, None] * albedo * lookup(r, own[sel])
    return out


def directional_albedo(row: tuple, mu) -> np.ndarray:
    """``E(mu_o)`` ``(N, 3)`` of a material row at its own roughness (:class:`brdf.LobeTable`'s
    albedo, which does not depend on the band limit)."""
    table = albedo_table(row)
    m = np.clip(np.asarray(mu, dtype=np.float64), brdf.MU_GRID[0], 1.0)
    return np.stack([np.interp(m, brdf.MU_GRID, table[:, c]) for c in range(3)], axis=1)


@functools.lru_cache(maxsize=256)
def albedo_table(row: tuple) -> np.ndarray:
    """``E(mu_o)`` of a material row on :data:`prt_addon.principled.MU_GRID`, ``(M, 3)`` (cached;
    what the shader's tables hold for a sharp material too)."""
    return brdf.lobe_table(brdf.Principled.from_row(row), 0).albedo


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
