"""Light from emissive surfaces: what the scene's emitters shed on the baked objects.

Emission does not turn with the HDRI: the relight adds it as a constant. An object's own
emission (Emission Color x Emission Strength: the radiance Cycles gives it) is drawn as it is
(the bridge reads it from the materials). The light it sheds on the baked objects is gathered
here once per vertex, as the irradiance

    E(x) = integral over the hemisphere of L_e(hit) cos(theta) d omega

where ``L_e`` is the emission of the triangle a ray hits first (either side: Cycles' mesh
emission is two-sided), by cosine-weighted rays (Malley's method on a spherical-Fibonacci disc,
turned by a random angle per vertex) and points sampled on the emitters by their power,
combined by multiple importance sampling (:func:`gather`), and relit as ``albedo / pi * E``
(diffuse reflection, one bounce of emitted light).

:func:`shed` decides per baked object whether the emitters light it by more than the bounce
threshold (``BOUNCE_SHARE x target`` of its unshadowed sky light, as a bounce is judged) and
gathers it; below that, a reason says it was left out.

Conventions as in :mod:`prt_addon.transfer` (world space, Z up, linear radiance).
"""

from __future__ import annotations

import math

import numpy as np

from . import sh, transfer
from .progress import report
from .reasons import Reason, add_wording

__all__ = ["SAMPLES", "cosine_disc", "gather", "gather_reference", "emitters", "shed"]

#: Rays per vertex of the gather.
SAMPLES = 256
#: Vertices per batch of the gather.
CHUNK = 512

add_wording(
    {
        "emission_gathered": (
            "the scene's emitters ({sources}) light it by {share:.1%} of its sky light (over {threshold:.1%}):"
            " gathered with {samples} rays a vertex"
        ),
        "emission_negligible": (
            "the scene's emitters ({sources}) light it by only {share:.2%} of its sky light (under"
            " {threshold:.1%}): left out"
        ),
    }
)


def cosine_disc(n: int) -> np.ndarray:
    """``n`` cosine-distributed directions about +Z, ``(n, 3)`` float64: a spherical-Fibonacci
    spiral on the unit disc (equal areas) lifted onto the hemisphere (Malley's method)."""
    if n < 1:
        raise ValueError(f"n must be positive, got {n}")
    i = np.arange(n) + 0.5
    r = np.sqrt(i / n)
    phi = i * (math.pi * (3.0 - math.sqrt(5.0)))
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(0.0, 1.0 - r * r))], axis=1)


def _frames(normals: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """``(V, 3, 3)`` orthonormal frames whose third row is each unit normal (Duff et al. 2017's
    branchless basis), turned about it by ``twist`` radians."""
    x, y, z = normals[:, 0], normals[:, 1], normals[:, 2]
    sign = np.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    t = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=1)
    s = np.stack([b, sign + y * y * a, -y], axis=1)
    c, d = np.cos(twist)[:, None], np.sin(twist)[:, None]
    return np.stack([c * t + d * s, -d * t + c * s, normals], axis=1)


def _luminance(rgb: np.ndarray) -> np.ndarray:
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


class _Emitters:
    """The scene's emissive triangles as :func:`gather` samples them: corners, unit normals,
    emitted radiance and luminance, and the light samples' density (per unit area:
    ``P_t / (P A_t)``, triangles chosen by power ``P_t``) and their cumulative distribution."""

    def __init__(self, vertices, triangles, emission):
        verts = np.asarray(vertices, dtype=np.float64)
        tris = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        self.emission = np.asarray(emission, dtype=np.float64).reshape(-1, 3)
        self.corners = verts[tris] if len(tris) else np.zeros((0, 3, 3))
        cross = np.cross(self.corners[:, 1] - self.corners[:, 0], self.corners[:, 2] - self.corners[:, 0])
        areas = 0.5 * np.linalg.norm(cross, axis=1)
        self.unit = np.where(areas[:, None] > 0, cross / np.maximum(2.0 * areas, 1e-300)[:, None], 0.0)
        self.lum = np.maximum(_luminance(self.emission), 0.0)
        power = self.lum * areas
        self.total = float(power.sum())
        self.density = self.lum / self.total if self.total > 0 else self.lum
        self.cdf = np.cumsum(power) / self.total if self.total > 0 else power

    def solid_density(self, prim, origins, directions, hit_points) -> np.ndarray:
        """A light sample's density per solid angle towards each hit on triangle ``prim``."""
        r2 = np.einsum("ij,ij->i", hit_points - origins, hit_points - origins)
        cos_y = np.abs(np.einsum("ij,ij->i", self.unit[prim], directions))
        return self.density[prim] * r2 / np.maximum(cos_y, 1e-12)

    def sample(self, rng, count: int):
        """``count`` points on the emitters: their triangles and positions."""
        t = np.minimum(np.searchsorted(self.cdf, rng.random(count), side="right"), len(self.cdf) - 1)
        a, b = rng.random(count), rng.random(count)
        flip = a + b > 1.0
        a, b = np.where(flip, 1.0 - a, a), np.where(flip, 1.0 - b, b)
        c = self.corners[t]
        return t, c[:, 0] + a[:, None] * (c[:, 1] - c[:, 0]) + b[:, None] * (c[:, 2] - c[:, 0])


