"""The World's environment: the one walker of its nodes, its image as an array, and caches.

:func:`find` follows the World's node tree the way a render does: from the active World Output's
Surface to the Background it shows, to the Environment Texture feeding that Background's Color,
to the Mapping node feeding the texture's Vector. Everything that reads or turns the
environment (baking, relighting, the rotation slider, the panels) uses it, so the rotation the
slider sets is always the one the lighting reads. What it cannot follow it says
(:attr:`Environment.ignored`): a Mix or Add Shader between backgrounds (the first Background fed
by an Environment Texture is used), a linked rotation, X/Y rotations, a non-unit scale.

Images are read once and cached (:func:`image_array`); the caches are bounded (least recently
used first out), cleared on file load and on unregister (:func:`clear`), and keyed by the
image's identity and a checksum of its pixels, so a repainted or reloaded image is read again.
"""

from __future__ import annotations

import collections
import dataclasses
import os
import time
import zlib

import bpy
import numpy as np

from ..prt_addon import bases, envmap

__all__ = [
    "Environment",
    "find",
    "linked_node",
    "backgrounds",
    "mapping_rotation",
    "set_mapping_rotation",
    "image_to_array",
    "image_array",
    "file_array",
    "source",
    "clear",
    "cache_sizes",
]

#: Least-recently-used bounds of the caches (images are a few MB each; projections are small).
MAX_IMAGES = 4
MAX_PROJECTIONS = 32


@dataclasses.dataclass
class Environment:
    """What the World lights with, as found by :func:`find`.

    Attributes
    ----------
    image : bpy.types.Image or None
        The Environment Texture's image (None when the texture has none).
    texture, mapping, background : str or None
        Node names (looked up again on use; no Blender data is kept).
    mapping_z : float
        The Z rotation the lighting is turned by (Mapping node sense; 0 without one).
    strength : float
        The Background's strength (1 when linked).
    ignored : list of str
        What the walker could not follow, for the panel.
    """

    image: object
    texture: str | None
    mapping: str | None
    background: str | None
    mapping_z: float
    strength: float
    ignored: list

    @property
    def rotation_reaches_render(self) -> bool:
        """Whether the rotation slider moves what Cycles and EEVEE render (a Mapping node)."""
        return self.mapping is not None


def _tree(scene):
    world = scene.world
    if world is None:
        return None
    if bpy.app.version < (5, 0, 0) and not world.use_nodes:
        return None
    return world.node_tree


def linked_node(socket, depth: int = 0):
    """The node feeding an input socket, through Reroute nodes; None when unlinked or the link is
    muted (as the render sees it)."""
    if socket is None or not socket.is_linked or depth > 32:
        return None
    link = socket.links[0]
    if getattr(link, "is_muted", False):
        return None
    node = link.from_node
    if node.type == "REROUTE":
        return linked_node(node.inputs[0], depth + 1)
    return node


def backgrounds(node, ignored: list, depth: int = 0) -> list:
    """Background nodes a shader output reaches, through Mix and Add Shader nodes."""
    if node is None or depth > 16:
        return []
    if node.type == "BACKGROUND":
        return [node]
    if node.type in ("MIX_SHADER", "ADD_SHADER"):
        found = []
        for socket in node.inputs:
            if socket.type == "SHADER":
                found += backgrounds(linked_node(socket), ignored, depth + 1)
        ignored.append(f"{node.name}: the mix of backgrounds (one Background is used)")
        return found
    ignored.append(f"{node.name}: a {node.bl_label} node in front of the World Output")
    return []


def _mapping_rotation_z(mapping, ignored: list) -> float:
    rotation = mapping.inputs.get("Rotation")
    if rotation is None or rotation.is_linked:
        ignored.append(f"{mapping.name}: its rotation is driven by a link (rotation 0 is used)")
        return 0.0
    x, y, z = (float(v) for v in rotation.default_value)
    if abs(x) > 1e-9 or abs(y) > 1e-9:
        ignored.append(f"{mapping.name}: X and Y rotations (only Z is used)")
    scale = mapping.inputs.get("Scale")
    if (
        scale is not None
        and not scale.is_linked
        and any(abs(float(s) - 1.0) > 1e-9 for s in scale.default_value)
    ):
        ignored.append(f"{mapping.name}: its scale")
    return -z if mapping.vector_type == "TEXTURE" else z  # Texture mapping applies the inverse


