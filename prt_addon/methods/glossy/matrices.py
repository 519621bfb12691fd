"""Glossy transfer: per-vertex transfer matrices and their relighting toward a view.

References
----------
- Sloan, Kautz and Snyder, "Precomputed Radiance Transfer for Real-Time Rendering in Dynamic,
  Low-Frequency Lighting Environments", SIGGRAPH 2002, section 6: a transfer matrix ``T`` maps
  the lighting's SH coefficients ``L`` to the *transferred incident radiance* ``L_T = T L``
  (what reaches the vertex after self-shadowing); the BRDF is applied to ``L_T`` at run time.
- Kautz, Sloan and Snyder, "Fast, Arbitrary BRDF Shading for Low-Frequency Lighting Using
  Spherical Harmonics", EGWR 2002: the BRDF's lobe for a view, projected on SH in the local
  frame and rotated to the vertex, dotted with the incident radiance.
- Sloan, Luna and Snyder, "Local, Deformable Precomputed Radiance Transfer", SIGGRAPH 2005: a
  function written as zonal harmonics about fixed directions rotates by rotating the directions
  (how :func:`view_terms` turns the local lobe of :mod:`prt_addon.principled` to the vertex).

Conventions
-----------
- World frame, Z up; SH index order ``l(l+1)+m`` without the Condon-Shortley phase (:mod:`sh`).
- ``T[v, i, j] = integral_{upper hemisphere of v} V(w) y_i(w) y_j(w) dw``: the surface itself
  blocks the lower hemisphere, so without bounces ``T`` is symmetric and positive
  semi-definite, and the unshadowed matrix of a vertex is the projection onto its hemisphere;
  with bounces, blocked directions carry what the occluders reflect (no longer symmetric).
- Radiance toward the eye ``= albedo_d / pi * (t . L) + sum_lm b_lm,c (T L)_lm,c`` with ``t``
  the diffuse transfer vector (shadowed or interreflected), ``albedo_d = base (1 - metallic)(1 -
  max_rgb E_dielectric(mu_o))`` and ``b`` the specular lobe toward the view in world SH per
  channel (:class:`prt_addon.principled.LobeTable`, rotated to the vertex by zonal harmonics).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ... import sh, transfer
from ...progress import report

__all__ = [
    "transfer_matrices",
    "transfer_matrices_reference",
    "local_frames",
    "view_terms",
    "specular",
    "specular_from_radiance",
    "relight",
    "specular_effect",
    "EFFECT_LMAX",
]

#: Band limit and sample counts of :func:`specular_effect` (an estimate for Auto, not a bake).
EFFECT_LMAX = 4
EFFECT_NORMALS = 64
EFFECT_SAMPLES = 256


def transfer_matrices(
    points,
    normals,
    lmax: int,
    *,
    samples: int = 1024,
    occluded=None,
    offset: float | None = None,
    seed: int = 0,
    progress=None,
    chunk: int = 64,
    threads: int | None = None,
    diffuse_lmax: int | None = None,
    intersect=None,
    bounced=None,
    direct=None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Monte Carlo transfer matrices and, from the same rays, shadowed diffuse transfer vectors.

    Each vertex casts ``samples`` rays on its hemisphere (a Fibonacci set with a random twist
    about the normal, as :func:`prt_addon.transfer.transfer_vectors`); ``T = sum_r w V_r y(w_r)
    y(w_r)^T`` with ``w = 2 pi / samples``.

    Parameters
    ----------
    points, normals : (V, 3) array_like
        World positions and normals (zero or non-finite normals give zero transfer).
    lmax : int
        Band limit of the matrices.
    samples : int
        Rays per vertex.
    occluded : callable or None
        Occlusion query; None: nothing occludes (the unshadowed hemisphere projection).
    diffuse_lmax : int or None
        Also return shadowed diffuse vectors at this band limit (None: don't).
    intersect, bounced : callables, optional
        Interreflection: ``intersect(origins, directions) -> (prim, u, v)`` (nearest hits, prim
        -1 for none) replaces ``occluded``, and ``bounced(prim, u, v, directions) -> (N, n)``
        gives the SH transfer of the radiance leaving each hit toward the vertex (0 for the back
        of a triangle), so a blocked direction brings the light its occluder reflects:
        ``T = sum_r w y(w_r) (V_r y(w_r) + (1 - V_r) g_r)^T``, no longer symmetric. Where
        ``bounced.channels`` is 3, it gives ``(N, n, 3)``, a transfer per colour channel (a
        coloured occluder), and the matrices are per channel.
    direct : (V,) array_like of bool, optional
        False: the matrix holds only what blocked directions bring (:mod:`.sharp`'s vertices).

    Returns
    -------
    matrices : (V, n, n) or (V, 3, n, n) ndarray of float32
        ``n = (lmax + 1) ** 2``; per channel where ``bounced`` is.
    vectors : (V, (diffuse_lmax + 1) ** 2) ndarray of float32, or None
    """
    if samples < 1:
        raise ValueError(f"samples must be positive, got {samples}")
    p, nrm, valid, offset = transfer.clean_inputs(points, normals, offset)
    n = sh.n_coeffs(lmax)
    top = max(lmax, diffuse_lmax if diffuse_lmax is not None else 0)
    local = transfer.hemisphere_fibonacci(samples).astype(np.float32)
    cosine = local[:, 2].astype(np.float32)
    weight = np.float32(2.0 * math.pi / samples)
    twist = np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi, size=len(p))
    _, frames = transfer.frame_rotations(nrm, twist)
    frames32 = frames.astype(np.float32)
    channels = int(getattr(bounced, "channels", 1)) if intersect is not None and bounced is not None else 1
    if channels not in (1, 3):
        raise ValueError(f"bounced light has 1 or 3 channels, got {channels}")
    matrices = np.zeros((len(p), n, n) if channels == 1 else (len(p), 3, n, n), dtype=np.float32)
    vectors = (
        None if diffuse_lmax is None else np.zeros((len(p), sh.n_coeffs(diffuse_lmax)), dtype=np.float32)
    )
    members = np.nonzero(valid)[0]
    tasks = [members[start : start + chunk] for start in range(0, len(members), chunk)]
    keep = np.ones(len(p), dtype=np.float32) if direct is None else np.asarray(direct, dtype=np.float32)
    if keep.shape != (len(p),):
        raise ValueError(f"direct must have one flag a vertex ({len(p)}), got shape {keep.shape}")

    def run(idx):
        directions = np.matmul(local[None], frames32[idx].transpose(0, 2, 1))  # (v, H, 3)
        flat = directions.reshape(-1, 3)
        gathered = None
        if intersect is not None:
            starts = (p[idx] + offset * nrm[idx]).astype(np.float32)
            prim, u, v = intersect(np.repeat(starts, samples, axis=0), flat)
            prim = np.asarray(prim, dtype=np.int64)
            visible = (prim < 0).reshape(len(idx), samples).astype(np.float32)
            hits = np.flatnonzero(prim >= 0)
            gathered = np.zeros((len(flat), n, channels), dtype=np.float32)
            if len(hits) and bounced is not None:
                rows = bounced(prim[hits], u[hits], v[hits], flat[hits])[:, :n]
                gathered[hits] = rows.reshape(len(hits), n, channels)
            gathered = gathered.reshape(len(idx), samples, n, channels)
        elif occluded is None:
            visible = np.ones((len(idx), samples), dtype=np.float32)
        else:
            starts = (p[idx] + offset * nrm[idx]).astype(np.float32)
            hit = np.asarray(occluded(np.repeat(starts, samples, axis=0), flat), dtype=bool)
            visible = (~hit).reshape(len(idx), samples).astype(np.float32)
        basis = sh.evaluate_basis(flat, top, dtype=np.float32).reshape(len(idx), samples, -1)
        yb = basis[:, :, :n]
        right = yb * (visible * keep[idx, None])[:, :, None]
        if gathered is None:
            matrices[idx] = weight * np.matmul(yb.transpose(0, 2, 1), right)
        else:  # (v, H, n, C): each channel's row, the channels side by side in one product
            right = right[:, :, :, None] + gathered * (1.0 - visible)[:, :, None, None]
            product = np.matmul(yb.transpose(0, 2, 1), right.reshape(len(idx), samples, n * channels))
            product = product.reshape(len(idx), n, n, channels)
            matrices[idx] = weight * (product[..., 0] if channels == 1 else product.transpose(0, 3, 1, 2))
        if vectors is not None:
            nd = vectors.shape[1]
            vectors[idx] = np.einsum("vh,vhk->vk", visible * (cosine * weight)[None, :], basis[:, :, :nd])
        return len(idx)

    done = [0]

    def batch_done(_task, count):
        done[0] += count
        report(progress, done[0], len(p))

    transfer.run_batches(run, tasks, threads, batch_done)
    return matrices, vectors


