"""Surface inputs from Blender materials: the one source for bakes, relighting and the clay
preview.

The albedo of a material is the Base Color of the Principled BSDF feeding its active Material
Output; glossy transfer also reads its Metallic, Roughness, IOR, Specular IOR Level and Specular
Tint (:func:`material_specular`). Where that input is linked (a texture), or the surface is not a Principled BSDF, the
material's viewport display colour is used, and a warning naming the material says so. A slot
without a material is :data:`DEFAULT_ALBEDO`.
"""

from __future__ import annotations

import bpy
import numpy as np

__all__ = [
    "DEFAULT_ALBEDO",
    "DEFAULT_SPECULAR",
    "NO_MATERIAL_SPECULAR",
    "material_albedo",
    "material_specular",
    "palette",
    "triangle_albedo",
    "triangle_specular",
    "vertex_albedo",
]

#: Albedo of a mesh or material slot without a material (linear RGB), as Blender's default grey.
DEFAULT_ALBEDO = (0.8, 0.8, 0.8)
#: The specular inputs glossy transfer reads, as one row (prt_addon.methods.glossy.SPECULAR):
#: Metallic, Roughness, IOR, Specular IOR Level, Specular Tint (RGB); a new Principled BSDF's.
DEFAULT_SPECULAR = (0.0, 0.5, 1.5, 0.5, 1.0, 1.0, 1.0)
#: Those of a slot without a material: Cycles and EEVEE draw it with a plain diffuse surface
#: (no specular layer: Specular IOR Level 0).
NO_MATERIAL_SPECULAR = (0.0, 0.5, 1.5, 0.0, 1.0, 1.0, 1.0)
_SPECULAR_INPUTS = ("Metallic", "Roughness", "IOR", "Specular IOR Level")
#: Principled layers glossy transfer does not model: input -> what a non-zero value adds.
_UNMODELLED = {
    "Coat Weight": "coat",
    "Sheen Weight": "sheen",
    "Transmission Weight": "transmission",
    "Subsurface Weight": "subsurface scattering",
    "Emission Strength": "emission",
}


def _principled(material):
    """The Principled BSDF node feeding the active Material Output's Surface, or None."""
    if material is None:
        return None
    legacy_off = bpy.app.version < (5, 0, 0) and not material.use_nodes
    tree = None if legacy_off else material.node_tree
    if tree is None:
        return None
    output = next((n for n in tree.nodes if n.type == "OUTPUT_MATERIAL" and n.is_active_output), None)
    surface = output.inputs["Surface"] if output else None
    if surface is None or not surface.is_linked:
        return None
    node = surface.links[0].from_node
    return node if node.type == "BSDF_PRINCIPLED" else None


def material_specular(material, warnings: list | None = None) -> tuple:
    """The specular inputs of a material as a :data:`DEFAULT_SPECULAR` row; appends to ``warnings``
    what is not modelled (textured inputs, which keep their unlinked values; coat, sheen,
    transmission, subsurface and emission; a surface that is not a Principled BSDF, which keeps
    the viewport display's Metallic and Roughness)."""
    if material is None:
        return NO_MATERIAL_SPECULAR
    node = _principled(material)
    if node is None:
        if warnings is not None:
            warnings.append(
                f"material {material.name!r}: the surface is not a Principled BSDF; glossy transfer uses its"
                " viewport display Metallic and Roughness"
            )
        return (float(material.metallic), float(material.roughness), *DEFAULT_SPECULAR[2:])
    values = []
    for name in _SPECULAR_INPUTS:
        socket = node.inputs[name]
        if socket.is_linked and warnings is not None:
            warnings.append(f"material {material.name!r}: {name} is textured; using its unlinked value")
        values.append(float(socket.default_value))
    tint = node.inputs["Specular Tint"]
    if tint.is_linked and warnings is not None:
        warnings.append(f"material {material.name!r}: Specular Tint is textured; using its unlinked value")
    values += [float(c) for c in tint.default_value[:3]]
    if warnings is not None:
        for name, what in _UNMODELLED.items():
            socket = node.inputs.get(name)
            if socket is not None and (socket.is_linked or float(socket.default_value) > 0.0):
                warnings.append(
                    f"material {material.name!r}: its {what} ({name}) is not modelled by the bake"
                )
    return tuple(values)


def material_albedo(material, warnings: list | None = None) -> tuple[float, float, float]:
    """Linear RGB albedo of a material (see the module docstring); appends to ``warnings``."""
    if material is None:
        return DEFAULT_ALBEDO
    # Before 5.0 a material may have a node tree that is switched off; from 5.0 nodes are always on.
    node = _principled(material)
    if node is not None:
        base = node.inputs["Base Color"]
        if not base.is_linked:
            return tuple(float(x) for x in base.default_value[:3])
        if warnings is not None:
            warnings.append(
                f"material {material.name!r}: Base Color is textured; using its viewport display colour"
            )
    return tuple(float(x) for x in material.diffuse_color[:3])


def palette(obj, warnings: list | None = None) -> np.ndarray:
    """``(slots, 3)`` float64 albedo per material slot of ``obj`` (one row without slots)."""
    rows = [material_albedo(slot.material, warnings) for slot in obj.material_slots]
    return np.array(rows or [DEFAULT_ALBEDO], dtype=np.float64)


def triangle_albedo(obj, mesh, warnings: list | None = None) -> np.ndarray:
    """``(T, 3)`` albedo of each loop triangle of ``mesh`` (``calc_loop_triangles`` done)."""
    mats = np.empty(len(mesh.loop_triangles), dtype=np.int64)
    mesh.loop_triangles.foreach_get("material_index", mats)
    colours = palette(obj, warnings)
    return colours[np.clip(mats, 0, len(colours) - 1)]


def triangle_specular(obj, mesh, warnings: list | None = None) -> np.ndarray:
    """``(T, 7)`` specular inputs (:data:`DEFAULT_SPECULAR` rows) of each loop triangle."""
    mats = np.empty(len(mesh.loop_triangles), dtype=np.int64)
    mesh.loop_triangles.foreach_get("material_index", mats)
    rows = np.array(
        [material_specular(slot.material, warnings) for slot in obj.material_slots] or [NO_MATERIAL_SPECULAR],
        dtype=np.float64,
    )
    return rows[np.clip(mats, 0, len(rows) - 1)]


def vertex_albedo(obj, mesh) -> np.ndarray:
    """Per-vertex albedo ``(V, 3)``: the mean of the albedos of the triangles around each vertex
    (loose vertices get the first slot's)."""
    mesh.calc_loop_triangles()
    tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", tris)
    per_tri = triangle_albedo(obj, mesh)
    total = np.zeros((len(mesh.vertices), 3))
    count = np.zeros(len(mesh.vertices))
    corners = tris.reshape(-1, 3)
    for k in range(3):
        np.add.at(total, corners[:, k], per_tri)
        np.add.at(count, corners[:, k], 1.0)
    loose = count == 0
    total[loose] = palette(obj)[0]
    count[loose] = 1.0
    return total / count[:, None]
