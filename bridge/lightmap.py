"""Lighting to Image: a baked object's relit radiance baked into an image in a UV map.

For game engines and any renderer that reads a lightmap. The image is made per texel from the
mesh that holds the bake (a refined object's companion, so its detail survives): the texel's
centre is found in a triangle of the lightmap UV map (:func:`prt_addon.uvmaps.rasterize`), the
per-vertex light is interpolated there as the viewport does, and the receiver's own albedo and
emission are evaluated at that point of the surface (the node walk of :mod:`bridge.materials`),
so a texture finer than the mesh stays sharp. Charts are padded so that mipmaps and bilinear
filtering do not bleed the background in.

The UV map: the one named, else the object's second UV map (a lightmap's usual place), else one
made by Blender's own Lightmap Pack, named :data:`LIGHTMAP_UV`. Main thread only.
"""

from __future__ import annotations

import bpy
import numpy as np

from ..prt_addon import uvmaps
from . import materials, storage

__all__ = ["LIGHTMAP_UV", "lightmap_uv", "bake_image", "padding_for"]

#: The UV map Lighting to Image makes when the object has no second one, and Lightmap Pack's
#: margin for it (its "Margin": three times its default, room for the padding of each chart).
LIGHTMAP_UV = "PRT Lightmap"
LIGHTMAP_MARGIN = 0.3


