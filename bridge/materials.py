"""Surface inputs from Blender materials: the one source for bakes, relighting and the clay
preview.

The albedo of a material is the Base Color of the Principled BSDF feeding its active Material
Output, per mesh corner (:func:`corner_albedo`): a constant, or where it is linked, the
material's nodes evaluated at each corner's UV (:mod:`bridge.base_color`: Image Texture through
Mix, Hue/Saturation, Color Ramp and other colour nodes). Where the chain holds a node that is
not evaluated, or the surface is not a Principled BSDF, the material's viewport display colour
is used, and a warning naming the material says so. A slot without a material is
:data:`DEFAULT_ALBEDO`. Emission is Emission Color (walked as Base Color) times Emission
Strength, per corner (:func:`corner_emission`). Glossy transfer also reads Metallic, Roughness,
IOR, Specular IOR Level and Specular Tint, per corner where they are textured (through the same
walk, Separate Color and Math included: :func:`corner_specular`).
"""

from __future__ import annotations

import bpy
import numpy as np

from . import base_color

__all__ = [
    "DEFAULT_ALBEDO",
    "DEFAULT_SPECULAR",
    "NO_MATERIAL_SPECULAR",
    "corner_albedo",
    "corner_emission",
    "draw_sites",
    "emits",
    "material_albedo",
    "material_specular",
    "palette",
    "point_albedo",
    "point_emission",
    "signature",
    "textured",
    "textured_emission",
    "triangle_emission",
    "triangle_albedo",
    "triangle_specular",
    "corner_specular",
    "corner_slots",
    "dominant_specular",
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
}


def _surface_node(material):
    """The node feeding the active Material Output's Surface, or None."""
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
    return surface.links[0].from_node


def principled(material):
    """The Principled BSDF node feeding the active Material Output's Surface, or None."""
    node = _surface_node(material)
    return node if node is not None and node.type == "BSDF_PRINCIPLED" else None


def material_specular(material, warnings: list | None = None) -> tuple:
    """The specular inputs of a material as a :data:`DEFAULT_SPECULAR` row, their unlinked values
    (:func:`corner_specular` evaluates textured ones); appends to ``warnings`` what is not
    modelled (coat, sheen, transmission, subsurface and emission; a surface that is not a
    Principled BSDF, which keeps the viewport display's Metallic and Roughness)."""
    if material is None:
        return NO_MATERIAL_SPECULAR
    node = principled(material)
    if node is None:
        if warnings is not None:
            warnings.append(
                f"material {material.name!r}: the surface is not a Principled BSDF; glossy transfer uses its"
                " viewport display Metallic and Roughness"
            )
        return (float(material.metallic), float(material.roughness), *DEFAULT_SPECULAR[2:])
    values = [float(node.inputs[name].default_value) for name in _SPECULAR_INPUTS]
    values += [float(c) for c in node.inputs["Specular Tint"].default_value[:3]]
    if warnings is not None:
        for name, what in _UNMODELLED.items():
            socket = node.inputs.get(name)
            if socket is not None and (socket.is_linked or float(socket.default_value) > 0.0):
                warnings.append(
                    f"material {material.name!r}: its {what} ({name}) is not modelled by the bake"
                )
    return tuple(values)


def material_albedo(material, warnings: list | None = None) -> tuple[float, float, float]:
    """Linear RGB albedo of a material as one colour: its unlinked Base Color, else its viewport
    display colour (appending why to ``warnings``)."""
    if material is None:
        return DEFAULT_ALBEDO
    # Before 5.0 a material may have a node tree that is switched off; from 5.0 nodes are always on.
    node = principled(material)
    if node is not None:
        base = node.inputs["Base Color"]
        if not base.is_linked:
            return tuple(float(x) for x in base.default_value[:3])
        if warnings is not None:
            warnings.append(
                f"material {material.name!r}: Base Color is textured; using its viewport display colour"
            )
    elif warnings is not None and _surface_node(material) is not None:
        warnings.append(
            f"material {material.name!r}: the surface is not a Principled BSDF; using its viewport display"
            " colour as the albedo"
        )
    return tuple(float(x) for x in material.diffuse_color[:3])


