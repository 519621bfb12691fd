"""What the viewport and ``api.render`` draw for a baked object: arrays, never GPU objects.

:func:`draw_data` reads a baked object's mesh (the one holding its transfer) and its method's
GPU payload (:meth:`prt_addon.methods.TransferMethod.gpu_payload`); :func:`lighting_rows` turns
the environment into the rows of the method's lighting block for one rotation; :func:`surface`
gives the per-vertex inputs of the CPU relight. The GPU side (``gpu_shaders``) builds batches,
textures and uniform buffers from these arrays; it never calls the API.
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np

from ..prt_addon import frames, methods, records
from . import albedo_map, materials, storage, world
from .scene import mesh_vertices, world_normals

__all__ = [
    "DrawData",
    "Frame",
    "draw_data",
    "current_geometry",
    "deforms",
    "animated_deformation",
    "object_frame",
    "surface",
    "added_light",
    "relight_inputs",
    "lighting_rows",
    "bake_key",
    "colour_key",
    "uv_sites",
    "clear",
]


@dataclasses.dataclass
class Frame:
    """Where a baked object is against where it was baked (:mod:`prt_addon.frames`)."""

    baked: np.ndarray  # (4, 4) float64 world matrix at the bake (the current one for old records)
    current: np.ndarray  # (4, 4) float64 world matrix now
    relative: np.ndarray | None  # (3, 3) rotation since the bake, None when it has not moved

    @property
    def to_bake(self) -> np.ndarray:
        """``M0 M1^-1``: world points now into the bake's frame."""
        return frames.to_bake_frame(self.baked, self.current)

    @property
    def turn_key(self):
        """Hashable: objects turned alike since their bakes share lighting rows (None: unmoved)."""
        return None if self.relative is None else self.relative.round(9).tobytes()

    def eye(self, eye) -> tuple:
        """A lighting block's ``eye`` (a point ``(x, y, z, 1)`` or a direction ``(x, y, z, 0)``)
        in the bake's frame."""
        e = np.asarray(eye, dtype=np.float64)
        if self.relative is None:
            return tuple(float(x) for x in e)
        if e[3] == 0.0:
            return (*(self.relative.T @ e[:3]), 0.0)
        return (*(self.to_bake @ e)[:3], 1.0)

    def clip(self, view_projection) -> np.ndarray:
        """The view-projection a shader drawing with the bake's model matrix needs to put the
        object where it is now: ``VP M1 M0^-1`` (float32)."""
        if self.relative is None:
            return np.asarray(view_projection, dtype=np.float32)
        return (np.asarray(view_projection, dtype=np.float64) @ np.linalg.inv(self.to_bake)).astype(
            np.float32
        )


def object_frame(obj, record=None) -> Frame:
    """The :class:`Frame` of a baked object (its record read when not given)."""
    current = np.array(obj.matrix_world, dtype=np.float64)
    record = record or storage.read_record(obj)
    baked = record.bake_matrix if record is not None else None
    if baked is None or not records.moved(record, current):
        return Frame(current if baked is None else baked, current, None)
    return Frame(baked, current, frames.relative_rotation(baked, current))


@dataclasses.dataclass
class DrawData:
    name: str
    method: str
    lmax: int
    options: dict  # the method's options baked with it
    positions: np.ndarray  # (V, 3) float32, object space
    normals: np.ndarray  # (V, 3) float32, object space vertex normals
    triangles: np.ndarray  # (T, 3) int32
    albedo: np.ndarray  # (V, 3) float32, the mean of each vertex's corners
    model: np.ndarray  # (4, 4) float32 object to world, row-major
    payload: methods.GPUPayload
    #: What is drawn when corners of a vertex differ in colour (materials.draw_sites):
    #: ``(site_vertex (S,) int32, site_albedo (S, 3) float32, site_triangles (T, 3) int32)``;
    #: None draws the vertices with ``albedo`` and ``triangles``.
    sites: tuple | None = None
    #: The Base Color as an image in UV space (:class:`bridge.albedo_map.AlbedoMap`), multiplied
    #: per pixel, and each site's UV ``(S, 2)`` float32; None: the albedo per site.
    albedo_map: object = None
    site_uv: np.ndarray | None = None
    #: The object's own emitted radiance ``(V, 3)`` float32 per vertex (the mean of its corners)
    #: and per site ``(S, 3)`` (None where it emits nothing), and the light of the scene's
    #: emitters its bake gathered ``(V, 3)`` (None: none; relit as ``albedo / pi``).
    emission: np.ndarray | None = None
    site_emission: np.ndarray | None = None
    emitted: np.ndarray | None = None
    #: The specular inputs of its main material (:func:`materials.dominant_specular`): the
    #: specular layer drawn with per-pixel lights.
    specular: tuple | None = None


