"""Ray-casting backends for baking transfer.

Two backends exist. Embree (Wald et al., "Embree: A Kernel Framework for Efficient CPU Ray
Tracing", ACM TOG 33(4), 2014) through the ``embreex`` package is the default: it is fast
and releases the GIL, so worker threads can cast rays in parallel. Where no ``embreex``
wheel exists for a platform, the Blender glue falls back to ``mathutils.bvhtree``; that
backend lives outside this package because the engine never imports Blender modules.

This module answers which backend a bake will use (:func:`embree_status`,
:func:`resolve_backend`) and offers occlusion queries through Embree
(:class:`EmbreeOccluder`) plus a slow brute-force reference (:func:`occluded_reference`)
that the tests compare it with.
"""

from __future__ import annotations

import dataclasses
import importlib

import numpy as np

__all__ = [
    "BACKENDS",
    "EmbreeStatus",
    "EmbreeOccluder",
    "Hits",
    "embree_status",
    "resolve_backend",
    "describe_backend",
    "occluded_reference",
    "intersect_reference",
    "NoHits",
    "RayCounter",
]

#: Backend identifiers accepted by :func:`resolve_backend`.
BACKENDS = ("AUTO", "EMBREE", "BVH")


@dataclasses.dataclass(frozen=True)
class EmbreeStatus:
    """Whether Embree can be used, and why not.

    Attributes
    ----------
    available : bool
        True when ``embreex`` imported and its ray-casting modules loaded.
    version : str
        The installed ``embreex`` version, or ``""``.
    error : str
        Why it is unavailable (the import error, in one line), or ``""``.
    """

    available: bool
    version: str = ""
    error: str = ""

    def describe(self) -> str:
        """One line for a user: which backend baking uses and why."""
        if self.available:
            return f"Embree (embreex {self.version})"
        return f"Blender BVH (Embree unavailable: {self.error})"


_STATUS: EmbreeStatus | None = None


def embree_status(*, refresh: bool = False) -> EmbreeStatus:
    """Probe ``embreex`` once and cache the answer.

    Parameters
    ----------
    refresh : bool
        Probe again instead of returning the cached status (tests use this after
        blocking or unblocking the module).

    Returns
    -------
    EmbreeStatus
    """
    global _STATUS
    if _STATUS is None or refresh:
        try:
            importlib.import_module("embreex.rtcore_scene")
            importlib.import_module("embreex.mesh_construction")
            try:
                from importlib import metadata

                version = metadata.version("embreex")
            except Exception:  # a bundled wheel may lack dist-info on sys.path
                version = "unknown version"
            _STATUS = EmbreeStatus(True, version=version)
        except Exception as exc:  # ImportError, or a broken binary (OSError)
            message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            _STATUS = EmbreeStatus(False, error=message)
    return _STATUS


def resolve_backend(requested: str = "AUTO") -> str:
    """Turn a requested backend into the one that will run.

    Parameters
    ----------
    requested : {'AUTO', 'EMBREE', 'BVH'}
        'AUTO' picks Embree when available, otherwise Blender's BVH.

    Returns
    -------
    str
        'EMBREE' or 'BVH'.

    Raises
    ------
    ValueError
        For an unknown name, or 'EMBREE' when Embree is unavailable (the message says why).
    """
    if requested not in BACKENDS:
        raise ValueError(f"unknown ray backend {requested!r}; expected one of {', '.join(BACKENDS)}")
    status = embree_status()
    if requested == "BVH":
        return "BVH"
    if status.available:
        return "EMBREE"
    if requested == "EMBREE":
        raise ValueError(f"the Embree backend was requested but is unavailable: {status.error}")
    return "BVH"


def describe_backend(requested: str = "AUTO") -> str:
    """One line for a user: the backend a bake with ``requested`` uses, and why.

    Raises
    ------
    ValueError
        As :func:`resolve_backend`.
    """
    backend = resolve_backend(requested)
    status = embree_status()
    if backend == "EMBREE":
        return status.describe()
    if status.available:
        return "Blender BVH (chosen in the settings; Embree is installed)"
    return status.describe()


