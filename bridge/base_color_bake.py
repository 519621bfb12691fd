"""Base Color the node walk cannot follow, baked by Cycles into an image.

The node walk (:mod:`bridge.base_color`) evaluates image textures and colour nodes; a procedural
texture (Noise, Voronoi, ...) or a node group on the way stops it. For those objects a bake first
asks Cycles for the Base Color itself: its Diffuse Color pass (``DIFFUSE`` with only ``COLOR``:
no lighting, one sample suffices) baked into an image in the object's render UV map
(:data:`SIZE` texels a side, margins of :data:`MARGIN`), packed into the .blend and kept on the
object (``Object.prt.base_color_image``) with the materials' signature it was made from. Where
the walk stops, the albedo is then read from that image (at corners, texels, per pixel),
instead of the viewport display colour; an edit of the materials makes it stale, and the next
bake makes it again.

Cycles needs an Image Texture node selected in each material to bake into: one is added for the
bake and removed after it, and every setting the bake changes (render engine, samples, bake
settings, selection) is put back. The Diffuse Color pass is the Base Color times (1 - Metallic)
times (1 - Transmission): both are set to 0 for the bake (their links lifted and put back), so a
metal's Base Color, its reflectance, is baked as it is. Main thread only.
"""

from __future__ import annotations

import hashlib

import bpy
import numpy as np

from ..prt_addon import texturing
from . import base_color

__all__ = ["SIZE", "MARGIN", "unsupported", "current", "ensure", "sample", "snapshot", "restore"]

SIZE = 1024
MARGIN = 4


def _signature(obj) -> str:
    from . import materials

    return hashlib.blake2b(repr(materials.signature(obj)).encode(), digest_size=10).hexdigest()


def unsupported(obj) -> list:
    """The materials of ``obj`` whose linked Base Color the node walk cannot follow and Cycles
    can (procedural textures, groups, attributes)."""
    from . import materials

    found = []
    mesh = obj.data
    for slot in obj.material_slots:
        material = slot.material
        node = materials.principled(material) if material is not None else None
        if node is None or not node.inputs["Base Color"].is_linked or material in found:
            continue
        try:
            base_color.evaluate(
                node.inputs["Base Color"], mesh, np.zeros(min(1, len(mesh.loops)), dtype=np.int64)
            )
        except base_color.Unsupported as exc:
            if exc.bakeable:  # a missing image or UV map keeps the viewport colour and its warning
                found.append(material)
    return found


