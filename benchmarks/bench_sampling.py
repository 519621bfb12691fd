"""Why rotated spherical-Fibonacci sampling: transfer error against sample count.

Shadowed transfer (lmax 4, 25 coefficients) of 2,000 vertices of the bench_transfer scene (a
bumpy sphere on a floor), for three direction sets of the same size per vertex:
uniform random (independent per vertex), one fixed spherical-Fibonacci set for every vertex, and
the baker's choice (a hemisphere Fibonacci set in each vertex's frame with a random twist about
the normal, half as many directions, all of them in the upper hemisphere, so the same rays).
Reference: the baker at 32,768 rays per vertex. Error: relative L2 over all vertices and
coefficients. Writes benchmarks/results/sampling.md. Command: ./dev bench.
"""

from __future__ import annotations

import math

import numpy as np
from bench_transfer import scene
from common import machine, write

from prt_addon import raytrace, sh, transfer, windowing

LMAX = 4


def transfer_with(points, normals, occ, directions_per_vertex):
    """Reference implementation for arbitrary per-vertex direction sets (V, S, 3), full sphere."""
    v, s, _ = directions_per_vertex.shape
    cos = np.einsum("vj,vsj->vs", normals, directions_per_vertex)
    upper = cos > 0
    vi, si = np.nonzero(upper)
    hit = occ.occluded(points[vi] + 1e-4 * normals[vi], directions_per_vertex[vi, si])
    w = np.where(upper, cos, 0.0)
    w[vi[hit], si[hit]] = 0.0
    basis = sh.evaluate_basis(directions_per_vertex.reshape(-1, 3), LMAX).reshape(v, s, -1)
    return 4 * math.pi / s * np.einsum("vs,vsk->vk", w, basis)


def main() -> None:
    vertices, triangles, points, normals = scene()
    rng = np.random.default_rng(0)
    pick = rng.choice(len(points), 2000, replace=False)
    points, normals = points[pick], normals[pick]
    occ = raytrace.EmbreeOccluder(vertices, triangles)
    reference = transfer.transfer_vectors(
        points, normals, LMAX, samples=32768, occluded=occ.occluded, offset=1e-4, seed=99
    )
    norm = np.linalg.norm(reference)
    lines = [
        "# Sampling: transfer error against directions per vertex",
        "",
        f"Machine: {machine()}. Command: `./dev bench`. Relative L2 error of shadowed transfer (lmax {LMAX})",
        "over 2,000 vertices against the baker at 32,768 rays per vertex. The sphere sets' directions cover the",
        "sphere and about half of them become rays; the baker casts that many rays on the hemisphere.",
        "",
        "| directions per vertex | uniform random | one Fibonacci set | per-vertex twisted hemisphere set (baker) |",
        "|---:|---:|---:|---:|",
    ]
    for total in (256, 1024, 4096):
        uniform = rng.normal(size=(len(points), total, 3))
        uniform /= np.linalg.norm(uniform, axis=2, keepdims=True)
        fixed = np.broadcast_to(windowing.fibonacci_sphere(total), (len(points), total, 3))
        errors = [
            np.linalg.norm(transfer_with(points, normals, occ, uniform) - reference) / norm,
            np.linalg.norm(transfer_with(points, normals, occ, np.ascontiguousarray(fixed)) - reference)
            / norm,
            np.linalg.norm(
                transfer.transfer_vectors(
                    points, normals, LMAX, samples=total // 2, occluded=occ.occluded, offset=1e-4
                )
                - reference
            )
            / norm,
        ]
        lines.append(f"| {total} | " + " | ".join(f"{100 * e:.2f}%" for e in errors) + " |")
    lines += [
        "",
        "One fixed Fibonacci set repeats the same directions at every vertex, so its error is correlated",
        "between neighbouring vertices; the baker's twisted hemisphere sets decorrelate it. Uniform random",
        "directions need far more for the same error.",
        "",
    ]
    print(write("sampling.md", "\n".join(lines)))


if __name__ == "__main__":
    main()
