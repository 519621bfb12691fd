"""Blender's BVH (``mathutils.bvhtree``) as the fallback occlusion backend for baking.

Same contract as :meth:`prt_addon.raytrace.EmbreeOccluder.occluded` and ``intersect``, so the
engine takes either. Rays are cast one by one in Python, an order of magnitude slower than one
Embree thread (``benchmarks/results/transfer.md`` has the measured rate): a fallback for
platforms without an ``embreex`` wheel. It touches no Blender data, but ``mathutils`` is not
documented as thread-safe, so it runs with ``threads=1``.
"""

from __future__ import annotations

import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree

__all__ = ["BVHOccluder"]


class BVHOccluder:
    """Occlusion queries against a triangle mesh through ``mathutils.bvhtree``.

    Parameters
    ----------
    vertices : (V, 3) array_like of float
    triangles : (T, 3) array_like of int
    """

    def __init__(self, vertices, triangles):
        v = np.asarray(vertices, dtype=np.float64)
        t = np.asarray(triangles, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3 or len(t) == 0:
            raise ValueError(f"need (V, 3) vertices and (T, 3) triangles, got {v.shape} and {t.shape}")
        if t.min() < 0 or t.max() >= len(v):
            raise ValueError(f"triangle indices must lie in [0, {len(v) - 1}]")
        self._tree = BVHTree.FromPolygons(v.tolist(), t.tolist(), all_triangles=True, epsilon=0.0)
        self.n_triangles = len(t)
        self._corners = v[t]  # (T, 3, 3) for barycentric coordinates of hits

    def occluded(self, origins, directions, *, t_near: float = 0.0, t_far: float = np.inf) -> np.ndarray:
        """``(N,)`` bool: True where the ray hits a triangle within ``[t_near, t_far]``."""
        o = np.asarray(origins, dtype=np.float64)
        d = np.asarray(directions, dtype=np.float64)
        if o.ndim != 2 or o.shape[1] != 3 or o.shape != d.shape:
            raise ValueError(
                f"origins and directions must both have shape (N, 3), got {o.shape} and {d.shape}"
            )
        lengths = np.linalg.norm(d, axis=1)
        out = np.zeros(len(o), dtype=bool)
        cast = self._tree.ray_cast
        for i in range(len(o)):
            length = lengths[i]
            if not length > 0:
                continue
            start = o[i] + t_near * d[i]
            # ray_cast normalizes the direction: convert the parametric interval to a distance.
            distance = (t_far - t_near) * length
            hit = cast(Vector(start), Vector(d[i]), distance if np.isfinite(distance) else 1.0e30)
            out[i] = hit[0] is not None
        return out

    def intersect(self, origins, directions):
        """Nearest hit per ray: ``(prim, u, v)`` as :meth:`.prt_addon.raytrace.EmbreeOccluder.intersect`."""
        o = np.asarray(origins, dtype=np.float64)
        d = np.asarray(directions, dtype=np.float64)
        if o.ndim != 2 or o.shape[1] != 3 or o.shape != d.shape:
            raise ValueError(
                f"origins and directions must both have shape (N, 3), got {o.shape} and {d.shape}"
            )
        prim = np.full(len(o), -1, dtype=np.int64)
        points = np.zeros((len(o), 3))
        cast = self._tree.ray_cast
        for i in range(len(o)):
            location, _normal, index, _distance = cast(Vector(o[i]), Vector(d[i]))
            if index is not None:
                prim[i] = index
                points[i] = location
        hit = prim >= 0
        u = np.zeros(len(o))
        v = np.zeros(len(o))
        if hit.any():
            a, b, c = (self._corners[prim[hit], k] for k in range(3))
            e1, e2, q = b - a, c - a, points[hit] - a
            d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
            q1, q2 = (q * e1).sum(1), (q * e2).sum(1)
            det = d11 * d22 - d12 * d12
            safe = np.where(det != 0, det, 1.0)
            u[hit] = np.where(det != 0, (d22 * q1 - d12 * q2) / safe, 0.0)
            v[hit] = np.where(det != 0, (d11 * q2 - d12 * q1) / safe, 0.0)
        return prim, u, v
