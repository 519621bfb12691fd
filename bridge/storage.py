"""Where a bake lives: the bake record, the attribute blocks, and which mesh holds them.

A bake of an object stores

- the blocks of its method's codec (:mod:`prt_addon.codecs`) as point-domain mesh attributes
  named ``prt_*`` (saved in the .blend, listed under Data > Attributes), and
- a :class:`Record` in ``Object.prt.bake_record`` (JSON): the method, its settings and reasons,
  the codec and its version, the block names, the fingerprints that make a bake stale, and the
  record's own schema version (:data:`SCHEMA`).

Which mesh holds the blocks is decided here only (:func:`holder` to read, :func:`_target` to
write): the object's own mesh when the evaluated mesh has the same vertices (no modifier adds
or removes any), is smoothly shaded, and no other object uses that mesh; otherwise a companion
mesh ``PRT <object>`` made from the evaluated object (``Object.prt.transfer_mesh``), so the
transfer stays bound to the vertices the viewport shows, across save and reload, and linked
duplicates (which see different occluders) each keep their own. Where flat shading, sharp
edges or custom normals split the corner normals, the companion has a vertex per split site
(:func:`split_mesh`), as the bake computed them.

Records of schema 1 (the first release: separate ``baked_*`` properties) are read and upgraded
in memory (:func:`read_record`); they are rewritten as schema 2 by the next bake.
"""

from __future__ import annotations

import dataclasses
import json

import bpy
import numpy as np

from ..prt_addon import codecs, methods
from ..prt_addon.codecs import sh_vector
from ..prt_addon.reasons import Reason, from_dicts
from . import scene

__all__ = [
    "SCHEMA",
    "Record",
    "holder",
    "read_record",
    "write",
    "read_encoded",
    "read_transfer",
    "remove",
    "transfer_bytes",
    "status",
]

#: Version of the bake record layout. 1: the first release's ``baked_*`` properties; 2: JSON.
SCHEMA = 2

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


@dataclasses.dataclass
class Record:
    """What the last bake of an object did (see the module docstring)."""

    method: str
    lmax: int
    samples: int
    bounces: int
    backend: str
    storage: str  # 'MESH' or 'COMPANION'
    codec: str
    codec_version: int
    codec_meta: dict
    blocks: list  # [name, kind] per attribute
    vertices: int
    tables: dict = dataclasses.field(default_factory=dict)  # name -> [shape, dtype] (see TABLES)
    geometry_hash: str = ""
    scene_hash: str = ""
    #: the baked object's specular inputs, for methods that read them ('' otherwise)
    surface_hash: str = ""
    lmax_reason: list = dataclasses.field(default_factory=list)  # of Reason dicts
    reasons: dict = dataclasses.field(default_factory=dict)  # topic -> list of Reason dicts
    options: dict = dataclasses.field(default_factory=dict)  # the method's own options
    basis: str = "SH"
    #: the object's world matrix at the bake (16 floats, row-major; [] in older records)
    frame: list = dataclasses.field(default_factory=list)
    #: its geometry in its own frame (a rigid move keeps it)
    local_hash: str = ""
    #: no other object's geometry reached it at the bake: it may move without a re-bake
    lone: bool = False
    #: every render-enabled object's world-space fingerprint at the bake (name -> hash)
    occluder_hashes: dict = dataclasses.field(default_factory=dict)
    #: the other objects the reach test's rays hit at the bake (prt_addon.frames.others_in_reach)
    reached: list = dataclasses.field(default_factory=list)
    #: baked at split sites (flat shading, sharp edges, custom normals: bridge.scene.split_sites)
    split: bool = False
    schema: int = SCHEMA

    @property
    def bake_matrix(self):
        """The world matrix at the bake as a (4, 4) array, or None for an older record."""
        return np.asarray(self.frame, dtype=np.float64).reshape(4, 4) if len(self.frame) == 16 else None

    @property
    def channels(self) -> int:
        return int(self.codec_meta.get("channels", 1))

    def reason_text(self, topic: str | None = None) -> list[str]:
        """Each reason as its own line (``topic`` None: the lmax reason)."""
        items = self.lmax_reason if topic is None else self.reasons.get(topic, [])
        return [reason.text() for reason in from_dicts({"x": items})["x"]]

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str, where: str) -> Record:
        data = json.loads(text)
        schema = int(data.get("schema", 0))
        if schema > SCHEMA:
            raise ValueError(
                f"{where}: its bake was made by a newer add-on (record schema {schema}); bake again"
            )
        fields = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in fields})


