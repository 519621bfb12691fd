"""Adaptive transfer: each receiver subdivided where its light varies across its triangles.

Transfer is stored at vertices and interpolated across triangles, so a coarse mesh shows what
its vertices see and nothing between them (a 4-vertex ground holds no shadow). As Direct3D's
``ComputeDirectLightingSHAdaptive`` does, the bake subdivides each receiver until the transfer
interpolated across every triangle is within the error target, or the object's vertex budget or
its smallest edge is reached. It is a geometry stage: it measures light with a probe of its own,
the methods then bake the refined vertices as they bake any others, and the artist's mesh is not
touched (the bridge stores the refined mesh as the object's companion).

The probe (:class:`Probe`), at a point with normal ``n``:

- SH: the shadowed transfer ``T = A_l Y_lm(n) - (4 pi / K) sum_j (1 - V_j) max(0, n . w_j) Y(w_j)``
  over one fixed spherical-Fibonacci set ``w_j`` of ``K`` directions for every point: the
  unshadowed part in closed form and only the blocked rays sampled, so neighbouring points
  differ only where their visibility or their normal does, never by sampling noise.
- Sharp light (for methods that model it): the lights' irradiance ``s_r = sum_m E_m V(d_mr)
  max(0, n . d_mr)`` along their paths as the HDRI turns about Z (``d_mr``: light ``m`` turned
  by the ``r``-th of :data:`PROBE_TURNS` azimuths).

The error of interpolating across a triangle is measured at its edge midpoints and, where it is
long (over :data:`SCREEN_LENGTH_SHARE` of the object's size), inside it (its centroid, and points
spread over the object by area, so that a large triangle is tested where a small shadow falls),
for every rotation of the lighting at once: a random rotation keeps each SH band's power, so the
RMS over rotations of ``dT . L`` is ``sqrt(sum_l |dT_l|^2 P_l / (2 l + 1))`` (``P_l``: the
lighting's power in band ``l``); the sharp part is the RMS over the turns. Relative to the
object's RMS irradiance, an edge whose midpoint is off by more than :data:`ADAPT_SHARE` of the
target is split. Splitting is conforming (no T-junctions): an edge splits in every triangle
that has it (also across flat-shaded corners, by position), a triangle with a split edge splits
its longest edge too (Rivara's rule, so triangles keep their shape), and each triangle splits
into 2, 3 or 4 by the pattern of its split edges.

Every refined vertex and corner is recorded by its barycentric coordinates in the object's
original triangles (:class:`Refinement`), so the bridge rebuilds positions, UVs and every
corner attribute from the artist's mesh, and a deformation moves refined vertices with it.

Conventions as in :mod:`prt_addon.transfer` (world space, Z up, ``l(l+1)+m``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import methods, sh, shadowmap, transfer, windowing
from .progress import report, scaled
from .reasons import Reason, add_wording

__all__ = [
    "ADAPT_SHARE",
    "DETAIL_SHARE",
    "PROBE_RAYS",
    "PROBE_LIGHTS",
    "PROBE_TURNS",
    "DEFAULT_BUDGET",
    "EDGE_SHARE",
    "Limits",
    "Probe",
    "Refinement",
    "refine",
    "apply",
    "detail_error",
    "shares",
    "adapt",
]

#: Refine where interpolating across a triangle changes the lit result by more than this share
#: of the error target (relative to the object's RMS irradiance): more than the bake's own noise
#: may be at the target, so what is left is under what Auto lets noise and truncation cost.
ADAPT_SHARE = 1.0
#: Refine an object at all where interpolating between its vertices misses more than this share
#: of the target of its light, in RMS over its area (the detail pilot, :func:`detail_error`).
DETAIL_SHARE = 0.5
#: Directions of the probe's fixed spherical-Fibonacci set (about half fall in a hemisphere).
PROBE_RAYS = 512
#: The brightest lights the sharp-light probe follows, and the azimuths of their paths (a
#: shadow's positions 22.5 degrees apart: refining for each, the mesh holds those between).
PROBE_LIGHTS = 8
PROBE_TURNS = 16
#: Vertices an object may gain at least when its budget is automatic (:func:`auto_budget`), and
#: its smallest edge as a share of its bounding diagonal by default (both are settings of each
#: object).
DEFAULT_BUDGET = 4096
#: The automatic budgets share one pool: the baked objects' vertices over this (a bake's added
#: vertices and the probe that places them cost about what the unrefined bake does), at least
#: DEFAULT_BUDGET.
POOL_SHARE = 3
EDGE_SHARE = 1.0 / 512.0
#: An edge is measured (its midpoint probed) where the light at one of its ends differs from the
#: mean of its neighbours' (the umbrella Laplacian: the field bends there) by this share of the
#: split threshold, or where it is longer than SCREEN_LENGTH_SHARE of the object's bounding
#: diagonal; a triangle inside likewise, by its edges. Elsewhere interpolation is taken as good:
#: a dense mesh's smoothly lit regions cost no probe (a shadow smaller than that length falling
#: entirely between smoothly lit vertices is missed).
SCREEN_SHARE = 1.0
SCREEN_LENGTH_SHARE = 1.0 / 64.0
#: An object is refined from the pool only when its share is at least this many vertices and
#: this share of its own (the first round probes all of it: not worth it for a few).
MIN_SHARE_VERTICES = 64
MIN_SHARE = 1.0 / 16.0
#: A round probes at most this many edges per vertex it may still add (the most promising
#: first: the larger end's umbrella Laplacian times the edge's length), and the insides of
#: their triangles: a fine mesh near its budget (a head whose self-shadows bend everywhere)
#: does not pay for probing all of it to place a few vertices. The others wait for a later
#: round, and the object is not taken as converged while some wait.
PROBE_SURPLUS = 4
#: Rounds of splitting at most (each may halve the longest edges).
MAX_ROUNDS = 24
#: Points inside the triangles the probe tests, spread over an object by area (at least one, the
#: centroid, a triangle): a shadow inside a large triangle that none of its edges' midpoints see.
AREA_SAMPLES = 256
#: Points the probe casts rays from at a time.
CHUNK = 256
#: Points spread over an object by area where the detail pilot compares its light with what its
#: vertices interpolate (whether the object needs refining at all).
DETAIL_SAMPLES = 128
#: The order of the probe's SH part at most (the refinement follows shadows, not fine ringing).
PROBE_LMAX = 8

add_wording(
    {
        "detail_enough": (
            "interpolating between its vertices changes its light by only {error:.2%} (under {limit:.2%}):"
            " no detail added"
        ),
        "detail_refined": (
            "interpolating between its vertices changed its light by {error:.1%} (over {limit:.1%}):"
            " {added} vertices added in {rounds} rounds, {left:.2%} left (RMS over its area; the worst"
            " point {worst:.0%})"
        ),
        "detail_budget": (
            "object {object!r}: its detail budget of {budget} vertices was reached with interpolation still"
            " missing {left:.1%} of its light (RMS; raise its Detail Budget for sharper shadows)"
        ),
        "detail_pool": (
            "object {object!r}: its share of the bake's detail ({budget} of the {pool} vertices the bake may"
            " add) was reached with interpolation still missing {left:.1%} of its light"
            " (RMS; give it a Detail Budget of its own for sharper shadows)"
        ),
        "detail_pool_spent": (
            "interpolating between its vertices changes its light by {error:.1%} (over {limit:.1%}), but the"
            " bake's detail ({pool} vertices) went where it misses more: {budget} were left for it (give it a"
            " Detail Budget of its own)"
        ),
        "detail_smallest_edge": (
            "refined down to the smallest edge ({edge:.3g}): what is left varies along lines no mesh"
            " interpolates (contact shadows)"
        ),
        "detail_off": "no detail added: Adaptive Detail is off for this object (its budget is 0)",
        "detail_not_asked": "no detail added: adaptive detail is off for this bake",
        "detail_slow_backend": (
            "no detail added: Blender's BVH (the ray backend without Embree) casts the detail probe's"
            " rays too slowly for Auto; set Adaptive Detail to On to refine anyway"
        ),
    }
)


@dataclasses.dataclass(frozen=True)
class Limits:
    """How far an object may be refined: ``budget`` vertices it may gain (None: automatic,
    :func:`auto_budget`; 0: none), and its ``min_edge`` (scene units; 0: :data:`EDGE_SHARE` of
    its bounding diagonal)."""

    budget: int | None = None
    min_edge: float = 0.0


def auto_budget(vertices: int) -> int:
    """The vertices an object may gain when its budget is automatic: as many as it has (so its
    bake costs at most about twice the unrefined one), at least :data:`DEFAULT_BUDGET` (a
    4-vertex ground under a sun needs some thousands for its shadows)."""
    return max(DEFAULT_BUDGET, int(vertices))


@dataclasses.dataclass
class Refinement:
    """One object's refined mesh, in terms of its original one.

    Attributes
    ----------
    sources, weights : (V, 3) int64, (V, 3) float64
        Each refined vertex as barycentric weights of three of the object's original vertices
        (its sites, object-local indices; the first ``original`` refined vertices are those
        sites themselves, in order).
    triangles : (T, 3) int64
        Refined triangles (refined vertex indices), wound as their source triangles.
    triangle_source : (T,) int64
        The object's original triangle each lies in (object-local, in the scene's order).
    corner_weights : (T, 3, 3) float64
        Each refined corner's barycentric coordinates in its source triangle.
    original : int
        The object's vertex count before refining.
    added, rounds : int
        Vertices added, rounds of splitting.
    error : float
        The relative interpolation error the last round measured, in RMS over the object's area
        (each triangle the RMS of its tested points: its edges' midpoints and inside).
    worst : float
        The largest relative interpolation error of a tested point in the last round.
    stopped : str
        'converged', 'budget', 'smallest edge' or 'rounds'.
    limits : Limits
        The limits it was refined with (``min_edge`` resolved to scene units).
    """

    sources: np.ndarray
    weights: np.ndarray
    triangles: np.ndarray
    triangle_source: np.ndarray
    corner_weights: np.ndarray
    original: int
    added: int
    rounds: int
    error: float
    worst: float
    stopped: str
    limits: Limits


class Probe:
    """The light a point receives, as the refinement compares it (see the module docstring).

    Parameters
    ----------
    lighting : ((L+1)^2, 3) array_like
        The lighting in SH (linear radiance) whose band powers weigh the SH part (for methods
        that bake sharp light: the lighting without its bright lights).
    lmax : int
        Order of the SH part.
    occluded : callable
        The scene's occlusion query.
    offset : float
        Ray-origin offset along the normal.
    lights : tuple of (M, 3) arrays, optional
        ``(directions, energies)`` of the bright lights whose paths the sharp part follows.
    pixel_lights : tuple of (P, 3) arrays, optional
        ``(directions, energies)`` of the lights the draw adds per pixel through shadow maps
        (:mod:`prt_addon.shadowmap`): interpolation misses nothing of their direct light, which
        only counts in the light errors are relative to (:meth:`scale`).
    threads : int, optional
    """

    def __init__(
        self, lighting, lmax: int, occluded, offset: float, *, lights=None, pixel_lights=None, threads=None
    ):
        self.lmax = int(lmax)
        coeffs = np.zeros((sh.n_coeffs(self.lmax), 3))
        given = np.asarray(lighting, dtype=np.float64).reshape(-1, 3)
        m = min(len(given), len(coeffs))
        coeffs[:m] = given[:m]
        ls, _ = sh.degrees_orders(self.lmax)
        # the luminance's power, as the sharp part's lights are weighed: one unit for both parts
        power = np.bincount(ls, weights=(coeffs @ _LUMINANCE) ** 2, minlength=self.lmax + 1)
        self.band_weight = power / (2 * np.arange(self.lmax + 1) + 1)  # E_R[(dT . R L)^2] per band
        self.weight_per_coeff = self.band_weight[ls]
        self.occluded = occluded
        self.offset = float(offset)
        self.threads = threads
        self.directions = windowing.fibonacci_sphere(PROBE_RAYS)
        self.directions32 = self.directions.astype(np.float32)
        self.harmonics = sh.evaluate_basis(self.directions, self.lmax)  # (K, n)
        self.solid = 4.0 * math.pi / PROBE_RAYS
        self.lights = _turned(lights, PROBE_LIGHTS)
        self.pixel = _turned(pixel_lights, None)

    def values(self, points, normals, progress=None) -> np.ndarray:
        """``(N, n + R + R)`` float64: each point's SH transfer and, with lights, its sharp
        irradiance at each turn (``R`` = :data:`PROBE_TURNS`), then with per-pixel lights their
        unshadowed irradiance at each turn (a scale only); :meth:`scaled` weighs a row so that its
        squared norm is the RMS over rotations of the irradiance it stands for."""
        return self.measure(points, normals, progress)[0]

    def measure(self, points, normals, progress=None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`values` and ``(N,)`` bool: which points are enclosed (every ray of their
        hemisphere blocked: inside closed geometry, such as the ground under a box standing on it
        or an eye inside a head), where no one sees an interpolation error."""
        p, n, valid, offset = transfer.clean_inputs(points, normals, self.offset)
        width = len(self.weight_per_coeff) + PROBE_TURNS * (
            (self.lights is not None) + (self.pixel is not None)
        )
        out = np.zeros((len(p), width))
        enclosed = np.zeros(len(p), dtype=bool)
        out[:, : len(self.weight_per_coeff)] = transfer.unshadowed_exact(n, self.lmax)
        members = np.flatnonzero(valid)
        tasks = [members[lo : lo + CHUNK] for lo in range(0, len(members), CHUNK)]

        def run(idx):
            starts = (p[idx] + offset * n[idx]).astype(np.float32)
            cosine = n[idx] @ self.directions.T  # (v, K)
            which, k = np.nonzero(cosine > 0.0)
            blocked = np.zeros(cosine.shape)
            open_rays = np.zeros(len(idx), dtype=np.int64)
            if len(which):
                hit = np.asarray(self.occluded(starts[which], self.directions32[k]), dtype=bool)
                blocked[which[hit], k[hit]] = cosine[which[hit], k[hit]]
                open_rays = np.bincount(which[~hit], minlength=len(idx))
            up = (cosine > 0.0).any(axis=1)
            rows = [-self.solid * (blocked @ self.harmonics)]
            if self.lights is not None:
                dirs, energy = self.lights
                cos_l = n[idx] @ dirs.T  # (v, R M)
                which, k = np.nonzero(cos_l > 0.0)
                lit = np.zeros(cos_l.shape)
                if len(which):
                    seen = ~np.asarray(self.occluded(starts[which], dirs[k].astype(np.float32)), dtype=bool)
                    lit[which[seen], k[seen]] = cos_l[which[seen], k[seen]] * energy[k[seen]]
                rows.append(lit.reshape(len(idx), PROBE_TURNS, -1).sum(axis=2))
            if self.pixel is not None:  # their unshadowed irradiance: a scale only (no rays)
                dirs, energy = self.pixel
                lit = np.maximum(n[idx] @ dirs.T, 0.0) * energy
                rows.append(lit.reshape(len(idx), PROBE_TURNS, -1).sum(axis=2))
            rows.append((up & (open_rays == 0))[:, None].astype(np.float64))  # enclosed
            return np.concatenate(rows, axis=1)

        done = [0]

        def batch_done(idx, result):
            out[idx, : result.shape[1] - 1] += result[:, :-1]
            enclosed[idx] = result[:, -1] > 0.5
            done[0] += len(idx)
            report(progress, done[0], len(p))

        transfer.run_batches(run, tasks, self.threads, batch_done)
        return out, enclosed

    def scaled(self, values: np.ndarray) -> np.ndarray:
        """``values`` (or differences of them) weighted so that the squared norm of a row is the
        mean square over rotations of the irradiance it stands for."""
        n = len(self.weight_per_coeff)
        out = np.asarray(values, dtype=np.float64).copy()
        out[:, :n] *= np.sqrt(self.weight_per_coeff)[None, :]
        out[:, n:] /= math.sqrt(PROBE_TURNS)
        if self.pixel is not None:  # drawn per pixel: no interpolation error
            out[:, -PROBE_TURNS:] = 0.0
        return out

    def scale(self, values: np.ndarray) -> float:
        """The RMS over points (rows of ``values``) and rotations of the light they receive,
        the per-pixel lights' included: what errors are relative to."""
        if not len(values):
            return 0.0
        square = np.sum(self.scaled(values) ** 2, axis=1)
        if self.pixel is not None:
            square = square + np.sum(np.asarray(values)[:, -PROBE_TURNS:] ** 2, axis=1) / PROBE_TURNS
        return math.sqrt(float(np.mean(square)))


def _turned(lights, count: int | None):
    """``(directions (R M, 3), luminance energies (R M,))`` of the ``count`` brightest of
    ``lights`` (all: None) at each of the :data:`PROBE_TURNS` azimuths; None without lights."""
    if lights is None or not len(lights[0]):
        return None
    directions, energy = (np.asarray(a, dtype=np.float64).reshape(-1, 3) for a in lights)
    order = np.argsort(-(energy @ _LUMINANCE), kind="stable")[:count]
    turns = np.linspace(0.0, 2.0 * math.pi, PROBE_TURNS, endpoint=False)
    c, s = np.cos(turns), np.sin(turns)
    d = directions[order]
    turned = np.stack(  # (R, M, 3): each light at each azimuth
        [c[:, None] * d[None, :, 0] - s[:, None] * d[None, :, 1],
         s[:, None] * d[None, :, 0] + c[:, None] * d[None, :, 1],
         np.broadcast_to(d[None, :, 2], (PROBE_TURNS, len(d)))],
        axis=-1,
    )  # fmt: skip
    return turned.reshape(-1, 3), np.tile(energy[order] @ _LUMINANCE, PROBE_TURNS)


_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


class _Mesh:
    """The refining mesh of one object: vertices as barycentric points of its original
    triangles, triangles with their source and corner coordinates, and the probe's values."""

    def __init__(self, points, normals, triangles):
        self.base_points = np.asarray(points, dtype=np.float64)
        self.base_normals = np.asarray(normals, dtype=np.float64)
        self.base_triangles = np.asarray(triangles, dtype=np.int64)
        s = len(self.base_points)
        self.sources = np.repeat(np.arange(s)[:, None], 3, axis=1)
        self.weights = np.zeros((s, 3))
        self.weights[:, 0] = 1.0
        self.points = self.base_points.copy()
        self.normals = self.base_normals.copy()
        self.triangles = self.base_triangles.copy()
        self.triangle_source = np.arange(len(self.triangles))
        self.corner_weights = np.repeat(np.eye(3)[None], len(self.triangles), axis=0)
        # vertices at one position (flat-shaded corners) share a place: edges split by place
        self.place = _places(self.points)

    def at(self, source_triangle: np.ndarray, bary: np.ndarray):
        """Points of barycentric coordinates ``bary`` (N, 3) in original triangles: positions,
        unit normals, and their sources and weights."""
        corners = self.base_triangles[source_triangle]  # (N, 3)
        points = np.einsum("nk,nkd->nd", bary, self.base_points[corners])
        normals = np.einsum("nk,nkd->nd", bary, self.base_normals[corners])
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.where(length > 1e-12, normals / np.where(length > 1e-12, length, 1.0), 0.0)
        return points, normals, corners, bary


def _places(points: np.ndarray) -> np.ndarray:
    """An id per distinct position (quantized to about 1e-9 of the extent)."""
    if not len(points):
        return np.zeros(0, dtype=np.int64)
    extent = float(np.abs(points).max()) or 1.0
    keys = np.round(points / (extent * 1e-9)).astype(np.int64)
    _, place = np.unique(keys, axis=0, return_inverse=True)
    return place.reshape(-1)


def _pair_ids(pairs: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Distinct unordered pairs of ids below ``count``: ``(E, 2)`` sorted pairs in lexicographic
    order, and each input pair's row in them (one int64 key per pair: a 1-D sort, several times
    faster than ``np.unique(axis=0)``, which sorts rows as opaque records)."""
    lo, hi = np.minimum(pairs[:, 0], pairs[:, 1]), np.maximum(pairs[:, 0], pairs[:, 1])
    keys, inverse = np.unique(lo.astype(np.int64) * max(int(count), 1) + hi, return_inverse=True)
    return np.stack([keys // max(int(count), 1), keys % max(int(count), 1)], axis=1), inverse.reshape(-1)


def _edges(triangles: np.ndarray):
    """The triangles' edges: ``(E, 2)`` vertex pairs (sorted), and each triangle's 3 edge ids
    (edge ``k`` of a triangle joins its corners ``k`` and ``k + 1``)."""
    pairs = np.stack([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]], axis=1)
    count = int(triangles.max()) + 1 if len(triangles) else 1
    edges, inverse = _pair_ids(pairs.reshape(-1, 2), count)
    return edges, inverse.reshape(-1, 3)


def _place_edges(mesh: _Mesh, edges: np.ndarray) -> np.ndarray:
    """``(E,)`` an id per edge's pair of places: edges between the same positions share it."""
    count = int(mesh.place.max()) + 1 if len(mesh.place) else 1
    return _pair_ids(mesh.place[edges], count)[1]


def _closure(
    mesh: _Mesh, edges, tri_edges, marked: np.ndarray, lengths: np.ndarray, place_edge=None
) -> np.ndarray:
    """Marked edges made conforming: an edge marked in one place is marked wherever it is
    (flat-shaded corners share positions, not vertices), and a triangle with a marked edge has
    its longest edge marked too (ties to the lower edge id), until nothing changes
    (``place_edge``: :func:`_place_edges`, when the caller has it)."""
    if place_edge is None:
        place_edge = _place_edges(mesh, edges)
    key = lengths[tri_edges] - 1e-12 * tri_edges  # longest, the lower id first on ties
    longest = tri_edges[np.arange(len(tri_edges)), np.argmax(key, axis=1)]
    places = place_edge.max() + 1 if len(place_edge) else 0
    while True:
        same_place = np.zeros(places, dtype=bool)
        same_place[place_edge[marked]] = True
        grown = marked | same_place[place_edge]
        touched = grown[tri_edges].any(axis=1)
        grown[longest[touched]] = True
        if (grown == marked).all():
            return marked
        marked = grown


def _split(mesh: _Mesh, edges, tri_edges, marked, lengths, values, midpoints) -> np.ndarray:
    """Split the marked edges: a new vertex at each one's midpoint (``midpoints``: its point,
    normal, sources and weights, probe values), each touched triangle into 2, 3 or 4 around its
    longest edge. Returns which triangles were kept (they come first, in order) and the triangle
    each new one was split from."""
    new_of_edge = np.full(len(edges), -1, dtype=np.int64)
    chosen = np.flatnonzero(marked)
    first = len(mesh.points)
    new_of_edge[chosen] = first + np.arange(len(chosen))
    points, normals, sources, weights, mid_values = midpoints(chosen)
    mesh.points = np.concatenate([mesh.points, points])
    mesh.normals = np.concatenate([mesh.normals, normals])
    mesh.sources = np.concatenate([mesh.sources, sources])
    mesh.weights = np.concatenate([mesh.weights, weights])
    values.append(mid_values)
    # a new vertex's place: one per place of its edge (flat-shaded twins share it)
    twin = _pair_ids(mesh.place[edges[chosen]], int(mesh.place.max()) + 1)[1]
    mesh.place = np.concatenate([mesh.place, mesh.place.max() + 1 + twin])
    touched = np.flatnonzero(marked[tri_edges].any(axis=1))
    keep = np.ones(len(mesh.triangles), dtype=bool)
    keep[touched] = False
    # each touched triangle rotated so that its longest edge joins corners 0 and 1
    key = lengths[tri_edges[touched]] - 1e-12 * tri_edges[touched]
    turn = (np.argmax(key, axis=1)[:, None] + np.arange(3)[None, :]) % 3  # (n, 3)
    rows = touched[:, None]
    v = mesh.triangles[rows, turn]  # (n, 3)
    b = mesh.corner_weights[rows, turn]  # (n, 3, 3)
    e = tri_edges[rows, turn]  # e[:, 0]: v0-v1 (longest), e[:, 1]: v1-v2, e[:, 2]: v2-v0
    m, q, s = new_of_edge[e[:, 0]], new_of_edge[e[:, 1]], new_of_edge[e[:, 2]]
    mb, qb, sb = 0.5 * (b[:, 0] + b[:, 1]), 0.5 * (b[:, 1] + b[:, 2]), 0.5 * (b[:, 2] + b[:, 0])
    has_q, has_s = (q >= 0)[:, None], (s >= 0)[:, None]
    v0, v1, v2 = v[:, 0], v[:, 1], v[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    # four child slots per triangle, in this order: (m, v1, q|v2), (m, q, v2) where q is split,
    # (v0, m, s|v2), (s, m, v2) where s is split: a bisection, or 3 or 4 children around m
    slot_v = np.stack(
        [
            np.stack([m, v1, np.where(q >= 0, q, v2)], axis=1),
            np.stack([m, q, v2], axis=1),
            np.stack([v0, m, np.where(s >= 0, s, v2)], axis=1),
            np.stack([s, m, v2], axis=1),
        ],
        axis=1,
    )  # (n, 4, 3)
    slot_b = np.stack(
        [
            np.stack([mb, b1, np.where(has_q, qb, b2)], axis=1),
            np.stack([mb, qb, b2], axis=1),
            np.stack([b0, mb, np.where(has_s, sb, b2)], axis=1),
            np.stack([sb, mb, b2], axis=1),
        ],
        axis=1,
    )  # (n, 4, 3, 3)
    used = np.stack([np.ones(len(touched), bool), q >= 0, np.ones(len(touched), bool), s >= 0], axis=1)
    parents = np.repeat(touched, used.sum(axis=1))
    mesh.triangles = np.concatenate([mesh.triangles[keep], slot_v[used]])
    mesh.triangle_source = np.concatenate([mesh.triangle_source[keep], mesh.triangle_source[parents]])
    mesh.corner_weights = np.concatenate([mesh.corner_weights[keep], slot_b[used]])
    return keep, parents


def _umbrella(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Each vertex's neighbours' mean value less its own, ``(V, width)`` (0 for a lone vertex)."""
    target = np.concatenate([edges[:, 0], edges[:, 1]])
    order = np.argsort(target, kind="stable")
    target = target[order]
    neighbour = np.concatenate([edges[:, 1], edges[:, 0]])[order]
    total = np.zeros_like(values)
    count = np.bincount(target, minlength=len(values)).astype(np.float64)
    if len(target):  # sums over each vertex's run of neighbours (a sort, not a scatter)
        starts = np.flatnonzero(np.r_[True, target[1:] != target[:-1]])
        total[target[starts]] = np.add.reduceat(values[neighbour], starts, axis=0)
    return np.where(count[:, None] > 0, total / np.maximum(count, 1.0)[:, None] - values, 0.0)


def _relative(probe: Probe, difference: np.ndarray, scale: float) -> np.ndarray:
    return (
        np.linalg.norm(probe.scaled(difference), axis=1) / scale if scale > 0 else np.zeros(len(difference))
    )


class _Tested:
    """What earlier rounds measured and still holds: each edge's midpoint (by its vertex pair,
    which never changes meaning) and each triangle's centroid error (carried with the triangles
    a round keeps)."""

    def __init__(self):
        self.keys = np.zeros(0, dtype=np.int64)  # sorted vertex-pair keys
        self.error = np.zeros(0)
        self.values: np.ndarray | None = None
        self.points = np.zeros((0, 3))
        self.normals = np.zeros((0, 3))
        self.sources = np.zeros((0, 3), dtype=np.int64)
        self.bary = np.zeros((0, 3))

    def find(self, keys: np.ndarray) -> np.ndarray:
        """Rows of ``keys`` in what was measured (-1: not measured)."""
        at = np.searchsorted(self.keys, keys)
        at = np.minimum(at, max(0, len(self.keys) - 1))
        found = (
            (len(self.keys) > 0) & (self.keys[at] == keys) if len(self.keys) else np.zeros(len(keys), bool)
        )
        return np.where(found, at, -1)

    def add(self, keys, error, values, points, normals, sources, bary) -> None:
        order = np.argsort(np.concatenate([self.keys, keys]), kind="stable")
        self.keys = np.concatenate([self.keys, keys])[order]
        self.error = np.concatenate([self.error, error])[order]
        self.values = (values if self.values is None else np.concatenate([self.values, values]))[order]
        self.points = np.concatenate([self.points, points])[order]
        self.normals = np.concatenate([self.normals, normals])[order]
        self.sources = np.concatenate([self.sources, sources])[order]
        self.bary = np.concatenate([self.bary, bary])[order]


def _measure_edges(mesh, probe, values, tested: _Tested, edges, tri_edges, splittable, scale):
    """Each splittable edge's midpoint error (measured once per edge) and its row in ``tested``."""
    keys = edges[:, 0] * (1 << 32) + edges[:, 1]
    rows = tested.find(keys)
    fresh = np.flatnonzero(splittable & (rows < 0))
    if len(fresh):
        owner = np.zeros(len(edges), dtype=np.int64)
        corner = np.zeros(len(edges), dtype=np.int64)
        owner[tri_edges.ravel()] = np.repeat(np.arange(len(mesh.triangles)), 3)
        corner[tri_edges.ravel()] = np.tile(np.arange(3), len(mesh.triangles))
        o, c = owner[fresh], corner[fresh]
        bary = 0.5 * (mesh.corner_weights[o, c] + mesh.corner_weights[o, (c + 1) % 3])
        points, normals, sources, bary = mesh.at(mesh.triangle_source[o], bary)
        mid, enclosed = probe.measure(points, normals)
        expected = 0.5 * (values[edges[fresh, 0]] + values[edges[fresh, 1]])
        error = np.where(enclosed, 0.0, _relative(probe, mid - expected, scale))  # unseen: no error
        tested.add(keys[fresh], error, mid, points, normals, sources, bary)
        rows = tested.find(keys)
    if not len(tested.keys):  # nothing measured (a budget of 0 probes nothing)
        return np.zeros(len(edges)), rows
    error = np.where(rows >= 0, tested.error[np.maximum(rows, 0)], 0.0)
    return np.where(splittable, error, 0.0), rows


def _areas(points, triangles) -> np.ndarray:
    p = points[triangles]
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def _inside_error(mesh: _Mesh, probe: Probe, values, fresh, scale: float, total_area: float, seed: int):
    """The largest relative error of interpolating inside each of the ``fresh`` triangles, at its
    centroid and at points spread by area (:data:`AREA_SAMPLES` over the whole object)."""
    areas = _areas(mesh.points, mesh.triangles[fresh])
    counts = np.maximum(1, np.round(AREA_SAMPLES * areas / max(total_area, 1e-300)).astype(np.int64))
    owner = np.repeat(np.arange(len(fresh)), counts)
    u = np.random.default_rng(seed).dirichlet([1.0, 1.0, 1.0], size=len(owner))
    u[np.cumsum(counts) - counts] = 1.0 / 3.0  # each triangle's first point is its centroid
    triangle = fresh[owner]
    bary = np.einsum("nc,nck->nk", u, mesh.corner_weights[triangle])
    at, nrm, _, _ = mesh.at(mesh.triangle_source[triangle], bary)
    interpolated = np.einsum("nc,ncd->nd", u, values[mesh.triangles[triangle]])
    exact, enclosed = probe.measure(at, nrm)
    error = np.where(enclosed, 0.0, _relative(probe, exact - interpolated, scale))
    worst = np.zeros(len(fresh))
    np.maximum.at(worst, owner, error)
    return worst


def _promising(candidates, score, tested: _Tested, edges, cap: int) -> tuple[np.ndarray, bool]:
    """The candidate edges a round probes: all of them, or where more of them are unmeasured than
    ``cap``, the ``cap`` unmeasured ones of the highest ``score`` (and those measured before);
    and whether some wait for a later round."""
    keys = edges[:, 0] * (1 << 32) + edges[:, 1]
    unmeasured = np.flatnonzero(candidates & (tested.find(keys) < 0))
    if len(unmeasured) <= cap:
        return candidates, False
    order = unmeasured[np.argsort(-score[unmeasured], kind="stable")]
    chosen = candidates.copy()
    chosen[order[cap:]] = False
    return chosen, True


def refine(points, normals, triangles, probe: Probe, *, target: float, limits: Limits, progress=None):
    """Refine one object (its vertices ``(S, 3)`` and triangles ``(T, 3)`` in their indices): each
    round splits the edges and triangles where interpolating the probe misses more than
    :data:`ADAPT_SHARE` of ``target`` (see the module docstring), until what is left is within
    :data:`DETAIL_SHARE` of ``target`` in RMS over the object's area, or nothing is over
    :data:`ADAPT_SHARE`, or its limits are reached. Returns a :class:`Refinement`."""
    mesh = _Mesh(points, normals, triangles)
    diagonal = float(np.linalg.norm(np.ptp(mesh.base_points, axis=0))) if len(mesh.base_points) else 0.0
    min_edge = float(limits.min_edge) if limits.min_edge > 0 else EDGE_SHARE * diagonal
    screen = SCREEN_LENGTH_SHARE * diagonal
    budget = auto_budget(len(mesh.base_points)) if limits.budget is None else int(limits.budget)
    limits = Limits(budget, min_edge)
    values = probe.values(mesh.points, mesh.normals)
    threshold = ADAPT_SHARE * float(target)
    enough = DETAIL_SHARE * float(target)
    scale = probe.scale(values)
    tested = _Tested()
    centre_error = np.full(len(mesh.triangles), np.nan)
    area = float(_areas(mesh.points, mesh.triangles).sum())
    stopped, worst, left, rounds = "converged", 0.0, 0.0, 0
    while len(mesh.triangles) and scale > 0.0:
        report(progress, min(rounds, MAX_ROUNDS), MAX_ROUNDS)
        edges, tri_edges = _edges(mesh.triangles)
        lengths = np.linalg.norm(mesh.points[edges[:, 0]] - mesh.points[edges[:, 1]], axis=1)
        splittable = lengths > 2.0 * limits.min_edge  # halves stay at least the smallest edge
        # measured where the light may bend between its ends (their umbrella Laplacian, which a
        # midpoint misses about half of), or the edge is long
        laplacian = _relative(probe, _umbrella(values, edges), scale)
        suspect = (laplacian > SCREEN_SHARE * threshold)[edges].any(axis=1) | (lengths > screen)
        room = limits.budget - (len(mesh.points) - len(mesh.base_points))
        cap = PROBE_SURPLUS * room if room > 0 else len(edges)  # none left: all, to say why it stops
        chosen, waiting = _promising(
            suspect & splittable, laplacian[edges].max(axis=1) * lengths, tested, edges, cap
        )
        error, rows = _measure_edges(mesh, probe, values, tested, edges, tri_edges, chosen, scale)
        fresh = np.flatnonzero(np.isnan(centre_error))  # a shadow inside a triangle no midpoint sees
        if len(fresh):  # long triangles only (their long edges are suspect): in a short one its
            inside = lengths[tri_edges[fresh]].max(axis=1) > screen  # edges' midpoints tell
            centre_error[fresh[~inside]] = 0.0
            if waiting:  # only the triangles of the edges probed now; the others stay untested
                inside &= chosen[tri_edges[fresh]].any(axis=1)
            if inside.any():
                centre_error[fresh[inside]] = _inside_error(
                    mesh, probe, values, fresh[inside], scale, area, rounds
                )
        known = np.nan_to_num(centre_error, nan=0.0)
        worst = float(max(error.max(initial=0.0), known.max(initial=0.0)))
        # what is left, in RMS over the area (each triangle the RMS of its tested points; an
        # edge left for a later round counted at what its ends' Laplacian predicts, about half)
        counted = error
        if waiting:
            later = suspect & splittable & ~chosen
            counted = np.where(later, 0.5 * laplacian[edges].max(axis=1), error)
        per_triangle = np.sqrt((known**2 + (counted[tri_edges] ** 2).sum(axis=1)) / 4.0)
        areas = _areas(mesh.points, mesh.triangles)
        left = math.sqrt(float(areas @ per_triangle**2) / max(float(areas.sum()), 1e-300))
        if left <= enough:
            stopped = "converged"
            break
        marked = error > threshold
        inside = np.flatnonzero(centre_error > threshold)
        marked[tri_edges[inside].ravel()] |= splittable[tri_edges[inside].ravel()]
        if not marked.any():
            if waiting and cap > 0:  # nothing to split among those probed: probe the next ones
                continue
            stopped = "budget" if waiting else ("converged" if worst <= threshold else "smallest edge")
            break
        if rounds >= MAX_ROUNDS:
            stopped = "rounds"
            break
        place_edge = _place_edges(mesh, edges)
        marked = _closure(mesh, edges, tri_edges, marked, lengths, place_edge) & splittable
        remaining = limits.budget - (len(mesh.points) - len(mesh.base_points))
        if marked.sum() > remaining:
            marked = _within(
                mesh, edges, tri_edges, marked, lengths, splittable, error, remaining, place_edge
            )
            stopped = "budget"
            if not marked.any():
                break
        # an edge marked without a probed midpoint (by the closure, or as an edge of a triangle
        # whose inside misses) is probed now: its new vertex needs its point and its values
        missing = marked & (rows < 0)
        if missing.any():
            rows = _measure_edges(mesh, probe, values, tested, edges, tri_edges, missing, scale)[1]

        def midpoints(chosen, rows=rows):
            r = rows[chosen]
            return tested.points[r], tested.normals[r], tested.sources[r], tested.bary[r], tested.values[r]

        new_values = []
        kept, parent = _split(mesh, edges, tri_edges, marked, lengths, new_values, midpoints)
        values = np.concatenate([values, *new_values])
        # tested inside again only where its parent missed inside and it is long (elsewhere its
        # edges' midpoints tell)
        corners = mesh.points[mesh.triangles[int(kept.sum()) :]]
        longest = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1)
        again = np.where((centre_error[parent] > threshold) & (longest > screen), np.nan, 0.0)
        centre_error = np.concatenate([centre_error[kept], again])
        rounds += 1
        if stopped == "budget":
            break
    report(progress, MAX_ROUNDS, MAX_ROUNDS)
    return Refinement(
        sources=mesh.sources,
        weights=mesh.weights,
        triangles=mesh.triangles,
        triangle_source=mesh.triangle_source,
        corner_weights=mesh.corner_weights,
        original=len(mesh.base_points),
        added=len(mesh.points) - len(mesh.base_points),
        rounds=rounds,
        error=left,
        worst=worst,
        stopped=stopped,
        limits=limits,
    )


