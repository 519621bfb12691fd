"""Blender's BVH (``mathutils.bvhtree``) as the fallback occlusion backend for baking.

Same contract as :meth:`.prt_addon.raytrace.EmbreeOccluder.occluded`, so the engine's
:func:`.prt_addon.transfer.transfer_vectors` takes either. Rays are cast one by one in Python
(about 0.26 M rays/s, roughly 17 times slower than one Embree thread): a fallback for platforms
without an ``embreex`` wheel. It touches no Blender data, but ``mathutils`` is not documented as
thread-safe, so use it with ``threads=1``.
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
