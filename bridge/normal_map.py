"""Normal maps: a material's Normal Map node evaluated at points of the surface.

Where a Principled BSDF's Normal comes from a Normal Map node (Tangent or Object space, its
Color an image chain the node walk follows, :mod:`bridge.base_color`), the shading normal at a
point is the node's, as Cycles computes it (:mod:`prt_addon.normals`): the map's texel, the
mesh's MikkTSpace tangents of the node's UV map (``Mesh.calc_tangents``) and its corner normals
interpolated at the point. :mod:`bridge.albedo_map` makes an image of these object-space normals
in the object's UV space, which the viewport and F12 read per pixel (sharp reflections and the
per-pixel lights); the transfer itself stays at the mesh's normals.

What is not followed (a Bump node, World space, a linked Strength, an n-gon the tangents cannot
be computed for) is named in a warning and the mesh's normals are used there. Main thread only.
"""

from __future__ import annotations

import numpy as np

from ..prt_addon import normals
from . import base_color

__all__ = ["normal_map_node", "mapped", "check", "point_normals"]

SPACES = ("TANGENT", "OBJECT")


def _principled(material):
    from . import materials

    return materials.principled(material)


def normal_map_node(material):
    """``(node, problem)``: the Normal Map node feeding ``material``'s Principled BSDF Normal
    (through Reroutes), or None, with why it is not followed (None when it is, or when nothing
    is linked)."""
    node = _principled(material) if material is not None else None
    socket = node.inputs.get("Normal") if node is not None else None
    if socket is None or not socket.is_linked:
        return None, None
    link = next((link for link in socket.links if not link.is_muted), None)
    source = link.from_node if link is not None else None
    while source is not None and source.type == "REROUTE" and source.inputs[0].is_linked:
        source = source.inputs[0].links[0].from_node
    if source is None:
        return None, None
    if source.type != "NORMAL_MAP" or source.mute:
        return None, f"its normal input ({source.bl_label}) is not modelled; the mesh's normals are used"
    if source.space not in SPACES:
        return (
            None,
            f"its Normal Map's {source.space.title()} space is not modelled; the mesh's normals are used",
        )
    return source, None


def check(material, mesh) -> list[str]:
    """What of ``material``'s normal map the bake and the draws cannot follow on ``mesh``, as
    warnings naming the material (cheap: no texel is read). The bake reports them; the draws
    then use the mesh's normals where they say so."""
    node, problem = normal_map_node(material)
    if problem is not None:
        return [f"material {material.name!r}: {problem}"]
    if node is None:
        return []
    out = []
    if node.inputs["Strength"].is_linked:
        out.append(f"material {material.name!r}: its Normal Map's linked Strength is read as its value")
    if node.space == "TANGENT":
        totals = np.empty(len(mesh.polygons), dtype=np.int64)
        mesh.polygons.foreach_get("loop_total", totals)
        if base_color.render_uv_layer(mesh, node.uv_map) is None:
            out.append(
                f"material {material.name!r}: its normal map needs a UV map the mesh {mesh.name!r} lacks"
            )
        elif (totals > 4).any():
            out.append(
                f"material {material.name!r}: its normal map's tangents need triangles and quads; mesh"
                f" {mesh.name!r} has n-gons, so its mesh normals are used (triangulate it)"
            )
    return out


def mapped(obj) -> bool:
    """Whether a material of ``obj`` has a Normal Map node this module follows."""
    return any(
        slot.material is not None and normal_map_node(slot.material)[0] is not None
        for slot in obj.material_slots
    )


def _corner_normals(mesh) -> np.ndarray:
    values = np.empty(len(mesh.loops) * 3, dtype=np.float32)
    mesh.corner_normals.foreach_get("vector", values)
    return values.reshape(-1, 3).astype(np.float64)


def _tangents(mesh, uv_map: str):
    """``(tangent (L, 3), sign (L,))`` of the UV map ``uv_map`` (the render one if empty), or a
    reason they cannot be computed."""
    layer = base_color.render_uv_layer(mesh, uv_map)
    if layer is None:
        return f"its UV map {uv_map!r} is not on the mesh" if uv_map else "the mesh has no UV map"
    try:
        mesh.calc_tangents(uvmap=layer.name)
    except RuntimeError as exc:  # n-gons: MikkTSpace needs triangles and quads
        return f"tangents cannot be computed ({exc})"
    tangent = np.empty(len(mesh.loops) * 3, dtype=np.float32)
    sign = np.empty(len(mesh.loops), dtype=np.float32)
    mesh.loops.foreach_get("tangent", tangent)
    mesh.loops.foreach_get("bitangent_sign", sign)
    mesh.free_tangents()
    return tangent.reshape(-1, 3).astype(np.float64), sign.astype(np.float64)


def point_normals(obj, mesh, corners, bary, warnings: list | None = None) -> np.ndarray:
    """``(N, 3)`` unit object-space shading normals at points inside triangles of ``mesh``
    (each one's three corners ``(N, 3)`` and barycentric coordinates ``(N, 3)``): the Normal
    Map node's where the face's material has one, else the interpolated corner normals."""
    from . import materials

    corners = np.asarray(corners, dtype=np.int64).reshape(-1, 3)
    slot_of = materials.corner_slots(obj, mesh)[corners[:, 0]] if len(corners) else np.zeros(0, np.int64)
    bary = np.asarray(bary, dtype=np.float64)
    corner_normals = _corner_normals(mesh)
    smooth = np.einsum("nk,nkd->nd", bary, corner_normals[corners])
    length = np.linalg.norm(smooth, axis=1, keepdims=True)
    out = np.where(length > 1e-12, smooth / np.maximum(length, 1e-300), [0.0, 0.0, 1.0])
    for index, slot in enumerate(obj.material_slots):
        rows = np.flatnonzero(slot_of == index)
        node, problem = normal_map_node(slot.material) if slot.material is not None else (None, None)
        if not len(rows) or node is None:
            continue
        try:
            color, notes = base_color.evaluate(node.inputs["Color"], mesh, corners[rows], bary[rows])
        except base_color.Unsupported as exc:
            if warnings is not None:
                warnings.append(f"material {slot.material.name!r}: its normal map is not modelled ({exc})")
            continue
        if warnings is not None:
            warnings.extend(notes)
        strength = float(node.inputs["Strength"].default_value)  # a linked one: check() says so
        if node.space == "OBJECT":
            out[rows] = normals.object_space(color, smooth[rows], strength)
            continue
        frame = _tangents(mesh, node.uv_map)
        if isinstance(frame, str):
            if warnings is not None:
                warnings.append(f"material {slot.material.name!r}: its normal map is not modelled: {frame}")
            continue
        tangent, sign = frame
        t = np.einsum("nk,nkd->nd", bary[rows], tangent[corners[rows]])
        s = np.where(np.einsum("nk,nk->n", bary[rows], sign[corners[rows]]) < 0.0, -1.0, 1.0)
        out[rows] = normals.tangent_space(color, smooth[rows], t, s, strength)
    return out