def deforms(obj) -> bool:
    """Whether ``obj``'s evaluated vertices may differ from its mesh's (modifiers, shape keys)."""
    keys = getattr(obj.data, "shape_keys", None)
    return bool(len(obj.modifiers) or (keys is not None and len(keys.key_blocks) > 1))


#: Modifiers whose result follows other objects or time, so a new frame may move the vertices.
_ANIMATED_MODIFIERS = {
    "ARMATURE",
    "NODES",
    "LATTICE",
    "CURVE",
    "HOOK",
    "MESH_DEFORM",
    "SURFACE_DEFORM",
    "WAVE",
    "OCEAN",
    "MESH_CACHE",
    "MESH_SEQUENCE_CACHE",
    "CLOTH",
    "SOFT_BODY",
}


def animated_deformation(obj) -> bool:
    """Whether a new frame may deform ``obj``: animated shape keys or modifier settings, or a
    modifier that follows other objects or time (Armature, Geometry Nodes, Wave, ...)."""
    keys = getattr(obj.data, "shape_keys", None)
    if keys is not None and keys.animation_data is not None:
        return True
    if any(m.type in _ANIMATED_MODIFIERS for m in obj.modifiers):
        return True
    animation = obj.animation_data
    if animation is None:
        return False
    if any(d.data_path.startswith("modifiers[") for d in animation.drivers):
        return True
    action = animation.action
    if action is None:
        return False
    curves = list(getattr(action, "fcurves", None) or [])
    for layer in getattr(action, "layers", []):
        for strip in layer.strips:
            for bag in strip.channelbags:
                curves += list(bag.fcurves)
    return any(c.data_path.startswith("modifiers[") for c in curves)


