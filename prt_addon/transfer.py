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

import collections
import contextlib
import dataclasses
import itertools
import math
import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import blas, sh, windowing
from .codecs import sh_vector
from .progress import report

__all__ = [
    "unshadowed_exact",
    "sample_sets",
    "transfer_vectors",
    "hemisphere_fibonacci",
    "frame_rotations",
    "rotate_rows",
    "interreflected_transfer",
    "coloured",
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
    tasks: list  # vertex indices: every valid vertex once, in compact spatial runs (by set in each)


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
    # a task's receivers by sample set: each set's rays are made, and projected, together
    tasks = [members[start : start + chunk] for start in range(0, len(members), chunk)]
    tasks = [task[np.argsort(assignment[task], kind="stable")] for task in tasks]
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


def _workers(threads: int | None) -> int:
    """The worker threads of a bake: ``threads``, or every core."""
    return max(1, threads or os.cpu_count() or 1)


def coloured(albedo) -> bool:
    """Whether any of ``(T, 3)`` albedos, clipped to [0, 1] as bakes use them, has channels that
    differ: the interreflected transfer is then per colour channel."""
    clipped = np.clip(np.asarray(albedo, dtype=np.float64), 0.0, 1.0)
    return not bool(np.all(clipped == clipped[:, :1]))


def run_batches(run, tasks, threads, on_result) -> None:
    """``run(task)`` for every task on a thread pool; ``on_result(task, result)`` in task order.

    At most two tasks a worker are started ahead of the result being handed on, so the results
    waiting for ``on_result`` stay few whatever their size. OpenBLAS's own threads would compete
    with ours for the cores, so it is held to one thread while the pool runs. When ``on_result``
    raises (a cancel, or Ctrl-C arriving in the main thread), the tasks not yet started are
    dropped before the exception propagates.
    """
    workers = _workers(threads)
    queue = iter(tasks)
    with (
        blas.single_threaded() if workers > 1 else contextlib.nullcontext(),
        ThreadPoolExecutor(max_workers=workers) as pool,
    ):
        try:
            started = collections.deque(
                (task, pool.submit(run, task)) for task in itertools.islice(queue, 2 * workers)
            )
            while started:
                task, future = started.popleft()
                result = future.result()
                for more in itertools.islice(queue, 1):
                    started.append((more, pool.submit(run, more)))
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
    memory: int | None = None,
    source_gather: tuple | None = None,
) -> tuple[np.ndarray, list[float]]:
    """Shadowed transfer plus diffuse interreflections for every vertex of a scene (Sloan 2002,
    section 5): each bounce gathers, over the same sample directions, the light reflected by the
    surface each occluded ray hits, in bounded memory (``docs/engine.md``, interreflection, has
    the sum, how the operator is kept or traced again, and the snapshot's precision).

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
        As in :func:`transfer_vectors` (progress counts vertices of the ray pass, and of the
        passes that trace again).
    bounce_terms : list, optional
        If given, each bounce's own contribution is appended to it, bounce 0 (the shadowed
        transfer) first, as ``(P, (lmax + 1) ** 2, C)`` float32 arrays with C = 1 for grey
        scenes, else 3 (used by :mod:`prt_addon.auto` to judge what a bounce adds per object).
    memory : int, optional
        Bytes the bake may hold beyond its result: the kept operator and the snapshot. Default:
        what keeps the bake within twice the stored transfer (the result, less the gatherer's
        tables, a task's temporaries per thread and a 1/8 margin), but at least
        :data:`OPERATOR_FLOOR`; 0 traces every bounce again.
    source_gather : (callable, list), optional
        One more gather through the first bounce's operator, of values of the caller's own:
        ``make(t0)`` receives the shadowed transfer of every vertex, ``(P, n)`` float32 (the
        sources' direct light in SH), and returns ``(P, J)`` values per source vertex in the
        units of a transfer (light arriving over the cosine, of a unit light); the list gets
        ``(P, J, C)`` float32, ``W @ values`` per colour channel: what each vertex gathers of
        those values in one bounce (the all-frequency method's exact bounce of its bright
        lights). Nothing is appended without bounces.

    Returns
    -------
    transfer : (P, (lmax + 1) ** 2, 3) ndarray of float32
        Per colour channel (bounces between coloured surfaces make it colour-dependent), in the
        layout of :func:`prt_addon.codecs.sh_vector.allocate` (stored without a copy); where every
        surface is grey, a read-only view of one channel broadcast to three.
    bounce_energy : list of float
        L2 norm of each bounce's contribution relative to bounce 0, over all channels (entry 0
        is 1.0).
    """
    tris = np.asarray(triangles, dtype=np.int64)
    rho = np.asarray(albedo, dtype=np.float64)  # clipped to [0, 1] where it is used
    if tris.ndim != 2 or tris.shape[1] != 3 or rho.shape != (len(tris), 3):
        raise ValueError(f"need (T, 3) triangles and (T, 3) albedo, got {tris.shape} and {rho.shape}")
    if bounces is not None and bounces < 0:
        raise ValueError(f"bounces must be non-negative or None, got {bounces}")
    if memory is not None and memory < 0:
        raise ValueError(f"memory must be non-negative bytes or None, got {memory}")
    smp = _sampling(points, normals, lmax, samples, offset, n_sets, seed, chunk)
    grey = not coloured(rho)  # one channel suffices when no surface is coloured
    channels = 1 if grey else 3
    gatherer = _Gatherer(smp, tris, rho, intersect, channels)  # its temporaries gone before the result
    out = sh_vector.allocate(len(smp.points), sh.n_coeffs(lmax), channels)
    current = out[None] if grey else np.moveaxis(out, 2, 0)  # (C, P, n) view of the result
    if memory is None:  # twice the stored transfer, less the result and what the bake's tables hold
        held = gatherer.nbytes + _task_bytes(chunk, samples, channels) * _workers(threads)
        memory = max(OPERATOR_FLOOR, out.base.nbytes - held - out.base.nbytes // 8)
    limit = max(0, memory - current.size * 2)  # the operator's share: room for a float16 snapshot
    sweeps = max_bounces if bounces is None else bounces
    work = _Work(progress, len(smp.points), min(sweeps, 3) if bounces is None else sweeps, limit)
    operator = _gather(gatherer, current, limit if sweeps else 0, threads, work)
    if source_gather is not None and sweeps:
        make, gathered = source_gather
        values = np.asarray(make(current[0]), dtype=np.float32)
        if values.ndim != 2 or len(values) != current.shape[1]:
            raise ValueError(f"source_gather values must be ({current.shape[1]}, J), got {values.shape}")
        gathered.append(_gather_values(gatherer, operator, values, threads, work))
    energies = _bounce(
        gatherer,
        operator,
        current,
        sweeps=sweeps,
        stop_below=bounce_threshold if bounces is None else None,
        bounce_terms=bounce_terms,
        threads=threads,
        work=work,
        exact=not operator.retrace and operator.nbytes + current.size * 4 <= memory,
    )
    work.finish()
    if grey:  # the one channel seen as three, without copies
        return np.broadcast_to(out[:, :, None], (*out.shape, 3)), energies
    return out, energies


#: Bytes an interreflected bake may hold beyond its result (kept operator and snapshot) whatever
#: the scene's size: small scenes keep their whole operator (the fastest bake) even where that
#: is more than the stored transfer.
OPERATOR_FLOOR = 256 << 20


@dataclasses.dataclass
class _Block:
    """One block of the gathering operator: ``current[receivers] = t0 + W @ previous[sources]``.

    ``W`` is ``(len(receivers), len(sources))`` per colour channel, kept sparse (its flat
    indices and values) and made dense for each bounce, where one matrix product (BLAS) replaces
    a gather, a multiply and a segmented sum per entry. Receivers are spatial neighbours (a
    Morton-ordered run), so they see mostly the same sources and ``W`` is 10-20% full.
    """

    receivers: np.ndarray  # (B,) int32
    sources: np.ndarray  # (U,) int32
    flat: np.ndarray  # (E,) int32 ``row * U + col`` of the nonzero weights
    vals: np.ndarray  # (C, E) float32 per colour channel

    @property
    def nbytes(self) -> int:
        return self.receivers.nbytes + self.sources.nbytes + self.flat.nbytes + self.vals.nbytes


@dataclasses.dataclass
class _Operator:
    """The gathering operator as far as it is kept: blocks beside their receivers' shadowed
    transfer ``(B, n)`` float32, and the receiver runs traced again each bounce."""

    kept: list = dataclasses.field(default_factory=list)  # (block, t0) pairs
    retrace: list = dataclasses.field(default_factory=list)  # (B,) int64 vertex indices each
    nbytes: int = 0
    kept_vertices: int = 0
    retrace_vertices: int = 0


class _Work:
    """Progress over the ray pass and the passes that trace again, as vertices of the scene
    (never moving back: the retraced share is first a projection of the operator's size)."""

    def __init__(self, progress, vertices: int, sweeps: int, limit: int):
        self.progress, self.vertices, self.sweeps, self.limit = progress, vertices, sweeps, limit
        self.shown = 0
        self.passed = 0  # vertices of the ray pass done
        self.swept = 0  # of the passes that trace again (all of them)

    def _show(self, done: float, total: float) -> None:
        self.shown = max(self.shown, min(self.vertices, int(self.vertices * done / max(total, 1.0))))
        report(self.progress, self.shown, self.vertices)

    def gathered(self, count: int, operator: _Operator) -> None:
        self.passed += count
        if operator.retrace:
            retraced = operator.retrace_vertices + self.vertices - self.passed  # the rest: all of it
        else:  # the operator's size so far, projected to the whole scene
            projected = operator.nbytes * self.vertices / max(1, self.passed)
            retraced = self.vertices * max(0.0, 1.0 - self.limit / projected) if projected else 0.0
        self._show(self.passed, self.vertices + self.sweeps * retraced)

    def traced(self, count: int, operator: _Operator, sweep: int) -> None:
        self.swept += count
        self.sweeps = max(self.sweeps, sweep + 1)
        self._show(self.vertices + self.swept, self.vertices + self.sweeps * operator.retrace_vertices)

    def finish(self) -> None:
        self.shown = self.vertices
        report(self.progress, self.vertices, self.vertices)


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
    distinct = values[np.take(lut, values, mode="clip") == positions]
    lut[distinct] = np.arange(len(distinct))
    return distinct, np.take(lut, values, mode="clip")


class _Gatherer:
    """Traces a run of receivers: their shadowed transfer and their block of the gathering
    operator (thread-safe: its lookup tables are per thread)."""

    def __init__(self, smp: _Sampling, tris, rho, intersect, channels: int):
        self.smp, self.tris, self.intersect, self.channels = smp, tris, intersect, channels
        self.n32 = smp.normals.astype(np.float32)
        smp.normals = None  # its float32 copy is what the rays need
        self.face_normal = None  # made on first need: Embree gives each hit's normal
        self.lock = threading.Lock()
        self.rho_pi = (np.clip(rho[:, :channels], 0.0, 1.0) / math.pi).T.astype(np.float32)  # (C, T)
        self.bases32 = smp.bases.astype(np.float32)  # float32 projection: within 1e-6 of float64 (tested)
        self.scratch = threading.local()  # per-thread lookup tables of _compact

    @property
    def nbytes(self) -> int:
        """What the gatherer and its sampling hold while the bake runs (the scene's own arrays
        aside)."""
        smp = self.smp
        tables = (self.n32, self.rho_pi, self.bases32, smp.assignment, smp.bases, smp.sets, smp.sets32)
        held = 0 if self.face_normal is None else self.face_normal.nbytes
        return held + sum(a.nbytes for a in tables) + sum(t.nbytes for t in smp.tasks)

    def _face_normals(self) -> np.ndarray:
        """``cross(b - a, c - a)`` of every triangle, ``(T, 3)`` float32 (for tracers whose hits
        carry no normal), made once, in slices: no float64 copies of the triangles."""
        with self.lock:
            if self.face_normal is None:
                p, tris = self.smp.points, self.tris
                normals = np.empty((len(tris), 3), dtype=np.float32)
                for lo in range(0, len(tris), 1 << 16):
                    a, b, c = (p[tris[lo : lo + (1 << 16), k]] for k in range(3))
                    normals[lo : lo + len(a)] = np.cross(b - a, c - a)
                self.face_normal = normals
        return self.face_normal

    def trace(self, idx, build: bool = True):
        """``(t0, block)``: the shadowed transfer of receivers ``idx`` (a task: its receivers of
        one sample set together), ``(B, n)`` float32, and their :class:`_Block` (None where they
        gather nothing, ``False`` unless ``build``)."""
        smp = self.smp
        ks = smp.assignment[idx]
        cut = np.flatnonzero(ks[1:] != ks[:-1]) + 1
        groups = [(int(ks[lo]), lo, hi) for lo, hi in zip(np.r_[0, cut], np.r_[cut, len(idx)], strict=True)]
        cosines = np.empty((len(idx), smp.sets.shape[1]), dtype=np.float32)
        for k, lo, hi in groups:
            np.matmul(self.n32[idx[lo:hi]], smp.sets32[k].T, out=cosines[lo:hi])
        upper = cosines > 0.0
        counts = upper.sum(axis=1)
        ends = np.cumsum(counts)
        flat = np.flatnonzero(upper)  # (R,) ray = receiver row * directions + direction
        ray_row = np.repeat(np.arange(len(idx)), counts)
        ray_dir = flat - ray_row * cosines.shape[1]
        ray_dirs = np.empty((len(flat), 3), dtype=np.float32)
        for k, lo, hi in groups:  # each set's directions, its receivers' rays being one run
            a, b = ends[lo] - counts[lo], ends[hi - 1]
            np.take(smp.sets32[k], ray_dir[a:b], axis=0, out=ray_dirs[a:b], mode="clip")  # all valid
        starts = (smp.points[idx] + smp.offset * self.n32[idx]).astype(np.float32)
        hits = self.intersect(np.repeat(starts, counts, axis=0), ray_dirs)
        prim = np.asarray(hits[0], dtype=np.int64)
        weights = np.maximum(cosines, 0.0)
        hit = prim >= 0
        weights.reshape(-1)[flat[hit]] = 0.0
        t0 = np.empty((len(idx), self.bases32.shape[2]), dtype=np.float32)
        for k, lo, hi in groups:
            np.matmul(weights[lo:hi], self.bases32[k], out=t0[lo:hi])
        t0 *= smp.weight
        if not build:
            return t0, False
        ng = getattr(hits, "ng", None)
        if ng is None:  # the front test from the triangle table
            front = np.flatnonzero(hit)
            facing = np.einsum("ij,ij->i", ray_dirs[front], self._face_normals()[prim[front]]) < 0.0
            front = front[facing]
        else:  # from the hits' own normals: no gathers (by columns: 3x einsum's speed)
            d, g = ray_dirs.T, np.asarray(ng).T
            front = np.flatnonzero(hit & (d[0] * g[0] + d[1] * g[1] + d[2] * g[2] < 0.0))
        row = ray_row[front]
        weight = smp.weight * cosines.reshape(-1)[flat[front]]
        return t0, self._block(idx, row, weight, prim[front], hits[1][front], hits[2][front])

    def _block(self, idx, row, weight, tri, u, v):
        """The receivers' gathering weights from their front-facing hits (receiver row, ray
        weight, triangle, barycentrics): each spreads its weight over the triangle's corners,
        summed per (receiver, source vertex) by bincount."""
        if len(tri) == 0:
            return None
        if not hasattr(self.scratch, "tri"):
            self.scratch.tri = np.empty(len(self.tris), dtype=np.int32)
            self.scratch.vertex = np.empty(len(self.smp.points), dtype=np.int32)
        bary = np.stack([1.0 - u - v, u, v], axis=1)
        hit_tris, tri_local = _compact(tri, self.scratch.tri)
        sources, corner_local = _compact(self.tris[hit_tris].reshape(-1), self.scratch.vertex)
        col = np.take(
            corner_local.reshape(-1, 3), tri_local, axis=0, mode="clip"
        )  # (H, 3) local source index
        cells = ((row * len(sources))[:, None] + col).reshape(-1)
        size = len(idx) * len(sources)
        per_corner = [
            (bary * (weight * self.rho_pi[ch, tri])[:, None]).reshape(-1) for ch in range(self.channels)
        ]
        if size <= DENSE_CELLS:  # sum per cell into the dense block, then keep its nonzeros
            sums = [np.bincount(cells, weights=w, minlength=size) for w in per_corner]
            keep = sums[0] != 0.0
            for other in sums[1:]:  # no (C, cells) stack of the sums
                keep |= other != 0.0
            cells = np.flatnonzero(keep)
            vals = np.stack([total[cells] for total in sums])
        else:  # a block seeing very many sources: sum per distinct cell (a sort) instead
            cells, inverse = np.unique(cells, return_inverse=True)
            vals = np.stack([np.bincount(inverse.reshape(-1), weights=w) for w in per_corner])
        if len(cells) == 0:  # every hit surface is black: nothing to gather
            return None
        flat = cells.astype(np.int32 if size < 2**31 else np.int64)
        return _Block(idx.astype(np.int32), sources.astype(np.int32), flat, vals.astype(np.float32))


def _task_bytes(chunk: int, samples: int, channels: int) -> int:
    """About what tracing one task holds at once: the dense block's float64 sums per channel
    and their mask (at most :data:`DENSE_CELLS` cells) and about 64 bytes a ray (origins,
    directions, hits, normals, weights)."""
    return DENSE_CELLS * (8 * channels + 1) + chunk * 2 * samples * 64


def _gather(gatherer: _Gatherer, current, limit: int, threads, work: _Work) -> _Operator:
    """The ray pass: every receiver's shadowed transfer into ``current`` ``(C, P, n)`` (each
    channel), and the operator's blocks kept, in task order, while they fit in ``limit`` bytes;
    the receivers after the first that does not fit are traced again each bounce."""
    operator = _Operator()
    full = [limit <= 0]

    def run(idx):
        t0, block = gatherer.trace(idx, build=not full[0])
        current[:, idx] = t0  # disjoint rows per task: safe across threads
        return t0, block

    def batch_done(idx, result):
        t0, block = result  # block False: not built, the budget being full already
        if block is None:  # these receivers gather nothing: their transfer stays t0
            pass
        elif block is not False and not full[0] and operator.nbytes + block.nbytes + t0.nbytes <= limit:
            operator.kept.append((block, t0))
            operator.nbytes += block.nbytes + t0.nbytes
            operator.kept_vertices += len(idx)
        else:  # from the first block that does not fit, every block is traced again
            full[0] = True
            operator.retrace.append(idx)
            operator.retrace_vertices += len(idx)
        work.gathered(len(idx), operator)

    run_batches(run, gatherer.smp.tasks, threads, batch_done)
    return operator


def _apply_dense(block: _Block, previous, ch: int) -> np.ndarray:
    """``W @ previous[ch, sources]``, ``(B, n)`` float32, as dense products, W made from its
    nonzeros in slices of at most :data:`DENSE_CELLS` cells."""
    width = len(block.sources)
    rows = max(1, DENSE_CELLS // width)
    sources = np.take(previous[ch], block.sources, axis=0, mode="clip").astype(
        np.float32, copy=False
    )  # (U, n)
    out = np.empty((len(block.receivers), previous.shape[2]), dtype=np.float32)
    if rows >= len(block.receivers):  # the whole block at once (the usual case)
        w = np.zeros(len(block.receivers) * width, dtype=np.float32)
        w[block.flat] = block.vals[ch]
        return np.matmul(w.reshape(-1, width), sources, out=out)
    for lo in range(0, len(block.receivers), rows):
        hi = min(lo + rows, len(block.receivers))
        a, b = np.searchsorted(block.flat, [lo * width, hi * width])
        w = np.zeros((hi - lo) * width, dtype=np.float32)
        w[block.flat[a:b] - lo * width] = block.vals[ch, a:b]
        np.matmul(w.reshape(hi - lo, width), sources, out=out[lo:hi])
    return out


def _apply_sparse(block: _Block, previous, ch: int) -> np.ndarray:
    """``W @ previous[ch, sources]``, ``(B, n)`` float32, from W's nonzeros: a gather, a
    multiply and a sum per receiver's run (for blocks too sparse for a dense product to pay)."""
    width = len(block.sources)
    rows, cols = np.divmod(block.flat, width)
    starts = np.flatnonzero(np.concatenate([[True], rows[1:] != rows[:-1]]))
    entries = max(1, DENSE_CELLS // previous.shape[2])  # a slice's (entries, n) float32 at most
    receivers = max(1, len(starts) * entries // len(cols))  # receivers a slice, on average
    out = np.zeros((len(block.receivers), previous.shape[2]), dtype=np.float32)
    for lo in range(0, len(starts), receivers):
        hi = lo + receivers
        a = starts[lo]
        b = starts[hi] if hi < len(starts) else len(cols)
        contrib = (
            np.take(previous[ch], block.sources[cols[a:b]], axis=0, mode="clip") * block.vals[ch, a:b, None]
        )
        out[rows[starts[lo:hi]]] = np.add.reduceat(contrib, starts[lo:hi] - a, axis=0)
    return out


def _apply(block: _Block, previous, ch: int) -> np.ndarray:
    """``W @ previous[ch, sources]`` by whichever of the two products suits the block's fill."""
    sparse = len(block.flat) < SPARSE_BELOW * len(block.receivers) * len(block.sources)
    return (_apply_sparse if sparse else _apply_dense)(block, previous, ch)


def _sweep(gatherer: _Gatherer, operator: _Operator, current, previous, term, threads, work, sweep):
    """One bounce more: ``current[:, r] = t0[r] + W @ previous`` for every receiver that gathers
    (``previous``: the snapshot of ``current``); each new bounce's part into ``term`` ``(P, n,
    C)`` when given. Returns the sum of squares of what the bounce added (float64)."""

    def update(block, t0):
        added = 0.0
        for ch in range(current.shape[0]):
            new = _apply(block, previous, ch)
            new += t0
            part = new - current[ch, block.receivers]
            flat = part.reshape(-1)
            added += float(np.dot(flat, flat))  # float32 BLAS: a bounce's energy to about 1e-5
            current[ch, block.receivers] = new
            if term is not None:
                term[block.receivers, :, ch] = part
        return added

    def run(item):
        if isinstance(item, tuple):  # a kept block
            return update(*item), 0
        t0, block = gatherer.trace(item)
        return (0.0 if block is None else update(block, t0)), len(item)

    total = [0.0]

    def batch_done(_item, result):
        total[0] += result[0]
        work.traced(result[1], operator, sweep)

    run_batches(run, operator.kept + operator.retrace, threads, batch_done)
    return total[0]


def _gather_values(gatherer: _Gatherer, operator: _Operator, values, threads, work=None) -> np.ndarray:
    """``W @ values`` for every receiver: ``(P, J, C)`` float32 of ``values`` ``(P, J)`` float32
    per source vertex (the same for every channel; the operator's weights carry the colour).
    Kept blocks are applied as they are, the others traced again (their rays' seeds are fixed,
    so they are the same blocks). Each block done asks ``work``'s progress whether to go on (a
    cancel raises there)."""
    channels = gatherer.channels
    out = np.zeros((len(values), values.shape[1], channels), dtype=np.float32)
    previous = np.broadcast_to(values[None], (channels, *values.shape))

    def apply(block):
        for ch in range(channels):
            out[block.receivers, :, ch] = _apply(block, previous, ch)

    def run(item):
        if isinstance(item, tuple):  # a kept block
            apply(item[0])
            return
        block = gatherer.trace(item)[1]
        if block is not None:
            apply(block)

    def batch_done(_item, _result):
        if work is not None:  # the bar stays where it is; Esc is heard
            report(work.progress, work.shown, work.vertices)

    run_batches(run, operator.kept + operator.retrace, threads, batch_done)
    return out


def _norm(a) -> float:
    """L2 norm of a float32 array of 2 or 3 axes (a view of any strides), summed in float64 by
    slices of 65,536 values: no full-size float64 copy whatever its shape."""
    planes = [a] if a.ndim == 2 else list(a)
    total = 0.0
    for plane in planes:
        step = max(1, (1 << 16) // max(1, plane.shape[1]))
        for i in range(0, len(plane), step):
            total += float(np.sum(np.square(plane[i : i + step], dtype=np.float64)))
    return math.sqrt(total)


def _bounce(gatherer, operator, current, *, sweeps, stop_below, bounce_terms, threads, work, exact):
    """Up to ``sweeps`` bounces, ``current`` ``(C, P, n)`` from the shadowed transfer to the
    total (``T_b = T0 + W T_{b-1}``), stopping early once a bounce adds less than
    ``stop_below`` of the light (None: never); returns each bounce's energy relative to bounce 0
    (see :func:`interreflected_transfer`). ``exact``: a float32 snapshot, else float16."""
    if bounce_terms is not None:
        bounce_terms.append(np.moveaxis(current, 0, 2).copy())  # bounce 0, (P, n, C)
    base = _norm(current) or 1.0  # bounce 0 over the same channels
    gathered = base
    energies = [1.0]
    if sweeps == 0 or not (operator.kept or operator.retrace):
        return energies
    previous = np.empty(current.shape, dtype=np.float32 if exact else np.float16)
    for sweep in range(sweeps):
        previous[...] = current
        term = None if bounce_terms is None else np.zeros(np.moveaxis(current, 0, 2).shape, np.float32)
        added = math.sqrt(_sweep(gatherer, operator, current, previous, term, threads, work, sweep))
        energies.append(added / base)
        if term is not None:
            bounce_terms.append(term)
        if stop_below is not None and added < stop_below * gathered:
            break
        gathered = _norm(current)
    return energies