def _slot_corners(
    material, mesh, loops: np.ndarray, warnings: list | None, bary=None, baked=None
) -> np.ndarray:
    """``(len(loops), 3)`` albedo of one material at the given corners (with ``bary``: at points
    inside triangles, ``loops`` their corners, :func:`bridge.base_color.evaluate`); where the
    walk stops, ``baked`` (the object's Cycles bake of its Base Color,
    :func:`bridge.base_color_bake.current`, read by calling it) when there is one."""
    node = principled(material)
    if node is not None:
        if warnings is not None:
            from . import normal_map

            warnings.extend(normal_map.check(material, mesh))
        base = node.inputs["Base Color"]
        if base.is_linked:
            try:
                colours, notes = base_color.evaluate(base, mesh, loops, bary)
            except base_color.Unsupported as exc:
                image = baked() if baked is not None else None
                if image is not None:
                    from . import base_color_bake

                    return base_color_bake.sample(image, mesh, loops, bary)
                if warnings is not None:
                    warnings.append(
                        f"material {material.name!r}: Base Color comes through {exc}, which the bake does"
                        " not evaluate; using its viewport display colour"
                    )
                return np.tile(np.array(material.diffuse_color[:3], dtype=np.float64), (len(loops), 1))
            if warnings is not None:
                warnings.extend(f"material {material.name!r}: {note}" for note in notes)
            return colours
    return np.tile(np.array(material_albedo(material, warnings), dtype=np.float64), (len(loops), 1))


def _value(socket):
    value = getattr(socket, "default_value", None)
    if value is None:
        return None
    return tuple(float(v) for v in value) if hasattr(value, "__len__") else float(value)


def _node_signature(node) -> tuple:
    parts = [node.name, node.bl_idname, node.mute]
    parts += [(s.identifier, _value(s)) for s in node.inputs if not s.is_linked]
    if node.type in ("RGB", "VALUE"):  # their value is their output's
        parts.append(_value(node.outputs[0]))
    for name in (
        "blend_type",
        "data_type",
        "interpolation",
        "extension",
        "projection",
        "vector_type",
        "uv_map",
        "space",
    ):
        parts.append(getattr(node, name, None))
    image = getattr(node, "image", None)
    if image is not None:
        parts.append(
            (
                image.name_full,
                tuple(image.size),
                image.is_dirty,
                image.filepath,
                image.colorspace_settings.name,
            )
        )
    ramp = getattr(node, "color_ramp", None)
    if ramp is not None:
        parts.append((ramp.interpolation, tuple((e.position, tuple(e.color)) for e in ramp.elements)))
    return tuple(parts)


def signature(obj) -> tuple:
    """What the colours drawn for ``obj`` depend on, cheaply (no texture is read): each slot's
    material, its display colour and its nodes' settings, links and images. A cache key."""
    out = []
    for slot in obj.material_slots:
        material = slot.material
        if material is None:
            out.append(None)
            continue
        tree = material.node_tree
        nodes = tuple(_node_signature(n) for n in tree.nodes) if tree is not None else ()
        links = (
            tuple(
                (
                    k.from_node.name,
                    k.from_socket.identifier,
                    k.to_node.name,
                    k.to_socket.identifier,
                    k.is_muted,
                )
                for k in tree.links
            )
            if tree is not None
            else ()
        )
        out.append((material.name_full, tuple(material.diffuse_color), nodes, links))
    return tuple(out)


def palette(obj, warnings: list | None = None) -> np.ndarray:
    """``(slots, 3)`` float64 one colour per material slot of ``obj`` (one row without slots);
    textured slots give their viewport display colour (see :func:`corner_albedo`)."""
    rows = [material_albedo(slot.material, warnings) for slot in obj.material_slots]
    return np.array(rows or [DEFAULT_ALBEDO], dtype=np.float64)


