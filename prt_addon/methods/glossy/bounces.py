"""The light a blocked direction brings when its occluder is a metal: the occluder's specular
reflection of the light that reaches it, toward the ray (metal on metal), not a diffuse
stand-in.

Sloan, Kautz and Snyder 2002 (section 6) bounce glossy transfer by further passes. Here a first
pass gives each vertex of the baked objects its incident light's transfer at a low band limit
(:data:`INCIDENT_LMAX`), through shadowing and the diffuse bounces; in the bake's pass a ray that
hits a metal triangle brings ``lobe^T T_hit``: the hit's specular lobe toward the ray's origin
(the one relighting uses, :class:`prt_addon.principled.LobeTable`: GGX, Fresnel and the
multiple-scattering compensation per colour channel, written on its local directions) applied
to the light reaching the hit's nearest vertex. Units: the SH radiance leaving the hit toward
the vertex per unit of the World's SH radiance coefficients, as the diffuse rows (``albedo /
pi`` times the diffuse transfer) are. Measured against Cycles in ``metal_split.md`` and
``glossy_cycles.md``.
"""

from __future__ import annotations

import numpy as np

from ... import principled as brdf
from ... import sh

__all__ = [
    "INCIDENT_LMAX",
    "SUNK",
    "BlockedLight",
    "lit_weights",
    "SpecularBounce",
    "metal_bounced",
    "reflected_rows",
]

#: Band limit of the first pass's incident light and of the hits' lobes (a metal's reflection
#: seen along a blocked direction; the receiving vertex's own lobe keeps the bake's limit).
INCIDENT_LMAX = 4


#: Metallic from which a triangle's hits reflect as a metal's lobe (below it, and for the
#: dielectric layer's few percent, the whole BSDF's reflection as diffuse light is the stand-in:
#: a textured Metallic a little above 0 does not make a scene trace the first pass).
METAL = 0.5
#: Hits whose rows are made at once (the gathered matrices: 7.5 kB a hit at lmax 4).
HIT_CHUNK = 2048


class SpecularBounce:
    """What the triangles' specular lobes send toward a ray that hits them.

    Parameters
    ----------
    points, normals : (P, 3) array_like
        Vertex positions (a triangle's own normal) and normals (interpolated at a hit).
    triangles : (T, 3) array_like of int
    rows : (T, 10) array_like
        Each triangle's material row (Base Color, then the specular inputs of
        :meth:`prt_addon.principled.Principled.from_row`).
    lmax : int
        Band limit of the rows.
    """

    def __init__(self, points, normals, triangles, rows, lmax: int):
        if not 0 <= int(lmax) <= 8:
            raise ValueError(f"lmax must be in [0, 8], got {lmax!r}")
        self.lmax = int(lmax)
        self.points = np.asarray(points, dtype=np.float64)
        self.normals = np.asarray(normals, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        keys = brdf.lobe_rows(np.asarray(rows, dtype=np.float64).reshape(-1, 10))
        unique, inverse = np.unique(np.round(keys, 6), axis=0, return_inverse=True)
        self.index = inverse.reshape(-1)
        self.tables = [brdf.row_lobe_table(tuple(float(x) for x in row), self.lmax) for row in unique]

    def rows(self, prim, u, v, directions) -> np.ndarray:
        """``(N, n, 3)`` float64: each hit's specular lobe toward the ray's origin in world SH
        (0 where the ray meets a triangle's back). A ray meeting a triangle's front below its
        shading normal's horizon (smooth shading bends the normal away at grazing hits) takes
        the triangle's own normal."""
        from .matrices import local_frames, world_lobe

        prim = np.asarray(prim, dtype=np.int64)
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        corners = self.triangles[prim]
        bary = np.stack([1.0 - u - v, u, v], axis=1).astype(np.float64)
        normal = np.einsum("nk,nkd->nd", bary, self.normals[corners])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
        to_origin = -d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-30)
        mu = np.einsum("nd,nd->n", normal, to_origin)
        low = mu < brdf.MU_GRID[0]
        if low.any():
            p = self.points[corners[low]]
            face = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
            face /= np.maximum(np.linalg.norm(face, axis=1, keepdims=True), 1e-30)
            normal[low] = face
            mu[low] = np.einsum("nd,nd->n", face, to_origin[low])
        out = np.zeros((len(prim), sh.n_coeffs(self.lmax), 3))
        front = mu > 0.0
        tangent, bitangent = local_frames(normal, to_origin)
        which = self.index[prim]
        for k, table in enumerate(self.tables):
            sel = np.flatnonzero(front & (which == k))
            if not len(sel):
                continue
            _, _, weights = table.at(mu[sel])  # (s, K, L + 1, 3)
            out[sel] = world_lobe(table, weights, tangent[sel], bitangent[sel], normal[sel])
        return out


