"""Deterministic test and reference scenes (dev tool, not shipped)."""

from __future__ import annotations

import math


def principled(bpy, name: str, color) -> object:
    material = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):  # nodes are always on from Blender 5.0
        material.use_nodes = True
    bsdf = material.node_tree.nodes.get("Principled BSDF")
    bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    bsdf.inputs["Roughness"].default_value = 1.0
    material.diffuse_color = (*color, 1.0)
    return material


#: The glossy references' materials (tools/cycles_references.py --glossy, benchmarks/glossy_cycles.py):
#: Principled inputs by name, the rest at the node's defaults.
GLOSSY_MATERIALS = {
    "dielectric": {"Base Color": (0.5, 0.5, 0.5), "Metallic": 0.0, "IOR": 1.5},
    "gold": {"Base Color": (1.0, 0.766, 0.336), "Metallic": 1.0},
}


def principled_with(bpy, name: str, inputs: dict) -> object:
    """A Principled BSDF material (:func:`principled`) with these inputs set (Base Color as RGB)."""
    material = principled(bpy, name, tuple(inputs["Base Color"])[:3])
    bsdf = material.node_tree.nodes["Principled BSDF"]
    for key, value in inputs.items():
        bsdf.inputs[key].default_value = (*tuple(value)[:3], 1.0) if key == "Base Color" else value
    return material