def _check_mesh(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.ascontiguousarray(vertices, dtype=np.float32)
    triangles = np.ascontiguousarray(triangles, dtype=np.int32)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {vertices.shape}")
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError(f"triangles must have shape (T, 3), got {triangles.shape}")
    if len(triangles) == 0:
        raise ValueError("the mesh has no triangles")
    if triangles.min() < 0 or triangles.max() >= len(vertices):
        raise ValueError(f"triangle indices must lie in [0, {len(vertices) - 1}]")
    if not np.isfinite(vertices).all():
        raise ValueError("vertices contain NaN or infinite coordinates")
    return vertices, triangles


def _check_rays(origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    origins = np.ascontiguousarray(origins, dtype=np.float32)
    directions = np.ascontiguousarray(directions, dtype=np.float32)
    if origins.ndim != 2 or origins.shape[1] != 3 or origins.shape != directions.shape:
        raise ValueError(
            f"origins and directions must both have shape (N, 3), got {origins.shape} and {directions.shape}"
        )
    return origins, directions


class EmbreeOccluder:
    """Occlusion queries against a static triangle mesh through Embree.

    Parameters
    ----------
    vertices : (V, 3) array_like of float
        World-space vertex positions (converted to float32, as Embree stores them).
    triangles : (T, 3) array_like of int
        Vertex indices of each triangle. Degenerate triangles are allowed (they never hit).

    Raises
    ------
    RuntimeError
        When Embree is unavailable (use :func:`embree_status` first).
    ValueError
        For malformed arrays.
    """

    def __init__(self, vertices, triangles):
        status = embree_status()
        if not status.available:
            raise RuntimeError(f"Embree is unavailable: {status.error}")
        from embreex import mesh_construction, rtcore_scene

        vertices, triangles = _check_mesh(vertices, triangles)
        self._scene = rtcore_scene.EmbreeScene()
        # TriangleMesh keeps a reference to its arrays inside the scene.
        self._mesh = mesh_construction.TriangleMesh(self._scene, vertices, triangles)
        self.n_triangles = len(triangles)

    def occluded(self, origins, directions, *, t_near: float = 0.0, t_far: float = np.inf) -> np.ndarray:
        """Test rays for any hit in ``[t_near, t_far]``.

        Parameters
        ----------
        origins, directions : (N, 3) array_like of float
            Ray origins and directions (directions need not be unit length; distances are
            in units of their length).
        t_near, t_far : float
            The interval along each ray in which a hit counts.

        Returns
        -------
        (N,) ndarray of bool
            True where the ray hits a triangle.
        """
        origins, directions = _check_rays(origins, directions)
        n = len(origins)
        if n == 0:
            return np.zeros(0, dtype=bool)
        # embreex's run() has no t_near: start the rays at t_near instead.
        if t_near:
            origins = np.ascontiguousarray(origins + np.float32(t_near) * directions)
        span = min(t_far - t_near, float(np.finfo(np.float32).max))
        dists = np.full(n, span, dtype=np.float32)
        hits = self._scene.run(origins, directions, dists=dists, query="OCCLUDED")
        # embreex returns the primitive id of an occluder, or -1 when unoccluded.
        return np.asarray(hits) != -1

    def intersect(self, origins, directions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit of each ray (``t > 0``).

        Returns
        -------
        :class:`Hits`, which unpacks as
        prim : (N,) ndarray of int64
            Index of the triangle hit, or -1.
        u, v : (N,) ndarray of float32
            Barycentric coordinates of the hit: ``point = (1 - u - v) a + u b + v c`` for the
            triangle's vertices ``(a, b, c)`` (0 where nothing is hit), as Embree gives them.

        and holds the hits' geometric normals as ``ng`` (Embree computes them anyway).
        """
        origins, directions = _check_rays(origins, directions)
        if len(origins) == 0:
            empty = np.zeros(0, np.float32)
            return Hits(np.zeros(0, dtype=np.int64), empty, empty, np.zeros((0, 3), np.float32))
        return _intersect_batch(self._scene, origins, directions)


class Hits(tuple):
    """Nearest hits ``(prim, u, v)`` (it unpacks as those three), with ``ng``: the geometric
    normal of each ray's hit, ``(N, 3)`` float32 ``cross(b - a, c - a)`` of the triangle hit
    (Embree's ``Ng``; not normalized, meaningless where nothing is hit), or None where a tracer
    does not give it."""

    def __new__(cls, prim, u, v, ng=None):
        hits = super().__new__(cls, (prim, u, v))
        hits.ng = ng
        return hits


def _intersect_batch(self_scene, origins, directions):
    result = self_scene.run(origins, directions, query="INTERSECT", output=1)
    return Hits(
        np.asarray(result["primID"], dtype=np.int64),
        np.asarray(result["u"], dtype=np.float32),
        np.asarray(result["v"], dtype=np.float32),
        np.asarray(result["Ng"], dtype=np.float32),
    )


def _moller_trumbore(vertices, triangles, origins, directions):
    """Per ray: ``(t, u, v, inside)`` against every triangle, float64 (Moller and Trumbore,
    "Fast, Minimum Storage Ray/Triangle Intersection", JGT 1997). ``inside`` ignores ``t``."""
    v = vertices.astype(np.float64)
    a, b, c = v[triangles[:, 0]], v[triangles[:, 1]], v[triangles[:, 2]]
    e1, e2 = b - a, c - a
    for o, d in zip(origins.astype(np.float64), directions.astype(np.float64), strict=True):
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        ok = np.abs(det) > 1e-300
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - a
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        w = (q @ d) * inv
        t = np.einsum("ij,ij->i", e2, q) * inv
        yield t, u, w, ok & (u >= 0) & (w >= 0) & (u + w <= 1)


def occluded_reference(vertices, triangles, origins, directions, *, t_near=0.0, t_far=np.inf) -> np.ndarray:
    """Brute-force occlusion in float64: every ray against every triangle.

    The Moller-Trumbore test, vectorised over triangles. O(N T): for tests and small meshes only.

    Parameters and return value as in :meth:`EmbreeOccluder.occluded`.
    """
    vertices, triangles = _check_mesh(vertices, triangles)
    origins, directions = _check_rays(origins, directions)
    result = np.zeros(len(origins), dtype=bool)
    for i, (t, _u, _w, hit) in enumerate(_moller_trumbore(vertices, triangles, origins, directions)):
        result[i] = bool((hit & (t >= t_near) & (t <= t_far)).any())
    return result


def intersect_reference(
    vertices, triangles, origins, directions
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Brute-force nearest hit in float64 (Moller-Trumbore); same return value as
    :meth:`EmbreeOccluder.intersect`. For tests and small meshes only."""
    vertices, triangles = _check_mesh(vertices, triangles)
    origins, directions = _check_rays(origins, directions)
    prim = np.full(len(origins), -1, dtype=np.int64)
    bu, bv = np.zeros(len(origins)), np.zeros(len(origins))
    for i, (t, u, w, hit) in enumerate(_moller_trumbore(vertices, triangles, origins, directions)):
        hit &= t > 0
        if hit.any():
            j = int(np.argmin(np.where(hit, t, np.inf)))
            prim[i], bu[i], bv[i] = j, u[j], w[j]
    return prim, bu, bv


class NoHits:
    """Tracer stand-in for a scene without triangles: nothing is ever hit."""

    n_triangles = 0

    @staticmethod
    def occluded(origins, directions):
        return np.zeros(len(origins), dtype=bool)

    @staticmethod
    def intersect(origins, directions):
        n = len(origins)
        return np.full(n, -1, dtype=np.int64), np.zeros(n), np.zeros(n)


class RayCounter:
    """Wraps a ray query and counts the rays it was asked (``+=`` on an int under the GIL)."""

    def __init__(self, query):
        self.query = query
        self.rays = 0

    def __call__(self, origins, directions):
        self.rays += len(origins)
        return self.query(origins, directions)