def _loop_materials(obj, mesh) -> np.ndarray:
    """The material slot of each corner ``(L,)``, clipped to the slots there are."""
    faces = len(mesh.polygons)
    starts = np.empty(faces, dtype=np.int64)
    totals = np.empty(faces, dtype=np.int64)
    slots = np.empty(faces, dtype=np.int64)
    mesh.polygons.foreach_get("loop_start", starts)
    mesh.polygons.foreach_get("loop_total", totals)
    mesh.polygons.foreach_get("material_index", slots)
    order = np.argsort(starts, kind="stable")  # faces own consecutive runs of corners
    per_loop = np.repeat(slots[order], totals[order])
    if len(per_loop) != len(mesh.loops):
        raise RuntimeError(f"mesh {mesh.name!r}: its faces do not cover its corners")
    return np.clip(per_loop, 0, max(len(obj.material_slots), 1) - 1)


def corner_slots(obj, mesh) -> np.ndarray:
    """The material slot of each corner of ``mesh`` ``(L,)`` int64, clipped to ``obj``'s slots."""
    return _loop_materials(obj, mesh)


class _Baked:
    """The object's Cycles bake of its Base Color (:func:`bridge.base_color_bake.current`),
    read on first need (most materials never need it)."""

    def __init__(self, obj):
        self.obj = obj.original if getattr(obj, "original", None) is not None else obj
        self.value, self.read = None, False

    def __call__(self):
        if not self.read:
            from . import base_color_bake

            self.value, self.read = base_color_bake.current(self.obj), True
        return self.value


def corner_albedo(obj, mesh, warnings: list | None = None) -> np.ndarray:
    """``(L, 3)`` float64 linear albedo at each corner (loop) of ``mesh``: a material's constant
    Base Color, or its textured Base Color evaluated at the corner's UV (see the module
    docstring)."""
    n_loops = len(mesh.loops)
    out = np.empty((n_loops, 3), dtype=np.float64)
    if not obj.material_slots:
        out[:] = DEFAULT_ALBEDO
        return out
    per_loop = _loop_materials(obj, mesh)
    baked = _Baked(obj)
    for index, slot in enumerate(obj.material_slots):
        loops = np.flatnonzero(per_loop == index)
        if not len(loops):
            continue
        out[loops] = (
            DEFAULT_ALBEDO
            if slot.material is None
            else _slot_corners(slot.material, mesh, loops, warnings, baked=baked)
        )
    return out


def point_albedo(
    obj, mesh, corners: np.ndarray, bary: np.ndarray, warnings: list | None = None
) -> np.ndarray:
    """``(N, 3)`` float64 linear albedo at points inside triangles of ``mesh``: each one's three
    corners ``(N, 3)`` (loops of one face) and barycentric coordinates ``(N, 3)``; the material
    of the face, its textured Base Color at the point's UV (what :func:`corner_albedo` is at
    corners)."""
    corners = np.asarray(corners, dtype=np.int64).reshape(-1, 3)
    out = np.empty((len(corners), 3), dtype=np.float64)
    if not obj.material_slots:
        out[:] = DEFAULT_ALBEDO
        return out
    slot_of = _loop_materials(obj, mesh)[corners[:, 0]] if len(corners) else np.zeros(0, dtype=np.int64)
    baked = _Baked(obj)
    for index, slot in enumerate(obj.material_slots):
        rows = np.flatnonzero(slot_of == index)
        if not len(rows):
            continue
        material = slot.material
        out[rows] = (
            DEFAULT_ALBEDO
            if material is None
            else _slot_corners(material, mesh, corners[rows], warnings, np.asarray(bary)[rows], baked)
        )
    return out


def textured(obj) -> bool:
    """Whether a material of ``obj`` has a linked Base Color (its colour varies inside faces)."""
    for slot in obj.material_slots:
        node = principled(slot.material) if slot.material is not None else None
        if node is not None and node.inputs["Base Color"].is_linked:
            return True
    return False


def _triangle_loops(mesh) -> np.ndarray:
    loops = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("loops", loops)
    return loops.reshape(-1, 3)


def _emission_parts(material, warnings: list | None):
    """A material's Principled emission: ``(colour socket, strength)`` or None where it emits
    nothing (no Principled BSDF, or an unlinked strength of 0)."""
    node = principled(material) if material is not None else None
    if node is None:
        return None
    strength_socket = node.inputs.get("Emission Strength")
    colour = node.inputs.get("Emission Color")
    if strength_socket is None or colour is None:
        return None
    if strength_socket.is_linked and warnings is not None:
        warnings.append(
            f"material {material.name!r}: Emission Strength is textured; using its unlinked value"
        )
    strength = float(strength_socket.default_value)
    if strength <= 0.0:
        return None
    return colour, strength