def checker(bpy, name: str, size: int, square: int, values=(0.8, 0.1), tint=(1.0, 1.0, 1.0)):
    """A float image of ``size`` texels a side in squares of ``square`` texels, alternating
    ``values`` (times ``tint``); returns it and its ``(size, size, 4)`` float32 texels (row 0
    at ``v = 0``, as Blender stores them)."""
    import numpy as np

    image = bpy.data.images.new(name, size, size, float_buffer=True)
    y, x = np.mgrid[0:size, 0:size]
    pattern = np.where((x // square + y // square) % 2 == 0, *values)
    rgba = np.ones((size, size, 4), dtype=np.float32)
    rgba[..., :3] = pattern[..., None] * np.asarray(tint)
    image.pixels.foreach_set(rgba.ravel())
    return image, rgba


def link_image(material, image, socket: str, interpolation: str = "Closest"):
    """An Image Texture of ``image`` feeding the Principled BSDF's input ``socket``."""
    tree = material.node_tree
    tex = tree.nodes.new("ShaderNodeTexImage")
    tex.image = image
    tex.interpolation = interpolation
    tree.links.new(tex.outputs["Color"], tree.nodes["Principled BSDF"].inputs[socket])
    return tex


def assign(obj, material) -> None:
    """Make ``material`` the object's only material."""
    obj.data.materials.clear()
    obj.data.materials.append(material)


def suzanne_on_plane(bpy, *, albedo=(0.8, 0.8, 0.8), subdivisions: int = 2):
    """Suzanne (subdivision applied, 7,958 vertices at level 2) on a subdivided ground plane.

    Returns the names ``(suzanne, plane)``. Both get a Principled BSDF of ``albedo``.
    """
    bpy.ops.mesh.primitive_plane_add(size=8.0, location=(0.0, 0.0, 0.0))
    plane = bpy.context.object
    plane.name = "Ground"
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.subdivide(number_cuts=15)
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.mesh.primitive_monkey_add(
        location=(0.0, 0.0, 0.72), rotation=(math.radians(-20), 0.0, math.radians(25))
    )
    monkey = bpy.context.object
    monkey.name = "Suzanne"
    if subdivisions:
        modifier = monkey.modifiers.new("Subdivision", "SUBSURF")
        modifier.levels = subdivisions
        modifier.render_levels = subdivisions
        bpy.ops.object.modifier_apply(modifier=modifier.name)
    bpy.ops.object.shade_smooth()
    material = principled(bpy, "Grey", albedo)
    plane.data.materials.append(material)
    monkey.data.materials.append(material)
    return monkey.name, plane.name


def environment_world(bpy, hdri_path: str, *, rotation_z: float = 0.0, strength: float = 1.0):
    """A World with Texture Coordinate > Mapping (Z rotation) > Environment Texture > Background."""
    world = bpy.data.worlds.new("PRT environment")
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    texcoord = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = (0.0, 0.0, rotation_z)
    texture = nodes.new("ShaderNodeTexEnvironment")
    texture.image = bpy.data.images.load(hdri_path, check_existing=True)
    background = nodes["Background"]
    background.inputs["Strength"].default_value = strength
    links.new(texcoord.outputs["Generated"], mapping.inputs["Vector"])
    links.new(mapping.outputs["Vector"], texture.inputs["Vector"])
    links.new(texture.outputs["Color"], background.inputs["Color"])
    bpy.context.scene.world = world
    return world


def cycles_vertex_bake(
    bpy,
    object_name: str,
    passes: set[str],
    samples: int,
    *,
    bake_type: str = "DIFFUSE",
    domain: str = "POINT",
):
    """Cycles bake (DIFFUSE with ``passes`` by default; COMBINED with every pass when ``passes``
    is empty) of one object to a FLOAT_COLOR attribute of ``domain`` ('POINT': each vertex the
    mean of its corners, as Blender stores it; 'CORNER': each corner shaded at its own UV and
    material); (V, 3) or (corners, 3) float32."""
    import numpy as np

    scene = bpy.context.scene
    obj = bpy.data.objects[object_name]
    mesh = obj.data
    attribute = mesh.color_attributes.new("cycles_bake", "FLOAT_COLOR", domain)
    mesh.color_attributes.active_color = attribute
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    scene.render.bake.target = "VERTEX_COLORS"
    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
    if passes:
        result = bpy.ops.object.bake(type=bake_type, pass_filter=set(passes), target="VERTEX_COLORS")
    else:
        result = bpy.ops.object.bake(type=bake_type, target="VERTEX_COLORS")
    if result != {"FINISHED"}:
        raise RuntimeError(f"Cycles bake failed: {result}")
    colors = np.empty((len(mesh.vertices) if domain == "POINT" else len(mesh.loops)) * 4, dtype=np.float32)
    mesh.color_attributes["cycles_bake"].data.foreach_get("color", colors)
    mesh.color_attributes.remove(mesh.color_attributes["cycles_bake"])
    return colors.reshape(-1, 4)[:, :3].copy()


def sun_world(
    bpy,
    *,
    elevation: float = 50.0,
    azimuth: float = 30.0,
    sun: float = 3e4,
    sky: float = 0.3,
    width: int = 256,
    name: str = "PRT sun",
):
    """A World lit by an equirectangular image made here: a sky of radiance ``sky`` and a sun of
    ``sun`` (a disc of about 2 degrees at ``elevation`` and ``azimuth`` degrees), through a Mapping
    node as :func:`environment_world` (the image packed, so a saved file keeps it)."""
    import numpy as np

    height = width // 2
    v = (np.arange(height) + 0.5) / height  # Blender's rows, bottom-up
    u = (np.arange(width) + 0.5) / width
    theta = (v - 0.5) * math.pi  # elevation of each row
    phi = (0.5 - u) * 2.0 * math.pi  # u = 0.5 - atan2(y, x) / 2 pi
    el, az = math.radians(elevation), math.radians(azimuth)
    d = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    x = np.cos(theta)[:, None] * np.cos(phi)[None, :]
    y = np.cos(theta)[:, None] * np.sin(phi)[None, :]
    z = np.broadcast_to(np.sin(theta)[:, None], x.shape)
    cosine = x * d[0] + y * d[1] + z * d[2]
    radiance = np.where(cosine > math.cos(math.radians(1.0 + 180.0 / width)), sun, sky)
    pixels = np.ones((height, width, 4), dtype=np.float32)
    pixels[..., :3] = radiance[..., None]
    image = bpy.data.images.new(name, width, height, float_buffer=True)
    image.pixels.foreach_set(pixels.ravel())
    image.file_format = "OPEN_EXR"  # packed as float: a saved file keeps the sun
    image.pack()
    world = bpy.data.worlds.new(name)
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    texcoord = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")
    texture = nodes.new("ShaderNodeTexEnvironment")
    texture.image = image
    links.new(texcoord.outputs["Generated"], mapping.inputs["Vector"])
    links.new(mapping.outputs["Vector"], texture.inputs["Vector"])
    links.new(texture.outputs["Color"], nodes["Background"].inputs["Color"])
    bpy.context.scene.world = world
    return world
