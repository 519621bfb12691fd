"""Diffuse transfer vectors (Sloan, Kautz and Snyder, "Precomputed Radiance Transfer for
Real-Time Rendering in Dynamic, Low-Frequency Lighting Environments", SIGGRAPH 2002).

For a vertex with normal ``n`` the transfer vector is

    T_k = integral Y_k(w) V(w) max(0, n . w) dw      (shadowed)
    T_k = integral Y_k(w) max(0, n . w) dw           (unshadowed; closed form A_l Y_k(n))

so that the irradiance under lighting ``L = sum_k L_k Y_k`` is ``E = T . L`` and the outgoing
radiance of a Lambertian surface is ``albedo / pi * E``.

Sampling: a spherical Fibonacci set of ``2 * samples`` directions over the whole sphere, of which
about ``samples`` fall in each vertex's upper hemisphere and become rays. ``n_sets`` randomly
rotated copies of the set are assigned to vertices at random, which decorrelates the error of
neighbouring vertices, while the SH basis of each set is evaluated once, so projecting the
visibility is a matrix product (``(vertices, directions) @ (directions, coefficients)``) and never
the bottleneck next to ray casting.

Self-intersection: rays start at ``point + offset * normal``; the default offset is ``1e-5`` of the
scene's bounding-box diagonal, and at least ``4e-6`` of its largest coordinate (float32 spacing in
Embree), so it scales with the scene (tested at 1e-3 and 1e3 units).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import blas, sh, windowing
from .progress import report

__all__ = [
    "unshadowed_exact",
    "sample_sets",
    "transfer_vectors",
    "hemisphere_fibonacci",
    "frame_rotations",
    "rotate_rows",
    "interreflected_transfer",
    "default_offset",
]

#: ``occluded(origins, directions) -> (N,) bool``: True where a ray hits geometry.
Occluder = Callable[[np.ndarray, np.ndarray], np.ndarray]


def unshadowed_exact(normals, lmax: int, dtype=np.float64, chunk: int = 16384, out=None) -> np.ndarray:
    """Closed-form unshadowed transfer ``A_l Y_lm(n)`` (Funk-Hecke), ``(V, (lmax + 1) ** 2)`` of
    ``dtype`` (evaluated in float64, ``chunk`` rows at a time, so a float32 result of a million
    vertices at lmax 20 needs no float64 copy of its size), or written into ``out`` (zeroed,
    of that shape, e.g. :func:`prt_addon.codecs.sh_vector.allocate`).

    Zero or non-finite normals (loose vertices) give a zero transfer vector.
    """
    n = np.asarray(normals, dtype=np.float64)
    norms = np.linalg.norm(n, axis=1) if n.ndim == 2 else np.zeros(0)
    valid = np.isfinite(norms) & (norms > 1e-20)
    out = np.zeros((len(n), sh.n_coeffs(lmax)), dtype=dtype) if out is None else _check_out(out, len(n), lmax)
    ls, _ = sh.degrees_orders(lmax)
    zonal = sh.clamped_cosine_zonal(lmax)[ls][None, :]
    rows = np.flatnonzero(valid)
    for start in range(0, len(rows), chunk):
        part = rows[start : start + chunk]
        out[part] = sh.evaluate_basis(n[part], lmax) * zonal
    return out


def _check_out(out, n_vertices: int, lmax: int) -> np.ndarray:
    if not isinstance(out, np.ndarray) or out.shape != (n_vertices, sh.n_coeffs(lmax)):
        raise ValueError(f"out must be an array of shape {(n_vertices, sh.n_coeffs(lmax))}")
    return out


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def sample_sets(samples: int, n_sets: int, seed: int = 0) -> np.ndarray:
    """``n_sets`` randomly rotated spherical Fibonacci sets of ``2 * samples`` directions.

    Returns
    -------
    (n_sets, 2 * samples, 3) ndarray of float64
    """
    if samples < 1 or n_sets < 1:
        raise ValueError(f"samples and n_sets must be positive, got {samples} and {n_sets}")
    rng = np.random.default_rng(seed)
    base = windowing.fibonacci_sphere(2 * samples)
    return np.stack([base @ _random_rotation(rng).T for _ in range(n_sets)])


def default_offset(points) -> float:
    """Ray-origin offset along the normal: ``max(1e-5 diagonal, 4e-6 max |coordinate|, 1e-12)``."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 0:
        return 1e-12
    diagonal = float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))
    return max(1e-5 * diagonal, 4e-6 * float(np.abs(p).max()), 1e-12)


