"""Finer bounce sources: subdivide coarse occluders for the interreflection pass only.

Interreflected transfer gathers a bounce from the hit triangle's vertices, interpolated
(:func:`prt_addon.transfer.interreflected_transfer`), so a coarse surface next to a finely
tessellated object smears its contact shadow in the light it reflects. Splitting each of its
triangles into ``n * n`` (the same flat surface, so tracing is unchanged) gives the gather
vertices where the light varies. The new vertices are appended after the scene's, so every
object's vertex range, and so its transfer, stays where it was; they are bounce sources only and
are never stored.

Conventions as in :mod:`prt_addon.transfer` (world space, triangles wound as given).
"""

from __future__ import annotations

import numpy as np

__all__ = ["subdivide", "lattice"]


def lattice(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric lattice of a triangle split ``n`` ways per edge.

    Returns
    -------
    ij : (K, 2) ndarray of int
        Lattice points ``(i, j)``, ``i + j <= n``: the point ``a + i/n (b - a) + j/n (c - a)``.
    triangles : (n * n, 3) ndarray of int
        Sub-triangles as indices into ``ij``, wound like ``(a, b, c)``.
    """
    ij = np.array([(i, j) for i in range(n + 1) for j in range(n + 1 - i)], dtype=np.int64)
    index = {(int(i), int(j)): k for k, (i, j) in enumerate(ij)}
    tris = []
    for i in range(n):
        for j in range(n - i):
            tris.append((index[i, j], index[i + 1, j], index[i, j + 1]))
            if i + j < n - 1:
                tris.append((index[i + 1, j], index[i + 1, j + 1], index[i, j + 1]))
    return ij, np.array(tris, dtype=np.int64)


def subdivide(
    points, normals, triangles, albedo, splits
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Split triangle ``t`` into ``splits[t] ** 2`` (1 keeps it), sharing vertices along edges.

    Parameters
    ----------
    points, normals : (P, 3) array_like
    triangles : (T, 3) array_like of int
    albedo : (T, C) array_like
        Per-triangle rows (the albedo, or every surface input stacked), copied to the
        sub-triangles.
    splits : (T,) array_like of int
        Splits per edge of each triangle. Where neighbours do not agree on their shared edge
        (the bounce-source split gives each triangle near a receiver its own count), the finer
        side has T-junctions: its points lie on the coarser side's edge, so rays see no gap (at
        most a float's hairline), and light interpolated across the edge may step there.

    Returns
    -------
    points, normals : (P + Q, 3) ndarray of float64
        The first P rows are the input; normals of new vertices interpolate the corners'
        (normalized; zero where they cancel).
    triangles : (T', 3) ndarray of int64
    albedo : (T', C) ndarray of float64
    """
    p = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.int64)
    rho = np.asarray(albedo, dtype=np.float64)
    counts = np.asarray(splits, dtype=np.int64)
    if counts.shape != (len(tris),) or (counts < 1).any():
        raise ValueError(f"need one split count >= 1 per triangle, got shape {counts.shape}")
    keep = counts == 1
    out_tris = [tris[keep]]
    out_rho = [rho[keep]]
    new_points: list = []
    new_normals: list = []
    edge_vertices: dict = {}
    next_id = len(p)
    lattices: dict = {}
    for t in np.flatnonzero(~keep):
        n = int(counts[t])
        if n not in lattices:
            lattices[n] = lattice(n)
        ij, sub = lattices[n]
        a, b, c = (int(v) for v in tris[t])
        ids = np.empty(len(ij), dtype=np.int64)
        for k, (i, j) in enumerate(ij):
            i, j = int(i), int(j)
            if (i, j) == (0, 0):
                ids[k] = a
                continue
            if (i, j) == (n, 0):
                ids[k] = b
                continue
            if (i, j) == (0, n):
                ids[k] = c
                continue
            if j == 0:  # on edge a-b, i steps from a
                key = (min(a, b), max(a, b), n, i if a < b else n - i)
            elif i == 0:  # on edge a-c, j steps from a
                key = (min(a, c), max(a, c), n, j if a < c else n - j)
            elif i + j == n:  # on edge b-c, j steps from b
                key = (min(b, c), max(b, c), n, j if b < c else n - j)
            else:
                key = None
            if key is not None and key in edge_vertices:
                ids[k] = edge_vertices[key]
                continue
            u, v = i / n, j / n
            w = 1.0 - u - v
            new_points.append(w * p[a] + u * p[b] + v * p[c])
            normal = w * nrm[a] + u * nrm[b] + v * nrm[c]
            length = np.linalg.norm(normal)
            new_normals.append(normal / length if length > 1e-12 else np.zeros(3))
            ids[k] = next_id
            if key is not None:
                edge_vertices[key] = next_id
            next_id += 1
        out_tris.append(ids[sub])
        out_rho.append(np.repeat(rho[t][None], len(sub), axis=0))
    if new_points:
        p = np.concatenate([p, np.array(new_points)])
        nrm = np.concatenate([nrm, np.array(new_normals)])
    return p, nrm, np.concatenate(out_tris), np.concatenate(out_rho)