def padding_for(size: int) -> int:
    """Texels each chart is padded by at ``size``: ``size / 128``, at least 2 (from 1024 texels
    up the mipmaps down to 1/8 stay inside the padding; a 256 or 512 image's down to 1/2 and
    1/4)."""
    return max(2, int(size) // 128)


def lightmap_uv(obj, uv_map: str | None) -> tuple[str, bool]:
    """The UV map of ``obj``'s mesh to bake into, and whether it was made now (Lightmap Pack,
    :data:`LIGHTMAP_MARGIN`); ValueError naming a missing ``uv_map``."""
    layers = obj.data.uv_layers
    if uv_map:
        if uv_map not in layers:
            names = ", ".join(layer.name for layer in layers) or "none"
            raise ValueError(f"object {obj.name!r} has no UV map {uv_map!r} (its UV maps: {names})")
        return uv_map, False
    if len(layers) >= 2:
        return layers[1].name, False
    if LIGHTMAP_UV in layers:
        return LIGHTMAP_UV, False
    before = {layer.name for layer in layers}
    active = layers.active.name if layers.active is not None else None
    with bpy.context.temp_override(
        active_object=obj, object=obj, selected_objects=[obj], selected_editable_objects=[obj]
    ):
        result = bpy.ops.uv.lightmap_pack(
            PREF_CONTEXT="ALL_FACES",
            PREF_PACK_IN_ONE=False,
            PREF_NEW_UVLAYER=True,
            PREF_MARGIN_DIV=LIGHTMAP_MARGIN,
        )
    made = [layer for layer in obj.data.uv_layers if layer.name not in before]
    if result != {"FINISHED"} or not made:
        raise RuntimeError(f"object {obj.name!r}: Lightmap Pack made no UV map")
    made[0].name = LIGHTMAP_UV
    if active is not None:
        obj.data.uv_layers.active = obj.data.uv_layers[active]  # the artist's textures keep theirs
    return LIGHTMAP_UV, True


def _corner_uvs(obj, holder, uv_name: str, depsgraph) -> np.ndarray:
    """``(L, 2)`` UVs of the holder's corners in the object's UV map ``uv_name``: its own where
    it is the object's mesh; through each refined corner's source corners (refined companion);
    the evaluated mesh's where the holder has its corners (split or modified companion)."""
    if holder == obj.data:
        uv = np.empty(len(holder.loops) * 2, dtype=np.float32)
        holder.uv_layers[uv_name].uv.foreach_get("vector", uv)
        return uv.reshape(-1, 2).astype(np.float64)
    obj_eval = obj.evaluated_get(depsgraph)
    evaluated = obj_eval.to_mesh()
    try:
        layer = evaluated.uv_layers.get(uv_name)
        if layer is None:
            raise ValueError(f"object {obj.name!r}: its evaluated mesh has no UV map {uv_name!r}")
        uv = np.empty(len(evaluated.loops) * 2, dtype=np.float32)
        layer.uv.foreach_get("vector", uv)
        uv = uv.reshape(-1, 2).astype(np.float64)
        n_loops = len(evaluated.loops)
    finally:
        obj_eval.to_mesh_clear()
    refined = storage.refined_corners(holder)
    if refined is not None:
        source, bary = refined
        if source.size and source.max() >= n_loops:
            raise ValueError(f"object {obj.name!r} changed since its bake (its faces); bake it again")
        starts = np.empty(len(holder.polygons), dtype=np.int64)
        holder.polygons.foreach_get("loop_start", starts)
        face_of = np.repeat(np.arange(len(starts)), 3)  # a refined companion's faces are triangles
        return np.einsum("lk,lkd->ld", bary, uv[source[face_of]])
    if n_loops != len(holder.loops):
        raise ValueError(f"object {obj.name!r} changed since its bake (its corners); bake it again")
    return uv


def _traced_sun(obj, holder, vertex, bary, sun, depsgraph) -> np.ndarray:
    """The per-pixel lights' direct irradiance ``(K, 3)`` at the texels' points (their vertices'
    positions and normals interpolated, in world space), traced against the scene's occluders
    as a bake sees them."""
    from ..prt_addon import raytrace, shadowmap, transfer
    from . import drawing, job
    from . import scene as bridge_scene

    co, normals, _tris = drawing.current_geometry(obj, holder, depsgraph)
    m = np.array(obj.matrix_world, dtype=np.float64)
    points = np.einsum("kc,kcd->kd", bary, co[vertex]) @ m[:3, :3].T + m[:3, 3]
    normal = np.einsum("kc,kcd->kd", bary, normals[vertex]) @ np.linalg.inv(m[:3, :3])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = np.where(length > 1e-12, normal / np.where(length > 1e-12, length, 1.0), 0.0)
    occluders = bridge_scene.gather(depsgraph, include={obj.name})
    tracer = job.make_tracer(raytrace.resolve_backend())(occluders.points, occluders.triangles)
    offset = transfer.default_offset(occluders.points)
    return shadowmap.traced_irradiance(points, normal, sun, tracer.occluded, offset=offset)


def bake_image(
    obj, holder, uv_name: str, size: int, padding: int, base, per_albedo, depsgraph, *, sun=None
) -> tuple:
    """The lightmap ``(size, size, 4)`` float32 (row 0 at ``v = 0``) and the share of texels
    charts cover: per texel ``base + per_albedo * albedo + emission`` (``base``, ``per_albedo``:
    ``(V, 3)`` per holder vertex; albedo and emission at the texel's point of the surface).
    ``sun``: the per-pixel lights (``GPULighting.pixel_lights``, world space) whose direct light
    is traced at each texel's point (:func:`prt_addon.shadowmap.traced_irradiance`) and added
    to ``per_albedo`` there."""
    holder.calc_loop_triangles()
    loops = np.empty(len(holder.loop_triangles) * 3, dtype=np.int64)
    holder.loop_triangles.foreach_get("loops", loops)
    loops = loops.reshape(-1, 3)
    corner_vertex = np.empty(len(holder.loops), dtype=np.int64)
    holder.loops.foreach_get("vertex_index", corner_vertex)
    uv = _corner_uvs(obj, holder, uv_name, depsgraph)
    coverage = uvmaps.rasterize(uv[loops], size, size)
    corners = loops[coverage.triangle]
    vertex = corner_vertex[corners]  # (K, 3)
    lit = np.einsum("kc,kcd->kd", coverage.bary, np.asarray(base)[vertex])
    light = np.einsum("kc,kcd->kd", coverage.bary, np.asarray(per_albedo)[vertex])
    if sun is not None:
        light += _traced_sun(obj, holder, vertex, coverage.bary, sun, depsgraph) / np.pi
    lit += light * materials.point_albedo(obj, holder, corners, coverage.bary)
    if materials.emits(obj):
        lit += materials.point_emission(obj, holder, corners, coverage.bary)
    image, _covered = uvmaps.pad(coverage.image(np.maximum(lit, 0.0)), coverage.mask, padding)
    rgba = np.ones((size, size, 4), dtype=np.float32)
    rgba[..., :3] = image
    return rgba, float(coverage.mask.mean())