@dataclasses.dataclass
class _Sampling:
    """What both bakers share: cleaned inputs, sample sets and their bases, and the batches."""

    points: np.ndarray  # (V, 3) float64
    normals: np.ndarray  # (V, 3) float64, unit or zero
    offset: float
    sets: np.ndarray  # (K, S, 3) float64
    sets32: np.ndarray  # (K, S, 3) float32, for Embree
    bases: np.ndarray  # (K, S, n) float64
    weight: float  # 4 pi / S
    assignment: np.ndarray  # (P,) int64 sample set of each vertex
    tasks: list  # vertex indices: every valid vertex once, in compact spatial runs


def clean_inputs(points, normals, offset):
    """float64 points, unit (or zero) normals, the valid mask and the ray offset."""
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or n.shape != p.shape:
        raise ValueError(f"points and normals must both have shape (V, 3), got {p.shape} and {n.shape}")
    norms = np.linalg.norm(n, axis=1)
    valid = np.isfinite(norms) & (norms > 1e-20) & np.isfinite(p).all(axis=1)
    n = np.where(valid[:, None], n / np.where(valid, norms, 1.0)[:, None], 0.0)
    if offset is None:
        offset = default_offset(p[valid]) if valid.any() else 1e-12
    return p, n, valid, offset


def _sampling(points, normals, lmax, samples, offset, n_sets, seed, chunk) -> _Sampling:
    p, n, valid, offset = clean_inputs(points, normals, offset)
    sets = sample_sets(samples, n_sets, seed)
    assignment = np.random.default_rng(seed + 1).integers(0, n_sets, size=len(p))
    order = spatial_order(p[valid])
    members = np.flatnonzero(valid)[order]
    tasks = [members[start : start + chunk] for start in range(0, len(members), chunk)]
    return _Sampling(
        points=p,
        normals=n,
        offset=offset,
        sets=sets,
        sets32=sets.astype(np.float32),
        bases=np.stack([sh.evaluate_basis(d, lmax) for d in sets]),
        weight=4.0 * math.pi / sets.shape[1],
        assignment=assignment,
        tasks=tasks,
    )


def run_batches(run, tasks, threads, on_result) -> None:
    """``run(task)`` for every task on a thread pool; ``on_result(task, result)`` in task order.

    OpenBLAS's own threads would compete with ours for the cores, so it is held to one thread
    while the pool runs. When ``on_result`` raises (a cancel, or Ctrl-C arriving in the main
    thread), the tasks not yet started are dropped before the exception propagates.
    """
    workers = max(1, threads or os.cpu_count() or 1)
    with (
        blas.single_threaded() if workers > 1 else contextlib.nullcontext(),
        ThreadPoolExecutor(max_workers=workers) as pool,
    ):
        try:
            for task, result in zip(tasks, pool.map(run, tasks), strict=True):
                on_result(task, result)
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise


def hemisphere_fibonacci(n: int) -> np.ndarray:
    """``n`` near-uniform directions on the upper (+Z) hemisphere, ``(n, 3)`` float64."""
    if n < 1:
        raise ValueError(f"n must be positive, got {n}")
    i = np.arange(n) + 0.5
    z = 1.0 - i / n  # uniform in z is uniform in solid angle
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * (math.pi * (3.0 - math.sqrt(5.0)))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


