"""The bright lights' first bounce, exact: a table per vertex over the lights' azimuths.

The bounce transfer relights the bright lights' bounced light through SH (``BOUNCE_LMAX``), and
SH at order 6 rounds off what a bright light does to the surfaces that bounce it: the clamped
cosine of a sun 8 degrees above a ground is 0.964 of itself at order 6 (it converges slowly,
as ``l^-5/2``), and the sharp shadow an object casts on the ground is blurred over tens of
degrees. Both are in the light a ground sends up to the object's underside (measured under
``sunrise`` on the adaptive-ground benchmark scene with the defaults: the lower third of
Suzanne's boxes 0.93 of Cycles', 0.95 with the table).

A bright light keeps its height as the HDRI turns about Z, so its first bounce is a function of
its azimuth alone. The bake tabulates, per vertex, at each of the few heights that hold most of
the lights' energy and ``N`` azimuths (``bounce_azimuths``), what the first bounce misses:

    ``C(x, h, phi_j) = sum_y W(x, y) (D(y, w_j) - S(y, w_j))``

with ``W`` the first bounce's gathering operator (:func:`prt_addon.transfer.interreflected_transfer`,
``source_gather``), ``D = V(y, w) max(0, n_y . w)`` the source vertex's exact direct transfer of
a unit light from ``w = (r cos phi_j, r sin phi_j, h)`` (a shadow ray each) and ``S = sum_k
t0_k(y) Y_k(w)`` the same through the SH the bounce transfer relights it with (to ``bounce_lmax``).
Relighting adds ``E_m C(x, h_m, phi_m)`` per bright light (linear between azimuths; a light
whose height is in no table keeps its SH bounce alone), so the SH bounce plus the table is the
exact first bounce of the light at the tabulated azimuths. Later bounces stay in SH (each a
further albedo times the view factor below the first).

Conventions: world space, Z up; azimuth ``phi = atan2(y, x)`` of the turned direction, table
column ``j`` at ``phi_j = 2 pi j / N``; values in the units of a transfer (irradiance over a
unit light, before the receiver's albedo over pi).
"""

from __future__ import annotations

import math

import numpy as np

from ... import sh
from ...bases import cube
from ...progress import report

__all__ = [
    "AZIMUTHS",
    "MAX_HEIGHTS",
    "HEIGHT_TOLERANCE",
    "table_heights",
    "directions",
    "source_values",
    "slots",
    "lookup",
    "texels",
]

#: Azimuths a table holds by default (``bounce_azimuths``; 0 turns the table off). Measured on the
#: adaptive-ground benchmark scene (tests/engine/test_light_bounce.py keeps the bound): linear
#: interpolation between 32 azimuths is within 1% of the bounce at the azimuths between.
AZIMUTHS = 32
#: Heights tabulated at most (storage: ``N`` half floats a height and channel per vertex).
MAX_HEIGHTS = 2
#: Lights within this of a table's height (in z, about 1.7 degrees near the horizon) use it.
HEIGHT_TOLERANCE = 0.03
#: A height is tabulated when its lights hold at least this share of the brightest height's.
HEIGHT_SHARE = 0.25


def table_heights(lights: cube.BrightLights) -> tuple:
    """The heights (z) to tabulate for these lights: their heights grouped where within
    :data:`HEIGHT_TOLERANCE` of the group's first, each group's energy-weighted mean z, the
    groups with at least :data:`HEIGHT_SHARE` of the brightest group's luminance, brightest
    first, at most :data:`MAX_HEIGHTS`."""
    z = np.asarray(lights.directions, dtype=np.float64).reshape(-1, 3)[:, 2]
    power = np.maximum(np.asarray(lights.energy, dtype=np.float64).reshape(-1, 3) @ cube.LUMINANCE, 0.0)
    if len(z) == 0 or not power.sum() > 0.0:
        return ()
    order = np.argsort(z)
    groups, first = [[order[0]]], z[order[0]]
    for i in order[1:]:
        if z[i] - first > HEIGHT_TOLERANCE:
            groups.append([])
            first = z[i]
        groups[-1].append(i)
    totals = np.array([power[g].sum() for g in groups])
    means = np.array([float(np.dot(power[g], z[g]) / max(power[g].sum(), 1e-300)) for g in groups])
    keep = [k for k in np.argsort(-totals) if totals[k] >= HEIGHT_SHARE * totals.max() and totals[k] > 0]
    return tuple(round(float(means[k]), 6) for k in keep[:MAX_HEIGHTS])


