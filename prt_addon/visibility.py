"""Per-vertex visibility on the cube grid, as bits, and the SH transfer those rays give.

For every vertex, one ray (or a 2 x 2 stratified set of four) through each cube texel above the
vertex's horizon (:mod:`prt_addon.bases.cube` for the grid). A texel's bit is set when its rays
reach the sky (the majority of them with four). Texels below the horizon are 0, so the bits are
``V(w) [n . w > 0]``: the cosine and the solid angle are applied when relighting. The same rays
give the shadowed SH transfer of the residual lighting by quadrature over the texels (texel
centres, exact solid angles), so the all-frequency method casts no other direct rays.

With ``fine`` only the texels it names get rays of their own; the others take the bit of the
coarse grid's texel holding them (:mod:`prt_addon.methods.allfreq` names the texels its bright
lights reach).

Bits are packed little-endian into 32-bit words: bit ``t`` of the flat texel index
``(face * n + i) * n + j`` is bit ``t % 32`` of word ``t // 32``.

References: Ng, Ramamoorthi and Hanrahan 2003 (visibility on a cube map at every vertex);
sampling and offsets as :func:`prt_addon.transfer.transfer_vectors`.
"""

from __future__ import annotations

import math

import numpy as np

from . import sh
from .bases import cube
from .progress import report
from .transfer import clean_inputs, run_batches

__all__ = ["words_per_vertex", "cube_visibility", "pack_bits", "unpack_bits", "bits_at"]

#: Stratified sub-texel positions for four rays per texel (fractions of the texel).
_STRATA = {1: ((0.5, 0.5),), 4: ((0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75))}


def words_per_vertex(n: int) -> int:
    """32-bit words of one vertex's bits on a ``6 x n x n`` grid."""
    return math.ceil(6 * n * n / 32)


def pack_bits(bits: np.ndarray) -> np.ndarray:
    """``(V, T)`` bool to ``(V, ceil(T / 32))`` uint32 words (see the module docstring)."""
    bits = np.asarray(bits, dtype=bool)
    v, t = bits.shape
    if t % 32:
        padded = np.zeros((v, math.ceil(t / 32) * 32), dtype=bool)
        padded[:, :t] = bits
        bits = padded
    as_bytes = np.ascontiguousarray(np.packbits(bits, axis=1, bitorder="little"))  # (V, T / 8)
    return as_bytes.view("<u4").astype(np.uint32)


def unpack_bits(words: np.ndarray, count: int) -> np.ndarray:
    """Inverse of :func:`pack_bits`: ``(V, W)`` uint32 to ``(V, count)`` bool."""
    words = np.ascontiguousarray(np.asarray(words, dtype="<u4"))
    as_bytes = words.view(np.uint8).reshape(len(words), -1)
    return np.unpackbits(as_bytes, axis=1, bitorder="little")[:, :count].astype(bool)