#: ``Rx(-pi/2)``: maps +Z to +Y, so ``Ry(b) = X Rz(b) X^T`` (the "J matrix" factorization).
_X = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def _rotate_z_rows(c: np.ndarray, angle: np.ndarray, lmax: int) -> np.ndarray:
    """Rows of ``c`` (coefficients) each rotated about Z by its own angle (rotation_matrix_z)."""
    out = c.copy()
    for m in range(1, lmax + 1):
        cm, sm = np.cos(m * angle)[:, None], np.sin(m * angle)[:, None]
        plus = [l * (l + 1) + m for l in range(m, lmax + 1)]
        minus = [l * (l + 1) - m for l in range(m, lmax + 1)]
        a, b = c[:, plus], c[:, minus]
        out[:, plus] = cm * a - sm * b
        out[:, minus] = sm * a + cm * b
    return out


def frame_rotations(normals: np.ndarray, twist: np.ndarray):
    """Euler angles ``(alpha, beta, gamma)`` of ``R = Rz(alpha) Ry(beta) Rz(gamma)`` mapping +Z to
    each normal, with ``gamma = twist`` (a rotation about the normal), and the matrices ``(V, 3, 3)``."""
    beta = np.arccos(np.clip(normals[:, 2], -1.0, 1.0))
    alpha = np.arctan2(normals[:, 1], normals[:, 0])
    gamma = np.asarray(twist, dtype=np.float64)
    ca, sa, cb, sb, cg, sg = (
        np.cos(alpha),
        np.sin(alpha),
        np.cos(beta),
        np.sin(beta),
        np.cos(gamma),
        np.sin(gamma),
    )
    r = np.empty((len(normals), 3, 3))
    r[:, 0, 0] = ca * cb * cg - sa * sg
    r[:, 0, 1] = -ca * cb * sg - sa * cg
    r[:, 0, 2] = ca * sb
    r[:, 1, 0] = sa * cb * cg + ca * sg
    r[:, 1, 1] = -sa * cb * sg + ca * cg
    r[:, 1, 2] = sa * sb
    r[:, 2, 0] = -sb * cg
    r[:, 2, 1] = sb * sg
    r[:, 2, 2] = cb
    return (alpha, beta, gamma), r


def _by_band(c: np.ndarray, m: np.ndarray, lmax: int) -> np.ndarray:
    """``c @ m`` for a block-diagonal SH matrix ``m``: one product per band, ``O(V (lmax+1)^3)``
    instead of ``O(V (lmax+1)^4)``."""
    out = np.empty_like(c)
    for l in range(lmax + 1):
        band = slice(l * l, (l + 1) ** 2)
        out[:, band] = c[:, band] @ m[band, band]
    return out


def rotate_rows(c: np.ndarray, angles, lmax: int, mx: np.ndarray | None = None) -> np.ndarray:
    """``rotation_matrix(Rz(a) Ry(b) Rz(g), lmax) @ c[v]`` for every row, in
    ``O(V (lmax + 1)^3)`` with one shared matrix per band: ``M(Ry(b)) = M(X) M(Rz(b)) M(X)^T``
    (``mx``: ``rotation_matrix(_X, lmax)``, computed here when not given)."""
    alpha, beta, gamma = angles
    mx = sh.rotation_matrix(_X, lmax) if mx is None else mx
    c = _rotate_z_rows(c, gamma, lmax)
    c = _by_band(c, mx, lmax)  # row form of M(X)^T c
    c = _rotate_z_rows(c, beta, lmax)
    c = _by_band(c, mx.T, lmax)  # row form of M(X) c
    return _rotate_z_rows(c, alpha, lmax)


