"""The glossy method's part of Auto: the 'specular' effect and how it is measured.

The decision is per material region (each lobe row of :func:`object_materials`: a material,
or a step of a textured Metallic or Roughness): a region needs its specular reflection modelled
when it is a metal (Metallic at least :data:`METAL`: its look is all specular), or when the
Principled BSDF's specular layer changes its radiance by more than :data:`GLOSSY_SHARE` of the
error target under the World's light turned as the artist will turn it (:func:`specular_change`:
the unshadowed specular part against the whole, at Auto's rotations). An object needs glossy
transfer when any of its regions does (:func:`glossy_regions`); the glossy bake then models the
regions that need it and draws the others diffuse.
"""

from __future__ import annotations

import math

import numpy as np

from ... import auto, effects, reasons, sh
from ... import principled as brdf
from ...reasons import Reason
from . import matrices as gt

__all__ = [
    "EFFECT",
    "GLOSSY_SHARE",
    "METAL",
    "object_materials",
    "specular_change",
    "glossy_regions",
    "measure",
]

#: A specular part that changes an object's radiance by more than this share of the target:
#: the object needs it modelled.
GLOSSY_SHARE = 1.0
#: A material with Metallic at least this is a metal: its specular part is always modelled.
METAL = 0.5

reasons.add_wording(
    {
        "surface_metal": "a metal (Metallic {metallic:.2f}): its look is all specular",
        "surface_glossy": "its specular reflection changes its radiance by {effect:.1%} (over {limit:.1%})",
        "surface_glossy_regions": (
            "{glossy} of its {regions} material regions ({share:.0%} of its surface) change by more than"
            " {limit:.1%} through their specular reflection (at most {effect:.1%}): glossy there, diffuse"
            " elsewhere"
        ),
        "surface_diffuse": (
            "its specular reflection changes its radiance by only {effect:.2%} (under {limit:.1%}): diffuse"
            " transfer suffices"
        ),
    }
)


def object_materials(scene, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The material rows an object's triangles use (Base Color then the specular inputs, as
    :meth:`.brdf.Principled.from_row` reads them) and each row's share of its area:
    ``(M, 10)``, ``(M,)`` float64 (none when the scene carries no specular inputs)."""
    lo, hi = scene.ranges[name]
    tris = np.asarray(scene.triangles)
    mine = (tris[:, 0] >= lo) & (tris[:, 0] < hi)
    specular = scene.surface.get("specular")
    if specular is None or not mine.any():
        return np.zeros((0, 10)), np.zeros(0)
    rows = np.concatenate([scene.surface["albedo"][mine], np.asarray(specular)[mine]], axis=1)
    p = np.asarray(scene.points, dtype=np.float64)
    t = tris[mine]
    area = 0.5 * np.linalg.norm(np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]), axis=1)
    # One row per lobe (brdf.lobe_rows: a textured Base Color gives every triangle its own
    # colour), its diffuse albedo the area-weighted mean of the triangles it stands for.
    keys = brdf.lobe_rows(rows)
    unique, inverse = np.unique(np.round(keys, 6), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    share = np.bincount(inverse, weights=area, minlength=len(unique))
    weight = np.where(share > 0, share, 1.0)
    for k in range(3):
        unique[:, k] = np.bincount(inverse, weights=area * rows[:, k], minlength=len(unique)) / weight
    return unique, share / max(share.sum(), 1e-30)


def _effect_sums(rows, coeffs) -> np.ndarray:
    """Per row ``(M, 2)``: the specular part's squared change and the radiance's squared sum
    (:func:`.matrices.specular_effect`, unshadowed, at Auto's rotations)."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 10)
    tables = [brdf.row_lobe_table(tuple(float(x) for x in row), gt.EFFECT_LMAX) for row in rows]
    return gt.specular_effect(tables, rows[:, :3], rows[:, 3], coeffs, rotations=auto.ROTATIONS)


def specular_change(rows, weights, coeffs) -> float:
    """Relative RMS change the specular part makes to the radiance of a surface with these
    materials (:func:`.matrices.specular_effect`, unshadowed, at Auto's rotations).

    ``rows``: ``(M, 10)`` material rows (:meth:`.brdf.Principled.from_row`); ``weights``:
    ``(M,)`` their shares of the surface; ``coeffs``: the lighting in SH.
    """
    sums = _effect_sums(rows, coeffs)
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    w = w / max(w.sum(), 1e-30)
    num, den = float(w @ sums[:, 0]), float(w @ sums[:, 1])
    return math.sqrt(num / den) if den > 0.0 else 0.0


def glossy_regions(rows, coeffs, target: float) -> tuple[np.ndarray, np.ndarray]:
    """Which material regions need their specular reflection modelled, and each one's
    :func:`specular_change` alone: ``(M,) bool``, ``(M,) float64`` (``rows`` ``(M, 10)``;
    ``coeffs`` the lighting in SH). Metals always need it; their change is not measured (NaN)."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 10)
    metal = rows[:, 3] >= METAL
    effect = np.full(len(rows), np.nan)
    if (~metal).any():  # one product for every region's lobe
        sums = _effect_sums(rows[~metal], coeffs)
        effect[~metal] = np.sqrt(sums[:, 0] / np.where(sums[:, 1] > 0.0, sums[:, 1], np.inf))
    return metal | (np.nan_to_num(effect) > GLOSSY_SHARE * target), effect


def specular_lighting(probe: effects.Probe) -> np.ndarray:
    """The lighting the lobes are measured under (a few bands where the bake may need fewer)."""
    if "specular_lighting" not in probe.cache:
        probe.cache["specular_lighting"] = (
            sh.project_equirect(probe.environment, gt.EFFECT_LMAX)
            if probe.environment is not None
            else probe.lighting
        )
    return probe.cache["specular_lighting"]


def measure(probe: effects.Probe, name: str) -> effects.Measured | None:
    """Whether object ``name`` needs its specular reflection modelled (see the module
    docstring); None without material inputs."""
    rows, weights = object_materials(probe.scene, name)
    if not len(rows):
        return None
    coeffs = specular_lighting(probe)
    need, each = glossy_regions(rows, coeffs, probe.target)
    limit = GLOSSY_SHARE * probe.target
    metal = rows[:, 3] >= METAL
    if not need.any():
        effect = specular_change(rows, weights, coeffs)
        values = {"effect": effect, "limit": limit}
        return effects.Measured(False, [Reason("surface_diffuse", values)], {"specular_change": effect})
    if need.all() and metal.any():
        metallic = float(rows[:, 3].max())
        return effects.Measured(
            True, [Reason("surface_metal", {"metallic": metallic})], {"metallic": metallic}
        )
    effect = float(np.nanmax(each, initial=0.0))
    if need.all():
        values = {"effect": effect, "limit": limit}
        return effects.Measured(True, [Reason("surface_glossy", values)], {"specular_change": effect})
    values = {
        "glossy": int(need.sum()),
        "regions": len(rows),
        "share": float(weights[need].sum()),
        "effect": float(np.nanmax(np.where(need, each, np.nan), initial=0.0))
        if (need & ~metal).any()
        else 1.0,
        "limit": limit,
    }
    return effects.Measured(
        True, [Reason("surface_glossy_regions", values)], {"specular_change": values["effect"]}
    )


EFFECT = effects.register(
    effects.Effect(
        "specular",
        "specular reflection",
        weight=8.0,
        topic="surface",
        measure=measure,
    )
)