def _cosine_part(emitters, intersect, x, nx, frames, base, n_light) -> np.ndarray:
    """The cosine-weighted rays' share of :func:`gather` (balance heuristic), ``(v, 3)``."""
    n_bsdf = len(base)
    d = np.einsum("kj,vjd->vkd", base, frames).reshape(-1, 3)
    o = np.repeat(x, n_bsdf, axis=0)
    prim, bu, bv = (np.asarray(a) for a in intersect(o.astype(np.float32), d.astype(np.float32))[:3])
    prim = prim.astype(np.int64)
    radiance = np.zeros((len(prim), 3))
    hit = prim >= 0
    hit[hit] &= emitters.lum[prim[hit]] > 0.0
    if hit.any():
        t = prim[hit]
        w = np.stack([1.0 - bu[hit] - bv[hit], bu[hit], bv[hit]], axis=1).astype(np.float64)
        y = np.einsum("kc,kcd->kd", w, emitters.corners[t])
        cos_x = np.maximum(np.einsum("ij,ij->i", d[hit], np.repeat(nx, n_bsdf, axis=0)[hit]), 0.0)
        p_b = n_bsdf * cos_x / math.pi
        p_l = n_light * emitters.solid_density(t, o[hit], d[hit], y)
        radiance[hit] = emitters.emission[t] * (cos_x / np.maximum(p_b + p_l, 1e-300))[:, None]
    return radiance.reshape(len(x), n_bsdf, 3).sum(axis=1)


def _light_part(emitters, intersect, x, nx, rng, n_bsdf, n_light) -> np.ndarray:
    """The emitter samples' share of :func:`gather` (balance heuristic), ``(v, 3)``: a sample
    counts where the nearest hit towards it is its own triangle."""
    t, y = emitters.sample(rng, len(x) * n_light)
    o = np.repeat(x, n_light, axis=0)
    to = y - o
    r = np.linalg.norm(to, axis=1)
    d = to / np.maximum(r, 1e-300)[:, None]
    cos_x = np.einsum("ij,ij->i", d, np.repeat(nx, n_light, axis=0))
    radiance = np.zeros((len(t), 3))
    k = np.flatnonzero((cos_x > 0.0) & (r > 0.0))
    if len(k):
        k = k[np.asarray(intersect(o[k].astype(np.float32), d[k].astype(np.float32))[0]) == t[k]]
    if len(k):
        p_l = n_light * emitters.solid_density(t[k], o[k], d[k], y[k])
        p_b = n_bsdf * cos_x[k] / math.pi
        radiance[k] = emitters.emission[t[k]] * (cos_x[k] / np.maximum(p_b + p_l, 1e-300))[:, None]
    return radiance.reshape(len(x), n_light, 3).sum(axis=1)


def gather(
    points,
    normals,
    vertices,
    triangles,
    emission,
    intersect,
    *,
    samples: int = SAMPLES,
    offset: float | None = None,
    seed: int = 0,
    threads: int | None = None,
    progress=None,
) -> np.ndarray:
    """The irradiance the emitters shed on each point, ``(V, 3)`` float64 (see the module
    docstring).

    Two estimators share ``samples`` rays a point, combined by multiple importance sampling
    (Veach and Guibas 1995, the balance heuristic: each sample weighs ``L cos / (N_b p_b + N_l
    p_l)``): cosine-weighted directions, which find large and near emitters, and points on the
    emitters chosen by their power (emission luminance times area) and then uniformly on the
    triangle, which find small and bright ones.

    Parameters
    ----------
    points, normals : (V, 3) array_like
        Receivers (world space; zero or non-finite normals receive nothing).
    vertices, triangles : (P, 3), (T, 3) array_like
        The traced scene (what ``intersect`` reports triangle indices of).
    emission : (T, 3) array_like
        Each triangle's emitted radiance (linear RGB).
    intersect : callable
        ``intersect(origins, directions) -> (prim, u, v)``, nearest hits (prim -1: none).
    samples : int
        Rays per point (half of each kind).
    """
    p, n, valid, offset = transfer.clean_inputs(points, normals, offset)
    if samples < 2:
        raise ValueError(f"samples must be at least 2, got {samples}")
    emitters = _Emitters(vertices, triangles, emission)
    out = np.zeros((len(p), 3))
    if not emitters.total > 0:
        return out
    n_bsdf = samples // 2
    n_light = samples - n_bsdf
    base = cosine_disc(n_bsdf)
    rng = np.random.default_rng(seed)
    twist = rng.uniform(0.0, 2.0 * math.pi, size=len(p))
    members = np.flatnonzero(valid)
    tasks = [members[lo : lo + CHUNK] for lo in range(0, len(members), CHUNK)]
    seeds = {
        int(task[0]): int(s) for task, s in zip(tasks, rng.integers(0, 2**63 - 1, len(tasks)), strict=True)
    }

    def run(idx):
        x, nx = p[idx] + offset * n[idx], n[idx]
        light = _cosine_part(emitters, intersect, x, nx, _frames(nx, twist[idx]), base, n_light)
        rays = np.random.default_rng(seeds[int(idx[0])])
        return light + _light_part(emitters, intersect, x, nx, rays, n_bsdf, n_light)

    done = [0]

    def batch_done(idx, result):
        out[idx] = result
        done[0] += len(idx)
        report(progress, done[0], len(p))

    transfer.run_batches(run, tasks, threads, batch_done)
    return out


