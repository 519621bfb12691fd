"""Albedo from Blender materials: the one source for bakes, relighting and the clay preview.

The albedo of a material is the Base Color of the Principled BSDF feeding its active Material
Output. Where that input is linked (a texture), or the surface is not a Principled BSDF, the
material's viewport display colour is used, and a warning naming the material says so. A slot
without a material is :data:`DEFAULT_ALBEDO`.
"""

from __future__ import annotations

import bpy
import numpy as np

__all__ = ["DEFAULT_ALBEDO", "material_albedo", "palette", "triangle_albedo", "vertex_albedo"]

#: Albedo of a mesh or material slot without a material (linear RGB), as Blender's default grey.
DEFAULT_ALBEDO = (0.8, 0.8, 0.8)


def material_albedo(material, warnings: list | None = None) -> tuple[float, float, float]:
    """Linear RGB albedo of a material (see the module docstring); appends to ``warnings``."""
    if material is None:
        return DEFAULT_ALBEDO
    # Before 5.0 a material may have a node tree that is switched off; from 5.0 nodes are always on.
    legacy_off = bpy.app.version < (5, 0, 0) and not material.use_nodes
    tree = None if legacy_off else material.node_tree
    if tree is not None:
        output = next((n for n in tree.nodes if n.type == "OUTPUT_MATERIAL" and n.is_active_output), None)
        surface = output.inputs["Surface"] if output else None
        if surface is not None and surface.is_linked:
            node = surface.links[0].from_node
            if node.type == "BSDF_PRINCIPLED":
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
