"""Rigid objects: transfer kept in the frame it was baked in, the lighting turned into it.

Sloan, Kautz and Snyder (SIGGRAPH 2002, section 6, "rigid objects") relight a moving object
whose transfer only it affects by rotating the lighting into the object's frame instead of
baking again. Here the transfer stays in the world frame of the bake (the object's world matrix
``M0`` then); when the object is now at ``M1`` the world it sees is turned by the relative
rotation ``R = rot(M1) rot(M0)^T``: the light arriving from world direction ``d1 = R d0``
reached the baked object from ``d0``, so the lighting in the bake frame is
``L_b(d0) = L(R d0)``. Environment lookups are written as *lookup rotations* ``Q`` with
``L(d) = image(Q d)``: a Mapping node with Z rotation ``a`` is ``Q = Rz(a)``, and the object's
motion composes as ``Q = Rz(a) R``. Eyes and surface points go into the bake frame by
``M0 M1^-1``.

Which objects may move so: :func:`others_in_reach` casts rays from an object's vertices at
every other mesh of the scene; an object none of them hits only shadows and lights itself
("lone"), and its bake stays valid wherever it goes.

Conventions: Z-up, right-handed, matrices row-major as ``mathutils`` prints them, acting on
column vectors.
"""

from __future__ import annotations

import math

import numpy as np

from .scene import SceneArrays
from .transfer import default_offset
from .windowing import fibonacci_sphere

__all__ = [
    "REACH_VERTICES",
    "REACH_DIRECTIONS",
    "rotation_part",
    "relative_rotation",
    "z_angle",
    "lookup_rotation",
    "to_bake_frame",
    "effective_rotation",
    "others_in_reach",
]

#: Vertices (at most) and directions per vertex the reach test casts from.
REACH_VERTICES = 512
REACH_DIRECTIONS = 96
#: A relative rotation this close to a turn about Z (largest element) is treated as one.
Z_TOLERANCE = 1e-6


def rotation_part(matrix) -> np.ndarray:
    """The rotation of a 4x4 (or 3x3) object matrix, ``(3, 3)`` float64 orthonormal (scale and
    shear removed by the polar decomposition; a mirror keeps its determinant of -1)."""
    m = np.asarray(matrix, dtype=np.float64)[:3, :3]
    u, _s, vt = np.linalg.svd(m)
    return u @ vt


def relative_rotation(bake_matrix, matrix) -> np.ndarray:
    """``R = rot(M1) rot(M0)^T``: how the object turned since the bake, ``(3, 3)``."""
    return rotation_part(matrix) @ rotation_part(bake_matrix).T


def z_angle(rotation) -> float | None:
    """The angle of a rotation about Z (radians, counter-clockwise seen from +Z), or None when
    the rotation also tilts (the all-frequency grids turn about Z only)."""
    r = np.asarray(rotation, dtype=np.float64)
    angle = math.atan2(r[1, 0], r[0, 0])
    c, s = math.cos(angle), math.sin(angle)
    z = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return angle if float(np.abs(r - z).max()) <= Z_TOLERANCE else None


def lookup_rotation(mapping_z: float, relative) -> np.ndarray:
    """``Q = Rz(mapping_z) R``: the environment lookup of an object turned by ``relative`` under a
    Mapping node turned by ``mapping_z`` (see the module docstring)."""
    c, s = math.cos(mapping_z), math.sin(mapping_z)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rz @ np.asarray(relative, dtype=np.float64)


def to_bake_frame(bake_matrix, matrix) -> np.ndarray:
    """``M0 M1^-1`` (4x4): takes a world point (an eye) from now into the frame of the bake."""
    return np.asarray(bake_matrix, dtype=np.float64) @ np.linalg.inv(np.asarray(matrix, dtype=np.float64))


def effective_rotation(angle: float, relative=None, *, z_only: bool = False):
    """What a method's ``rotation`` argument gets for an object turned by ``relative`` (None: not
    turned) under the environment turned by ``angle`` about Z: a float (an angle about Z) when
    the object turned about Z only, else the lookup rotation ``Q`` (3, 3). ``z_only``: the
    method turns about Z only (all-frequency grids): the turn's Z part is used."""
    if relative is None:
        return float(angle)
    z = z_angle(relative)
    if z is None and z_only:
        r = np.asarray(relative, dtype=np.float64)
        z = math.atan2(r[1, 0], r[0, 0])
    if z is not None:
        return float(angle) + z
    return lookup_rotation(float(angle), relative)


def others_in_reach(scene: SceneArrays, name: str, make_tracer, *, seed: int = 0) -> list[str]:
    """Names of the other objects rays from ``name``'s vertices hit (``'instances'`` for
    geometry outside every named range, e.g. instances), nearest hits, up to
    :data:`REACH_VERTICES` vertices with :data:`REACH_DIRECTIONS` directions each over the
    hemisphere of the vertex normal. An empty list: the object only affects itself.

    ``make_tracer(points, triangles)`` builds a tracer with ``intersect(origins, directions)``
    returning the triangle hit (or -1) first.
    """
    lo, hi = scene.ranges[name]
    triangles = np.asarray(scene.triangles)
    if len(triangles) == 0:
        return []
    first = triangles[:, 0]
    others = ~((first >= lo) & (first < hi))
    if not others.any():
        return []
    other_tris = triangles[others]
    rng = np.random.default_rng(seed)
    vertices = np.arange(lo, hi)
    if len(vertices) > REACH_VERTICES:
        vertices = np.sort(rng.choice(vertices, REACH_VERTICES, replace=False))
    points, normals = scene.points[vertices], scene.normals[vertices]
    directions = fibonacci_sphere(REACH_DIRECTIONS)
    cos = normals @ directions.T  # (n, D)
    which, k = np.nonzero(cos > 1e-3)
    if len(which) == 0:
        return []
    offset = default_offset(scene.points[lo:hi])
    origins = points[which] + offset * normals[which]
    hit = np.asarray(make_tracer(scene.points, other_tris).intersect(origins, directions[k])[0])
    hit = hit[hit >= 0]
    if len(hit) == 0:
        return []
    owners = set()
    hit_first = other_tris[np.unique(hit), 0]
    for other, (a, b) in scene.ranges.items():
        if other != name and ((hit_first >= a) & (hit_first < b)).any():
            owners.add(other)
    inside = np.zeros(len(hit_first), dtype=bool)
    for a, b in scene.ranges.values():
        inside |= (hit_first >= a) & (hit_first < b)
    if not inside.all():
        owners.add("instances")
    return sorted(owners)
