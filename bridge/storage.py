"""Where a bake lives: the bake record, the attribute blocks, and which mesh holds them.

A bake of an object stores

- the blocks of its method's codec (:mod:`prt_addon.codecs`) as point-domain mesh attributes
  named ``prt_*`` (saved in the .blend, listed under Data > Attributes), and
- its :class:`prt_addon.records.Record` in ``Object.prt.bake_record`` (JSON): what was baked,
  with what and why, and the fingerprints its staleness rules compare
  (:func:`prt_addon.records.status`).

Which mesh holds the blocks is decided here only (:func:`holder` to read, :func:`_target` to
write): the object's own mesh when the evaluated mesh has the same vertices (no modifier adds
or removes any), is smoothly shaded, and no other object uses that mesh; otherwise a companion
mesh ``PRT <object>`` made from the evaluated object (``Object.prt.transfer_mesh``), so the
transfer stays bound to the vertices the viewport shows, across save and reload, and linked
duplicates (which see different occluders) each keep their own. Where flat shading, sharp
edges or custom normals split the corner normals, the companion has a vertex per split site
(:func:`split_mesh`), as the bake computed them.

Records of schema 1 (the first release: separate ``baked_*`` properties) are read and upgraded
in memory (:func:`read_record`, :func:`prt_addon.records.legacy`); they are rewritten as schema
2 by the next bake.
"""

from __future__ import annotations

import dataclasses

import bpy
import numpy as np

from ..prt_addon import codecs, methods, records
from ..prt_addon.records import Record
from . import scene

__all__ = [
    "holder",
    "read_record",
    "write",
    "read_encoded",
    "read_transfer",
    "remove",
    "transfer_bytes",
    "status",
]

#: The ID property of the holder mesh that keeps a codec's per-object tables (name -> flat array).
TABLES = "prt_tables"
#: The attribute value property of each block kind (``foreach_get`` / ``foreach_set``).
_VALUE = {
    "FLOAT4X4": "value",
    "FLOAT_COLOR": "color",
    "FLOAT_VECTOR": "vector",
    "FLOAT": "value",
    "INT": "value",
}


#: The first release's ID properties of a bake (read into a schema-1 record).
_LEGACY_PROPS = (
    "baked_mode",
    "baked_lmax",
    "baked_colored",
    "baked_samples",
    "baked_bounces",
    "baked_backend",
    "baked_storage",
    "bake_reasons",
    "lmax_reason",
    "geometry_hash",
    "scene_hash",
)


def read_record(obj) -> Record | None:
    """The object's bake record, or None when it is not baked."""
    props = obj.prt
    if not props.is_baked:
        return None
    if props.bake_record:
        return Record.from_json(props.bake_record, f"object {obj.name!r}")
    return records.legacy({key: props.get(key) for key in _LEGACY_PROPS if props.get(key) is not None})


#: The split companion's point attribute: the evaluated vertex of each site.
SITE_VERTEX = "prt_site_vertex"


def holder(obj, record: Record | None = None):
    """The mesh that holds ``obj``'s transfer blocks (None when it is missing)."""
    record = record or read_record(obj)
    if record is None:
        return None
    return obj.prt.transfer_mesh if record.storage == "COMPANION" else obj.data


def _split(obj, depsgraph):
    """The evaluated mesh's split sites (``bridge.scene.split_sites``) or None, and whether its
    vertices are the object's own mesh's."""
    obj_eval = obj.evaluated_get(depsgraph)
    evaluated = obj_eval.to_mesh()
    try:
        normals = scene.vertex_normals(evaluated)
        return scene.split_sites(evaluated, normals), len(normals) == len(obj.data.vertices)
    finally:
        obj_eval.to_mesh_clear()


def split_names(objects, depsgraph=None) -> set:
    """Which of ``objects`` a status check gathers at their split sites: those baked split
    (:attr:`Record.split`), so that the check sees what the bake computed; a bake from before
    splitting is checked as it was baked (a split appearing since makes it stale)."""
    names = set()
    for obj in objects:
        try:
            record = read_record(obj)
        except ValueError:
            record = None
        if record is not None and record.split:
            names.add(obj.name)
    return names