def transfer_matrices_reference(normals, visible_fn, lmax: int, *, samples: int = 4096) -> np.ndarray:
    """The slow reference: per vertex, an independent stratified (z, phi) grid on its
    hemisphere, ``visible_fn(vertex_index, directions (N, 3)) -> (N,) bool``; float64."""
    nrm = np.asarray(normals, dtype=np.float64)
    side = int(math.isqrt(samples))
    z = (np.arange(side) + 0.5) / side
    phi = (np.arange(side) + 0.5) / side * 2.0 * math.pi
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1.0 - zz**2)
    local = np.stack([r * np.cos(pp), r * np.sin(pp), zz], axis=-1).reshape(-1, 3)
    w = 2.0 * math.pi / len(local)
    out = np.zeros((len(nrm), sh.n_coeffs(lmax), sh.n_coeffs(lmax)))
    for v, nv in enumerate(nrm):
        nv = nv / np.linalg.norm(nv)
        helper = np.array([1.0, 0.0, 0.0]) if abs(nv[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        t = np.cross(nv, helper)
        t /= np.linalg.norm(t)
        b = np.cross(nv, t)
        dirs = local @ np.stack([t, b, nv])
        y = sh.evaluate_basis(dirs, lmax)
        vis = np.asarray(visible_fn(v, dirs), dtype=np.float64)
        out[v] = (y * (w * vis)[:, None]).T @ y
    return out


def local_frames(normals, to_eye) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's lobe frame: the unit tangent toward the view (the part of ``to_eye``
    perpendicular to the normal) and ``normal x tangent``; where the view is along the normal,
    a fixed perpendicular (the lobe is zonal there)."""
    nrm = np.asarray(normals, dtype=np.float64)
    mu = np.einsum("vk,vk->v", nrm, to_eye)
    side = to_eye - mu[:, None] * nrm
    length = np.linalg.norm(side, axis=1)
    helper = np.where(np.abs(nrm[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    fallback = helper - np.einsum("vk,vk->v", helper, nrm)[:, None] * nrm
    side = np.where((length > 1e-6)[:, None], side, fallback)
    tangent = side / np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-30)
    return tangent, np.cross(nrm, tangent)


def world_lobe(table, weights, tangent, bitangent, normal) -> np.ndarray:
    """A lobe's world SH vector per vertex and channel ``(s, n, 3)``: ``sum_k weights[k, l]
    y_lm(F d_k)``, ``weights`` :meth:`LobeTable.at`'s ``(s, K, lmax + 1, 3)`` and ``F`` the
    vertex's frame (``tangent``, ``bitangent``, ``normal``, each ``(s, 3)``)."""
    lmax = table.lmax
    frame = np.stack([tangent, bitangent, normal], axis=1)  # (s, 3 axes, 3)
    world = np.einsum("kj,sjc->skc", table.directions, frame)  # (s, K, 3)
    y = sh.evaluate_basis(world.reshape(-1, 3), lmax).reshape(len(frame), len(table.directions), -1)
    return np.einsum("ski,skic->sic", y, weights[:, :, sh.degrees_orders(lmax)[0], :])


def view_terms(normals, positions, eye, tables, material_index, *, chunk: int = 8192) -> dict:
    """Per-vertex view quantities: ``mu_o`` (clamped at 0), the reflection vector ``R``, and from
    each vertex's material table (:class:`prt_addon.principled.LobeTable`) the specular albedo, the
    dielectric albedo and the lobe's world SH vector per channel ``lobe`` ``(V, n, 3)``:
    ``sum_k weights[k, l] y_lm(F d_k)`` with ``F`` the vertex's frame (:func:`local_frames`).

    ``eye``: a world point (3,) or per-vertex view directions ``(V, 3)`` toward the eye
    (for a camera at infinity). A vertex facing away from the eye (``mu_o <= 0``) gets no
    specular part.
    """
    nrm = np.asarray(normals, dtype=np.float64)
    eye = np.asarray(eye, dtype=np.float64)
    to_eye = eye - np.asarray(positions, dtype=np.float64) if eye.ndim == 1 else eye
    to_eye = to_eye / np.maximum(np.linalg.norm(to_eye, axis=1, keepdims=True), 1e-30)
    mu = np.einsum("vk,vk->v", nrm, to_eye)
    refl = 2.0 * mu[:, None] * nrm - to_eye
    lmax = tables[0].lmax
    n = sh.n_coeffs(lmax)
    albedo = np.zeros((len(nrm), 3))
    dielectric = np.zeros((len(nrm), 3))
    lobe = np.zeros((len(nrm), n, 3))
    tangent, bitangent = local_frames(nrm, to_eye)
    index = np.asarray(material_index, dtype=np.int64)
    for k, table in enumerate(tables):
        for start in range(0, len(nrm), chunk):
            sel = start + np.nonzero(index[start : start + chunk] == k)[0]
            if not len(sel):
                continue
            albedo[sel], dielectric[sel], weights = table.at(mu[sel])
            lobe[sel] = world_lobe(table, weights, tangent[sel], bitangent[sel], nrm[sel])
    facing = mu > 0.0
    albedo[~facing] = 0.0
    lobe[~facing] = 0.0
    return {
        "mu": np.maximum(mu, 0.0),
        "reflect": refl,
        "albedo": albedo,
        "dielectric": dielectric,
        "lobe": lobe,
    }


def specular(matrices, lighting, terms) -> np.ndarray:
    """Specular radiance ``sum_lm lobe_lm,c (T L)_lm,c``: ``(V, 3)`` float64.

    ``matrices``: ``(V, n, n)``, or ``(V, 3, n, n)`` one per colour channel; ``lighting``:
    ``(n_L, 3)`` SH radiance (``n_L >= n``; its first ``n`` coefficients are used); ``terms``:
    :func:`view_terms`'s dict.
    """
    t = np.asarray(matrices)
    n = t.shape[-1]
    lobe = terms["lobe"][:, :n]
    light = np.asarray(lighting, dtype=np.float64)[:n]
    # (lobe_c^T T_c) L_c: one matrix-vector product per vertex and channel, then a dot
    if t.ndim == 4:
        u = np.einsum("vic,vcij->vjc", lobe.astype(t.dtype), t).astype(np.float64)
    else:
        u = np.einsum("vic,vij->vjc", lobe.astype(t.dtype), t).astype(np.float64)
    return np.einsum("vjc,jc->vc", u, light)


def specular_from_radiance(transferred, terms) -> np.ndarray:
    """Specular radiance from each vertex's transferred radiance ``T L`` ``(V, n, 3)``:
    ``(V, 3)`` float64 (the same as :func:`specular` with the product already made)."""
    t = np.asarray(transferred, dtype=np.float64)
    return np.einsum("vnc,vnc->vc", terms["lobe"][:, : t.shape[1]], t)


def relight(matrices, vectors, lighting, terms, base_color, metallic) -> np.ndarray:
    """Radiance toward the eye, diffuse plus specular, ``(V, 3)`` float32 clamped at 0.

    ``vectors``: diffuse transfer ``(V, n_d)`` or ``(V, n_d, 3)``; ``base_color`` ``(V, 3)``,
    ``metallic`` ``(V,)``.
    """
    light = np.asarray(lighting, dtype=np.float64)
    vec = np.asarray(vectors, dtype=np.float64)
    nd = vec.shape[1]
    irr = np.einsum("vkc,kc->vc", vec, light[:nd]) if vec.ndim == 3 else vec @ light[:nd]
    weight = (1.0 - np.asarray(metallic, dtype=np.float64))[:, None] * (
        1.0 - terms["dielectric"].max(axis=1, keepdims=True)
    )
    diffuse = np.asarray(base_color, dtype=np.float64) * weight / np.pi * np.maximum(irr, 0.0)
    out = diffuse + np.maximum(specular(matrices, light, terms), 0.0)
    return out.astype(np.float32)


@functools.lru_cache(maxsize=4)
def _effect_frames(lmax: int, n_normals: int, samples: int):
    """Normals over the sphere, their unshadowed transfer matrices (the projection onto each
    hemisphere) and diffuse vectors, for :func:`specular_effect`."""
    half = transfer.hemisphere_fibonacci(n_normals // 2)
    normals = np.concatenate([half, half * np.array([1.0, 1.0, -1.0])])
    matrices, _ = transfer_matrices(np.zeros_like(normals), normals, lmax, samples=samples)
    return normals, matrices.astype(np.float64), transfer.unshadowed_exact(normals, lmax)


def specular_effect(tables, base_color, metallic, lighting, *, rotations=(0.0,), min_mu: float = 0.05):
    """How much the specular part changes an unshadowed surface's radiance: per material, the
    sums of ``(glossy - diffuse only)^2`` and of ``glossy^2`` over normals spread on the sphere,
    views toward them (cosine above ``min_mu``) and the lighting's rotations, each pair weighted
    by its cosine (the screen area a surface covers falls with it).

    Glossy: this module's relight with unshadowed transfer; diffuse only: ``base / pi``
    times the irradiance, as a diffuse method relights. Their ratio's square root (summed over
    an object's materials) is the relative RMS change the specular part makes.

    Parameters
    ----------
    tables : list of :class:`prt_addon.principled.LobeTable`
        One per material, at one band limit ``lmax``.
    base_color : (M, 3) array_like
    metallic : (M,) array_like
    lighting : (n_L, 3) array_like
        SH radiance (beyond ``(lmax + 1) ** 2`` unused; fewer coefficients: the rest are 0).
    rotations : sequence of float
        Turns of the lighting about Z (radians).

    Returns
    -------
    (M, 2) ndarray of float64
        ``[sum (g - d)^2, sum g^2]`` per material.
    """
    lmax = tables[0].lmax
    normals, matrices, vectors = _effect_frames(lmax, EFFECT_NORMALS, EFFECT_SAMPLES)
    n = sh.n_coeffs(lmax)
    light = np.zeros((n, 3))
    given = np.asarray(lighting, dtype=np.float64)[:n]
    light[: len(given)] = given  # a lighting known to fewer bands: the rest is 0
    base = np.asarray(base_color, dtype=np.float64).reshape(-1, 3)
    metal = np.asarray(metallic, dtype=np.float64).reshape(-1)
    # every (normal, view) pair with the view above the normal's horizon
    ni, vi = np.nonzero(normals @ normals.T > min_mu)
    views = normals[vi]
    out = np.zeros((len(tables), 2))
    terms_of = [
        view_terms(normals[ni], np.zeros_like(views), views, [table], np.zeros(len(ni), int))
        for table in tables
    ]
    for angle in rotations:
        rotated = sh.rotation_matrix_z(float(angle), lmax) @ light
        irradiance = np.maximum(vectors @ rotated, 0.0)[ni]
        transferred = np.einsum("vij,jc->vic", matrices, rotated)[ni]
        for m, terms in enumerate(terms_of):
            diffuse = base[m] / np.pi * irradiance
            weight = (1.0 - metal[m]) * (1.0 - terms["dielectric"].max(axis=1, keepdims=True))
            glossy = weight * diffuse + np.maximum(specular_from_radiance(transferred, terms), 0.0)
            # each (normal, view) pair weighted by the screen area it covers (its cosine)
            mu = terms["mu"][:, None]
            out[m] += (((glossy - diffuse) ** 2 * mu).sum(), (glossy**2 * mu).sum())
    return out