def find(scene) -> Environment | None:
    """The environment the World's output shows (see the module docstring), or None."""
    tree = _tree(scene)
    if tree is None:
        return None
    output = next((n for n in tree.nodes if n.type == "OUTPUT_WORLD" and n.is_active_output), None)
    output = output or next((n for n in tree.nodes if n.type == "OUTPUT_WORLD"), None)
    if output is None:
        return None
    ignored: list = []
    for background in backgrounds(linked_node(output.inputs.get("Surface")), ignored):
        texture = linked_node(background.inputs.get("Color"))
        if texture is None or texture.type != "TEX_ENVIRONMENT":
            if texture is not None:
                ignored.append(f"{texture.name}: a {texture.bl_label} node (not an Environment Texture)")
            continue
        strength_socket = background.inputs["Strength"]
        strength = 1.0 if strength_socket.is_linked else float(strength_socket.default_value)
        mapping = linked_node(texture.inputs.get("Vector"))
        mapping_z = 0.0
        if mapping is not None and mapping.type != "MAPPING":
            ignored.append(f"{mapping.name}: a {mapping.bl_label} node in front of the texture")
            mapping = None
        if mapping is not None:
            mapping_z = _mapping_rotation_z(mapping, ignored)
        return Environment(
            texture.image,
            texture.name,
            mapping.name if mapping is not None else None,
            background.name,
            mapping_z,
            strength,
            ignored,
        )
    return None


def mapping_rotation(scene) -> float | None:
    """The Z rotation of the environment's Mapping node (Mapping-node sense), or None when there
    is no Mapping node whose rotation can be set (none, or its rotation is linked)."""
    env = find(scene)
    if env is None or env.mapping is None or _tree(scene).nodes[env.mapping].inputs["Rotation"].is_linked:
        return None
    return env.mapping_z


def set_mapping_rotation(scene, value: float) -> bool:
    """Turn the environment's Mapping node to ``value`` about Z; False when there is none."""
    env = find(scene)
    if env is None or env.mapping is None:
        return False
    mapping = _tree(scene).nodes[env.mapping]
    rotation = mapping.inputs["Rotation"]
    if rotation.is_linked:
        return False
    rotation.default_value[2] = -value if mapping.vector_type == "TEXTURE" else value
    return True


# ---------------------------------------------------------------------------------------------
# Images as arrays, cached


def _load(image) -> bool:
    try:
        image.pixels[0]  # accessing the pixels loads the buffer
    except (IndexError, RuntimeError):
        return False
    return image.has_data


def _pixels(image) -> np.ndarray:
    width, height = image.size[:]
    if width == 0 or height == 0 or image.channels == 0 or not image.has_data and not _load(image):
        raise ValueError(f"image {image.name!r} has no pixels (is its file {image.filepath!r} missing?)")
    flat = np.empty(width * height * image.channels, dtype=np.float32)
    image.pixels.foreach_get(flat)
    return flat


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
    return _to_array(image, _pixels(image), sanitize_pixels)


def _to_array(image, flat, sanitize_pixels=True):
    width, height = image.size[:]
    array = envmap.from_blender_pixels(flat, width, height, image.channels)
    if sanitize_pixels:
        array, _ = envmap.sanitize(array, name=f"image {image.name!r}")
    return array


class _LRU(collections.OrderedDict):
    def __init__(self, limit: int):
        super().__init__()
        self.limit = limit

    def get_or(self, key, make):
        if key in self:
            self.move_to_end(key)
            return self[key]
        value = make()
        self[key] = value
        while len(self) > self.limit:
            self.popitem(last=False)
        return value


_images = _LRU(MAX_IMAGES)  # key -> (H, W, 3) array
_projections = _LRU(MAX_PROJECTIONS)  # (key, basis, order) -> lighting
_checked: dict = {}  # image identity -> (time checked, pixel checksum)