def _within(
    mesh, edges, tri_edges, marked, lengths, splittable, error, remaining, place_edge=None
) -> np.ndarray:
    """The worst edges whose conforming closure fits ``remaining`` new vertices (bisection on
    how many of the worst are taken)."""
    order = np.argsort(-error * lengths, kind="stable")  # the largest share of the area's error first
    order = order[marked[order] & (error[order] > 0)]
    lo, hi, best = 0, len(order), np.zeros_like(marked)
    while lo < hi:
        k = (lo + hi + 1) // 2
        trial = np.zeros_like(marked)
        trial[order[:k]] = True
        trial = _closure(mesh, edges, tri_edges, trial, lengths, place_edge) & splittable
        if trial.sum() <= remaining:
            lo, best = k, trial
        else:
            hi = k - 1
    return best


def apply(scene, refinements: dict):
    """The scene with each refined object's vertices and triangles replaced by its refinement's
    (``refinements``: name -> :class:`Refinement`); other objects and instances keep theirs,
    renumbered. Per-triangle surface inputs follow each refined triangle's source; fingerprints
    and frames stay the original geometry's (what staleness compares)."""
    if not refinements:
        return scene
    p_old = len(scene.points)
    first = scene.triangles[:, 0] if len(scene.triangles) else np.zeros(0, dtype=np.int64)
    spans = sorted((scene.ranges[name], name) for name in refinements)
    new_index = np.arange(p_old)
    points, normals, ranges = [], [], {}
    cursor, shift = 0, 0
    keep_tris = np.ones(len(scene.triangles), dtype=bool)
    object_tris, object_rows = [], []
    for (lo, hi), name in spans:
        r = refinements[name]
        points.append(scene.points[cursor:lo])
        normals.append(scene.normals[cursor:lo])
        new_index[cursor:lo] += shift
        start = lo + shift
        corners = r.sources  # (V, 3) object-local
        w = r.weights
        base_p = scene.points[lo:hi]
        base_n = scene.normals[lo:hi]
        refined_p = np.einsum("vk,vkd->vd", w, base_p[corners])
        refined_n = np.einsum("vk,vkd->vd", w, base_n[corners])
        length = np.linalg.norm(refined_n, axis=1, keepdims=True)
        refined_n = np.where(length > 1e-12, refined_n / np.where(length > 1e-12, length, 1.0), 0.0)
        points.append(refined_p)
        normals.append(refined_n)
        new_index[lo:hi] = start + np.arange(hi - lo)  # the sites come first, in order
        ranges[name] = (start, start + len(refined_p))
        mine = np.flatnonzero((first >= lo) & (first < hi))
        keep_tris[mine] = False
        object_tris.append(start + r.triangles)
        object_rows.append(mine[r.triangle_source])
        shift += len(refined_p) - (hi - lo)
        cursor = hi
    points.append(scene.points[cursor:])
    normals.append(scene.normals[cursor:])
    new_index[cursor:] += shift
    growth = np.array([len(refinements[name].sources) - (hi - lo) for (lo, hi), name in spans])
    ends = np.array([hi for (lo, hi), _ in spans])
    for name, (lo, hi) in scene.ranges.items():
        if name not in ranges:
            delta = int(growth[ends <= lo].sum())  # what the refined objects before it grew by
            ranges[name] = (lo + delta, hi + delta)
    rows = np.concatenate([np.flatnonzero(keep_tris), *object_rows])
    triangles = np.concatenate([new_index[scene.triangles[keep_tris]], *object_tris])
    surface = {key: np.asarray(value)[rows] for key, value in scene.surface.items()}
    extra = {}
    if scene.triangle_loops is not None:
        extra["triangle_loops"] = np.asarray(scene.triangle_loops)[rows]
    return scene.replaced(
        points=np.concatenate(points),
        normals=np.concatenate(normals),
        triangles=triangles,
        surface=surface,
        ranges=ranges,
        **extra,
    )


