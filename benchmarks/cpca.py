"""Clustered PCA of transfer: compression error against fit time (Sloan et al. 2003).

Writes benchmarks/results/cpca.md. Data: shadowed SH transfer at lmax 8 (256 rays) of a bumpy
sphere on a floor (benchmarks/bench_transfer.py's scene) at about 10k and 100k vertices. Error:
the shading error of the compressed transfer against the uncompressed transfer (relative RMSE of
``T . L`` over the vertices), per bundled HDRI at 4 rotations each, so it is the codec's own
error, not an error against Cycles. Goal (issue 12): 100k vertices at lmax 8 in at most 30 s on
2 cores at 1% shading error. Command: ./dev bench cpca.
"""

from __future__ import annotations

import os
import time

import numpy as np
from bench_transfer import scene
from common import bundled_hdris, load_hdri, machine, write

from prt_addon import raytrace, sh, transfer
from prt_addon.methods.glossy import cpca

LMAX = 8
CONFIGS = ((1, 24), (64, 24), (256, 16), (256, 8))
GOAL_SECONDS = 30.0
GOAL_ERROR = 0.01


def probes(lmax):
    """``{name: (n, 12)}``: each bundled HDRI's SH at 4 rotations, 3 channels."""
    out = {}
    for name, path in sorted(bundled_hdris().items()):
        coeffs = sh.project_equirect(load_hdri(path), lmax)
        cols = [sh.rotation_matrix_z(k * np.pi / 2, lmax) @ coeffs for k in range(4)]
        out[name] = np.concatenate(cols, axis=1)
    return out


def main() -> None:
    lights = probes(LMAX)
    names = list(lights)
    every = np.concatenate([lights[n] for n in names], axis=1)
    lines = [
        "# Clustered PCA of transfer",
        "",
        f"Machine: {machine()}. Command: `./dev bench cpca`. Shadowed SH transfer at lmax {LMAX} (81",
        "coefficients, 256 rays) of a bumpy sphere on a floor. Error: shading error of the compressed",
        "transfer against the uncompressed one (relative RMSE of `T . L` over the vertices) under each",
        "bundled HDRI at 4 rotations: the codec's own error, not an error against Cycles. Fit: k-means,",
        "per-cluster PCA and 3 rounds of reassignment by reconstruction error, on all cores.",
        "",
        f"Goal: 100k vertices in at most {GOAL_SECONDS:.0f} s at {GOAL_ERROR:.0%} shading error.",
        "",
        "| vertices | clusters x vectors | fit, s | error, all maps | "
        + " | ".join(names)
        + " | bytes a vertex | tables, KB | relight, ms |",
        "|---:|---|---:|---:|" + "---:|" * len(names) + "---:|---:|---:|",
    ]
    verdict = []
    for n_lat, n_lon in ((72, 140), (224, 448)):
        vertices, triangles, points, normals = scene(n_lat, n_lon)
        occluder = raytrace.EmbreeOccluder(vertices, triangles)
        start = time.perf_counter()
        x = transfer.transfer_vectors(points, normals, LMAX, samples=256, occluded=occluder.occluded)
        bake = time.perf_counter() - start
        print(f"cpca: {len(points):,} vertices baked in {bake:.1f} s", flush=True)
        light0 = lights[names[0]][:, 0]
        for clusters, vectors in CONFIGS:
            start = time.perf_counter()
            model = cpca.fit(x, clusters, vectors)
            seconds = time.perf_counter() - start
            errors = [cpca.shading_error(x, model, lights[n]) for n in names]
            total = cpca.shading_error(x, model, every)
            relight = min(_timed(model.apply, light0) for _ in range(5))
            lines.append(
                f"| {len(points):,} | {model.n_clusters} x {model.n_vectors} | {seconds:.1f} | {total:.2%} | "
                + " | ".join(f"{e:.2%}" for e in errors)
                + f" | {model.nbytes_per_vertex} | {model.table_nbytes / 1024:.0f} | {relight * 1e3:.1f} |"
            )
            print(f"cpca: {len(points):,} {clusters}x{vectors}: {seconds:.1f} s, {total:.2%}", flush=True)
            if len(points) > 50_000 and (clusters, vectors) == (256, 16):
                met = seconds <= GOAL_SECONDS and total <= GOAL_ERROR
                verdict.append(
                    f"At {len(points):,} vertices, 256 x 16: {seconds:.1f} s and {total:.2%}"
                    f" ({'goal met' if met else 'goal missed'}; uncompressed {4 * x.shape[1]} bytes a vertex)."
                )
    lines += ["", *verdict, "", f"Relight: `model.apply(L)` for one channel ({os.cpu_count()} cores)."]
    print(write("cpca.md", "\n".join(lines) + "\n"))


def _timed(fn, *args) -> float:
    start = time.perf_counter()
    fn(*args)
    return time.perf_counter() - start


if __name__ == "__main__":
    main()