def directions(heights, azimuths: int) -> np.ndarray:
    """``(H N, 3)`` float64 unit directions of the table's columns, height-major."""
    phi = 2.0 * np.pi * np.arange(int(azimuths)) / int(azimuths)
    out = []
    for h in heights:
        h = float(np.clip(h, -1.0, 1.0))
        r = math.sqrt(max(0.0, 1.0 - h * h))
        out.append(np.stack([r * np.cos(phi), r * np.sin(phi), np.full(len(phi), h)], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 3))


def source_values(
    points, normals, t0, dirs, n_bounce: int, occluded, offset: float, progress=None, chunk: int = 4096
):
    """``D - S`` per source vertex and column, ``(P, J)`` float32 (module docstring): one shadow
    ray per vertex and column where the light is above its surface, and the SH of its shadowed
    transfer ``t0`` ``(P, n)`` at ``dirs`` to ``n_bounce`` coefficients, ``chunk`` vertices at a
    time (no ``(P, J)`` temporaries beyond the result). ``progress(done, total)`` after each
    chunk (its cancel stops the pass). Returns the values and the rays cast."""
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    dirs = np.asarray(dirs, dtype=np.float64)
    basis = sh.evaluate_basis(dirs, math.isqrt(n_bounce) - 1).astype(np.float32)[:, :n_bounce]  # (J, n)
    t0 = np.asarray(t0, dtype=np.float32)
    values = np.empty((len(points), len(dirs)), dtype=np.float32)
    dirs32 = dirs.astype(np.float32)
    rays = 0
    for lo in range(0, len(points), chunk):
        hi = min(lo + chunk, len(points))
        block = -(t0[lo:hi, :n_bounce] @ basis.T)  # -S
        cosines = normals[lo:hi] @ dirs.T
        r, c = np.nonzero(cosines > 0.0)
        if len(r):
            origins = (points[lo:hi] + offset * normals[lo:hi]).astype(np.float32)
            seen = ~np.asarray(occluded(origins[r], dirs32[c]), dtype=bool)
            block[r[seen], c[seen]] += cosines[r[seen], c[seen]].astype(np.float32)
        values[lo:hi] = block
        rays += len(r)
        report(progress, hi, len(points))
    return values, rays


def slots(heights, turned: np.ndarray) -> np.ndarray:
    """``(M,)`` int: the table height each light direction uses (``turned`` ``(M, 3)``), or -1
    where none is within :data:`HEIGHT_TOLERANCE`."""
    turned = np.asarray(turned, dtype=np.float64).reshape(-1, 3)
    if not len(heights) or not len(turned):
        return np.full(len(turned), -1, dtype=np.int64)
    gap = np.abs(turned[:, 2:3] - np.asarray(heights, dtype=np.float64)[None])
    best = np.argmin(gap, axis=1)
    return np.where(gap[np.arange(len(turned)), best] <= HEIGHT_TOLERANCE, best, -1)


def lookup(table: np.ndarray, heights, turned, energy) -> np.ndarray:
    """The table's light for lights at ``turned`` ``(M, 3)`` directions with ``energy`` ``(M,
    3)``: ``(V, 3)`` float64, linear between azimuths (as the shader, ``allfreq.glsl``).

    ``table`` is ``(V, H, N)`` or ``(V, H, N, 3)`` float32."""
    turned = np.asarray(turned, dtype=np.float64).reshape(-1, 3)
    energy = np.asarray(energy, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((len(table), 3))
    n = table.shape[2]
    for m, slot in enumerate(slots(heights, turned)):
        if slot < 0 or not energy[m].any():
            continue
        u = (math.atan2(turned[m, 1], turned[m, 0]) * n / (2.0 * math.pi)) % n
        j0 = int(math.floor(u)) % n
        t = u - math.floor(u)
        column = (1.0 - t) * table[:, slot, j0] + t * table[:, slot, (j0 + 1) % n]
        out += column[:, None] * energy[m] if column.ndim == 1 else column * energy[m]
    return out


def texels(table: np.ndarray) -> np.ndarray:
    """GPU texels of a table ``(V, H, N[, 3])``: per vertex, channel and height ``N / 4`` RGBA
    texels, ``(V C H N / 4, 4)`` float32 (``N`` a multiple of 4)."""
    per = table if table.ndim == 4 else table[..., None]
    ordered = np.ascontiguousarray(np.moveaxis(per, 3, 1), dtype=np.float32)  # (V, C, H, N)
    return ordered.reshape(-1, 4)