def transfer_vectors(
    points,
    normals,
    lmax: int,
    *,
    samples: int = 1024,
    visibility: bool = True,
    occluded: Occluder | None = None,
    offset: float | None = None,
    seed: int = 0,
    progress: Callable[[int, int], bool | None] | None = None,
    chunk: int = 256,
    threads: int | None = None,
    dtype=np.float32,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Monte Carlo transfer vectors for every vertex.

    Each vertex casts ``samples`` rays: a spherical-Fibonacci set on the hemisphere, carried to
    the vertex's frame (+Z to its normal) with a random twist about the normal, so neighbouring
    vertices get decorrelated directions. The visibility is projected in that local frame, where
    the SH basis of the set is shared by every vertex (one matrix product per batch), and the
    coefficients are then rotated to world space (:func:`rotate_rows`).

    Parameters
    ----------
    points, normals : (V, 3) array_like
        World-space positions and normals (normals are normalized here; zero or non-finite
        normals give a zero transfer vector, never NaN).
    lmax : int
    samples : int
        Rays per vertex.
    visibility : bool
        True: shadowed transfer (visibility times cosine); False: the clamped cosine alone,
        sampled the same way (a Monte Carlo check of the closed form).
    occluded : callable, optional
        Occlusion query (for example ``raytrace.EmbreeOccluder(...).occluded``); required with
        ``visibility``.
    offset : float, optional
        Ray-origin offset along the normal; default :func:`default_offset`.
    seed : int
        Seed of the twists (the bake is deterministic for a given seed).
    progress : callable, optional
        ``progress(done_vertices, total)`` after each batch: a :class:`prt_addon.progress.Progress`
        (which raises :class:`~prt_addon.progress.Cancelled` once cancelled) or a plain callable
        (returning True cancels: :class:`~prt_addon.progress.Cancelled` is raised here).
    chunk : int
        Vertices per occlusion batch.
    threads : int, optional
        Worker threads (default: all cores). Embree and numpy release the GIL, so batches run in
        parallel; ``occluded`` must be thread-safe (Embree's is) or ``threads=1`` used.
    dtype : numpy dtype
        Of the result (float32, as stored in the mesh attributes; the sums are float64).
    out : (V, (lmax + 1) ** 2) ndarray, optional
        Zeroed array to write the result into (e.g. :func:`prt_addon.codecs.sh_vector.allocate`,
        which the encoder then stores without a copy); ``dtype`` is then its own.

    Returns
    -------
    (V, (lmax + 1) ** 2) ndarray of ``dtype``
    """
    if visibility and occluded is None:
        raise ValueError("shadowed transfer (visibility=True) needs an occlusion query")
    if samples < 1:
        raise ValueError(f"samples must be positive, got {samples}")
    p, n, valid, offset = clean_inputs(points, normals, offset)
    local = hemisphere_fibonacci(samples)  # (H, 3)
    local32 = local.astype(np.float32)
    basis = sh.evaluate_basis(local, lmax)  # (H, n), shared by every vertex
    cosine = local[:, 2]  # the clamped cosine is the local z
    weight = 2.0 * math.pi / samples
    twist = np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi, size=len(p))
    mx = sh.rotation_matrix(_X, lmax)
    # The result is written batch by batch in its own dtype: no full-size float64 array.
    out = np.zeros((len(p), sh.n_coeffs(lmax)), dtype=dtype) if out is None else _check_out(out, len(p), lmax)
    members = np.nonzero(valid)[0]
    tasks = [members[start : start + chunk] for start in range(0, len(members), chunk)]
    unshadowed = weight * (cosine @ basis)

    def run(idx):
        angles, frames = frame_rotations(n[idx], twist[idx])  # per batch: no (V, 3, 3) arrays
        if not visibility:
            local = np.broadcast_to(unshadowed, (len(idx), len(unshadowed)))
        else:
            # (v, H, 3): every local direction carried to the vertex's frame (a batched matmul)
            frames32 = frames.astype(np.float32)
            directions = np.matmul(local32[None], frames32.transpose(0, 2, 1)).reshape(-1, 3)
            starts = (p[idx] + offset * n[idx]).astype(np.float32)
            origins = np.repeat(starts, samples, axis=0)
            visible = ~np.asarray(occluded(origins, directions), dtype=bool).reshape(len(idx), samples)
            local = weight * ((visible * cosine[None, :]) @ basis)
        out[idx] = rotate_rows(local, angles, lmax, mx)
        return len(idx)

    done = [0]

    def batch_done(_task, count):
        done[0] += count
        report(progress, done[0], len(p))

    run_batches(run, tasks, threads, batch_done)
    return out


#: ``intersect(origins, directions) -> (prim, u, v)``: nearest hit per ray (prim -1 for none).
Intersector = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def interreflected_transfer(
    points,
    normals,
    triangles,
    albedo,
    lmax: int,
    *,
    intersect: Intersector,
    samples: int = 1024,
    bounces: int | None = None,
    bounce_threshold: float = 0.01,
    max_bounces: int = 8,
    offset: float | None = None,
    n_sets: int = 16,
    seed: int = 0,
    progress: Callable[[int, int], bool | None] | None = None,
    chunk: int = 256,
    threads: int | None = None,
    bounce_terms: list | None = None,
) -> tuple[np.ndarray, list[float]]:
    """Shadowed transfer plus diffuse interreflections for every vertex of a scene (Sloan 2002, 5).

    Bounce 0 is the shadowed transfer ``T0``. Each later bounce gathers, over the same sample
    directions, the light reflected by the surface each occluded ray hits:
    ``dT_b(v) = sum_s (4 pi / S) max(0, n . w_s) (albedo_hit / pi) dT_{b-1}(hit)``, with
    ``dT_{b-1}(hit)`` interpolated barycentrically from the hit triangle's vertices. A ray that
    reaches the back of a triangle (``w . face normal > 0``) gathers nothing. The hit records are
    computed once, so bounces after the first cost no rays.

    Parameters
    ----------
    points, normals : (P, 3) array_like
        Every vertex of the scene (world space), in the indexing of ``triangles``.
    triangles : (T, 3) array_like of int
        The scene's triangles: the same mesh that ``intersect`` traces.
    albedo : (T, 3) array_like
        Diffuse albedo per triangle, linear RGB in [0, 1].
    lmax : int
    intersect : callable
        Nearest-hit query on the same mesh (e.g. ``raytrace.EmbreeOccluder(...).intersect``).
    samples : int
    bounces : int, optional
        Number of bounces; ``None`` chooses: stop once a bounce adds less than
        ``bounce_threshold`` of the light gathered so far (L2 norm of the transfer, i.e. of the
        irradiance over all lightings), at most ``max_bounces``.
    offset, n_sets, seed, progress, chunk, threads
        As in :func:`transfer_vectors` (progress counts vertices of the gathering pass).
    bounce_terms : list, optional
        If given, each bounce's own contribution is appended to it, bounce 0 (the shadowed
        transfer) first, as ``(P, (lmax + 1) ** 2, C)`` float32 arrays with C = 1 for grey
        scenes, else 3 (used by :mod:`prt_addon.auto` to judge what a bounce adds per object).

    Returns
    -------
    transfer : (P, (lmax + 1) ** 2, 3) ndarray of float32
        Per colour channel (bounces between coloured surfaces make it colour-dependent); where
        every surface is grey, a read-only view of one channel broadcast to three.
    bounce_energy : list of float
        L2 norm of each bounce's contribution relative to bounce 0, over all channels (entry 0
        is 1.0).
    """
    tris = np.asarray(triangles, dtype=np.int64)
    rho = np.clip(np.asarray(albedo, dtype=np.float64), 0.0, 1.0)
    if tris.ndim != 2 or tris.shape[1] != 3 or rho.shape != (len(tris), 3):
        raise ValueError(f"need (T, 3) triangles and (T, 3) albedo, got {tris.shape} and {rho.shape}")
    if bounces is not None and bounces < 0:
        raise ValueError(f"bounces must be non-negative or None, got {bounces}")
    smp = _sampling(points, normals, lmax, samples, offset, n_sets, seed, chunk)
    grey = bool(np.all(rho == rho[:, :1]))  # one channel suffices when no surface is coloured
    t0, blocks = _gather(smp, tris, rho, intersect, threads, progress, 1 if grey else 3)
    total, energies = _bounce(
        t0,
        blocks,
        channels=1 if grey else 3,
        bounces=bounces,
        bounce_threshold=bounce_threshold,
        max_bounces=max_bounces,
        bounce_terms=bounce_terms,
        progress=progress,
        threads=threads,
    )
    if grey:  # the one channel seen as three, without copies
        total = np.broadcast_to(total, (*total.shape[:2], 3))
    return total, energies


@dataclasses.dataclass
class _Block:
    """One block of the gathering operator: ``current[receivers] += W @ previous[sources]``.

    ``W`` is ``(len(receivers), len(sources))`` per colour channel, kept sparse (its flat
    indices and values) and made dense for each bounce, where one matrix product (BLAS) replaces
    a gather, a multiply and a segmented sum per entry. Receivers are spatial neighbours (a
    Morton-ordered run), so they see mostly the same sources and ``W`` is 10-20% full.
    """

    receivers: np.ndarray  # (B,) int32
    sources: np.ndarray  # (U,) int32
    flat: np.ndarray  # (E,) int32 ``row * U + col`` of the nonzero weights
    vals: np.ndarray  # (C, E) float32 per colour channel


def spatial_order(points) -> np.ndarray:
    """Indices of ``points`` along a Morton (Z-order) curve of 2^10 cells a side, ``(P,)`` int64:
    a run of this order is a compact neighbourhood."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    span = float(np.ptp(p, axis=0).max()) or 1.0
    q = np.clip(((p - p.min(axis=0)) / span * 1023.0).astype(np.int64), 0, 1023)
    code = np.zeros(len(p), dtype=np.int64)
    for bit in range(10):
        for axis in range(3):
            code |= ((q[:, axis] >> bit) & 1) << (3 * bit + axis)
    return np.argsort(code, kind="stable")


