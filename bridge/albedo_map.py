"""Per-pixel albedo: a baked object's Base Color as an image in its UV space.

Transfer is baked without the receiver's own albedo and multiplied by it where it is drawn
(Direct3D's ``MultiplyAlbedo``), so the colour need not live at vertices: where a material's
Base Color is textured, this module makes an image of it in the object's render UV map, each
texel the node walk of :mod:`bridge.base_color` at the texel's point on the surface (the face
that holds the texel's centre, its material, its UV maps interpolated there;
:func:`prt_addon.uvmaps.rasterize`), padded :data:`PADDING` texels beyond each chart so that
bilinear filtering and mipmaps do not bleed the background in. The shader multiplies it per
pixel (:mod:`gpu_shaders.prt_draw`); Lighting to Image multiplies it per texel.

Made where it is drawn, from the materials as they are (an edit of the Base Color shows without
a bake), and kept while the mesh and the materials' signature stay the same. Where a chain
holds a node the walk does not evaluate (a procedural texture, a group), that material's
texels are its viewport display colour, as its corners are (:mod:`bridge.materials`). Where
a material's Emission Color is textured, its emission is made alike (the shader adds it per
pixel).

Main thread only.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib

import numpy as np

from ..prt_addon import uvmaps
from . import base_color, materials, normal_map

__all__ = ["AlbedoMap", "albedo_map", "map_size", "clear", "PADDING"]

#: Texels each chart is padded by.
PADDING = 4
#: The image's size: its materials' largest image, within these bounds (a procedural or
#: constant chain: DEFAULT_SIZE).
MIN_SIZE, DEFAULT_SIZE, MAX_SIZE = 256, 1024, 2048
_CACHE: collections.OrderedDict = collections.OrderedDict()
MAX_CACHE = 8


@dataclasses.dataclass
class AlbedoMap:
    """An object's Base Color in UV space: ``image`` ``(H, W, 4)`` float32 linear RGBA (row 0 at
    ``v = 0``), in the UV map ``uv_layer`` of its mesh; ``emission`` likewise its emitted radiance
    where a material's Emission Color is textured (None otherwise: emission is per corner);
    ``normal`` the unit object-space shading normal (rgb) where a material has a normal map
    (:mod:`bridge.normal_map`; None otherwise)."""

    image: np.ndarray
    uv_layer: str
    emission: np.ndarray | None = None
    normal: np.ndarray | None = None


def map_size(obj) -> int:
    """The albedo image's side for ``obj``: its materials' largest Image Texture, clamped."""
    largest = 0
    for slot in obj.material_slots:
        tree = slot.material.node_tree if slot.material is not None else None
        for node in tree.nodes if tree is not None else ():
            image = getattr(node, "image", None) if node.type == "TEX_IMAGE" else None
            if image is not None:
                largest = max(largest, *image.size)
    if largest == 0:
        return DEFAULT_SIZE
    return int(min(MAX_SIZE, max(MIN_SIZE, largest)))


def albedo_map(obj, mesh, warnings: list | None = None) -> AlbedoMap | None:
    """The :class:`AlbedoMap` of ``obj`` drawn with ``mesh`` (the one holding its transfer), or
    None where no material's Base Color or Emission Color is textured and none has a normal map
    (its colours are per face, and its corners carry them exactly) or the mesh has no UV map."""
    bumped = normal_map.mapped(obj)
    if not (materials.textured(obj) or materials.textured_emission(obj) or bumped):
        return None
    layer = base_color.render_uv_layer(mesh)
    if layer is None:
        return None
    uv = np.empty(len(mesh.loops) * 2, dtype=np.float32)
    layer.uv.foreach_get("vector", uv)
    key = (
        obj.name_full,
        mesh.name_full,
        len(mesh.vertices),
        len(mesh.loops),
        layer.name,
        hashlib.blake2b(uv.tobytes(), digest_size=12).digest(),  # a UV edit makes it again
        materials.signature(obj),
        obj.prt.base_color_signature,  # a Cycles bake of a procedural Base Color, made again
        obj.prt.base_color_image.name_full if obj.prt.base_color_image is not None else None,
        _normals_digest(mesh) if bumped else None,  # Shade Flat/Smooth, an edit: normals anew
    )
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    size = map_size(obj)
    mesh.calc_loop_triangles()
    loops = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("loops", loops)
    loops = loops.reshape(-1, 3)
    coverage = uvmaps.rasterize(uv.reshape(-1, 2)[loops], size, size)
    colours = materials.point_albedo(obj, mesh, loops[coverage.triangle], coverage.bary, warnings)
    result = AlbedoMap(_rgba(coverage, colours), layer.name)
    if materials.textured_emission(obj):
        glow = materials.point_emission(obj, mesh, loops[coverage.triangle], coverage.bary, warnings)
        result.emission = _rgba(coverage, glow)
    if bumped:
        facing = normal_map.point_normals(obj, mesh, loops[coverage.triangle], coverage.bary, warnings)
        result.normal = _rgba(coverage, facing)
    _CACHE[key] = result
    while len(_CACHE) > MAX_CACHE:
        _CACHE.popitem(last=False)
    return result


def _normals_digest(mesh) -> bytes:
    normals = np.empty(len(mesh.loops) * 3, dtype=np.float32)
    mesh.corner_normals.foreach_get("vector", normals)
    return hashlib.blake2b(normals.tobytes(), digest_size=12).digest()


def _rgba(coverage, values) -> np.ndarray:
    """Per-texel ``values`` ``(K, 3)`` as a padded ``(H, W, 4)`` float32 image (alpha 1)."""
    image, _covered = uvmaps.pad(coverage.image(values), coverage.mask, PADDING)
    rgba = np.ones((*coverage.shape, 4), dtype=np.float32)
    rgba[..., :3] = image
    return rgba


def clear() -> None:
    """Forget the cached images (file load, unregister)."""
    _CACHE.clear()
