"""A scene as arrays: what every transfer method reads, and its fingerprints.

The Blender bridge (``bridge/scene.py``) fills a :class:`SceneArrays` from the evaluated
depsgraph; the engine never sees Blender data. World space, Z up, scene units; per-triangle
surface inputs in linear RGB.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math

import numpy as np

__all__ = ["SceneArrays", "digest"]


def digest(*arrays) -> str:
    """Fingerprint of arrays; floats are quantized to about 1e-6 of their magnitude, so that
    moving something and moving it back (float round-off) does not count as a change."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        a = np.asarray(a)
        if a.dtype.kind == "f":
            peak = float(np.abs(a).max()) if a.size else 0.0
            unit = 2.0 ** (math.floor(math.log2(peak)) - 20) if peak > 0 else 1.0
            a = np.round(np.nan_to_num(a) / unit).astype(np.int64)
        h.update(np.ascontiguousarray(a, dtype=np.int64).tobytes())
    return h.hexdigest()


@dataclasses.dataclass
class SceneArrays:
    """World-space triangles of every occluder, with per-object vertex ranges.

    Attributes
    ----------
    points, normals : (P, 3) ndarray of float64
        Every vertex of every occluder (normals unit or zero).
    triangles : (T, 3) ndarray of int64
        Indices into ``points``; degenerate triangles are already dropped.
    surface : dict
        Per-triangle surface inputs, e.g. ``'albedo'``: (T, 3) float64 linear RGB in [0, 1].
    ranges : dict
        ``name -> (lo, hi)``: the vertex range of each baked-or-bakeable object (not instances).
    warnings : list of str
        What gathering noticed (textured colours, bad coordinates).
    fingerprint : str
        Geometry and surface inputs of the render-enabled occluders (staleness).
    frames : dict
        ``name -> (4, 4)`` float64 object-to-world matrix of each object in :attr:`ranges`.
    local_hashes : dict
        ``name -> str``: its geometry in its own frame (points and normals in object space), so
        that a rigid move does not change it.
    object_hashes : dict
        ``name -> str``: each render-enabled object's world-space geometry and albedo (its
        instances included), to name the occluder that changed.
    triangle_loops : (T, 3) ndarray of int64, optional
        Each triangle's corners as the mesh corners (loops) of its object's evaluated mesh, in
        the triangle's corner order (-1 for instances): where a refined object's corner
        attributes (UVs, materials) come from (:mod:`prt_addon.adaptive`).
    """

    points: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray
    surface: dict
    ranges: dict
    warnings: list = dataclasses.field(default_factory=list)
    fingerprint: str = ""
    frames: dict = dataclasses.field(default_factory=dict)
    local_hashes: dict = dataclasses.field(default_factory=dict)
    object_hashes: dict = dataclasses.field(default_factory=dict)
    triangle_loops: np.ndarray | None = None

    @property
    def albedo(self) -> np.ndarray:
        """(T, 3) per-triangle diffuse albedo."""
        return self.surface["albedo"]

    def vertices(self, name: str) -> np.ndarray:
        """Indices of ``name``'s vertices in :attr:`points`."""
        lo, hi = self.ranges[name]
        return np.arange(lo, hi)

    def count(self, names) -> int:
        """Vertices of the objects ``names`` together."""
        return sum(self.ranges[n][1] - self.ranges[n][0] for n in names)

    def object_fingerprint(self, name: str) -> str:
        lo, hi = self.ranges[name]
        return digest(self.points[lo:hi], self.normals[lo:hi])

    def object_surface_fingerprint(self, name: str) -> str:
        """The specular inputs of ``name``'s triangles (what a glossy bake of it depends on
        besides its geometry); '' when the scene carries none."""
        specular = self.surface.get("specular")
        if specular is None:
            return ""
        lo, hi = self.ranges[name]
        first = np.asarray(self.triangles)[:, 0] if len(self.triangles) else np.zeros(0, dtype=np.int64)
        mine = (first >= lo) & (first < hi)
        return digest(np.asarray(specular)[mine], np.asarray(self.surface["albedo"])[mine])

    def replaced(self, **changes) -> SceneArrays:
        """A copy with some arrays replaced (e.g. bounce sources split by :mod:`prt_addon.refine`)."""
        return dataclasses.replace(self, **changes)