def detail_error(points, normals, triangles, probe: Probe, *, seed: int = 0) -> float:
    """How much interpolating between an object's vertices misses of its light: the relative
    RMS, at :data:`DETAIL_SAMPLES` points spread over its triangles by area, of the probe against
    what the triangle's corners interpolate (the detail pilot: cheap, so that objects whose
    vertices see their light are never refined)."""
    p = np.asarray(points, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.int64)
    if not len(tris):
        return 0.0
    areas = _areas(p, tris)
    if areas.sum() <= 0:
        return 0.0
    rng = np.random.default_rng(seed)
    which = rng.choice(len(tris), size=DETAIL_SAMPLES, p=areas / areas.sum())
    u = rng.dirichlet([1.0, 1.0, 1.0], size=DETAIL_SAMPLES)
    corners = tris[which]
    used, inverse = np.unique(corners.ravel(), return_inverse=True)
    n = np.asarray(normals, dtype=np.float64)
    at = np.einsum("nk,nkd->nd", u, p[corners])
    nrm = np.einsum("nk,nkd->nd", u, n[corners])
    both, enclosed = probe.measure(np.concatenate([p[used], at]), np.concatenate([n[used], nrm]))
    at_vertices, exact = both[: len(used)], both[len(used) :]
    interpolated = np.einsum("nk,nkd->nd", u, at_vertices[inverse.reshape(-1, 3)])
    scale = probe.scale(exact)
    if scale <= 0:
        return 0.0
    seen = ~enclosed[len(used) :]  # a point inside closed geometry shows no error
    miss = np.sum(probe.scaled(exact - interpolated) ** 2, axis=1) * seen
    return math.sqrt(float(np.mean(miss))) / scale