def _legacy_record(obj) -> Record | None:
    """A schema-1 record (separate ``baked_*`` ID properties) upgraded in memory."""
    props = obj.prt
    mode = props.get("baked_mode")
    if not props.is_baked or not mode:
        return None
    lmax = int(props.get("baked_lmax", 0))
    channels = 3 if props.get("baked_colored") else 1
    n = (lmax + 1) ** 2
    text = props.get("bake_reasons", "")
    legacy = {
        "lmax_reason": [Reason("legacy", {"text": props.get("lmax_reason", "")}).to_dict()],
        "reasons": {"record": [Reason("legacy", {"text": text}).to_dict()]} if text else {},
    }
    return Record(
        method=str(mode),
        lmax=lmax,
        samples=int(props.get("baked_samples", 0)),
        bounces=int(props.get("baked_bounces", 0)),
        backend=str(props.get("baked_backend", "")),
        storage=str(props.get("baked_storage", "MESH")),
        codec=sh_vector.NAME,
        codec_version=1,
        codec_meta={"n_coeffs": n, "channels": channels},
        blocks=[[name, "FLOAT4X4"] for name in sh_vector.block_names(n, channels)],
        vertices=-1,
        geometry_hash=str(props.get("geometry_hash", "")),
        scene_hash=str(props.get("scene_hash", "")),
        schema=1,
        **legacy,
    )


def read_record(obj) -> Record | None:
    """The object's bake record, or None when it is not baked."""
    props = obj.prt
    if not props.is_baked:
        return None
    if props.bake_record:
        return Record.from_json(props.bake_record, f"object {obj.name!r}")
    return _legacy_record(obj)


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
        mats = list(source.materials)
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


def _target(obj, depsgraph) -> tuple[object, str]:
    """The mesh a new bake of ``obj`` writes to, and 'MESH' or 'COMPANION' (see the docstring)."""
    old = obj.prt.transfer_mesh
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


#: The split companion's point attribute: the evaluated vertex of each site.
SITE_VERTEX = "prt_site_vertex"


def site_vertices(mesh):
    """``(S,)`` int64 evaluated vertex of each site of a split companion, or None."""
    attribute = mesh.attributes.get(SITE_VERTEX) if mesh is not None else None
    if attribute is None:
        return None
    values = np.empty(len(mesh.vertices), dtype=np.int32)
    attribute.data.foreach_get("value", values)
    return values.astype(np.int64)


def _remove_blocks(mesh) -> None:
    for name in [a.name for a in mesh.attributes if a.name.startswith("prt_") and a.name != SITE_VERTEX]:
        mesh.attributes.remove(mesh.attributes[name])
    if TABLES in mesh:
        del mesh[TABLES]