def _identity(image) -> tuple:
    return ("image", image.name_full, image.filepath, tuple(image.size), image.source)


def _file_stamp(image):
    """``(modification time, size)`` of a clean image's file on disk, or None (packed, generated,
    painted, or no file)."""
    if image.is_dirty or image.packed_file is not None or image.source not in ("FILE", "SEQUENCE", "MOVIE"):
        return None
    try:
        stat = os.stat(bpy.path.abspath(image.filepath, library=image.library))
    except (OSError, ValueError):
        return None
    return (stat.st_mtime_ns, stat.st_size)


def image_array(image, *, recheck_after: float = 0.0) -> tuple[tuple, np.ndarray]:
    """``(key, (H, W, 3) array)`` of an image datablock, cached.

    A clean image from a file is keyed by the file's modification time and size (nothing is read
    when it is cached). A painted, packed or generated image is keyed by a checksum of its pixels,
    re-read at most every ``recheck_after`` seconds (the viewport passes 1 s so that a frame does
    not read every pixel; scripts get a fresh check), so a repainted image is read again.
    """
    identity = _identity(image)
    stamp = _file_stamp(image)
    if stamp is not None:
        key = identity + ("file",) + stamp
        return key, _images.get_or(key, lambda: image_to_array(image))
    now = time.monotonic()
    seen = _checked.get(identity)
    flat = None
    if seen is None or now - seen[0] >= recheck_after:
        flat = _pixels(image)
        seen = (now, zlib.adler32(memoryview(flat).cast("B")))
        _checked[identity] = seen
        if len(_checked) > 4 * MAX_IMAGES:
            _checked.pop(next(iter(_checked)))
    key = identity + ("pixels", seen[1])
    return key, _images.get_or(key, lambda: _to_array(image, flat if flat is not None else _pixels(image)))


def file_array(path: str) -> tuple[tuple, np.ndarray]:
    """``(key, array)`` of an EXR or HDR file, cached by path, size and modification time."""
    path = os.path.abspath(bpy.path.abspath(str(path)))
    try:
        stat = os.stat(path)
        key = ("file", path, stat.st_mtime_ns, stat.st_size)
    except OSError:
        key = ("file", path, None, None)
    return key, _images.get_or(key, lambda: envmap.load(path))


def clear(*_args) -> None:
    """Drop every cached image and projection (on file load and unregister)."""
    _images.clear()
    _projections.clear()
    _checked.clear()


def cache_sizes() -> tuple[int, int]:
    """``(images, projections)`` cached now (for tests and diagnostics)."""
    return len(_images), len(_projections)


@dataclasses.dataclass
class Source:
    """An environment to light with: its cache key, pixels, and the World's rotation and strength."""

    key: tuple
    image: np.ndarray  # (H, W, 3) float32 linear radiance, row 0 at the top
    mapping_z: float
    strength: float

    def projection(self, basis: str, order: int):
        """The environment on ``basis`` at ``order`` as the image holds it (cached)."""
        return _projections.get_or(
            (self.key, basis, int(order)), lambda: bases.get(basis).project(self.image, order)
        )

    def lighting(self, method, order: int, options: dict | None = None):
        """The environment as a transfer method relights with it at ``order`` and its options
        (:meth:`~prt_addon.methods.TransferMethod.project`, cached), times the Background's strength."""
        key = (self.key, *method.lighting_key(order, options))
        return _projections.get_or(key, lambda: method.project(self.image, order, options)).scaled(
            self.strength
        )


def source(scene, environment=None, *, recheck_after: float = 0.0) -> Source:
    """The World's environment (``environment`` None) or an EXR/HDR file, as a :class:`Source`.

    Raises
    ------
    ValueError
        When the World has no Environment Texture with an image (and no file is given).
    """
    if environment is not None:
        key, image = file_array(environment)
        return Source(key, image, 0.0, 1.0)
    env = find(scene)
    if env is None or env.image is None:
        raise ValueError("the World has no Environment Texture with an image; pass environment=PATH")
    key, image = image_array(env.image, recheck_after=recheck_after)
    return Source(key, image, env.mapping_z, env.strength)
