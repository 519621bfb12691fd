"""Blender glue for environment lighting: image datablocks as numpy arrays.

The engine (:mod:`.prt_addon.envmap`) reads files; inside Blender an image datablock (for
example the one in the World's Environment Texture node) can be the source instead.
"""

from __future__ import annotations

import numpy as np

from .prt_addon import envmap

__all__ = ["image_to_array"]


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
