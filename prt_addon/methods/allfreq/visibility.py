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

from ... import sh
from ...bases import cube
from ...progress import report
from ...transfer import clean_inputs, run_batches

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
            b, c = cube.AXES[a]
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


#: The finest grid the SH quadrature of the residual runs on: a finer grid's bits are averaged
#: over each of its texels (fractional visibility), at a quarter of the cost at 64.
QUADRATURE_SIZE = 32


def slot_layout(n: int, fine, coarse: int) -> tuple[np.ndarray, int, np.ndarray]:
    """Where each texel's bit is stored in the compact layout of a bake with ``fine`` texels:
    first the fine texels in ascending order, then every texel of the ``coarse`` grid.

    Returns ``fine_ids`` (ascending flat texel indices), ``count`` (bits a vertex) and
    ``slot_of`` ``(6 n^2,)`` int64: the stored bit a lookup of each texel reads (its own, or its
    coarse texel's)."""
    fine = np.asarray(fine, dtype=bool).reshape(6 * n * n)
    fine_ids = np.flatnonzero(fine)
    step = n // coarse
    f, i, j = np.unravel_index(np.arange(6 * n * n), (6, n, n))
    slot_of = len(fine_ids) + (f * coarse + i // step) * coarse + j // step
    slot_of[fine_ids] = np.arange(len(fine_ids))
    return fine_ids, len(fine_ids) + 6 * coarse * coarse, slot_of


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
    coarse_rays: int | None = None,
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
        Texels traced at the grid's own resolution; any other texel takes the bit of the
        ``coarse`` grid's texel holding it (rays through the coarse texel), so a bake traces finely
        only where sharp light falls, and only those bits and the coarse grid's are stored (the
        compact layout, :func:`slot_layout`). None (the default) traces and stores every texel.
        Needs ``jitter`` 0.
    coarse : int, optional
        Face size of the coarse grid (a power of two below ``n``; default ``n // 4``).
    coarse_rays : int, optional
        Face size of the grid whose texel-centre rays give the borrowed texels their visibility
        (a multiple of ``coarse``, at most ``n // 2`` and the quadrature's size; default
        ``coarse``): the SH quadrature sees each of these rays, and a stored coarse bit is the
        majority of the rays in its texel (ties visible). Finer rays sharpen the residual's
        transfer where its edges cross a coarse texel (the horizon seen from a surface tilted
        towards the ground) without storing more bits.
    offset, seed, progress, chunk, threads
        As :func:`prt_addon.transfer.transfer_vectors` (progress counts vertices).

    Returns
    -------
    words : (V, W) ndarray of uint32
        ``W = words_per_vertex(n)``, or with ``fine`` ``ceil(count / 32)`` (:func:`slot_layout`).
    transfer : (V, (lmax + 1) ** 2) ndarray of float32
        ``sum_t bit(t) max(0, n . c_t) dOmega_t Y(c_t)`` over texel centres ``c_t`` of the grid at
        ``min(n, QUADRATURE_SIZE)`` (a finer grid's bits averaged over each texel, a borrowed bit
        counting as its coarse texel's; the cosine at each texel's centre, clamped at 0).
    rays : int
        Rays cast.
    """
    p, nrm, valid, offset = clean_inputs(points, normals, offset)
    n = int(n)
    coarse = _check_grid(n, rays_per_texel, jitter, fine, coarse)
    coarse_rays = coarse if coarse_rays is None else int(coarse_rays)
    if fine is not None and (
        coarse_rays % coarse or coarse_rays >= n or coarse_rays > min(n, QUADRATURE_SIZE) or n % coarse_rays
    ):
        raise ValueError(
            f"coarse_rays must be a multiple of coarse {coarse} dividing the face size {n}, below it and at"
            f" most {min(n, QUADRATURE_SIZE)}, got {coarse_rays!r}"
        )
    grid = _Grid(n, lmax, _STRATA[rays_per_texel], jitter, fine, coarse, coarse_rays)
    words = np.zeros((len(p), grid.width), dtype=np.uint32)
    transfer = np.zeros((len(p), sh.n_coeffs(lmax)), dtype=np.float64)
    members = np.nonzero(valid)[0]
    tasks = [members[start : start + chunk] for start in range(0, len(members), chunk)]

    def run(idx):
        rng = np.random.default_rng([seed, int(idx[0])])  # the same bits for any thread count
        seen, cast = grid.trace(p[idx] + offset * nrm[idx], nrm[idx], occluded, rng)
        words[idx], transfer[idx] = grid.bits_and_transfer(nrm[idx], seen)
        return len(idx), cast

    done, rays = [0], [0]

    def batch_done(_task, result):
        done[0] += result[0]
        rays[0] += result[1]
        report(progress, done[0], len(p))

    run_batches(run, tasks, threads, batch_done)
    return words, transfer.astype(np.float32), rays[0]


class _Grid:
    """The rays of :func:`cube_visibility` and what their results become, for a chunk of vertices.

    With ``fine`` the whole fine grid is never built: the stored bits are the fine texels' own
    votes and the coarse grid's, and the quadrature grid's coverage is the mean of its children's
    votes, each child voting with its own rays or its coarse texel's."""

    def __init__(self, n, lmax, offsets, jitter, fine, coarse, coarse_rays=None):
        coarse_rays = coarse if coarse_rays is None else coarse_rays
        self.n, self.offsets, self.jitter, self.coarse = n, offsets, float(jitter), coarse
        self.texels = 6 * n * n
        self.q = q = min(n, QUADRATURE_SIZE)
        quad_centres = cube.face_directions(q).reshape(-1, 3)
        weights = cube.texel_solid_angles(q).ravel()
        self.basis32 = (sh.evaluate_basis(quad_centres, lmax) * weights[:, None]).astype(np.float32)
        self.quad32 = quad_centres.astype(np.float32)
        self.layout = slot_layout(n, fine, coarse) if fine is not None else None
        self.width = math.ceil(self.layout[1] / 32) if self.layout is not None else words_per_vertex(n)
        self.shared, self.source = _ray_plan(n, offsets, fine, coarse_rays) if not jitter else (None, None)
        r = n // q  # the children of quadrature texel (f, i, j): (f, r i + a, r j + b)
        f, i, j = np.unravel_index(np.arange(6 * q * q), (6, q, q))
        a, b = np.meshgrid(np.arange(r), np.arange(r), indexing="ij")
        self.children = (f[:, None] * n + r * i[:, None] + a.ravel()) * n + r * j[:, None] + b.ravel()
        if self.source is not None and len(offsets) == 1:
            self._plan_cover(fine)
        if self.layout is not None:  # the coarse texels some texel borrows from, in the plan's order
            borrowed = ~np.asarray(fine, dtype=bool).reshape(self.texels)
            fb, ib, jb = np.unravel_index(np.flatnonzero(borrowed), (6, n, n))
            step, ray_step = n // coarse, n // coarse_rays
            self.parents = np.unique((fb * coarse + ib // step) * coarse + jb // step)
            self.ray_owner = None  # rays at the stored grid: one ray a stored texel
            if coarse_rays != coarse:  # the ray texels (as _ray_plan orders them), each one-hot
                rays = np.unique((fb * coarse_rays + ib // ray_step) * coarse_rays + jb // ray_step)
                fr, ir, jr = np.unravel_index(rays, (6, coarse_rays, coarse_rays))
                k = coarse_rays // coarse
                owner = (fr * coarse + ir // k) * coarse + jr // k
                self.ray_owner = np.zeros((len(rays), len(self.parents)), dtype=np.float32)
                self.ray_owner[np.arange(len(rays)), np.searchsorted(self.parents, owner)] = 1.0

    def trace(self, starts, normals, occluded, rng) -> tuple[np.ndarray, int]:
        """``(V, R)`` int8: 1 where ray ``r`` of the vertex reaches the sky; and the rays cast."""
        if self.shared is None:  # per-vertex jitter: directions of their own
            count = len(self.offsets) * self.texels
            dirs = _ray_directions(self.n, self.offsets, self.jitter, rng, len(starts))
            dirs = dirs.reshape(len(starts), count, 3)
            up = np.einsum("btk,bk->bt", dirs, normals) > 0.0
            flat = np.flatnonzero(up)
            ray_dirs = dirs.reshape(-1, 3)[flat].astype(np.float32)
        else:  # the same directions for every vertex: only the horizon differs
            count = len(self.shared)
            up = (normals.astype(np.float32) @ self.shared.T) > 0.0
            flat = np.flatnonzero(up)
            ray_dirs = self.shared[flat % count]
        origins = np.repeat(starts.astype(np.float32), up.sum(axis=1), axis=0)
        hit = np.asarray(occluded(origins, ray_dirs), dtype=bool)
        seen = np.zeros(up.size, dtype=np.int8)
        seen[flat[~hit]] = 1
        return seen.reshape(len(starts), count), len(flat)

    def _votes(self, seen, texels) -> np.ndarray:
        """The bits of ``texels`` (any shape of fine texel indices): their rays' majority."""
        strata = len(self.offsets)
        if strata == 1:
            return np.take(seen, self.source[texels, 0], axis=1).astype(bool)
        return 2 * seen[:, self.source[texels]].sum(axis=-1, dtype=np.int32) >= strata

    def _plan_cover(self, fine) -> None:
        """One ray a texel: a quadrature texel's borrowed children all take the bit of the one
        coarse texel holding it, so its coverage is that ray times their count plus its fine
        children's own rays (added in one pass per child position: unique targets each)."""
        rays = self.source[self.children, 0]  # (Tq, k): each child's ray
        own = np.zeros(self.children.shape, dtype=bool) if fine is None else np.asarray(fine)[self.children]
        if fine is None:
            own[:] = True
        self.borrowed_count = (~own).sum(axis=1).astype(np.float32)
        first_borrowed = np.argmax(~own, axis=1)
        self.parent_ray = rays[np.arange(len(rays)), first_borrowed]  # any borrowed child's ray
        self.fine_passes = [(np.flatnonzero(own[:, c]), rays[own[:, c], c]) for c in range(rays.shape[1])]

    def _cover(self, seen) -> np.ndarray:
        """``(V, 6 q^2)`` float32: each quadrature texel's share of visible children."""
        k = self.children.shape[1]
        if len(self.offsets) == 1:
            cover = np.take(seen, self.parent_ray, axis=1) * self.borrowed_count
            for targets, rays in self.fine_passes:
                cover[:, targets] += np.take(seen, rays, axis=1)
        else:
            votes = self._votes(seen, self.children)
            cover = votes.sum(axis=2, dtype=np.float32)
        return cover * np.float32(1.0 / k)

    def bits_and_transfer(self, normals, seen) -> tuple[np.ndarray, np.ndarray]:
        """The stored words and the SH quadrature of a chunk's ray results."""
        v, strata = len(seen), len(self.offsets)
        if self.shared is None:  # jittered: the whole grid, each texel's own strata
            bits = 2 * seen.reshape(v, strata, self.texels).sum(axis=1, dtype=np.int32) >= strata
            cover = bits[:, self.children].mean(axis=2, dtype=np.float32)
            words = pack_bits(bits)
        elif self.layout is None:  # the whole grid
            bits = self._votes(seen, np.arange(self.texels))
            cover = bits[:, self.children].mean(axis=2, dtype=np.float32) if self.q < self.n else bits
            words = pack_bits(bits)
        else:
            fine_ids, count, _ = self.layout
            stored = np.zeros((v, count), dtype=bool)
            stored[:, : len(fine_ids)] = self._votes(seen, fine_ids)  # the fine texels' own rays
            if len(self.parents):  # each coarse texel's rays' majority (ties visible)
                ray_count = len(self.parents) if self.ray_owner is None else len(self.ray_owner)
                votes = seen[:, strata * len(fine_ids) :].reshape(v, strata, ray_count).sum(axis=1)
                total = strata
                if self.ray_owner is not None:
                    votes = votes.astype(np.float32) @ self.ray_owner
                    total = self.ray_owner.sum(axis=0) * strata
                stored[:, len(fine_ids) + self.parents] = 2 * votes >= total
            cover = self._cover(seen)
            words = pack_bits(stored)
        cosine = np.maximum(normals.astype(np.float32) @ self.quad32.T, 0.0)
        return words, (cover.reshape(v, -1) * cosine) @ self.basis32