def bits_at(words: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Bits ``index`` (any shape of flat texel indices) of every vertex: ``(V, *index.shape)`` 0/1."""
    index = np.asarray(index, dtype=np.int64)
    picked = np.asarray(words)[:, index >> 5]
    return (picked >> (index & 31).astype(np.uint32)) & np.uint32(1)


def _ray_directions(n: int, offsets, jitter: float, rng, count: int) -> np.ndarray:
    """``(count, S, 6 n^2, 3)`` unit ray directions: each texel's stratum position plus jitter."""
    edges = np.arange(n, dtype=np.float64)
    out = np.empty((count, len(offsets), 6, n, n, 3))
    for s, (ou, ov) in enumerate(offsets):
        spread = 0.5 / math.sqrt(len(offsets))  # half a stratum
        if jitter:
            ju = ou + jitter * spread * rng.uniform(-1.0, 1.0, size=(count, 6, n, n))
            jv = ov + jitter * spread * rng.uniform(-1.0, 1.0, size=(count, 6, n, n))
        else:
            ju = np.full((count, 6, n, n), ou)
            jv = np.full((count, 6, n, n), ov)
        u = -1.0 + 2.0 * (edges[None, None, None, :] + ju) / n
        v = -1.0 + 2.0 * (edges[None, None, :, None] + jv) / n
        for f in range(6):
            a, sign = f // 2, 1.0 if f % 2 == 0 else -1.0
            b, c = cube._AXES[a]
            out[:, s, f, :, :, a] = sign
            out[:, s, f, :, :, b] = u[:, f]
            out[:, s, f, :, :, c] = v[:, f]
    out = out.reshape(count, len(offsets), 6 * n * n, 3)
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _ray_plan(n: int, offsets, fine, coarse: int) -> tuple[np.ndarray, np.ndarray]:
    """The shared rays of every vertex and which of them vote for each texel's bit.

    Returns ``(R, 3)`` float32 directions (stratum centres) and ``(6 n^2, S)`` indices into them:
    a texel in ``fine`` (or every texel when ``fine`` is None) has rays of its own; any other
    texel takes the bit of the ``coarse``-grid texel holding it (that texel's rays)."""
    texels, strata = 6 * n * n, len(offsets)
    own = _ray_directions(n, offsets, 0.0, None, 1)[0]  # (S, T, 3)
    if fine is None:
        return own.reshape(-1, 3).astype(np.float32), np.arange(strata)[None, :] * texels + np.arange(texels)[
            :, None
        ]
    fine = np.asarray(fine, dtype=bool).reshape(texels)
    step = n // coarse
    f, i, j = np.unravel_index(np.arange(texels), (6, n, n))
    parent = (f * coarse + i // step) * coarse + j // step
    wanted = np.unique(parent[~fine])  # coarse texels some texel takes its bit from
    big = _ray_directions(coarse, offsets, 0.0, None, 1)[0]  # (S, Tc, 3)
    fine_ids = np.flatnonzero(fine)
    directions = np.concatenate([own[:, fine_ids].reshape(-1, 3), big[:, wanted].reshape(-1, 3)]).astype(
        np.float32
    )
    source = np.empty((texels, strata), dtype=np.int64)
    for s in range(strata):
        source[fine_ids, s] = s * len(fine_ids) + np.arange(len(fine_ids))
        coarse_slot = np.searchsorted(wanted, parent[~fine])
        source[~fine, s] = strata * len(fine_ids) + s * len(wanted) + coarse_slot
    return directions, source


def _check_grid(n: int, rays_per_texel, jitter, fine, coarse) -> int | None:
    """ValueError naming a bad argument of :func:`cube_visibility`; the coarse face size."""
    if rays_per_texel not in _STRATA:
        raise ValueError(f"rays_per_texel must be 1 or 4, got {rays_per_texel!r}")
    if not 0.0 <= float(jitter) <= 1.0:
        raise ValueError(f"jitter must be between 0 and 1, got {jitter!r}")
    if fine is None:
        return None
    coarse = int(coarse) if coarse is not None else max(1, n // 4)
    if jitter:
        raise ValueError("a coarse grid outside the fine texels needs jitter 0")
    if coarse < 1 or coarse >= n or n % coarse:
        raise ValueError(f"coarse must divide the face size {n} and be smaller, got {coarse!r}")
    if np.asarray(fine).size != 6 * n * n:
        raise ValueError(f"fine must have one flag per texel ({6 * n * n}), got {np.asarray(fine).size}")
    return coarse


def cube_visibility(
    points,
    normals,
    *,
    n: int = cube.DEFAULT_SIZE,
    lmax: int = 6,
    occluded,
    rays_per_texel: int = 1,
    jitter: float = 0.0,
    fine=None,
    coarse: int | None = None,
    offset: float | None = None,
    seed: int = 0,
    progress=None,
    chunk: int = 64,
    threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Visibility bits on the cube grid and the shadowed SH transfer of the same rays.

    Parameters
    ----------
    points, normals : (V, 3) array_like
        World-space positions and normals (zero or non-finite normals: no rays, zero bits).
    n : int
        Cube face size (a power of two).
    lmax : int
        Order of the SH transfer returned (the residual lighting's).
    occluded : callable
        ``occluded(origins, directions) -> (N,) bool``.
    rays_per_texel : {1, 4}
        One ray per texel, or four in 2 x 2 strata (the bit is their majority, ties visible).
    jitter : float
        0 casts through the stratum centres; 1 jitters uniformly over each stratum (per vertex).
    fine : (6 n^2,) array_like of bool, optional
        Texels traced at the grid's own resolution; the bit of any other texel is that of the
        ``coarse`` grid's texel holding it (rays through the coarse texel), so a bake traces finely
        only where sharp light falls. None (the default) traces every texel. Needs ``jitter`` 0.
    coarse : int, optional
        Face size of the coarse grid (a power of two below ``n``; default ``n // 4``).
    offset, seed, progress, chunk, threads
        As :func:`prt_addon.transfer.transfer_vectors` (progress counts vertices).

    Returns
    -------
    words : (V, words_per_vertex(n)) ndarray of uint32
    transfer : (V, (lmax + 1) ** 2) ndarray of float32
        ``sum_t bit(t) max(0, n . c_t) dOmega_t Y(c_t)`` over texel centres ``c_t``.
    rays : int
        Rays cast.
    """
    p, nrm, valid, offset = clean_inputs(points, normals, offset)
    n = int(n)
    coarse = _check_grid(n, rays_per_texel, jitter, fine, coarse)
    texels = 6 * n * n
    centres = cube.face_directions(n).reshape(-1, 3)
    weights = cube.texel_solid_angles(n).ravel()
    basis = sh.evaluate_basis(centres, lmax) * weights[:, None]  # (T, k): dOmega_t Y(c_t)
    words = np.zeros((len(p), words_per_vertex(n)), dtype=np.uint32)
    transfer = np.zeros((len(p), sh.n_coeffs(lmax)), dtype=np.float64)
    offsets = _STRATA[rays_per_texel]
    members = np.nonzero(valid)[0]
    tasks = [members[start : start + chunk] for start in range(0, len(members), chunk)]

    shared, source = _ray_plan(n, offsets, fine, coarse) if not jitter else (None, None)
    borrowed = None if fine is None else ~np.asarray(fine, dtype=bool).reshape(texels)
    basis32 = basis.astype(np.float32)
    centres32 = centres.astype(np.float32)

    def run(idx):
        if shared is None:  # per-vertex jitter: directions of their own
            count = len(offsets) * texels
            rng = np.random.default_rng([seed, int(idx[0])])  # the same bits for any thread count
            dirs = _ray_directions(n, offsets, jitter, rng, len(idx)).reshape(len(idx), count, 3)
            up = np.einsum("btk,bk->bt", dirs, nrm[idx]) > 0.0
            flat = np.flatnonzero(up)
            ray_dirs = dirs.reshape(-1, 3)[flat].astype(np.float32)
        else:  # the same directions for every vertex: only the horizon differs
            count = len(shared)
            up = (nrm[idx].astype(np.float32) @ shared.T) > 0.0
            flat = np.flatnonzero(up)
            ray_dirs = shared[flat % count]
        starts = (p[idx] + offset * nrm[idx]).astype(np.float32)
        origins = np.repeat(starts, up.sum(axis=1), axis=0)
        hit = np.asarray(occluded(origins, ray_dirs), dtype=bool)
        seen = np.zeros(up.size, dtype=np.int8)
        seen[flat[~hit]] = 1
        seen = seen.reshape(len(idx), count)
        if shared is None:
            votes = seen.reshape(len(idx), len(offsets), texels).sum(axis=1, dtype=np.int32)
        elif len(offsets) == 1:
            votes = np.take(seen, source[:, 0], axis=1)  # (V, T): each texel's one ray
        else:
            votes = seen[:, source].sum(axis=2, dtype=np.int32)  # (V, T)
        cosine = np.maximum(nrm[idx].astype(np.float32) @ centres32.T, 0.0)
        bits = np.ascontiguousarray(2 * votes >= len(offsets))  # majority, ties visible
        if borrowed is not None:  # a coarse texel's bit, but never below this texel's horizon
            bits &= ~borrowed | (cosine > 0.0)
        words[idx] = pack_bits(bits)
        transfer[idx] = (bits * cosine) @ basis32
        return len(idx), len(flat)

    done, rays = [0], [0]

    def batch_done(_task, result):
        done[0] += result[0]
        rays[0] += result[1]
        report(progress, done[0], len(p))

    run_batches(run, tasks, threads, batch_done)
    return words, transfer.astype(np.float32), rays[0]
