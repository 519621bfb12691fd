"""Setting up the World for an HDRI: Environment Texture, Mapping and Texture Coordinate nodes.

:func:`load_hdri` makes the World show an image file the way :func:`.world.find` follows it
(World Output <- Background <- Environment Texture <- Mapping <- Texture Coordinate), so the
rotation slider turns what Cycles and EEVEE render too. It reuses every node of that chain that
is already there and creates only what is missing, also a World for a scene without one. The
image is loaded first: a file Blender cannot read leaves the scene as it was.
"""

from __future__ import annotations

import os

import bpy

from . import world

__all__ = ["HDRI_EXTENSIONS", "load_hdri"]

#: File types the Environment Texture reads as high dynamic range.
HDRI_EXTENSIONS = (".exr", ".hdr")


def _load_image(path: str):
    absolute = bpy.path.abspath(path)
    if os.path.splitext(absolute)[1].lower() not in HDRI_EXTENSIONS:
        raise ValueError(f"{path!r} is not an EXR or HDR file")
    if not os.path.isfile(absolute):
        raise ValueError(f"no HDRI file at {path!r}")
    existing = {image.as_pointer() for image in bpy.data.images}
    try:
        image = bpy.data.images.load(absolute, check_existing=True)
    except RuntimeError as exc:
        raise ValueError(f"Blender cannot read {path!r}: {exc}") from exc
    if image.size[0] == 0 or image.size[1] == 0:
        if image.as_pointer() not in existing:
            bpy.data.images.remove(image)  # leave the file as it was
        raise ValueError(f"{path!r} holds no pixels Blender can read")
    return image


def _node(tree, kind: str, location):
    node = tree.nodes.new(kind)
    node.location = location
    return node


def _world_output(tree):
    outputs = [n for n in tree.nodes if n.type == "OUTPUT_WORLD"]
    active = next((n for n in outputs if n.is_active_output), None)
    return active or (outputs[0] if outputs else _node(tree, "ShaderNodeOutputWorld", (300, 300)))


def _background(tree, output, notes: list):
    """The Background the World Output shows; one is made (and linked) when it shows none."""
    surface = output.inputs["Surface"]
    linked = world.linked_node(surface)
    if linked is not None and linked.type == "BACKGROUND":
        return linked
    if linked is not None:
        found = world.backgrounds(linked, [])
        if found:
            notes.append(f"{linked.name}: a mix of backgrounds; the HDRI goes into {found[0].name}")
            return found[0]
        notes.append(f"{linked.name}: no longer shown (the World Output shows the HDRI)")
    background = _node(tree, "ShaderNodeBackground", (output.location.x - 200, output.location.y))
    tree.links.new(background.outputs["Background"], surface)
    return background


def load_hdri(scene, path: str) -> dict:
    """Light ``scene`` with the HDRI at ``path`` through its World's nodes.

    Returns
    -------
    dict
        ``image`` (the image's name), ``created`` (node types that were added), ``notes``
        (what was replaced or could not be followed, for the report).

    Raises
    ------
    ValueError
        Naming the file when it is not an EXR or HDR file, is missing or unreadable; nothing
        is changed then.
    """
    image = _load_image(path)
    created, notes = [], []
    if scene.world is None:
        scene.world = bpy.data.worlds.new("World")
        created.append("World")
    world_data = scene.world
    if bpy.app.version < (5, 0, 0) and not world_data.use_nodes:
        world_data.use_nodes = True
    tree = world_data.node_tree
    before = {n.name for n in tree.nodes}
    output = _world_output(tree)
    background = _background(tree, output, notes)
    texture = world.linked_node(background.inputs["Color"])
    if texture is None or texture.type != "TEX_ENVIRONMENT":
        if texture is not None:
            notes.append(f"{texture.name}: a {texture.bl_label} node, replaced by an Environment Texture")
        x, y = background.location
        texture = _node(tree, "ShaderNodeTexEnvironment", (x - 320, y))
        tree.links.new(texture.outputs["Color"], background.inputs["Color"])
    texture.image = image
    mapping = world.linked_node(texture.inputs["Vector"])
    if mapping is not None and mapping.type != "MAPPING":
        notes.append(f"{mapping.name}: a {mapping.bl_label} node in front of the texture (kept; no rotation)")
    elif mapping is None:
        x, y = texture.location
        mapping = _node(tree, "ShaderNodeMapping", (x - 200, y))
        coordinates = _node(tree, "ShaderNodeTexCoord", (x - 400, y))
        tree.links.new(coordinates.outputs["Generated"], mapping.inputs["Vector"])
        tree.links.new(mapping.outputs["Vector"], texture.inputs["Vector"])
    created += sorted(n.bl_idname for n in tree.nodes if n.name not in before)
    return {"image": image.name, "created": created, "notes": notes}
