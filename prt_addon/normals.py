"""Shading normals from normal maps, as Cycles shades them.

A material's Normal Map node (tangent space) turns a texel's colour ``c`` into a normal in the
surface's tangent frame: ``N' = normalize(x T + y B + z N)`` with ``(x, y, z) = 2 c - 1``, the
interpolated (unnormalized) corner tangent ``T`` and normal ``N`` of the mesh, and the
bitangent ``B = sign * cross(N, T)`` (MikkTSpace, Blender's ``Mesh.calc_tangents``); Strength
``s`` blends it with the surface normal, ``normalize(N + s (N' - N))``. Object space reads
``2 c - 1`` as the object-space normal itself.

A mapped normal may face away from the viewer's reflection: Cycles' specular closures bend it
back so that the reflected ray leaves the surface at least ``min(0.9 I.Ng, 0.01)`` above the
geometric plane (:func:`valid_reflection`). This module solves that condition in closed form:
the normal is turned towards the geometric normal ``Ng``, in their common plane, to the first
angle where the reflection of the view ``I`` reaches the threshold.

Arrays are ``(N, 3)`` float64, object or world space alike (Z-up); unit vectors unless said.

References: Mikkelsen 2008, "Simulation of wrinkled surfaces revisited" (the tangent frame);
Blender manual, Shader Nodes, Normal Map; Cycles' microfacet closures (valid reflections),
the condition as the Blender manual and release notes describe it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["tangent_space", "object_space", "valid_reflection", "valid_reflection_reference"]


def _unit(v: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = length > 1e-12
    return np.where(ok, v / np.where(ok, length, 1.0), fallback)


def _blend(mapped: np.ndarray, normal: np.ndarray, strength) -> np.ndarray:
    s = np.maximum(np.broadcast_to(np.asarray(strength, dtype=np.float64), (len(normal),)), 0.0)
    unit_n = _unit(normal, np.array([0.0, 0.0, 1.0]))
    out = _unit(unit_n + (mapped - unit_n) * s[:, None], unit_n)
    return np.where(np.isfinite(out).all(axis=1, keepdims=True), out, unit_n)


def tangent_space(color, normal, tangent, sign, strength=1.0) -> np.ndarray:
    """The shading normal of a tangent-space normal map, ``(N, 3)`` unit.

    Parameters
    ----------
    color : (N, 3) array_like
        The map's texel values as stored (Non-Color data, 0.5 is the unperturbed axis).
    normal, tangent : (N, 3) array_like
        The corners' normal and tangent interpolated at each point (need not be unit).
    sign : (N,) array_like
        The bitangent sign (+-1).
    strength : float or (N,) array_like
        The node's Strength (clamped at 0; 0 gives the surface normal).
    """
    c = 2.0 * np.asarray(color, dtype=np.float64)[:, :3] - 1.0
    n = np.asarray(normal, dtype=np.float64)
    t = np.asarray(tangent, dtype=np.float64)
    b = np.asarray(sign, dtype=np.float64)[:, None] * np.cross(n, t)
    mapped = _unit(c[:, :1] * t + c[:, 1:2] * b + c[:, 2:3] * n, _unit(n, np.array([0.0, 0.0, 1.0])))
    return _blend(mapped, n, strength)


def object_space(color, normal, strength=1.0) -> np.ndarray:
    """The shading normal of an object-space normal map (``2 c - 1`` in object space),
    ``(N, 3)`` unit, blended with ``normal`` by ``strength``."""
    c = 2.0 * np.asarray(color, dtype=np.float64)[:, :3] - 1.0
    n = np.asarray(normal, dtype=np.float64)
    return _blend(_unit(c, _unit(n, np.array([0.0, 0.0, 1.0]))), n, strength)


def valid_reflection(normal, geometric, to_eye) -> np.ndarray:
    """Shading normals bent so that the view's mirror direction stays above the surface.

    Parameters
    ----------
    normal, geometric, to_eye : (N, 3) array_like
        Unit shading normal ``N``, unit geometric normal ``Ng`` on the viewer's side, unit
        direction towards the viewer ``I``.

    Returns
    -------
    (N, 3) ndarray
        ``N`` where ``R = 2 (N.I) N - I`` has ``R.Ng >= t = min(0.9 I.Ng, 0.01)``; otherwise
        the normal ``cos(a) Ng + sin(a) X`` (``X``: ``N``'s part across ``Ng``) at the smallest
        angle ``a`` where ``R.Ng = t``.
    """
    n = np.asarray(normal, dtype=np.float64)
    ng = np.asarray(geometric, dtype=np.float64)
    i = np.asarray(to_eye, dtype=np.float64)
    iz = np.einsum("nj,nj->n", i, ng)
    threshold = np.minimum(0.9 * np.maximum(iz, 0.0), 0.01)
    r_z = 2.0 * np.einsum("nj,nj->n", n, i) * np.einsum("nj,nj->n", n, ng) - iz
    bad = r_z < threshold
    if not bad.any():
        return n.copy()
    x = _unit(n - np.einsum("nj,nj->n", n, ng)[:, None] * ng, _unit(i - iz[:, None] * ng, ng))
    ix = np.einsum("nj,nj->n", i, x)
    # R(a).Ng = Iz cos(2a) + Ix sin(2a): its first crossing of t from a = 0 (where it is Iz >= t)
    amplitude = np.hypot(iz, ix)
    phase = np.arctan2(ix, iz)
    spread = np.arccos(np.clip(threshold / np.maximum(amplitude, 1e-300), -1.0, 1.0))
    roots = np.stack([phase - spread, phase + spread]) % (2.0 * np.pi)
    roots = np.where(roots <= 1e-12, 2.0 * np.pi, roots)
    a = 0.5 * roots.min(axis=0)
    bent = np.cos(a)[:, None] * ng + np.sin(a)[:, None] * x
    return np.where(bad[:, None], bent, n)


def valid_reflection_reference(normal, geometric, to_eye, steps: int = 200_000) -> np.ndarray:
    """:func:`valid_reflection` by scanning the angle from ``Ng`` towards ``N`` (slow, one
    normal at a time; for the tests)."""
    n = np.asarray(normal, dtype=np.float64)
    ng = np.asarray(geometric, dtype=np.float64)
    i = np.asarray(to_eye, dtype=np.float64)
    t = min(0.9 * max(float(i @ ng), 0.0), 0.01)
    if 2.0 * (n @ i) * (n @ ng) - i @ ng >= t:
        return n
    across = n - (n @ ng) * ng
    x = across / np.linalg.norm(across) if np.linalg.norm(across) > 1e-12 else None
    if x is None:
        x = (i - (i @ ng) * ng) / np.linalg.norm(i - (i @ ng) * ng)
    a = np.linspace(0.0, np.pi, steps)
    cand = np.cos(a)[:, None] * ng + np.sin(a)[:, None] * x
    r_z = 2.0 * (cand @ i) * (cand @ ng) - i @ ng
    first = int(np.argmax(r_z < t))
    return cand[max(first - 1, 0)]