def current_geometry(obj, mesh, depsgraph=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Object-space positions and vertex normals ``(V, 3)`` and triangles of the mesh holding
    ``obj``'s transfer, at the object's deformed (evaluated) positions where it deforms
    (Armature, shape keys, Displace) and the evaluated mesh has the same vertices; the holder's
    own otherwise. A refined companion's vertices follow the evaluated vertices they blend, with
    their interpolated normals."""
    co, normals, tris = mesh_vertices(mesh)
    refined = storage.refined_geometry(mesh)  # a refined companion: its normals are the bake's
    if refined is not None:
        normals = refined[2]
    if not deforms(obj):
        return co, normals, tris
    import bpy

    sites = storage.site_vertices(mesh)  # a split companion: a vertex per corner normal
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    obj_eval = obj.evaluated_get(depsgraph)
    evaluated = obj_eval.to_mesh()
    try:
        moved, moved_normals, _ = mesh_vertices(evaluated)
    finally:
        obj_eval.to_mesh_clear()
    if refined is not None:
        sources, weights, _ = refined
        if len(sources) == len(co) and (not len(sources) or sources.max() < len(moved)):
            positions = np.einsum("vk,vkd->vd", weights, moved[sources])
            if sites is not None:  # split sites keep their own normals (their faces' fans)
                return positions, normals, tris
            blended = np.einsum("vk,vkd->vd", weights, moved_normals[sources])
            length = np.linalg.norm(blended, axis=1, keepdims=True)
            return (
                positions,
                np.where(length > 1e-12, blended / np.where(length > 1e-12, length, 1.0), 0.0),
                tris,
            )
        return co, normals, tris
    if sites is not None and len(sites) == len(co) and (not len(sites) or sites.max() < len(moved)):
        return moved[sites], normals, tris  # the sites' own normals stay (their faces' fans)
    if sites is None and len(moved) == len(co):
        return moved, moved_normals, tris
    return co, normals, tris


def bake_key(obj) -> tuple:
    """Changes whenever ``obj``'s bake does (a re-bake, an undo, a delete): for GPU caches."""
    return (obj.prt.is_baked, obj.prt.bake_serial, obj.prt.bake_record)


def colour_key(obj) -> tuple:
    """Changes whenever the colours drawn for ``obj`` may (its materials' signature)."""
    return materials.signature(obj)


def draw_data(obj, depsgraph=None) -> DrawData:
    """Arrays and the GPU payload of a baked object, at its deformed positions
    (:func:`current_geometry`), each corner with its own colour (:func:`materials.draw_sites`);
    ValueError naming it when it is not baked."""
    record, values = storage.read_transfer(obj)
    mesh = storage.holder(obj, record)
    co, normals, tris = current_geometry(obj, mesh, depsgraph)
    image = albedo_map.albedo_map(obj, mesh)
    glow = materials.corner_emission(obj, mesh) if materials.emits(obj) else None
    emission = None if glow is None else _vertex_mean(mesh, glow).astype(np.float32)
    if image is not None:  # a site per (vertex, UV): the image is read at each corner's UV
        site_vertex, site_uv, site_triangles, site_loop = uv_sites(mesh, image.uv_layer)
        per_vertex = materials.vertex_albedo(obj, mesh)
        site_albedo = per_vertex[site_vertex].astype(np.float32)  # per vertex: the read-back's
        site_emission = None
        if glow is not None and image.emission is None:
            site_emission = glow[site_loop].astype(np.float32)
        split = True
    else:
        site_vertex, site_albedo, site_triangles, per_vertex, site_emission = materials.draw_sites(
            obj, mesh, glow
        )
        site_uv = None
        split = len(site_vertex) > len(co)
    emitted = storage.emitted_light(mesh, record)
    return DrawData(
        obj.name,
        record.method,
        record.lmax,
        dict(record.options),
        co.astype(np.float32),
        normals.astype(np.float32),
        tris.astype(np.int32),
        per_vertex.astype(np.float32),
        object_frame(obj, record).baked.astype(np.float32),
        methods.get(record.method).gpu_payload(values),
        (site_vertex.astype(np.int32), site_albedo, site_triangles.astype(np.int32)) if split else None,
        image,
        site_uv,
        emission,
        site_emission if split else None,
        None if emitted is None else emitted.astype(np.float32),
        specular=materials.dominant_specular(obj, mesh),
    )


def _vertex_mean(mesh, corners: np.ndarray) -> np.ndarray:
    """The mean of each vertex's corners' values, ``(V, k)``."""
    vertex = np.empty(len(mesh.loops), dtype=np.int64)
    mesh.loops.foreach_get("vertex_index", vertex)
    count = np.maximum(np.bincount(vertex, minlength=len(mesh.vertices)), 1).astype(np.float64)
    total = np.stack(
        [
            np.bincount(vertex, weights=corners[:, k], minlength=len(mesh.vertices))
            for k in range(corners.shape[1])
        ],
        axis=1,
    )
    return total / count[:, None]


def uv_sites(mesh, uv_layer: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A site per distinct (vertex, UV) of ``mesh``'s loop triangles in UV map ``uv_layer``:
    ``site_vertex`` ``(S,)`` int64, ``site_uv`` ``(S, 2)`` float32, the triangles over sites
    ``(T, 3)`` int64 and each site's first corner ``(S,)`` int64 (``calc_loop_triangles``
    done), so that UV seams keep their own UVs."""
    loops = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("loops", loops)
    vertex = np.empty(len(mesh.loops), dtype=np.int64)
    mesh.loops.foreach_get("vertex_index", vertex)
    uv = np.empty(len(mesh.loops) * 2, dtype=np.float32)
    mesh.uv_layers[uv_layer].uv.foreach_get("vector", uv)
    uv = uv.reshape(-1, 2)
    keys = np.column_stack([vertex[loops].astype(np.float64), uv[loops].astype(np.float64)])
    unique, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    return (
        unique[:, 0].astype(np.int64),
        uv[loops][first].astype(np.float32),
        inverse.reshape(-1, 3).astype(np.int64),
        loops[first],
    )


def surface(obj, record=None) -> dict:
    """Per-vertex inputs of a baked object's CPU relight: ``albedo`` (the mean of each vertex's
    corners), world ``positions`` and unit ``normals`` ``(V, 3)``, for the vertices of the mesh
    that holds its transfer at their deformed positions, in the frame of the bake (where the
    object was then: a lone object that moved is relit there, with the light and the eye turned
    into that frame)."""
    record = record or storage.read_record(obj)
    mesh = storage.holder(obj, record)
    co, normals, _ = current_geometry(obj, mesh)
    m = object_frame(obj, record).baked
    emitted = storage.emitted_light(mesh, record)
    return {
        "albedo": materials.vertex_albedo(obj, mesh),
        "positions": co @ m[:3, :3].T + m[:3, 3],
        "normals": world_normals(normals, m),
        # added to the relit radiance: its own emission, and the emitters' light it reflects
        "emission": _vertex_mean(mesh, materials.corner_emission(obj, mesh))
        if materials.emits(obj)
        else None,
        "emitted": emitted,
    }


def added_light(surface: dict):
    """What the relight adds to a method's radiance, ``(V, 3)`` (or 0): the object's own
    emission, and the light of the scene's emitters it reflects (``albedo / pi * E``)."""
    extra = 0.0
    if surface.get("emission") is not None:
        extra = extra + surface["emission"]
    if surface.get("emitted") is not None:
        extra = extra + surface["albedo"] / np.pi * surface["emitted"]
    return extra