def split_mesh(obj, depsgraph, name: str):
    """A new mesh from ``obj``'s evaluated mesh with a vertex per split site (a corner normal
    of its own: flat faces, sharp edges, custom normals), the same faces, corners, UV maps and
    materials; shaded smooth, so its vertex normals are those of the sites' fans."""
    obj_eval = obj.evaluated_get(depsgraph)
    source = obj_eval.to_mesh()
    try:
        co, normals, _ = scene.mesh_vertices(source)
        site_vertex, _site_normals, corner_site = scene.split_sites(source, normals)
        faces = len(source.polygons)
        starts = np.empty(faces, dtype=np.int32)
        slots = np.empty(faces, dtype=np.int32)
        source.polygons.foreach_get("loop_start", starts)
        source.polygons.foreach_get("material_index", slots)
        uvs = {}
        for layer in source.uv_layers:
            values = np.empty(len(source.loops) * 2, dtype=np.float32)
            layer.uv.foreach_get("vector", values)
            uvs[layer.name] = (values, layer.active, layer.active_render)
        mats = [m.original if m is not None else None for m in source.materials]  # not evaluated copies
    finally:
        obj_eval.to_mesh_clear()
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(site_vertex))
    mesh.vertices.foreach_set("co", co[site_vertex].astype(np.float32).ravel())
    mesh.loops.add(len(corner_site))
    mesh.loops.foreach_set("vertex_index", corner_site.astype(np.int32))
    mesh.polygons.add(faces)
    mesh.polygons.foreach_set("loop_start", starts)
    mesh.polygons.foreach_set("material_index", slots)
    mesh.polygons.foreach_set("use_smooth", np.ones(faces, dtype=bool))
    mesh.update(calc_edges=True)
    for layer_name, (values, active, active_render) in uvs.items():
        layer = mesh.uv_layers.new(name=layer_name)
        layer.uv.foreach_set("vector", values)
        if active:
            mesh.uv_layers.active = layer
        layer.active_render = active_render
    for material in mats:
        mesh.materials.append(material)
    mesh.validate(clean_customdata=False)
    # which evaluated vertex each site is: drawn where a deformation moves it (bridge.drawing)
    mesh.attributes.new(SITE_VERTEX, "INT", "POINT").data.foreach_set("value", site_vertex.astype(np.int32))
    return mesh


@dataclasses.dataclass
class Detail:
    """What a bake refined an object to (:class:`prt_addon.adaptive.Refinement`), with what the
    companion is built from: ``loops`` ``(T, 3)`` int64, the evaluated mesh's corners of each of
    the object's triangles as the bake gathered them (:attr:`prt_addon.scene.SceneArrays.triangle_loops`),
    and whether its transform mirrored (the gathered triangles were wound the other way)."""

    refinement: object
    loops: np.ndarray
    mirrored: bool


#: A refined companion's point attributes: the three evaluated vertices each refined vertex is
#: a blend of, the blend's weights, and its interpolated normal (what the bake used; Blender's
#: own vertex normals of the refined faces would be flatter).
REFINED_SOURCES = ("prt_src_a", "prt_src_b", "prt_src_c")
REFINED_WEIGHTS = "prt_src_w"
REFINED_NORMAL = "prt_normal"
#: And its faces' source triangle corners (loops of the evaluated mesh) and each corner's
#: barycentric coordinates there.
REFINED_LOOPS = ("prt_src_l0", "prt_src_l1", "prt_src_l2")
REFINED_BARY = "prt_src_bary"
#: The attributes of a companion's geometry (kept when a bake's blocks are replaced).