#: Cells of a block's dense gathering matrix built at once (8 MB of float64 sums, 4 MB of
#: float32 products, per thread): larger blocks are summed by a sort and multiplied in slices
#: of rows.
DENSE_CELLS = 1 << 20
#: A block whose matrix is less full than this multiplies its nonzeros one by one (gather,
#: multiply, segmented sum) instead of as a dense matrix. Measured on two cores: on a
#: self-shadowing terrain of 160k vertices (blocks about 1% full) 1% beats both all-dense
#: (1.4x slower) and all-sparse (1.1x); Suzanne's blocks (10-20% full) stay dense.
SPARSE_BELOW = 0.01


def _compact(values, lut):
    """The distinct entries of ``values`` (non-negative ints) and each entry's index among them,
    in ``O(len(values))`` without a sort: ``lut`` is a scratch int array longer than the largest
    value, whose old contents never matter (every entry read is written first)."""
    positions = np.arange(len(values))
    lut[values] = positions  # of repeated values one position survives, whichever it is
    distinct = values[lut[values] == positions]
    lut[distinct] = np.arange(len(distinct))
    return distinct, lut[values]


def _gather(smp: _Sampling, tris, rho, intersect, threads, progress, channels):
    """The one ray pass: shadowed transfer ``t0`` ``(P, n)`` float32 and the gathering operator
    (a list of :class:`_Block`, disjoint receivers)."""
    p, n, offset, sets, sets32 = smp.points, smp.normals, smp.offset, smp.sets, smp.sets32
    bases, weight, assignment = smp.bases, smp.weight, smp.assignment
    n_dirs = sets.shape[1]
    flat_sets32 = sets32.reshape(-1, 3)
    n32 = n.astype(np.float32)
    a, b, c = p[tris[:, 0]], p[tris[:, 1]], p[tris[:, 2]]
    face_normal = np.cross(b - a, c - a).astype(np.float32)
    rho_pi = (rho[:, :channels] / math.pi).T.copy()  # (C, T)
    bases32 = bases.astype(np.float32)  # float32 projection: within 1e-6 of float64 (tested)
    t0 = np.zeros((len(p), bases.shape[2]), dtype=np.float32)
    scratch = threading.local()  # per-thread lookup tables of _compact

    def run(idx):
        if not hasattr(scratch, "tri"):
            scratch.tri = np.empty(len(tris), dtype=np.int32)
            scratch.vertex = np.empty(len(p), dtype=np.int32)
        ks = assignment[idx]
        groups = [(k, np.flatnonzero(ks == k)) for k in np.unique(ks)]
        cosines = np.empty((len(idx), n_dirs), dtype=np.float32)
        for k, group in groups:
            cosines[group] = n32[idx[group]] @ sets32[k].T
        upper = cosines > 0.0
        flat = np.flatnonzero(upper)
        ray_row, ray_dir = np.divmod(flat, n_dirs)
        starts = (p[idx] + offset * n[idx]).astype(np.float32)
        origins = np.repeat(starts, upper.sum(axis=1), axis=0)
        ray_dirs = flat_sets32[ks[ray_row] * n_dirs + ray_dir]
        prim, u, v = intersect(origins, ray_dirs)
        prim = np.asarray(prim, dtype=np.int64)
        hit = prim >= 0
        weights = np.maximum(cosines, 0.0)
        weights.reshape(-1)[flat[hit]] = 0.0
        for k, group in groups:
            t0[idx[group]] = weight * (weights[group] @ bases32[k])
        # The block's gathering weights: each front-facing hit spreads its weight over the hit
        # triangle's corners (barycentrically), summed per (receiver, source vertex) by bincount.
        front = np.flatnonzero(hit)
        front = front[np.einsum("ij,ij->i", ray_dirs[front], face_normal[prim[front]]) < 0.0]
        tri = prim[front]
        if len(tri) == 0:
            return None
        row = ray_row[front]
        coef = weight * cosines.reshape(-1)[flat[front]]
        bary = np.stack([1.0 - u[front] - v[front], u[front], v[front]], axis=1) * coef[:, None]
        hit_tris, tri_local = _compact(tri, scratch.tri)
        sources, corner_local = _compact(tris[hit_tris].reshape(-1), scratch.vertex)
        col = corner_local.reshape(-1, 3)[tri_local]  # (H, 3) local source index
        cells = (row[:, None] * len(sources) + col).reshape(-1)
        size = len(idx) * len(sources)
        per_corner = [(bary * rho_pi[ch, tri][:, None]).reshape(-1) for ch in range(channels)]
        if size <= DENSE_CELLS:  # sum per cell into the dense block, then keep its nonzeros
            sums = [np.bincount(cells, weights=w, minlength=size) for w in per_corner]
            keep = sums[0] != 0.0 if channels == 1 else np.any(sums, axis=0)
            cells = np.flatnonzero(keep)
            vals = np.stack([total[cells] for total in sums])
        else:  # a block seeing very many sources: sum per distinct cell (a sort) instead
            cells, inverse = np.unique(cells, return_inverse=True)
            vals = np.stack([np.bincount(inverse.reshape(-1), weights=w) for w in per_corner])
        if len(cells) == 0:  # every hit surface is black: nothing to gather
            return None
        flat = cells.astype(np.int32 if size < 2**31 else np.int64)
        return _Block(idx.astype(np.int32), sources.astype(np.int32), flat, vals.astype(np.float32))

    blocks = []
    done = [0]

    def batch_done(task, block):
        if block is not None:
            blocks.append(block)
        done[0] += len(task)
        report(progress, done[0], len(p))

    run_batches(run, smp.tasks, threads, batch_done)
    return t0, blocks