#: A triangle's corner that receives less than this share of the light its brightest corner
#: does is taken to be inside another surface (an eyeball sunk in its socket has corners in the
#: head): a hit's light is interpolated from the other corners.
SUNK = 0.25


def lit_weights(bary, seen) -> np.ndarray:
    """Barycentric weights ``(N, 3)`` over the corners that see light: those whose ``seen``
    ``(N, 3)`` (the light reaching each corner, >= 0) is at least :data:`SUNK` of the triangle's
    brightest, renormalized to sum to 1; unchanged where no corner sees any."""
    bary = np.asarray(bary, dtype=np.float64)
    seen = np.asarray(seen, dtype=np.float64)
    keep = seen >= SUNK * seen.max(axis=1, keepdims=True)
    w = np.where(keep, bary, 0.0)
    total = w.sum(axis=1, keepdims=True)
    usable = (total > 1e-12) & (seen.max(axis=1, keepdims=True) > 0.0)
    return np.where(usable, w / np.where(total > 1e-12, total, 1.0), bary)


def reflected_rows(incident, rows_of, specular: SpecularBounce, metal, diffuse, fallback):
    """``bounced(prim, u, v, directions)`` for :func:`.matrices.transfer_matrices` in which a
    metal's hits reflect the light that reaches them.

    Parameters
    ----------
    incident : (R, 3, n_b, n_b) ndarray of float32
        First-pass transfer matrices per colour channel: the incident light through shadowing
        and the diffuse bounces, at the vertices ``rows_of`` maps to.
    rows_of : (P,) ndarray of int
        Each scene vertex's row of ``incident``, -1 for none.
    specular : SpecularBounce
        The hits' lobes (at band limit ``n_b``'s).
    metal : (T,) ndarray of bool
        Triangles whose specular part is a metal's (Metallic at least :data:`METAL`).
    diffuse, fallback : callables
        :func:`prt_addon.methods.glossy.bounce_rows` of the Base Color under the layer alone,
        and of the whole BSDF taken as diffuse (what the other hits bring); ``width`` their
        rows' length.

    A hit on a ``metal`` triangle takes its nearest corner among those :func:`lit_weights`
    keeps (by ``T``'s constant-to-constant entry, the light reaching it; a corner without a row
    sees none); where that corner has a row, the hit gets ``diffuse``'s row plus ``lobe^T T``
    (its lobe toward the ray's origin applied to the light reaching the corner), else
    ``fallback``'s. Rows are per channel: ``(N, n, 3)`` float32.
    """
    n_b = incident.shape[-1]
    tris = specular.triangles
    # how much light reaches each vertex (its incident light's constant part)
    seen = np.zeros(len(rows_of))
    has = np.flatnonzero(rows_of >= 0)
    seen[has] = np.maximum(incident[rows_of[has], :, 0, 0].astype(np.float64).mean(axis=1), 0.0)

    def per_channel(rows):
        rows = np.asarray(rows, dtype=np.float32)
        return np.repeat(rows[:, :, None], 3, axis=2) if rows.ndim == 2 else rows

    def bounced(prim, u, v, directions):
        prim = np.asarray(prim, dtype=np.int64)
        u, v, directions = np.asarray(u), np.asarray(v), np.asarray(directions)
        corners = tris[prim]
        bary = lit_weights(np.stack([1.0 - u - v, u, v], axis=1), seen[corners])
        row = rows_of[corners[np.arange(len(prim)), np.argmax(bary, axis=1)]]
        reflecting = metal[prim] & (row >= 0)
        sel = np.flatnonzero(reflecting)
        out = np.zeros((len(prim), fallback.width, 3), dtype=np.float32)
        rest = np.flatnonzero(~reflecting)  # the stand-in only where no metal lobe replaces it
        if len(rest):
            out[rest] = per_channel(fallback(prim[rest], u[rest], v[rest], directions[rest]))
        for start in range(0, len(sel), HIT_CHUNK):
            s = sel[start : start + HIT_CHUNK]
            lobe = specular.rows(prim[s], u[s], v[s], directions[s])[:, :n_b].astype(np.float32)
            out[s] = per_channel(diffuse(prim[s], u[s], v[s], directions[s]))
            out[s, :n_b] += np.einsum("nic,ncij->njc", lobe, incident[row[s]])
        return out

    bounced.channels = 3
    bounced.width = fallback.width
    return bounced