def refined_mesh(obj, depsgraph, name: str, detail: Detail):
    """A new mesh of ``obj``'s evaluated mesh refined as ``detail`` says: each refined vertex the
    blend of its sources (at the evaluated positions, or split sites), each face a refined
    triangle with the material of the face it lies in, UV maps and colour attributes carried
    (corners through the refined corner's barycentric coordinates in its source triangle, points
    through the refined vertex's blend). Shaded smooth; the interpolated normals are stored."""
    r = detail.refinement
    obj_eval = obj.evaluated_get(depsgraph)
    source = obj_eval.to_mesh()
    try:
        co, normals, _ = scene.mesh_vertices(source)
        sites = scene.split_sites(source, normals)
        site_vertex = np.arange(len(co)) if sites is None else sites[0]
        site_normals = normals if sites is None else sites[1]
        if len(site_vertex) != r.original:
            raise ValueError(
                f"object {obj.name!r}: {len(site_vertex)} vertices now, {r.original} at the bake; bake it again"
            )
        n_loops = len(source.loops)
        starts = np.empty(len(source.polygons), dtype=np.int64)
        totals = np.empty(len(source.polygons), dtype=np.int64)
        slots = np.empty(len(source.polygons), dtype=np.int32)
        source.polygons.foreach_get("loop_start", starts)
        source.polygons.foreach_get("loop_total", totals)
        source.polygons.foreach_get("material_index", slots)
        loop_polygon = np.repeat(np.arange(len(starts)), totals)
        loop_vertex = np.empty(n_loops, dtype=np.int64)
        source.loops.foreach_get("vertex_index", loop_vertex)
        uvs = []
        for layer in source.uv_layers:
            values = np.empty(n_loops * 2, dtype=np.float32)
            layer.uv.foreach_get("vector", values)
            uvs.append((layer.name, values.reshape(-1, 2), layer.active, layer.active_render))
        colours = []
        for attribute in source.color_attributes:
            if attribute.domain not in {"POINT", "CORNER"}:
                continue
            size = len(source.vertices) if attribute.domain == "POINT" else n_loops
            values = np.empty(size * 4, dtype=np.float32)
            attribute.data.foreach_get("color", values)
            colours.append((attribute.name, attribute.data_type, attribute.domain, values.reshape(-1, 4)))
        active_colour = source.color_attributes.active_color_name
        mats = [m.original if m is not None else None for m in source.materials]  # not evaluated copies
    finally:
        obj_eval.to_mesh_clear()
    vertex_of = site_vertex[r.sources]  # (V, 3) evaluated vertices of each refined vertex
    positions = np.einsum("vk,vkd->vd", r.weights, co[vertex_of])
    blended = np.einsum("vk,vkd->vd", r.weights, site_normals[r.sources])
    length = np.linalg.norm(blended, axis=1, keepdims=True)
    blended = np.where(length > 1e-12, blended / np.where(length > 1e-12, length, 1.0), 0.0)
    order = [0, 2, 1] if detail.mirrored else [0, 1, 2]  # back to the mesh's own winding
    triangles = r.triangles[:, order]
    bary = r.corner_weights[:, order]  # (T, 3 corners, 3 source corners)
    source_loops = detail.loops[r.triangle_source]  # (T, 3) the source triangle's corners

    def corners(per_loop):  # a corner attribute at each refined corner
        return np.einsum("tck,tkd->tcd", bary, per_loop[source_loops]).reshape(-1, per_loop.shape[1])

    faces = len(triangles)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(positions))
    mesh.vertices.foreach_set("co", positions.astype(np.float32).ravel())
    mesh.loops.add(3 * faces)
    mesh.loops.foreach_set("vertex_index", triangles.astype(np.int32).ravel())
    mesh.polygons.add(faces)
    mesh.polygons.foreach_set("loop_start", (3 * np.arange(faces)).astype(np.int32))
    mesh.polygons.foreach_set("material_index", slots[loop_polygon[source_loops[:, 0]]])
    mesh.polygons.foreach_set("use_smooth", np.ones(faces, dtype=bool))
    mesh.update(calc_edges=True)
    for layer_name, values, active, active_render in uvs:
        layer = mesh.uv_layers.new(name=layer_name)
        layer.uv.foreach_set("vector", corners(values.astype(np.float64)).astype(np.float32).ravel())
        if active:
            mesh.uv_layers.active = layer
        layer.active_render = active_render
    for colour_name, data_type, domain, values in colours:
        if domain == "POINT":
            blend = np.einsum("vk,vkd->vd", r.weights, values[vertex_of].astype(np.float64))
        else:
            blend = corners(values.astype(np.float64))
        attribute = mesh.color_attributes.new(colour_name, data_type, domain)
        attribute.data.foreach_set("color", blend.astype(np.float32).ravel())
    if active_colour and active_colour in mesh.color_attributes:
        mesh.color_attributes.active_color = mesh.color_attributes[active_colour]
    for material in mats:
        mesh.materials.append(material)
    mesh.validate(clean_customdata=False)
    for k, attribute_name in enumerate(REFINED_SOURCES):
        mesh.attributes.new(attribute_name, "INT", "POINT").data.foreach_set(
            "value", vertex_of[:, k].astype(np.int32)
        )
    mesh.attributes.new(REFINED_WEIGHTS, "FLOAT_VECTOR", "POINT").data.foreach_set(
        "vector", r.weights.astype(np.float32).ravel()
    )
    mesh.attributes.new(REFINED_NORMAL, "FLOAT_VECTOR", "POINT").data.foreach_set(
        "vector", blended.astype(np.float32).ravel()
    )
    # each face's source corners and each corner's place among them: a UV map or colour added
    # to the object later (Lighting to Image's lightmap) reaches the refined faces too
    for k, attribute_name in enumerate(REFINED_LOOPS):
        mesh.attributes.new(attribute_name, "INT", "FACE").data.foreach_set(
            "value", source_loops[:, k].astype(np.int32)
        )
    mesh.attributes.new(REFINED_BARY, "FLOAT_VECTOR", "CORNER").data.foreach_set(
        "vector", bary.reshape(-1, 3).astype(np.float32).ravel()
    )
    if sites is not None:  # which evaluated vertex each site is (the first rows are the sites)
        vertex = np.full(len(positions), -1, dtype=np.int32)
        vertex[: r.original] = site_vertex
        mesh.attributes.new(SITE_VERTEX, "INT", "POINT").data.foreach_set("value", vertex)
    return mesh