def _apply_dense(block: _Block, current, previous, channels) -> None:
    """``current[:, receivers] = W @ previous[:, sources]`` as dense products, W made from its
    nonzeros in slices of at most :data:`DENSE_CELLS` cells."""
    width = len(block.sources)
    rows = max(1, DENSE_CELLS // width)
    for ch in range(channels):
        sources = previous[ch, block.sources]  # (U, n)
        for lo in range(0, len(block.receivers), rows):
            hi = min(lo + rows, len(block.receivers))
            a, b = np.searchsorted(block.flat, [lo * width, hi * width])
            w = np.zeros((hi - lo) * width, dtype=np.float32)
            w[block.flat[a:b] - lo * width] = block.vals[ch, a:b]
            current[ch, block.receivers[lo:hi]] = w.reshape(hi - lo, width) @ sources


def _apply_sparse(block: _Block, current, previous, channels) -> None:
    """``current[:, receivers] = W @ previous[:, sources]`` from W's nonzeros: a gather, a multiply
    and a sum per receiver's run (for blocks too sparse for a dense product to pay)."""
    width = len(block.sources)
    rows, cols = np.divmod(block.flat, width)
    starts = np.flatnonzero(np.concatenate([[True], rows[1:] != rows[:-1]]))
    entries = max(1, DENSE_CELLS // previous.shape[2])  # a slice's (entries, n) float32 at most
    receivers = max(1, len(starts) * entries // len(cols))  # receivers a slice, on average
    for ch in range(channels):
        for lo in range(0, len(starts), receivers):
            hi = lo + receivers
            a = starts[lo]
            b = starts[hi] if hi < len(starts) else len(cols)
            contrib = previous[ch, block.sources[cols[a:b]]] * block.vals[ch, a:b, None]
            current[ch, block.receivers[rows[starts[lo:hi]]]] = np.add.reduceat(
                contrib, starts[lo:hi] - a, axis=0
            )


def _norm(a) -> float:
    """L2 norm of a float32 array, summed in float64 by rows of its last axis (slices of about
    a million values: no full-size float64 copy whatever its shape)."""
    rows = a.reshape(-1, a.shape[-1]) if a.size else np.zeros((0, 1))
    step = max(1, (1 << 20) // max(1, rows.shape[1]))
    return math.sqrt(
        sum(float(np.sum(np.square(rows[i : i + step], dtype=np.float64))) for i in range(0, len(rows), step))
    )


def _bounce(
    t0,
    blocks,
    *,
    channels,
    bounces,
    bounce_threshold,
    max_bounces,
    bounce_terms,
    progress,
    threads=None,
):
    """Apply the gathering operator bounce after bounce: ``(P, n, channels)`` float32 total
    transfer and each bounce's energy relative to bounce 0 (see :func:`interreflected_transfer`).
    """
    # One channel: the total is summed into t0 itself (the caller is done with it), so the
    # bounces hold three transfer-sized arrays at most: the total, the last bounce and this one.
    total = t0[:, :, None] if channels == 1 else np.repeat(t0[:, :, None], channels, axis=2)
    if bounce_terms is not None:
        bounce_terms.append(total.copy())
    # (C, P, n) float32, per channel (read only: one channel is a view of t0)
    previous = t0[None] if channels == 1 else np.repeat(t0[None], channels, axis=0)
    base = _norm(total) or 1.0  # bounce 0 over the same channels
    gathered = base
    energies = [1.0]
    limit = max_bounces if bounces is None else bounces
    for _ in range(limit):
        if not blocks:
            break
        current = np.zeros_like(previous)

        def apply(block, current=current, previous=previous):
            sparse = len(block.flat) < SPARSE_BELOW * len(block.receivers) * len(block.sources)
            (_apply_sparse if sparse else _apply_dense)(block, current, previous, channels)

        run_batches(apply, blocks, threads, lambda _block, _result: None)
        report(progress, len(t0), len(t0))  # between bounces: a cancel stops here too
        added = _norm(current)
        energies.append(added / base)
        term = np.moveaxis(current, 0, 2)  # (P, n, C)
        total += term
        if bounce_terms is not None:
            bounce_terms.append(term.copy())
        previous = current
        if bounces is None and added < bounce_threshold * gathered:
            break
        gathered = _norm(total)
    return total, energies