def _slot_emission(material, mesh, loops, warnings, bary=None) -> np.ndarray:
    parts = _emission_parts(material, warnings)
    if parts is None:
        return np.zeros((len(loops), 3))
    colour, strength = parts
    if colour.is_linked:
        try:
            values, notes = base_color.evaluate(colour, mesh, loops, bary)
        except base_color.Unsupported as exc:
            if warnings is not None:
                warnings.append(
                    f"material {material.name!r}: Emission Color comes through {exc}, which the bake does not"
                    " evaluate; using its unlinked value"
                )
            values = np.tile(np.array(colour.default_value[:3], dtype=np.float64), (len(loops), 1))
        else:
            if warnings is not None:
                warnings.extend(f"material {material.name!r}: {note}" for note in notes)
    else:
        values = np.tile(np.array(colour.default_value[:3], dtype=np.float64), (len(loops), 1))
    return np.maximum(values, 0.0) * strength


def emits(obj) -> bool:
    """Whether a material of ``obj`` emits light (a Principled Emission Strength above 0)."""
    return any(_emission_parts(slot.material, None) is not None for slot in obj.material_slots)


def textured_emission(obj) -> bool:
    """Whether a material of ``obj`` emits with a linked (textured) Emission Color."""
    for slot in obj.material_slots:
        parts = _emission_parts(slot.material, None)
        if parts is not None and parts[0].is_linked:
            return True
    return False


def corner_emission(obj, mesh, warnings: list | None = None) -> np.ndarray:
    """``(L, 3)`` float64 emitted radiance at each corner of ``mesh``: Emission Color (its nodes
    walked at the corner's UV, as Base Color) times Emission Strength, as Cycles emits it; zero
    for slots that do not emit."""
    out = np.zeros((len(mesh.loops), 3))
    if not obj.material_slots:
        return out
    per_loop = _loop_materials(obj, mesh)
    for index, slot in enumerate(obj.material_slots):
        loops = np.flatnonzero(per_loop == index)
        if len(loops) and slot.material is not None:
            out[loops] = _slot_emission(slot.material, mesh, loops, warnings)
    return out


def point_emission(
    obj, mesh, corners: np.ndarray, bary: np.ndarray, warnings: list | None = None
) -> np.ndarray:
    """:func:`corner_emission` at points inside triangles (as :func:`point_albedo`)."""
    corners = np.asarray(corners, dtype=np.int64).reshape(-1, 3)
    out = np.zeros((len(corners), 3))
    if not obj.material_slots or not len(corners):
        return out
    slot_of = _loop_materials(obj, mesh)[corners[:, 0]]
    for index, slot in enumerate(obj.material_slots):
        rows = np.flatnonzero(slot_of == index)
        if len(rows) and slot.material is not None:
            out[rows] = _slot_emission(slot.material, mesh, corners[rows], warnings, np.asarray(bary)[rows])
    return out


def triangle_emission(obj, mesh, warnings: list | None = None) -> np.ndarray:
    """``(T, 3)`` emitted radiance of each loop triangle (the mean of its corners'), zeros for an
    object that does not emit (``calc_loop_triangles`` done)."""
    if not emits(obj):
        return np.zeros((len(mesh.loop_triangles), 3))
    return corner_emission(obj, mesh, warnings)[_triangle_loops(mesh)].mean(axis=1)


def triangle_albedo(obj, mesh, warnings: list | None = None, corners: np.ndarray | None = None) -> np.ndarray:
    """``(T, 3)`` albedo of each loop triangle of ``mesh`` (``calc_loop_triangles`` done): the mean
    of its three corners' (``corners``: :func:`corner_albedo`, computed when not given)."""
    corners = corner_albedo(obj, mesh, warnings) if corners is None else corners
    return corners[_triangle_loops(mesh)].mean(axis=1)