def _probe_for(request, lmax: int, sharp: bool, occluded, offset: float, *, maps: int = 0) -> Probe:
    """The probe of a bake's lighting: the environment in SH (without its bright lights, whose
    paths the probe follows instead, for a method that models sharp light, less the ``maps``
    its draw adds per pixel), through ``occluded`` (None: nothing occludes, for a method that
    models no shadows)."""
    occluded = occluded or _nothing_occludes
    from .bases import cube

    lmax = min(int(lmax), PROBE_LMAX)
    image = request.environment
    if image is None:
        coeffs = np.zeros((1, 3))
        coeffs[0] = 2.0 * math.sqrt(math.pi)  # a white sky of radiance 1
        return Probe(coeffs, lmax, occluded, offset, threads=request.threads)
    lights = pixel = None
    if sharp:
        found, image = cube.bright_lights(image, PROBE_LIGHTS)
        drawn, _ = shadowmap.pixel_lights(
            found.directions, found.energy, found.spread, found.share, limit=maps
        )
        lights = (found.directions[~drawn], found.energy[~drawn])
        pixel = (found.directions[drawn], found.energy[drawn])  # none drawn: no pixel part
    return Probe(
        sh.project_equirect(image, lmax),
        lmax,
        occluded,
        offset,
        lights=lights,
        pixel_lights=pixel,
        threads=request.threads,
    )