def metal_bounced(points, normals, sites, specular: SpecularBounce, metal, diffuse, fallback, **trace):
    """The first pass and :func:`reflected_rows` for the vertices ``sites`` (indices into
    ``points``): their incident light's transfer at ``specular.lmax`` through shadowing and
    ``fallback``'s bounces, traced with ``trace`` (``samples``, ``offset``, ``threads``,
    ``intersect`` as :func:`.matrices.transfer_matrices` takes them, and ``cancelled()``, true
    to stop: then :class:`prt_addon.progress.Cancelled` is raised as a bake's progress does)."""
    from . import matrices as gt

    cancelled = trace.pop("cancelled", None)
    sites = np.asarray(sites, dtype=np.int64)
    incident, _ = gt.transfer_matrices(
        np.asarray(points)[sites], np.asarray(normals)[sites], specular.lmax, bounced=fallback, seed=1,
        progress=None if cancelled is None else (lambda _done, _total: cancelled()), **trace,
    )  # fmt: skip
    if incident.ndim == 3:  # a grey scene: the same light in each channel
        incident = np.repeat(incident[:, None], 3, axis=1)
    rows_of = np.full(len(points), -1, dtype=np.int64)
    rows_of[sites] = np.arange(len(sites))
    return reflected_rows(incident, rows_of, specular, metal, diffuse, fallback)


class BlockedLight:
    """What blocked directions bring in a glossy bake's matrices, per set of vertices.

    ``scene``: :class:`prt_addon.scene.Scene` (points, normals, triangles); ``rows`` ``(T, 10)``
    its triangles' material rows; ``reflects`` ``(T, 3)`` what each whole BSDF reflects as
    diffuse (:func:`prt_addon.principled.bounce_albedo`); ``full`` the scene's diffuse transfer;
    ``lmax`` the matrices' band limit (the metal hits' is at most :data:`INCIDENT_LMAX`); ``bounce_rows`` :func:`prt_addon.methods.glossy.bounce_rows`.
    Without a metal triangle the rows are the diffuse stand-in alone and no first pass is traced.
    """

    def __init__(self, scene, rows, reflects, full, lmax: int, bounce_rows):
        rows = np.asarray(rows, dtype=np.float64)
        self.points, self.normals = scene.points, scene.normals
        self.stand_in = bounce_rows(scene.points, scene.triangles, reflects, full)
        self.metal = rows[:, 3] >= METAL
        self.lobes = self.under = None
        if self.metal.any():
            lmax = min(INCIDENT_LMAX, int(lmax))
            self.lobes = SpecularBounce(scene.points, scene.normals, scene.triangles, rows, lmax)
            self.under = bounce_rows(scene.points, scene.triangles, brdf.bounce_parts(rows)[1], full)

    def for_sites(self, sites, **trace):
        """``bounced`` for :func:`.matrices.transfer_matrices` at the vertices ``sites``
        (:func:`metal_bounced`'s ``trace``). The first pass is traced at those of ``sites``
        that are a metal triangle's corners (what a metal hit reads), not at the others: the
        stand-in where ``sites`` hold no metal."""
        sites = np.asarray(sites, dtype=np.int64)
        if self.lobes is None:
            return self.stand_in
        corner = np.zeros(len(self.points), dtype=bool)
        corner[self.lobes.triangles[self.metal].ravel()] = True
        read = sites[corner[sites]]
        if not len(read):
            return self.stand_in
        return metal_bounced(
            self.points, self.normals, read, self.lobes, self.metal, self.under, self.stand_in, **trace
        )