def refined_geometry(mesh):
    """A refined companion's ``(sources (V, 3) int64, weights (V, 3) float64, normals (V, 3)
    float64)`` (see :func:`refined_mesh`), or None for any other mesh."""
    if mesh is None or REFINED_WEIGHTS not in mesh.attributes:
        return None
    n = len(mesh.vertices)
    sources = np.empty((3, n), dtype=np.int32)
    for k, attribute_name in enumerate(REFINED_SOURCES):
        mesh.attributes[attribute_name].data.foreach_get("value", sources[k])
    weights = np.empty(n * 3, dtype=np.float32)
    mesh.attributes[REFINED_WEIGHTS].data.foreach_get("vector", weights)
    normals = np.empty(n * 3, dtype=np.float32)
    mesh.attributes[REFINED_NORMAL].data.foreach_get("vector", normals)
    return (
        sources.T.astype(np.int64),
        weights.reshape(-1, 3).astype(np.float64),
        normals.reshape(-1, 3).astype(np.float64),
    )


def refined_corners(mesh):
    """A refined companion's faces' source corners ``(F, 3)`` int64 (loops of the evaluated
    mesh) and its corners' barycentric coordinates there ``(L, 3)`` float64, or None."""
    if mesh is None or REFINED_BARY not in mesh.attributes:
        return None
    loops = np.empty((3, len(mesh.polygons)), dtype=np.int32)
    for k, attribute_name in enumerate(REFINED_LOOPS):
        mesh.attributes[attribute_name].data.foreach_get("value", loops[k])
    bary = np.empty(len(mesh.loops) * 3, dtype=np.float32)
    mesh.attributes[REFINED_BARY].data.foreach_get("vector", bary)
    return loops.T.astype(np.int64), bary.reshape(-1, 3).astype(np.float64)