def current(obj):
    """``(pixels (H, W, 4) float32 linear, uv map name)`` of the object's baked Base Color while
    its materials are as they were baked, or None."""
    image = getattr(obj.prt, "base_color_image", None)
    if image is None or obj.prt.base_color_signature != _signature(obj) or image.size[0] == 0:
        return None
    width, height = image.size
    pixels = np.empty(width * height * image.channels, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    return pixels.reshape(height, width, image.channels), obj.prt.base_color_uv


def sample(baked, mesh, loops, bary=None) -> np.ndarray:
    """The baked Base Color at corners ``loops`` of ``mesh`` (or, with ``bary``, at points inside
    triangles), ``(N, 3)`` float64, bilinear in its UV map."""
    pixels, uv_name = baked
    uv = base_color.uv_at(mesh, uv_name, loops, bary)
    return texturing.sample_image(pixels, uv, interpolation="Linear", extension="EXTEND")[:, :3].astype(
        np.float64
    )


def snapshot(names) -> dict:
    """Each named object's baked-Base-Color settings, for :func:`restore`."""
    return {
        name: (obj.prt.base_color_image, obj.prt.base_color_signature, obj.prt.base_color_uv)
        for name in names
        if (obj := bpy.data.objects.get(name)) is not None
    }


def restore(states: dict, made: list) -> None:
    """Put the settings of :func:`snapshot` back and remove the images :func:`ensure` made."""
    for name, state in states.items():
        obj = bpy.data.objects.get(name)
        if obj is not None:
            obj.prt.base_color_image, obj.prt.base_color_signature, obj.prt.base_color_uv = state
    for image in made:
        if image.name in bpy.data.images and image.users == 0:
            bpy.data.images.remove(image)
    made.clear()


def ensure(obj, made: list) -> str | None:
    """Bake ``obj``'s Base Color with Cycles where the walk cannot follow it and the baked image
    is missing or stale (appending a new image to ``made``); returns a note for the report, or
    None when nothing was needed."""
    materials_ = unsupported(obj)
    if not materials_:
        return None
    if current(obj) is not None:
        return None
    layer = base_color.render_uv_layer(obj.data)
    names = ", ".join(repr(m.name) for m in materials_)
    if layer is None:
        return f"object {obj.name!r}: Base Color of {names} is procedural and the object has no UV map to bake it into"
    image = bpy.data.images.new(f"PRT Base Color {obj.name}", SIZE, SIZE, alpha=False, float_buffer=True)
    made.append(image)
    _cycles_bake(obj, image)
    image.file_format = "OPEN_EXR"
    image.pack()
    obj.prt.base_color_image = image
    obj.prt.base_color_signature = _signature(obj)
    obj.prt.base_color_uv = layer.name
    return f"object {obj.name!r}: Base Color of {names} baked by Cycles into {image.name!r} (the walk stops at a procedural node)"


#: The Principled inputs that scale the Diffuse Color pass, zeroed for the bake.
_WEIGHTS = ("Metallic", "Transmission Weight", "Transmission")


def _lift_weights(material) -> list:
    """Set each Principled BSDF's Metallic and Transmission to 0 (unlinking them), returning
    ``(material, node name, (input, value), linked source socket or None)`` to put back."""
    lifted = []
    for node in material.node_tree.nodes:
        if node.bl_idname != "ShaderNodeBsdfPrincipled":
            continue
        for name in _WEIGHTS:
            socket = node.inputs.get(name)
            if socket is None:
                continue
            source = socket.links[0].from_socket if socket.is_linked else None
            lifted.append((material, node.name, (name, socket.default_value), source))
            for link in list(socket.links):
                material.node_tree.links.remove(link)
            socket.default_value = 0.0
    return lifted


def _cycles_bake(obj, image) -> None:
    scene = bpy.context.scene
    view_layer = bpy.context.view_layer
    render, bake = scene.render, scene.render.bake
    saved = {
        "engine": render.engine,
        "samples": scene.cycles.samples,
        "target": bake.target,
        "margin": bake.margin,
        "use_clear": bake.use_clear,
        "selected_to_active": bake.use_selected_to_active,
        "selection": [o for o in view_layer.objects if o.select_get()],
        "active": view_layer.objects.active,
    }
    added, lifted = [], []
    try:
        for slot in obj.material_slots:
            material = slot.material
            if material is None or material.node_tree is None or any(m is material for m, _n, _a in added):
                continue
            nodes = material.node_tree.nodes
            node = nodes.new("ShaderNodeTexImage")
            node.image = image
            added.append((material, node, nodes.active))
            nodes.active = node
            lifted += _lift_weights(material)
        render.engine = "CYCLES"
        scene.cycles.samples = 1
        bake.target = "IMAGE_TEXTURES"
        bake.margin = MARGIN
        bake.use_clear = True
        bake.use_selected_to_active = False
        for other in saved["selection"]:
            other.select_set(False)
        obj.select_set(True)
        view_layer.objects.active = obj
        layer = base_color.render_uv_layer(obj.data)
        try:
            result = bpy.ops.object.bake(
                type="DIFFUSE", pass_filter={"COLOR"}, target="IMAGE_TEXTURES", uv_layer=layer.name
            )
        except RuntimeError as exc:
            raise ValueError(
                f"object {obj.name!r}: Cycles could not bake its procedural Base Color: {exc}"
            ) from None
        if result != {"FINISHED"}:
            raise ValueError(
                f"object {obj.name!r}: Cycles could not bake its procedural Base Color ({result})"
            )
    finally:
        for material, name, value, source in reversed(lifted):
            socket = material.node_tree.nodes[name].inputs[value[0]]
            socket.default_value = value[1]
            if source is not None:
                material.node_tree.links.new(source, socket)
        for material, node, active in added:
            material.node_tree.nodes.remove(node)
            if active is not None:
                material.node_tree.nodes.active = active
        render.engine = saved["engine"]
        scene.cycles.samples = saved["samples"]
        bake.target, bake.margin = saved["target"], saved["margin"]
        bake.use_clear, bake.use_selected_to_active = saved["use_clear"], saved["selected_to_active"]
        obj.select_set(False)
        for other in saved["selection"]:
            other.select_set(True)
        view_layer.objects.active = saved["active"]