#: Decoded transfer and surface inputs of recently relit objects (a turn costs only the relight).
_RELIGHT_CACHE: collections.OrderedDict = collections.OrderedDict()
MAX_RELIGHT_CACHE = 8


def relight_inputs(obj) -> tuple:
    """``(record, values, surface)`` of a baked object for its CPU relight, cached while its bake,
    transform, materials and mesh stay the same (so that turning the light reads nothing)."""
    record = storage.read_record(obj)
    if record is None:
        raise ValueError(f"object {obj.name!r} has no PRT bake")
    mesh = storage.holder(obj, record)
    key = (
        obj.name_full,
        bake_key(obj),
        mesh.name_full if mesh is not None else None,
        len(mesh.vertices) if mesh is not None else 0,
        tuple(v for row in obj.matrix_world for v in row),
        materials.signature(obj),  # a texture or node edit changes the colours
    )
    if key in _RELIGHT_CACHE:
        _RELIGHT_CACHE.move_to_end(key)
        record, values, cached = _RELIGHT_CACHE[key]
        # A deforming object's positions follow its shape keys and modifiers: read them again.
        return (record, values, surface(obj, record)) if deforms(obj) else (record, values, cached)
    record, values = storage.read_transfer(obj)
    entry = (record, values, surface(obj, record))
    _RELIGHT_CACHE[key] = entry
    while len(_RELIGHT_CACHE) > MAX_RELIGHT_CACHE:
        _RELIGHT_CACHE.popitem(last=False)
    return entry


def clear() -> None:
    """Forget the cached relight inputs and albedo images (file load, unregister)."""
    _RELIGHT_CACHE.clear()
    albedo_map.clear()


def lighting_rows(
    scene,
    method: str,
    lmax: int,
    *,
    options=None,
    environment=None,
    rotation: float = 0.0,
    recheck_after=0.0,
    relative=None,
):
    """A method's lighting block for one rotation (its ``gpu_lighting``: ``(k, 4)`` rows, or a
    ``GPULighting`` with per-frame textures): the environment (the World's, or a file) turned by
    the World's Mapping rotation plus ``rotation``, and into the bake's frame of an object that
    turned by ``relative`` since (:attr:`Frame.relative`)."""
    method = methods.get(method)
    src = world.source(scene, environment, recheck_after=recheck_after)
    lighting = src.lighting(method, lmax, options)
    turn = frames.effective_rotation(src.mapping_z + float(rotation), relative, z_only=method.rotation == "Z")
    return method.gpu_lighting(lighting, turn, lmax, options)