def _target(obj, depsgraph, detail: Detail | None = None) -> tuple[object, str]:
    """The mesh a new bake of ``obj`` writes to, and 'MESH' or 'COMPANION' (see the docstring)."""
    old = obj.prt.transfer_mesh
    if detail is not None:  # refined: always a companion (the artist's mesh is untouched)
        target = refined_mesh(obj, depsgraph, f"PRT {obj.name}", detail)
        target.name = f"PRT {obj.name}"
        obj.prt.transfer_mesh = target
        if old is not None and old.users == 0:
            bpy.data.meshes.remove(old)
        return target, "COMPANION"
    sites, same = _split(obj, depsgraph)
    if sites is not None or not same or obj.data.users > 1:
        if sites is not None:
            target = split_mesh(obj, depsgraph, f"PRT {obj.name}")
        else:
            target = bpy.data.meshes.new_from_object(
                obj.evaluated_get(depsgraph), preserve_all_data_layers=False, depsgraph=depsgraph
            )
        target.name = f"PRT {obj.name}"
        obj.prt.transfer_mesh = target
        storage = "COMPANION"
    else:
        obj.prt.transfer_mesh = None
        target, storage = obj.data, "MESH"
    if old is not None and old.users == 0:
        bpy.data.meshes.remove(old)
    return target, storage


def site_vertices(mesh):
    """``(S,)`` int64 evaluated vertex of each site of a split companion, or None."""
    attribute = mesh.attributes.get(SITE_VERTEX) if mesh is not None else None
    if attribute is None:
        return None
    values = np.empty(len(mesh.vertices), dtype=np.int32)
    attribute.data.foreach_get("value", values)
    return values.astype(np.int64)


#: The attributes of a companion's geometry (kept when a bake's blocks are replaced).
GEOMETRY = frozenset(
    {SITE_VERTEX, REFINED_WEIGHTS, REFINED_NORMAL, REFINED_BARY, *REFINED_SOURCES, *REFINED_LOOPS}
)


def _remove_blocks(mesh) -> None:
    for name in [a.name for a in mesh.attributes if a.name.startswith("prt_") and a.name not in GEOMETRY]:
        mesh.attributes.remove(mesh.attributes[name])
    if TABLES in mesh:
        del mesh[TABLES]


#: The point attribute of the light the scene's emitters shed on the object (irradiance, RGB).
EMITTED = "prt_emitted"


def emitted_light(mesh, record: Record | None = None):
    """``(V, 3)`` float64 light of the scene's emitters at the holder's vertices (the bake's
    ``prt_emitted``), or None where the bake gathered none."""
    if mesh is None or EMITTED not in mesh.attributes or (record is not None and not record.emitted):
        return None
    values = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.attributes[EMITTED].data.foreach_get("vector", values)
    return values.reshape(-1, 3).astype(np.float64)


def write(
    obj, depsgraph, encoded: codecs.Encoded, record: Record, detail: Detail | None = None, emitted=None
) -> str:
    """Store one object's encoded transfer and its record (main thread); returns the storage
    ('MESH' or 'COMPANION'). The stored record says where, whether it was baked split, and the
    blocks and tables as written (:func:`prt_addon.records.stored_fields`). ``detail``: the
    object was refined (its transfer is at the refined vertices), stored on a refined companion
    (:func:`refined_mesh`). ``emitted``: the light of the scene's emitters at its vertices
    ``(V, 3)`` (:data:`EMITTED`)."""
    target, storage = _target(obj, depsgraph, detail)
    split = SITE_VERTEX in target.attributes
    if len(target.vertices) != encoded.n_vertices:
        raise RuntimeError(
            f"object {obj.name!r}: {encoded.n_vertices} transfer rows for {len(target.vertices)} vertices"
        )
    _remove_blocks(target)
    for block in encoded.blocks:
        attribute = target.attributes.new(block.name, block.kind, "POINT")
        attribute.data.foreach_set(_VALUE[block.kind], block.data.ravel())
    if emitted is not None:
        light = np.asarray(emitted, dtype=np.float32).reshape(-1, 3)
        if len(light) != len(target.vertices):
            raise RuntimeError(
                f"object {obj.name!r}: {len(light)} rows of emitted light for {len(target.vertices)} vertices"
            )
        target.attributes.new(EMITTED, "FLOAT_VECTOR", "POINT").data.foreach_set("vector", light.ravel())
    if encoded.tables:  # ID property arrays: saved with the mesh, restored by undo
        target[TABLES] = {name: np.asarray(table).ravel().tolist() for name, table in encoded.tables.items()}
    full = dataclasses.replace(
        record, storage=storage, split=split, emitted=emitted is not None, **records.stored_fields(encoded)
    )
    obj.prt.is_baked = True
    obj.prt.bake_record = full.to_json()
    obj.prt.bake_serial += 1
    return storage