def write(obj, depsgraph, encoded: codecs.Encoded, record: dict) -> str:
    """Store one object's encoded transfer and its record (main thread); returns the storage.

    ``record`` holds the :class:`Record` fields that are not about storage (method, lmax,
    samples, bounces, backend, hashes, reasons).
    """
    target, storage = _target(obj, depsgraph)
    split = SITE_VERTEX in target.attributes
    if len(target.vertices) != encoded.n_vertices:
        raise RuntimeError(
            f"object {obj.name!r}: {encoded.n_vertices} transfer rows for {len(target.vertices)} vertices"
        )
    _remove_blocks(target)
    for block in encoded.blocks:
        attribute = target.attributes.new(block.name, block.kind, "POINT")
        attribute.data.foreach_set(_VALUE[block.kind], block.data.ravel())
    if encoded.tables:  # ID property arrays: saved with the mesh, restored by undo
        target[TABLES] = {name: np.asarray(table).ravel().tolist() for name, table in encoded.tables.items()}
    full = Record(
        storage=storage,
        codec=encoded.codec,
        codec_version=encoded.version,
        codec_meta=dict(encoded.meta),
        blocks=[[b.name, b.kind] for b in encoded.blocks],
        vertices=encoded.n_vertices,
        tables={name: [list(t.shape), np.asarray(t).dtype.str] for name, t in encoded.tables.items()},
        split=split,
        **record,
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


def summary(record: Record) -> str:
    """A few words on a bake, from its method (``'shadowed, lmax 8, 1024 samples'``)."""
    try:
        method = methods.get(record.method)
    except KeyError:
        return f"{record.method.lower()} (unknown method)"
    return method.summary(dataclasses.asdict(record))


def moved(record: Record, matrix) -> bool:
    """Whether an object's world matrix differs from the one it was baked at."""
    baked = record.bake_matrix
    if baked is None:
        return False
    m = np.asarray(matrix, dtype=np.float64)
    return not np.allclose(m, baked, rtol=0.0, atol=1e-7 * max(1.0, float(np.abs(baked).max())))


def _reach_box(scene_arrays, name):
    lo, hi = scene_arrays.ranges[name]
    points = scene_arrays.points[lo:hi]
    low, high = points.min(axis=0), points.max(axis=0)
    pad = float(np.linalg.norm(high - low))
    return low - pad, high + pad


def _near(scene_arrays, name) -> list[str]:
    """Other objects whose bounds come within one object diagonal of ``name``'s."""
    low, high = _reach_box(scene_arrays, name)
    near = []
    for other, (lo, hi) in scene_arrays.ranges.items():
        if other == name or hi <= lo:
            continue
        points = scene_arrays.points[lo:hi]
        if (points.min(axis=0) <= high).all() and (points.max(axis=0) >= low).all():
            near.append(other)
    return near


def _occluder_change(record: Record, scene_arrays, name: str, candidates=None) -> str | None:
    """The first other object added, removed or changed since the bake, in words (or None)."""
    before, now = record.occluder_hashes, scene_arrays.object_hashes
    names = sorted((set(before) | set(now)) - {name}) if candidates is None else sorted(candidates)
    for other in names:
        if other not in before and other in now:
            return f"{other} was added near it"
        if other in before and other not in now:
            return f"{other} was removed or hidden"
        if before.get(other) != now.get(other):
            return f"{other} changed (moved, edited or its material)"
    return None


def status(obj, scene_arrays) -> tuple[str, str]:
    """``('NOT_BAKED' | 'BAKED' | 'STALE', reason)`` of ``obj`` against the gathered scene."""
    try:
        record = read_record(obj)
    except ValueError as exc:
        return "STALE", str(exc)
    if record is None:
        return "NOT_BAKED", "not baked"
    if obj.name not in scene_arrays.ranges:
        return "STALE", "the object is hidden or has no geometry"
    method = methods.get(record.method) if record.method in methods.names() else None
    if record.local_hash and record.occluder_hashes:  # a record that knows its frame
        stale = _frame_status(obj, record, method, scene_arrays)
        if stale is not None:
            return "STALE", stale
    else:
        if scene_arrays.object_fingerprint(obj.name) != record.geometry_hash:
            return "STALE", "the object's geometry or transform changed"
        if (method is None or method.rays is not None) and scene_arrays.fingerprint != record.scene_hash:
            return "STALE", "the occluders (other objects, their materials or transforms) changed"
    if record.surface_hash and scene_arrays.object_surface_fingerprint(obj.name) != record.surface_hash:
        return "STALE", "its materials' specular inputs (Metallic, Roughness, IOR, Specular) changed"
    return "BAKED", summary(record) + (
        ", moved with its bake" if moved(record, scene_arrays.frames[obj.name]) else ""
    )


def _frame_status(obj, record: Record, method, scene_arrays) -> str | None:
    """Why a record with its frame is stale, or None: its own mesh changed; it moved although
    other objects shadow or light it; an all-frequency bake was tilted; an occluder changed."""
    name = obj.name
    if scene_arrays.local_hashes.get(name) != record.local_hash:
        return "its mesh changed since the bake (edited, modifiers or deformation)"
    lone = record.lone or (method is not None and method.rays is None)
    has_moved = moved(record, scene_arrays.frames[name])
    if has_moved and not lone:
        which = ", ".join(record.reached[:3]) + (" and others" if len(record.reached) > 3 else "")
        return f"it moved relative to the objects that shadow or light it ({which})"
    if has_moved and method is not None and method.basis != "SH":
        from ..prt_addon import frames

        if frames.z_angle(frames.relative_rotation(record.bake_matrix, scene_arrays.frames[name])) is None:
            return "it was tilted: all-frequency shadows turn with it about Z only; bake it again"
    if method is not None and method.rays is None:
        return None  # no rays: nothing else reaches its transfer
    near = _near(scene_arrays, name)
    if lone and has_moved and near:
        return f"it moved near {near[0]}, which may shadow it now"
    # what can change its light: the objects that reached it, and any object near it now
    return _occluder_change(
        record, scene_arrays, name, candidates=set(near) | set(record.reached) - {"instances"}
    )
