"""Speed of the mathutils.bvhtree fallback against Embree on the same rays (needs Blender)."""

from __future__ import annotations

import importlib
import time

import numpy as np


def measure(vertices, triangles, points, normals, embree) -> str:
    import addon_utils

    module = next(m.__name__ for m in addon_utils.modules() if m.__name__.endswith(".prt"))
    bvh = importlib.import_module(module + ".bvh").BVHOccluder(vertices, triangles)
    from prt_addon import transfer

    rays = []

    def recording(o, d):
        rays.append((o.copy(), d.copy()))
        return embree.occluded(o, d)

    transfer.transfer_vectors(points, normals, 4, samples=256, occluded=recording, threads=1)
    n = sum(len(o) for o, _ in rays)
    start = time.perf_counter()
    slow = np.concatenate([bvh.occluded(o, d) for o, d in rays])
    t_bvh = time.perf_counter() - start
    start = time.perf_counter()
    fast = np.concatenate([embree.occluded(o, d) for o, d in rays])
    t_embree = time.perf_counter() - start
    return (
        f"Blender BVH fallback on {n:,} of the same rays: {n / t_bvh / 1e6:.2f} Mrays/s against Embree "
        f"{n / t_embree / 1e6:.2f} Mrays/s on one thread ({t_bvh / t_embree:.0f}x slower); "
        f"{int((slow != fast).sum())} rays disagree."
    )
