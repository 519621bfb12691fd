"""Speed of shadowed transfer baking against raw Embree occlusion on the same rays.

Writes benchmarks/results/transfer.md. Scene: a bumpy sphere (radius 1) on a floor, generated
here; vertices of the sphere are baked at lmax 4 and 8. Command: ./dev bench.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from common import machine, write

from prt_addon import raytrace, transfer


def scene(n_lat=64, n_lon=128):
    theta = np.linspace(0.0, np.pi, n_lat)
    phi = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    r = 1.0 + 0.08 * np.sin(5 * t) * np.cos(7 * p)
    pts = np.stack([r * np.sin(t) * np.cos(p), r * np.sin(t) * np.sin(p), 1.1 + r * np.cos(t)], -1).reshape(
        -1, 3
    )
    idx = np.arange(n_lat * n_lon).reshape(n_lat, n_lon)
    a, b = idx[:-1], np.roll(idx, -1, axis=1)[:-1]
    c, d = np.roll(idx, -1, axis=1)[1:], idx[1:]
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    floor = np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0.0]])
    vertices = np.concatenate([pts, floor])
    triangles = np.concatenate(
        [tris, [[len(pts), len(pts) + 1, len(pts) + 2], [len(pts), len(pts) + 2, len(pts) + 3]]]
    )
    normals = pts - np.array([0, 0, 1.1])
    return vertices, triangles, pts, normals / np.linalg.norm(normals, axis=1)[:, None]


def main() -> None:
    vertices, triangles, points, normals = scene()
    occluder = raytrace.EmbreeOccluder(vertices, triangles)
    samples = 512
    lines = [
        "# Transfer baking speed",
        "",
        f"Machine: {machine()}. Command: `./dev bench`. Scene: {len(points)} vertices baked, {len(triangles)} triangles,",
        f"{samples} rays per vertex (shadowed). Best of three runs of each, interleaved.",
        "",
        "| lmax | threads | bake, s | rays | bake Mrays/s | raw Embree Mrays/s, same rays | ratio |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for lmax in (4, 8):
        for threads in (1, 2):
            rays = []

            def recording(o, d, rays=rays):
                rays.append((o.copy(), d.copy()))
                return occluder.occluded(o, d)

            transfer.transfer_vectors(points, normals, lmax, samples=samples, occluded=recording, threads=1)
            n_rays = sum(len(o) for o, _ in rays)
            bake = raw = float("inf")
            for _ in range(3):  # best of three of each, interleaved: the machine is shared
                start = time.perf_counter()
                transfer.transfer_vectors(
                    points, normals, lmax, samples=samples, occluded=occluder.occluded, threads=threads
                )
                bake = min(bake, time.perf_counter() - start)
                start = time.perf_counter()
                with ThreadPoolExecutor(max_workers=threads) as pool:
                    list(pool.map(lambda r: occluder.occluded(*r), rays))
                raw = min(raw, time.perf_counter() - start)
            lines.append(
                f"| {lmax} | {threads} | {bake:.2f} | {n_rays:,} | {n_rays / bake / 1e6:.2f} | {n_rays / raw / 1e6:.2f} | {raw / bake:.2f} |"
            )
    # The BVH fallback needs bpy's mathutils; measured when this runs inside Blender (./dev bench).
    try:
        import addon_utils  # noqa: F401  (only inside Blender)
        import bvh_probe
    except ImportError:
        bvh_probe = None
    if bvh_probe is not None:
        lines += ["", bvh_probe.measure(vertices, triangles, points[:256], normals[:256], occluder)]
    print(write("transfer.md", "\n".join(lines) + "\n"))


if __name__ == "__main__":
    main()