def _nothing_occludes(origins, directions):
    return np.zeros(len(origins), dtype=bool)


def _area(points, triangles) -> float:
    return float(_areas(np.asarray(points, dtype=np.float64), np.asarray(triangles, dtype=np.int64)).sum())


def shares(needs: dict, pool: int) -> dict:
    """The automatic budgets: ``pool`` vertices shared by the objects ``needs`` (name ->
    ``(error, area)``: the detail pilot's error and the object's area) in proportion to
    ``error^2 x area`` (what each adds to the scene's squared interpolation error). Returns
    name -> budget, largest need first (the order to refine them in; what one leaves unused goes
    to those after it, :func:`adapt`)."""
    weight = {name: float(error) ** 2 * float(area) for name, (error, area) in needs.items()}
    order = sorted(weight, key=lambda name: -weight[name])
    total = sum(weight.values())
    return {
        name: int(pool * weight[name] / total) if total > 0 else pool // max(len(order), 1) for name in order
    }


def adapt(scene, bake_plan, request, tracer, progress=None, *, slow: bool = False) -> tuple[dict, dict, list]:
    """The adaptive stage of a bake: per baked object, the detail pilot (:func:`detail_error`)
    and, where it misses more than :data:`DETAIL_SHARE` of the target (every object when
    ``request.adaptive`` is True), :func:`refine` within the object's limits (``slow``: the
    tracer casts rays one by one, Blender's BVH; Auto then adds no detail, and says why)
    (``request.limits``). Objects whose budget is automatic share one pool, the bake's objects'
    vertices over :data:`POOL_SHARE` (at least :data:`DEFAULT_BUDGET`, or the largest
    ``detail_pool`` of their methods),
    so that a bake costs at most about twice the unrefined one, given where interpolation
    misses most (:func:`shares`). Returns
    ``{name: Refinement}``, the reasons per object (topic 'detail') and the warnings (a budget
    reached)."""
    names = [(group.method, name) for group in bake_plan.groups for name in group.names]
    reasons, refinements, warnings = {}, {}, []
    if request.adaptive is False:
        return refinements, {name: [Reason("detail_not_asked")] for _, name in names}, warnings
    if request.adaptive == "AUTO" and slow:
        return refinements, {name: [Reason("detail_slow_backend")] for _, name in names}, warnings
    maps = {  # the per-pixel lights of each method (the options are one per method)
        group.method: methods.get(group.method).pixel_light_count(group.settings.options)
        for group in bake_plan.groups
    }
    offset = transfer.default_offset(scene.points)
    probes: dict = {}
    limit = DETAIL_SHARE * float(request.target)
    first = scene.triangles[:, 0] if len(scene.triangles) else np.zeros(0, dtype=np.int64)
    pilot = scaled(progress, 0.0, 0.1)
    wanted = {}  # name -> (probe, points, normals, triangles, error)
    for k, (method_name, name) in enumerate(names):
        limits = request.limits.get(name, Limits())
        if limits.budget is not None and limits.budget <= 0:
            reasons[name] = [Reason("detail_off")]
            continue
        lo, hi = scene.ranges[name]
        mine = (first >= lo) & (first < hi)
        if not mine.any():
            continue
        provides = methods.get(method_name).provides
        # the probe sees what it models, and not what its draw adds per pixel
        kind = ("shadows" in provides, "sharp_light" in provides, maps[method_name])
        if kind not in probes:
            occluded = tracer.occluded if kind[0] else None
            probes[kind] = _probe_for(request, bake_plan.lmax, kind[1], occluded, offset, maps=kind[2])
        probe = probes[kind]
        points, normals, triangles = scene.points[lo:hi], scene.normals[lo:hi], scene.triangles[mine] - lo
        error = detail_error(points, normals, triangles, probe)
        report(pilot, k + 1, len(names))
        if error <= limit and request.adaptive == "AUTO":
            reasons[name] = [Reason("detail_enough", {"error": error, "limit": limit})]
            continue
        wanted[name] = (probe, points, normals, triangles, error, limits)
    automatic = {name: (w[4], _area(w[1], w[3])) for name, w in wanted.items() if w[5].budget is None}
    method_of = {name: method_name for method_name, name in names}
    floor = max([DEFAULT_BUDGET] + [int(methods.get(method_of[name]).detail_pool or 0) for name in automatic])
    pool = max(floor, scene.count([name for _, name in names]) // POOL_SHARE)
    budgets = shares(automatic, pool)
    order = list(budgets) + [name for name in wanted if name not in budgets]
    left = pool
    for k, name in enumerate(order):
        share = scaled(progress, 0.1 + 0.9 * k / len(order), 0.1 + 0.9 * (k + 1) / len(order))
        probe, points, normals, triangles, error, limits = wanted[name]
        pooled = name in budgets
        if pooled:  # its share of what is left (what those before it left unused comes to it)
            rest = sum(budgets[n] for n in order[k:] if n in budgets)
            given = int(left * budgets[name] / rest) if rest > 0 else left
            limits = Limits(given, limits.min_edge)
            if given < max(MIN_SHARE_VERTICES, len(points) * MIN_SHARE):  # not worth probing it all
                values = {"error": error, "limit": limit, "budget": given, "pool": pool}
                reasons[name] = [Reason("detail_pool_spent", values)]
                report(share, 1, 1)
                continue
        result = refine(
            points, normals, triangles, probe, target=request.target, limits=limits, progress=share
        )
        if pooled:
            left -= result.added
        refinements[name] = result
        values = {
            "error": error,
            "limit": limit,
            "added": result.added,
            "rounds": result.rounds,
            "left": result.error,
            "worst": result.worst,
        }
        reasons[name] = [Reason("detail_refined", values)]
        if result.stopped == "budget":
            budget = {"object": name, "budget": result.limits.budget, "left": result.error, "pool": pool}
            code = "detail_pool" if pooled else "detail_budget"
            reasons[name].append(Reason(code, budget))
            warnings.append(Reason(code, budget))
        elif result.stopped == "smallest edge":
            reasons[name].append(Reason("detail_smallest_edge", {"edge": result.limits.min_edge}))
    return refinements, reasons, warnings