def gather_reference(points, normals, triangles, vertices, emission, *, rings: int = 64):
    """Independent quadrature of :func:`gather` for tests: the midpoint rule on a
    ``rings x 2 rings`` grid in (polar, azimuth) about each normal, weighted by
    ``cos sin dtheta dphi``, traced by :func:`prt_addon.raytrace.intersect_reference`."""
    from .raytrace import intersect_reference

    theta = (np.arange(rings) + 0.5) * (0.5 * math.pi / rings)
    phi = (np.arange(2 * rings) + 0.5) * (math.pi / rings)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    local = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1).reshape(-1, 3)
    weight = (np.cos(th) * np.sin(th)).ravel() * (0.5 * math.pi / rings) * (math.pi / rings)
    out = []
    for x, normal in zip(np.asarray(points, float), np.asarray(normals, float), strict=True):
        frame = _frames(normal[None, :] / np.linalg.norm(normal), np.zeros(1))[0]
        d = local @ frame
        prim, _u, _v = intersect_reference(vertices, triangles, np.tile(x + 1e-6 * normal, (len(d), 1)), d)
        radiance = np.where((prim >= 0)[:, None], np.asarray(emission)[np.maximum(prim, 0)], 0.0)
        out.append((radiance * weight[:, None]).sum(axis=0))
    return np.array(out)


def _sky_irradiance(normals, environment) -> np.ndarray:
    """Each normal's unshadowed irradiance from the environment (``(H, W, 3)``; None: a white
    sky of radiance 1), ``(V, 3)`` (order 2 holds irradiance to about 1%)."""
    if environment is None:
        coeffs = np.zeros((9, 3))
        coeffs[0] = 2.0 * math.sqrt(math.pi)
    else:
        coeffs = sh.project_equirect(environment, 2)
    return np.maximum(transfer.unshadowed_exact(normals, 2) @ coeffs[:9], 0.0)


def shed(
    scene, names, intersect, *, threshold: float, environment=None, names_of=None, threads=None, progress=None
):
    """Per baked object (``names``), the emitters' irradiance at its vertices where it is more
    than ``threshold`` of its sky light (RMS), and the reasons (topic 'emission'). Returns
    ``({name: (V, 3) float32}, {name: [Reason]})``; nothing where the scene has no emitter
    (``scene.surface['emission']`` absent or zero). ``names_of(triangle mask) -> str`` names the
    emitting objects for the reasons."""
    if not emitters(scene):
        return {}, {}
    emission = np.asarray(scene.surface["emission"], dtype=np.float64)
    sources = names_of(np.any(emission > 0.0, axis=1)) if names_of is not None else "emissive faces"
    gathered, reasons = {}, {}
    for k, name in enumerate(names):
        lo, hi = scene.ranges[name]
        part = _part(progress, k, len(names))
        light = gather(
            scene.points[lo:hi], scene.normals[lo:hi], scene.points, scene.triangles, emission, intersect,
            threads=threads, progress=part,
        )  # fmt: skip
        sky = _sky_irradiance(
            transfer.clean_inputs(scene.points[lo:hi], scene.normals[lo:hi], None)[1], environment
        )
        reference = float(np.sqrt(np.mean(sky**2)))
        share = float(np.sqrt(np.mean(light**2))) / reference if reference > 0 else math.inf
        values = {"sources": sources, "share": share, "threshold": threshold, "samples": SAMPLES}
        if share > threshold:
            gathered[name] = light.astype(np.float32)
            reasons[name] = [Reason("emission_gathered", values)]
        else:
            reasons[name] = [Reason("emission_negligible", values)]
    return gathered, reasons


def _part(progress, k: int, n: int):
    from .progress import scaled

    return scaled(progress, k / n, (k + 1) / n)


def emitters(scene) -> bool:
    """Whether any triangle of ``scene`` emits (``surface['emission']`` above 0)."""
    emission = scene.surface.get("emission")
    return emission is not None and bool(np.any(np.asarray(emission) > 0.0))