def read_encoded(obj) -> tuple[Record, codecs.Encoded]:
    """The stored record and blocks of a baked object; ValueError naming the object otherwise."""
    record = read_record(obj)
    if record is None:
        raise ValueError(f"object {obj.name!r} has no PRT bake")
    mesh = holder(obj, record)
    if mesh is None:
        raise ValueError(f"object {obj.name!r}: its PRT companion mesh is missing; bake again")
    missing = [name for name, _kind in record.blocks if name not in mesh.attributes]
    if missing:
        raise ValueError(
            f"object {obj.name!r}: transfer attributes {', '.join(missing)} are missing; bake again"
        )
    if record.vertices >= 0 and len(mesh.vertices) != record.vertices:
        raise ValueError(
            f"object {obj.name!r}: its mesh has {len(mesh.vertices)} vertices, the bake {record.vertices}; bake again"
        )
    blocks = []
    for name, kind in record.blocks:
        width, dtype = codecs.BLOCK_KINDS[kind]
        flat = np.empty(len(mesh.vertices) * width, dtype=dtype)
        mesh.attributes[name].data.foreach_get(_VALUE[kind], flat)
        blocks.append(codecs.Block(name, kind, flat.reshape(-1, width)))
    stored = mesh.get(TABLES, {})
    if any(name not in stored for name in record.tables):
        raise ValueError(f"object {obj.name!r}: its transfer tables are missing; bake again")
    tables = {
        name: np.asarray(_as_list(stored[name]), dtype=np.dtype(dtype)).reshape(shape)
        for name, (shape, dtype) in record.tables.items()
    }
    encoded = codecs.Encoded(record.codec, record.codec_version, blocks, dict(record.codec_meta), tables)
    return record, encoded


def _as_list(value):
    return value.to_list() if hasattr(value, "to_list") else list(value)


def read_transfer(obj) -> tuple[Record, np.ndarray]:
    """The record and the decoded transfer of a baked object (its method's own array)."""
    record, encoded = read_encoded(obj)
    try:
        method = methods.get(record.method)
    except KeyError:
        raise ValueError(
            f"object {obj.name!r}: baked with an unknown method {record.method!r}; bake again"
        ) from None
    try:
        return record, method.decode(encoded)
    except ValueError as exc:
        raise ValueError(f"object {obj.name!r}: {exc}") from exc


def remove(obj) -> bool:
    """Delete ``obj``'s bake (blocks, companion mesh, record); False when it had none."""
    record = read_record(obj)
    if record is None:
        return False
    mesh = holder(obj, record)
    if mesh is not None:
        _remove_blocks(mesh)
    companion = obj.prt.transfer_mesh
    obj.prt.transfer_mesh = None
    if companion is not None and companion.users == 0:
        bpy.data.meshes.remove(companion)
    obj.prt.is_baked = False
    obj.prt.bake_record = ""
    obj.prt.bake_serial += 1
    return True


def transfer_bytes(obj) -> int:
    """Bytes the object's transfer blocks and tables take in the .blend; 0 if not baked."""
    record = read_record(obj)
    mesh = holder(obj, record) if record is not None else None
    if mesh is None:
        return 0
    blocks = sum(len(mesh.vertices) * codecs.BLOCK_KINDS[kind][0] * 4 for _name, kind in record.blocks)
    tables = sum(int(np.prod(shape)) * np.dtype(dtype).itemsize for shape, dtype in record.tables.values())
    return blocks + tables


def status(obj, scene_arrays) -> tuple[str, str]:
    """``('NOT_BAKED' | 'BAKED' | 'STALE', reason)`` of ``obj`` against the gathered scene
    (:func:`prt_addon.records.status`)."""
    try:
        record = read_record(obj)
    except ValueError as exc:
        return "STALE", str(exc)
    return records.status(record, scene_arrays, obj.name)