def _slot_specular(material, mesh, loops: np.ndarray, warnings: list | None) -> np.ndarray:
    """``(len(loops), 7)`` specular inputs of one material at the given corners: each textured
    input (Metallic, Roughness, IOR, Specular IOR Level, Specular Tint) evaluated at the corner
    by the node walk (:func:`bridge.base_color.evaluate`: e.g. glTF's Separate Color of one
    metallic-roughness image), the others their unlinked values; where the walk stops, the
    unlinked value with a warning naming the node."""
    out = np.tile(np.array(material_specular(material, warnings), dtype=np.float64), (len(loops), 1))
    node = principled(material)
    if node is None:
        return out
    inputs = [(name, "FLOAT", column) for column, name in enumerate(_SPECULAR_INPUTS)]
    for name, kind, column in [*inputs, ("Specular Tint", "COLOR", slice(4, 7))]:
        socket = node.inputs[name]
        if not socket.is_linked:
            continue
        try:
            values, notes = base_color.evaluate(socket, mesh, loops, kind=kind)
        except base_color.Unsupported as exc:
            if warnings is not None:
                warnings.append(
                    f"material {material.name!r}: {name} comes through {exc}, which the bake does not"
                    " evaluate; using its unlinked value"
                )
            continue
        out[:, column] = values
        if warnings is not None:
            warnings.extend(f"material {material.name!r}: {note}" for note in notes)
    return out


def corner_specular(obj, mesh, warnings: list | None = None) -> np.ndarray:
    """``(L, 7)`` float64 specular inputs (:data:`DEFAULT_SPECULAR` rows) at each corner of
    ``mesh``: constant per material, or textured inputs evaluated at the corner's UV."""
    out = np.empty((len(mesh.loops), 7), dtype=np.float64)
    if not obj.material_slots:
        out[:] = NO_MATERIAL_SPECULAR
        return out
    per_loop = _loop_materials(obj, mesh)
    for index, slot in enumerate(obj.material_slots):
        loops = np.flatnonzero(per_loop == index)
        if not len(loops):
            continue
        if slot.material is None:
            out[loops] = NO_MATERIAL_SPECULAR
        else:
            out[loops] = _slot_specular(slot.material, mesh, loops, warnings)
    return out


def triangle_specular(obj, mesh, warnings: list | None = None) -> np.ndarray:
    """``(T, 7)`` specular inputs (:data:`DEFAULT_SPECULAR` rows) of each loop triangle: the mean
    of its corners' (:func:`corner_specular`; Metallic mixes metal and dielectric linearly, as
    the Principled BSDF does)."""
    mats = np.empty(len(mesh.loop_triangles), dtype=np.int64)
    mesh.loop_triangles.foreach_get("material_index", mats)
    slots = [slot.material for slot in obj.material_slots]
    if not any(_specular_textured(m) for m in slots):  # per slot: no corner walk
        rows = np.array(
            [material_specular(m, warnings) for m in slots] or [NO_MATERIAL_SPECULAR], dtype=np.float64
        )
        return rows[np.clip(mats, 0, len(rows) - 1)]
    return corner_specular(obj, mesh, warnings)[_triangle_loops(mesh)].mean(axis=1)


def _specular_textured(material) -> bool:
    node = principled(material)
    names = (*_SPECULAR_INPUTS, "Specular Tint")
    return node is not None and any(node.inputs[name].is_linked for name in names)


def dominant_specular(obj, mesh) -> tuple:
    """The specular inputs (a :data:`DEFAULT_SPECULAR` row) of the material that covers most of
    ``mesh``'s area: what the per-pixel lights' specular layer is drawn with over diffuse
    transfer (one layer an object)."""
    rows = [material_specular(slot.material) for slot in obj.material_slots] or [NO_MATERIAL_SPECULAR]
    if len(rows) == 1 or not len(mesh.polygons):
        return tuple(rows[0])
    index = np.empty(len(mesh.polygons), dtype=np.int64)
    mesh.polygons.foreach_get("material_index", index)
    area = np.empty(len(mesh.polygons), dtype=np.float64)
    mesh.polygons.foreach_get("area", area)
    share = np.bincount(np.clip(index, 0, len(rows) - 1), weights=area, minlength=len(rows))
    return tuple(rows[int(np.argmax(share))])


