"""Blender glue for environment lighting: image datablocks as numpy arrays.

The engine (:mod:`.prt_addon.envmap`) reads files; inside Blender an image datablock (for
example the one in the World's Environment Texture node) can be the source instead.
"""

from __future__ import annotations

import numpy as np

from .prt_addon import envmap

__all__ = ["image_to_array", "world_environment"]


def image_to_array(image, *, sanitize_pixels: bool = True) -> np.ndarray:
    """Pixels of a ``bpy.types.Image`` as ``(H, W, 3)`` float32 linear RGB, row 0 at the top.

    Float images (EXR, HDR) are returned as stored (scene linear). Byte images hold display
    values; Blender's ``pixels`` returns them as stored too, so pass a linear float image for
    lighting.

    Raises
    ------
    ValueError
        When the image has no pixels (missing file, packed data unavailable); names the image.
    """
    width, height = image.size[:]
    channels = image.channels
    if width == 0 or height == 0 or channels == 0 or not image.has_data and not _load(image):
        raise ValueError(f"image {image.name!r} has no pixels (is its file {image.filepath!r} missing?)")
    flat = np.empty(width * height * channels, dtype=np.float32)
    image.pixels.foreach_get(flat)
    array = envmap.from_blender_pixels(flat, width, height, channels)
    if sanitize_pixels:
        array, _ = envmap.sanitize(array, name=f"image {image.name!r}")
    return array


def _load(image) -> bool:
    try:
        image.pixels[0]  # accessing the pixels loads the buffer
    except (IndexError, RuntimeError):
        return False
    return image.has_data


def world_environment(scene):
    """The World's environment: ``(image, mapping_z, strength)``, or None without one.

    Finds the first Environment Texture node with an image in the World's node tree, the Z
    rotation of a Mapping node linked into its Vector input (0 without one), and the Strength of
    the Background node it feeds (1 when unknown).
    """
    world = scene.world
    tree = world.node_tree if world is not None else None
    if tree is None:
        return None
    texture = next((n for n in tree.nodes if n.type == "TEX_ENVIRONMENT" and n.image is not None), None)
    if texture is None:
        return None
    mapping_z = 0.0
    vector = texture.inputs["Vector"]
    if vector.is_linked and vector.links[0].from_node.type == "MAPPING":
        mapping = vector.links[0].from_node
        rotation = mapping.inputs.get("Rotation")
        if rotation is not None and not rotation.is_linked:
            mapping_z = float(rotation.default_value[2])
    strength = 1.0
    for link in texture.outputs["Color"].links:
        if link.to_node.type == "BACKGROUND":
            socket = link.to_node.inputs["Strength"]
            strength = 1.0 if socket.is_linked else float(socket.default_value)
            break
    return texture.image, mapping_z, strength