def vertex_albedo(obj, mesh, corners: np.ndarray | None = None) -> np.ndarray:
    """Per-vertex albedo ``(V, 3)``: the mean of the corners around each vertex (loose vertices
    get the first slot's colour). What per-vertex outputs (``api.relight``, colour export)
    multiply with; the viewport and renders keep each corner's own (:func:`draw_sites`)."""
    corners = corner_albedo(obj, mesh) if corners is None else corners
    vertex = np.empty(len(mesh.loops), dtype=np.int64)
    mesh.loops.foreach_get("vertex_index", vertex)
    n = len(mesh.vertices)
    count = np.bincount(vertex, minlength=n).astype(np.float64)
    total = np.stack([np.bincount(vertex, weights=corners[:, k], minlength=n) for k in range(3)], axis=1)
    loose = count == 0
    total[loose] = palette(obj)[0]
    count[loose] = 1.0
    return total / count[:, None]


def draw_sites(obj, mesh, emission: np.ndarray | None = None):
    """What the viewport draws: a vertex per distinct (vertex, corner albedo) pair (and corner
    emission, ``emission`` ``(L, 3)``: :func:`corner_emission`, when the object emits).

    Returns ``site_vertex`` ``(S,)`` int32 (the mesh vertex each site reads its transfer from),
    ``site_albedo`` ``(S, 3)`` float32, ``site_triangles`` ``(T, 3)`` int32 (loop triangles over
    sites), ``vertex_albedo`` ``(V, 3)`` float64 and ``site_emission`` ``(S, 3)`` float32 (None
    without ``emission``). Where every corner of a vertex has the same colours, the sites are the
    vertices themselves (``S = V``); corners on a material border or a UV seam with other colours
    get a site of their own, so colours are not averaged across.
    ``mesh.calc_loop_triangles`` must have been called.
    """
    corners = corner_albedo(obj, mesh)
    per_vertex = vertex_albedo(obj, mesh, corners)
    values, start = corners, per_vertex
    if emission is not None:  # split where either colour differs
        vertex = np.empty(len(mesh.loops), dtype=np.int64)
        mesh.loops.foreach_get("vertex_index", vertex)
        count = np.maximum(np.bincount(vertex, minlength=len(mesh.vertices)), 1).astype(np.float64)
        mean = (
            np.stack(
                [np.bincount(vertex, weights=emission[:, k], minlength=len(mesh.vertices)) for k in range(3)],
                axis=1,
            )
            / count[:, None]
        )
        values, start = np.hstack([corners, emission]), np.hstack([per_vertex, mean])
    tri_loops = _triangle_loops(mesh)
    tri_vertices = np.empty(tri_loops.size, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", tri_vertices)
    corner_colour = values[tri_loops.ravel()].astype(np.float32)
    n = len(mesh.vertices)
    drawn = start.astype(np.float32)
    # A vertex whose corners differ keeps the colour of one of them; the others get sites.
    split = ~np.all(corner_colour == drawn[tri_vertices], axis=1)
    first = np.flatnonzero(split)[::-1]  # the last write wins: each vertex's first split corner
    drawn[tri_vertices[first]] = corner_colour[first]
    own = np.all(corner_colour == drawn[tri_vertices], axis=1)
    sites = np.where(own, tri_vertices, -1)
    site_vertex = [np.arange(n, dtype=np.int64)]
    site_values = [drawn]
    other = np.flatnonzero(~own)
    if len(other):
        keys = np.column_stack(
            [tri_vertices[other].astype(np.float64), corner_colour[other].astype(np.float64)]
        )
        unique, inverse = np.unique(keys, axis=0, return_inverse=True)
        sites[other] = n + inverse.ravel()
        site_vertex.append(unique[:, 0].astype(np.int64))
        site_values.append(unique[:, 1:].astype(np.float32))
    site_values = np.concatenate(site_values)
    return (
        np.concatenate(site_vertex).astype(np.int32),
        site_values[:, :3],
        sites.reshape(-1, 3).astype(np.int32),
        per_vertex,
        site_values[:, 3:6] if emission is not None else None,
    )
