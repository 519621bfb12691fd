"""Materials and meshes as artists make them, against Cycles: textured Base Color, several
materials a mesh, flat shading, deformed objects.

The albedo at each corner (``bridge.materials.corner_albedo``: the material's nodes evaluated at
the corner's UV) against Cycles' Diffuse Color bake of the same corners; a textured Suzanne's
relit radiance against Cycles' shadowed Diffuse bake; material borders drawn without averaging;
a flat-shaded cube baked at its corner normals against Cycles per corner; a shape key drawn at
the deformed positions; the viewport's cache dropped when they change."""

import importlib
import math
import warnings

import bpy
import numpy as np
import pytest
import scenes
from helpers import bundled_hdris

# Named tolerances. Corner albedo: the largest difference from Cycles' Diffuse Color bake of the
# same corners (Cycles samples the texture in float32 and its colour ramp from a 256-entry
# table; a byte image's step is 1/255).
CORNER_ALBEDO_ATOL = 0.01
# A textured Suzanne, shadowed, 1024 rays, against Cycles' Diffuse Direct x Color bake at 256
# samples: measured 5.1% (the untextured Suzanne: 3.2%, tests/blender/test_bake_cycles.py; the
# dark checker squares make Cycles' noise weigh more), about 15% above.
TEXTURED_SHADOWED_RMSE = 0.06


def _image(name="pattern", width=64, height=32):
    """A byte sRGB image with smooth bands and a hard checker (so interpolation and seams
    matter), packed so that Cycles reads the same pixels."""
    image = bpy.data.images.new(name, width, height, alpha=True)
    y, x = np.mgrid[0:height, 0:width]
    rgba = np.ones((height, width, 4), dtype=np.float32)
    rgba[..., 0] = 0.5 + 0.5 * np.sin(2 * np.pi * 3 * x / width)
    rgba[..., 1] = ((x // 8 + y // 8) % 2) * 0.8 + 0.1
    rgba[..., 2] = y / (height - 1)
    image.pixels.foreach_set(rgba.ravel())
    image.pack()
    image.colorspace_settings.name = "sRGB"
    return image


def _image_material(name: str, image):
    """A new material whose Principled BSDF has an Image Texture of ``image`` beside it:
    ``(material, nodes, links, bsdf, texture)``."""
    material = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    nodes, links = material.node_tree.nodes, material.node_tree.links
    bsdf = nodes["Principled BSDF"]
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = image
    return material, nodes, links, bsdf, tex


def _textured_material(kind: str, image):
    material, nodes, links, bsdf, tex = _image_material(f"textured {kind}", image)
    colour = tex.outputs["Color"]
    if kind == "hue_mix":
        hue = nodes.new("ShaderNodeHueSaturation")
        hue.inputs["Hue"].default_value = 0.62
        hue.inputs["Saturation"].default_value = 1.3
        hue.inputs["Value"].default_value = 0.9
        links.new(colour, hue.inputs["Color"])
        mix = nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.blend_type = "MULTIPLY"
        mix.inputs["Factor"].default_value = 0.7
        links.new(hue.outputs["Color"], mix.inputs[6])  # A (colour)
        mix.inputs[7].default_value = (0.9, 0.6, 0.3, 1.0)  # B (colour)
        colour = mix.outputs[2]  # Result (colour)
    elif kind == "ramp":
        ramp = nodes.new("ShaderNodeValToRGB")
        ramp.color_ramp.elements[0].color = (0.05, 0.1, 0.6, 1.0)
        ramp.color_ramp.elements[1].color = (0.9, 0.8, 0.1, 1.0)
        middle = ramp.color_ramp.elements.new(0.45)
        middle.color = (0.8, 0.1, 0.1, 1.0)
        links.new(colour, ramp.inputs["Fac"])  # a colour read as a factor: its luminance
        colour = ramp.outputs["Color"]
    elif kind == "mapping":
        tex.interpolation = "Closest"
        coords = nodes.new("ShaderNodeTexCoord")
        mapping = nodes.new("ShaderNodeMapping")
        mapping.inputs["Scale"].default_value = (2.0, 1.5, 1.0)
        mapping.inputs["Rotation"].default_value = (0.0, 0.0, math.radians(20.0))
        mapping.inputs["Location"].default_value = (0.1, 0.2, 0.0)
        links.new(coords.outputs["UV"], mapping.inputs["Vector"])
        links.new(mapping.outputs["Vector"], tex.inputs["Vector"])
    links.new(colour, bsdf.inputs["Base Color"])
    return material


@pytest.fixture
def materials(addon):
    return importlib.import_module(addon.__name__ + ".bridge.materials")


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["image", "hue_mix", "ramp", "mapping"])
def test_corner_albedo_matches_cycles_diffuse_color(empty_scene, materials, kind):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=24, ring_count=12)
    sphere = bpy.context.object
    material = _textured_material(kind, _image())
    # No specular layer: Cycles' Diffuse Color is then the Base Color itself (with the layer it
    # is scaled by the share the layer leaves, about 0.96 at IOR 1.5).
    material.node_tree.nodes["Principled BSDF"].inputs["Specular IOR Level"].default_value = 0.0
    sphere.data.materials.append(material)
    ours = materials.corner_albedo(sphere, sphere.data)
    cycles = scenes.cycles_vertex_bake(bpy, sphere.name, {"COLOR"}, 1, domain="CORNER")
    per_corner = np.abs(ours - cycles).max(axis=1)
    spread = float(np.ptp(cycles, axis=0).max())
    off = float((per_corner > CORNER_ALBEDO_ATOL).mean())
    print(
        f"{kind}: corner albedo against Cycles' Diffuse Color, largest difference {per_corner.max():.4f},"
        f" {100 * off:.2f}% of {len(per_corner)} corners beyond {CORNER_ALBEDO_ATOL} (spread {spread:.2f})"
    )
    assert spread > 0.3  # the texture does vary over the sphere
    # Closest interpolation: a corner exactly on a texel edge may round to the neighbour texel in
    # Cycles' float32 (1 corner of 1,104 here); Linear has no such edge.
    assert off <= (0.01 if kind == "mapping" else 0.0)


def test_unsupported_nodes_fall_back_with_a_warning(empty_scene, materials):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=8, ring_count=4)
    sphere = bpy.context.object
    material = _textured_material("image", _image())
    nodes, links = material.node_tree.nodes, material.node_tree.links
    noise = nodes.new("ShaderNodeTexNoise")
    links.new(noise.outputs["Color"], nodes["Principled BSDF"].inputs["Base Color"])
    material.diffuse_color = (0.2, 0.3, 0.4, 1.0)
    sphere.data.materials.append(material)
    found = []
    albedo = materials.corner_albedo(sphere, sphere.data, found)
    np.testing.assert_allclose(albedo, np.tile([0.2, 0.3, 0.4], (len(albedo), 1)), atol=1e-6)
    assert any("Noise Texture" in w and "viewport display colour" in w and material.name in w for w in found)


def test_a_mesh_without_uvs_says_so(empty_scene, materials):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=8, ring_count=4)
    sphere = bpy.context.object
    sphere.data.uv_layers.remove(sphere.data.uv_layers[0])
    sphere.data.materials.append(_textured_material("image", _image()))
    found = []
    materials.corner_albedo(sphere, sphere.data, found)
    assert any("no UV map" in w for w in found)


@pytest.mark.slow
def test_a_textured_suzanne_relights_as_cycles_shades_it(api, empty_scene):
    monkey = bpy.data.objects[scenes.suzanne_on_plane(bpy, subdivisions=1)[0]]
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    material = _textured_material("hue_mix", _image())
    monkey.data.materials.clear()
    monkey.data.materials.append(material)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        report = api.bake([monkey], method="SHADOWED", lmax=8, samples=1024, adaptive=False)
    assert not any("textured" in w for w in report["warnings"])
    ours = api.relight(monkey).astype(np.float64)
    cycles = scenes.cycles_vertex_bake(bpy, monkey.name, {"DIRECT", "COLOR"}, 256).astype(np.float64)
    # What the fallback (the viewport display colour) gave before: the same light, grey albedo.
    albedo = api.read_bake(monkey)["albedo"]
    grey = ours / np.maximum(albedo, 1e-6) * np.array(material.diffuse_color[:3])

    def rmse(a):
        return float(np.sqrt(((a - cycles) ** 2).sum() / (cycles**2).sum()))

    print(
        f"textured Suzanne against Cycles: {100 * rmse(ours):.2f}% (display colour: {100 * rmse(grey):.2f}%)"
    )
    assert rmse(ours) < TEXTURED_SHADOWED_RMSE
    assert rmse(grey) > 3 * TEXTURED_SHADOWED_RMSE  # the texture matters in this scene


def _two_material_grid():
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=2, y_subdivisions=2, size=2.0)  # 2 x 2 faces
    grid = bpy.context.object
    for name, colour in (("red", (0.8, 0.0, 0.0, 1.0)), ("green", (0.0, 0.8, 0.0, 1.0))):
        material = bpy.data.materials.new(name)
        if bpy.app.version < (5, 0, 0):
            material.use_nodes = True
        material.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = colour
        grid.data.materials.append(material)
    centres = np.empty(len(grid.data.polygons) * 3)
    grid.data.polygons.foreach_get("center", centres)
    right = (centres.reshape(-1, 3)[:, 0] > 0).astype(np.int64)
    grid.data.polygons.foreach_set("material_index", right)
    grid.data.update()
    return grid


def test_material_borders_keep_each_sides_colour(empty_scene, materials):
    grid = _two_material_grid()
    grid.data.calc_loop_triangles()
    site_vertex, site_albedo, site_triangles, per_vertex, _ = materials.draw_sites(grid, grid.data)
    assert len(site_vertex) == len(grid.data.vertices) + 3  # the three border vertices, twice
    corners = materials.corner_albedo(grid, grid.data)
    loops = np.empty(len(grid.data.loop_triangles) * 3, dtype=np.int64)
    grid.data.loop_triangles.foreach_get("loops", loops)
    verts = np.empty_like(loops)
    grid.data.loop_triangles.foreach_get("vertices", verts)
    np.testing.assert_array_equal(site_vertex[site_triangles.ravel()], verts)
    np.testing.assert_allclose(site_albedo[site_triangles.ravel()], corners[loops], atol=1e-6)
    border = np.unique(site_vertex[len(grid.data.vertices) :])
    np.testing.assert_allclose(per_vertex[border], [[0.4, 0.4, 0.0]] * 3, atol=1e-6)  # the mean, for exports


@pytest.mark.gpu
def test_the_render_draws_material_borders_without_blending(api, empty_scene, gpu_backend):
    grid = _two_material_grid()
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    bpy.ops.object.camera_add(location=(0.0, 0.0, 4.0), rotation=(0.0, 0.0, 0.0))
    bpy.context.scene.camera = bpy.context.object
    api.bake([grid], method="UNSHADOWED", lmax=2)
    image = api.render(width=64, height=64, background="NONE")
    row = image[32]
    # x = -0.2 and +0.2 (the border is at 0; averaged colours would be a third yellow there)
    left, right = row[27], row[36]
    assert left[0] > 0.05 and left[1] < 0.02 * left[0], left
    assert right[1] > 0.05 and right[0] < 0.02 * right[1], right


def _raised_suzanne():
    """Suzanne on the ground under forest.exr with a shape key "Raised" (0.3 up, value 0), and her
    basis positions."""
    monkey = bpy.data.objects[scenes.suzanne_on_plane(bpy, subdivisions=0)[0]]
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    monkey.shape_key_add(name="Basis")
    raised = monkey.shape_key_add(name="Raised")
    co = np.empty(len(monkey.data.vertices) * 3)
    monkey.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    raised.data.foreach_set("co", (co + [0.0, 0.0, 0.3]).ravel())
    raised.value = 0.0
    return monkey, raised, co


def test_a_shape_key_is_drawn_where_it_deforms_the_mesh(api, empty_scene):
    drawing = importlib.import_module(api.__name__.rsplit(".", 1)[0] + ".bridge.drawing")
    monkey, raised, co = _raised_suzanne()
    raised.value = 1.0
    bpy.context.view_layer.update()
    api.bake([monkey], method="SHADOWED", lmax=4, samples=64, adaptive=False)
    assert api.bake_status(monkey)[0] == "BAKED"
    data = drawing.draw_data(monkey)
    np.testing.assert_allclose(data.positions, co + [0.0, 0.0, 0.3], atol=1e-5)  # deformed, as baked
    raised.value = 0.0
    bpy.context.view_layer.update()
    assert api.bake_status(monkey)[0] == "STALE"  # another shape: its own shadows changed
    np.testing.assert_allclose(drawing.draw_data(monkey).positions, co, atol=1e-5)


def test_the_viewport_forgets_what_deformation_or_materials_change(api, empty_scene):
    viewport = importlib.import_module(api.__name__.rsplit(".", 1)[0] + ".gpu_shaders.viewport")
    monkey, raised, _ = _raised_suzanne()
    bpy.context.view_layer.update()
    viewport._meshes.update({monkey.name: ("key", None), "Ground": ("key", None)})
    bpy.context.scene.prt.env_rotation = 0.7  # turning the HDRI rebuilds nothing
    bpy.context.view_layer.update()
    assert viewport.cached_objects() == ["Ground", monkey.name]
    raised.value = 0.5  # the shape key's geometry update: only that object is rebuilt
    bpy.context.view_layer.update()
    assert sorted(viewport.cached_objects()) == ["Ground"]
    viewport._meshes[monkey.name] = ("key", None)
    monkey.active_material.diffuse_color = (0.1, 0.2, 0.3, 1.0)  # colours drawn: everything rebuilt
    bpy.context.view_layer.update()
    assert viewport.cached_objects() == []


# A flat-shaded cube (the default cube: every corner its face's normal), shadowed, 1024 rays,
# per corner against Cycles' Diffuse Direct x Color corner bake at 256 samples: measured 4.6%
# (the top and the sides about 2%; most of it is the bottom face 5 cm above the ground).
FLAT_CUBE_RMSE = 0.055


@pytest.mark.slow
def test_a_flat_shaded_cube_is_baked_at_its_corner_normals(api, empty_scene):
    bpy.ops.mesh.primitive_plane_add(size=6.0)
    # lifted a little: a face lying exactly in the ground is a contact case of its own
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.0, 0.0, 0.55), rotation=(0.0, 0.0, 0.4))
    cube = bpy.context.object
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        api.bake([cube], method="SHADOWED", lmax=8, samples=1024, adaptive=False)
    assert api.bake_status(cube)[0] == "BAKED"
    holder = cube.prt.transfer_mesh
    assert holder is not None and len(holder.vertices) == 24  # 8 corners x 3 face normals
    assert len(cube.data.vertices) == 8  # the artist's mesh is not touched
    site = np.empty(len(holder.loops), dtype=np.int64)
    holder.loops.foreach_get("vertex_index", site)
    ours = api.relight(cube).astype(np.float64)[site]
    cycles = scenes.cycles_vertex_bake(bpy, cube.name, {"DIRECT", "COLOR"}, 256, domain="CORNER")
    error = float(np.sqrt(((ours - cycles) ** 2).sum() / (cycles**2).sum()))
    print(f"flat-shaded cube per corner against Cycles: {100 * error:.2f}%")
    assert error < FLAT_CUBE_RMSE
    # the export writes each corner its face's colour
    name = api.export_colors(cube, kind="FLOAT")
    attribute = cube.data.color_attributes[name]
    assert attribute.domain == "CORNER"
    colours = np.empty(len(cube.data.loops) * 4, dtype=np.float32)
    attribute.data.foreach_get("color", colours)
    np.testing.assert_allclose(colours.reshape(-1, 4)[:, :3], ours, rtol=1e-5, atol=1e-6)


def _unshadowed(api, objects):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        api.bake(objects, method="UNSHADOWED", lmax=2)


def test_a_node_edit_relights_with_the_new_colour(api, empty_scene):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=8, ring_count=4)
    sphere = bpy.context.object
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    material = _textured_material("image", _image())
    nodes, links = material.node_tree.nodes, material.node_tree.links
    rgb = nodes.new("ShaderNodeRGB")
    rgb.outputs[0].default_value = (0.8, 0.1, 0.1, 1.0)
    links.new(rgb.outputs[0], nodes["Principled BSDF"].inputs["Base Color"])
    sphere.data.materials.append(material)
    _unshadowed(api, [sphere])
    red = api.relight(sphere)
    rgb.outputs[0].default_value = (0.1, 0.1, 0.8, 1.0)  # no depsgraph update in between
    blue = api.relight(sphere)
    np.testing.assert_allclose(blue, red * [0.1 / 0.8, 1.0, 0.8 / 0.1], rtol=1e-4)  # the new colour


def test_split_bakes_with_loose_vertices_stay_baked_and_a_new_split_is_stale(api, empty_scene):
    bpy.ops.mesh.primitive_cube_add(size=1.0)
    cube = bpy.context.object
    cube.data.vertices.add(5)  # loose vertices: no corner, so no site
    cube.data.update()
    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6, location=(3.0, 0.0, 0.0))
    sphere = bpy.context.object
    bpy.ops.object.shade_smooth()
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    _unshadowed(api, [cube, sphere])
    assert api.read_bake(cube)["storage"] == "COMPANION" and api.read_bake(sphere)["storage"] == "MESH"
    assert api.bake_status(cube)[0] == "BAKED"
    assert api.bake_status(sphere)[0] == "BAKED"
    bpy.context.view_layer.objects.active = sphere
    bpy.ops.object.select_all(action="DESELECT")
    sphere.select_set(True)
    bpy.ops.object.shade_flat()  # the same vertices and vertex normals, other corner normals
    assert api.bake_status(sphere)[0] == "STALE"


def test_a_flat_shaded_mesh_is_drawn_where_its_shape_key_moves_it(api, empty_scene):
    drawing = importlib.import_module(api.__name__.rsplit(".", 1)[0] + ".bridge.drawing")
    bpy.ops.mesh.primitive_cube_add(size=1.0)
    cube = bpy.context.object
    cube.shape_key_add(name="Basis")
    key = cube.shape_key_add(name="Up")
    co = np.empty(len(cube.data.vertices) * 3)
    cube.data.vertices.foreach_get("co", co)
    key.data.foreach_set("co", (co.reshape(-1, 3) + [0.0, 0.0, 0.5]).ravel())
    key.value = 0.0
    bpy.context.view_layer.update()
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    _unshadowed(api, [cube])
    before = drawing.draw_data(cube).positions.copy()
    key.value = 1.0
    bpy.context.view_layer.update()
    after = drawing.draw_data(cube).positions
    assert len(after) == 24  # the split sites
    np.testing.assert_allclose(after, before + [0.0, 0.0, 0.5], atol=1e-6)


def test_a_new_frame_rebuilds_only_what_animation_deforms(api, empty_scene):
    viewport = importlib.import_module(api.__name__.rsplit(".", 1)[0] + ".gpu_shaders.viewport")
    bpy.ops.mesh.primitive_uv_sphere_add(segments=8, ring_count=4)
    static = bpy.context.object
    static.modifiers.new("Subdivision", "SUBSURF")  # deforms, but the same every frame
    bpy.ops.mesh.primitive_uv_sphere_add(segments=8, ring_count=4, location=(3.0, 0.0, 0.0))
    keyed = bpy.context.object
    keyed.shape_key_add(name="Basis")
    block = keyed.shape_key_add(name="Key")
    block.value = 0.0
    block.keyframe_insert("value", frame=1)
    block.value = 1.0
    block.keyframe_insert("value", frame=10)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    _unshadowed(api, [static, keyed])
    viewport._meshes.update({static.name: ("key", None), keyed.name: ("key", None)})
    bpy.context.scene.frame_set(5)
    assert viewport.cached_objects() == [static.name]


def test_the_export_keeps_material_borders_sharp(api, empty_scene):
    grid = _two_material_grid()
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    _unshadowed(api, [grid])
    radiance = api.relight(grid)  # per vertex: a border vertex has the mean albedo (0.4, 0.4, 0)
    name = api.export_colors(grid, kind="FLOAT")
    attribute = grid.data.color_attributes[name]
    assert attribute.domain == "CORNER"
    colours = np.empty(len(grid.data.loops) * 4, dtype=np.float32)
    attribute.data.foreach_get("color", colours)
    colours = colours.reshape(-1, 4)[:, :3]
    vertex = np.empty(len(grid.data.loops), dtype=np.int64)
    grid.data.loops.foreach_get("vertex_index", vertex)
    faces = np.repeat(
        [p.material_index for p in grid.data.polygons], [p.loop_total for p in grid.data.polygons]
    )
    red, green = faces == 0, faces == 1
    np.testing.assert_array_equal(colours[red, 1], 0.0)
    np.testing.assert_array_equal(colours[green, 0], 0.0)
    # the light of the vertex, the colour of the corner's own face (0.8 where the mean is 0.4 or 0.8)
    albedo = np.where(red[:, None], [0.8, 0.0, 0.0], [0.0, 0.8, 0.0])
    mean = np.zeros((len(grid.data.vertices), 3))
    np.add.at(mean, vertex, albedo)
    mean /= np.bincount(vertex)[:, None]
    expected = radiance[vertex] / np.where(mean[vertex] > 0, mean[vertex], 1.0) * albedo
    np.testing.assert_allclose(colours, expected, rtol=1e-5, atol=1e-7)


# A checker on a 4-vertex plane under a uniform sky of 1, drawn top-down pixel for texel: the
# radiance is the albedo (an unshadowed plane's irradiance is pi), so each pixel away from the
# squares' edges must be its texel's albedo within half a percent (the albedo image is half floats).
PER_PIXEL_ALBEDO_RTOL = 0.005


@pytest.mark.gpu
@pytest.mark.parametrize("method", ["UNSHADOWED", "GLOSSY"])
def test_a_checker_on_a_4_vertex_plane_is_drawn_per_pixel(api, empty_scene, gpu_backend, method):
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.object
    size, square = 64, 8
    image, rgba = scenes.checker(bpy, "checker", size, square, tint=(1.0, 0.7, 0.4))
    y, x = np.mgrid[0:size, 0:size]
    albedo = rgba[..., 0]  # 0.8 and 0.1 (the tint's red is 1)
    material = bpy.data.materials.new("checker")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    scenes.link_image(material, image, "Base Color")
    scenes.assign(plane, material)
    scenes.sun_world(bpy, sun=1.0, sky=1.0)  # uniform
    settings = {"samples": 16, "bounces": 0} if method == "GLOSSY" else {}
    api.bake([plane.name], method=method, lmax=2, **settings)
    bpy.ops.object.camera_add(location=(0.0, 0.0, 5.0), rotation=(0.0, 0.0, 0.0))
    camera = bpy.context.object
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 2.0
    bpy.context.scene.camera = camera
    pixels = api.render([plane.name], width=size, height=size, background="NONE")
    drawn = pixels[::-1, :, :3]  # row 0 at the bottom, as the image's
    expected = rgba[..., :3]
    inner = (
        ((x % square) > 0) & ((x % square) < square - 1) & ((y % square) > 0) & ((y % square) < square - 1)
    )
    assert pixels[..., 3].min() == 1.0  # the plane fills the frame
    if method == "GLOSSY":  # its specular part is not the albedo's: the squares still show, per pixel
        bright, dark = inner & (albedo > 0.5), inner & (albedo < 0.5)
        assert np.isfinite(drawn).all() and drawn[bright].mean() > 3.0 * drawn[dark].mean()
        return
    np.testing.assert_allclose(drawn[inner], expected[inner], rtol=PER_PIXEL_ALBEDO_RTOL)


# A Noise Texture's Base Color baked by Cycles into a 1024-texel image and drawn per pixel,
# against Cycles' own render of the same plane under a uniform sky (radiance = albedo; no
# specular layer): relative RMSE within 2% (0.9% was measured with Cycles at 256 samples; the
# test renders 64, whose noise is part of what it allows, with the bake's bilinear texels
# against the texture at each pixel's centre).
PROCEDURAL_RMSE = 0.02


@pytest.mark.gpu
def test_a_procedural_base_color_is_baked_by_cycles_and_drawn_per_pixel(
    api, empty_scene, gpu_backend, tmp_path
):
    import demo

    envmap = importlib.import_module(api.__name__.rsplit(".", 1)[0] + ".prt_addon.envmap")
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.object
    material = scenes.principled(bpy, "Noisy", (0.5, 0.5, 0.5))
    material.node_tree.nodes["Principled BSDF"].inputs["Specular IOR Level"].default_value = 0.0  # diffuse
    noise = material.node_tree.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = 4.0
    material.node_tree.links.new(
        noise.outputs["Color"], material.node_tree.nodes["Principled BSDF"].inputs["Base Color"]
    )
    scenes.assign(plane, material)
    scenes.sun_world(bpy, sun=1.0, sky=1.0, width=64)
    images = set(bpy.data.images.keys())
    report = api.bake([plane.name], method="UNSHADOWED", lmax=2)
    assert any("baked by Cycles" in note for note in report["notes"]), report["notes"]
    baked = plane.prt.base_color_image
    assert baked is not None and baked.packed_file is not None and baked.name not in images
    bpy.ops.object.camera_add(location=(0.0, 0.0, 5.0))
    camera = bpy.context.object
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 2.0
    scene = bpy.context.scene
    scene.camera = camera
    prt = api.render([plane.name], width=48, height=48, background="NONE")[..., :3]
    cycles = demo.cycles_frame(bpy, envmap, scene, 64, 48, 48, str(tmp_path), 0)
    inner = (slice(2, -2), slice(2, -2))  # the frame's edge is the plane's: Cycles' edge pixels see past it
    rmse = float(np.sqrt(((prt[inner] - cycles[inner]) ** 2).sum() / (cycles[inner] ** 2).sum()))
    assert rmse < PROCEDURAL_RMSE, rmse
    assert np.ptp(prt.mean(axis=-1)) > 0.1  # the noise shows: not one viewport colour
    # the materials changed: the Cycles bake is stale and read no more (the next bake makes it)
    noise.inputs["Scale"].default_value = 9.0
    assert (
        importlib.import_module(api.__name__.rsplit(".", 1)[0] + ".bridge.base_color_bake").current(plane)
        is None
    )


def _noisy_metal(name: str, metallic: float):
    material = scenes.principled(bpy, name, (0.5, 0.5, 0.5))
    bsdf = material.node_tree.nodes["Principled BSDF"]
    noise = material.node_tree.nodes.new("ShaderNodeTexNoise")
    material.node_tree.links.new(noise.outputs["Color"], bsdf.inputs["Base Color"])
    value = material.node_tree.nodes.new("ShaderNodeValue")
    value.outputs[0].default_value = metallic
    material.node_tree.links.new(value.outputs[0], bsdf.inputs["Metallic"])
    return material


def test_a_procedural_metal_bakes_its_reflectance_in_the_render_uv_map(api, empty_scene):
    """Cycles' Diffuse Color pass is Base Color x (1 - Metallic): the bake lifts Metallic (and
    puts its link back), and bakes into the render UV map, which the albedo reads."""
    bake_module = importlib.import_module(api.__name__.rsplit(".", 1)[0] + ".bridge.base_color_bake")
    images = {}
    for metallic in (0.0, 1.0):
        bpy.ops.mesh.primitive_plane_add(size=2.0, location=(3.0 * metallic, 0.0, 0.0))
        plane = bpy.context.object
        plane.name = f"Metal {metallic:g}"
        mesh = plane.data
        mesh.uv_layers.new(name="Flipped")  # a second map, the render one: u mirrored
        flipped = np.empty(len(mesh.loops) * 2, dtype=np.float32)
        mesh.uv_layers["Flipped"].uv.foreach_get("vector", flipped)
        flipped[0::2] = 1.0 - flipped[0::2]
        mesh.uv_layers["Flipped"].uv.foreach_set("vector", flipped)
        mesh.uv_layers["Flipped"].active_render = True
        mesh.uv_layers.active = mesh.uv_layers[0]  # the edited one is not the render one
        material = _noisy_metal(plane.name, metallic)
        scenes.assign(plane, material)
        assert bake_module.ensure(plane, []) is not None
        pixels, uv_name = bake_module.current(plane)
        assert uv_name == "Flipped"
        images[metallic] = pixels[..., :3]
        bsdf = material.node_tree.nodes["Principled BSDF"]
        assert bsdf.inputs["Metallic"].is_linked  # put back as it was
        assert len(material.node_tree.nodes) == 4  # output, BSDF, noise, value: the bake's node removed
    # the metal's reflectance is the noise, as the dielectric's albedo is (one sample each: equal)
    inner = (slice(16, -16), slice(16, -16))
    assert np.abs(images[1.0][inner] - images[0.0][inner]).max() < 0.02
    assert images[1.0][inner].mean() > 0.2


def test_a_failed_cycles_bake_names_the_object_and_changes_nothing(api, empty_scene):
    """Two procedural objects, the second one hidden (Cycles bakes only visible objects): the
    bake refuses, naming it, and the first one keeps no image either."""
    names = []
    for k in range(2):
        bpy.ops.mesh.primitive_plane_add(size=2.0, location=(3.0 * k, 0.0, 0.0))
        plane = bpy.context.object
        plane.name = f"Noisy {k}"
        scenes.assign(plane, _noisy_metal(plane.name, 0.0))
        names.append(plane.name)
    bpy.data.objects[names[1]].hide_set(True)
    images = set(bpy.data.images.keys())
    with pytest.raises(ValueError, match="Noisy 1"):
        api.bake(names, method="UNSHADOWED", lmax=2)
    assert set(bpy.data.images.keys()) == images
    assert all(bpy.data.objects[name].prt.base_color_image is None for name in names)
    assert api.bake_status(bpy.data.objects[names[0]])[0] == "NOT_BAKED"


def _metal_rough_image():
    """A Non-Color byte image as glTF's metallic-roughness texture: roughness in green (smooth
    bands), metallic in blue (0/1 checker edges)."""
    width, height = 32, 16
    image = bpy.data.images.new("metal_rough", width, height, alpha=False)
    y, x = np.mgrid[0:height, 0:width]
    rgba = np.ones((height, width, 4), dtype=np.float32)
    rgba[..., 1] = 0.15 + 0.8 * (0.5 + 0.5 * np.sin(2 * np.pi * 2 * x / width))
    rgba[..., 2] = ((x // 4 + y // 4) % 2).astype(np.float32)
    image.pixels.foreach_set(rgba.ravel())
    image.pack()
    image.colorspace_settings.name = "Non-Color"
    return image


def _metal_rough_material(image, into=None):
    """What Blender's glTF importer builds for pbrMetallicRoughness: the image through Separate
    Color, green times the roughness factor (a Math node) into Roughness, blue into Metallic.
    ``into``: also link the metallic chain to this input (a reference bake reads it there)."""
    material, nodes, links, bsdf, tex = _image_material("gltf metal rough", image)
    separate = nodes.new("ShaderNodeSeparateColor")
    links.new(tex.outputs["Color"], separate.inputs["Color"])
    factor = nodes.new("ShaderNodeMath")
    factor.operation = "MULTIPLY"
    factor.inputs[1].default_value = 0.8
    links.new(separate.outputs["Green"], factor.inputs[0])
    links.new(factor.outputs[0], bsdf.inputs["Roughness"])
    links.new(separate.outputs["Blue"], bsdf.inputs["Metallic"])
    if into is not None:
        links.new(separate.outputs["Blue"], bsdf.inputs[into])
        bsdf.inputs["Emission Strength"].default_value = 1.0
    return material


@pytest.mark.slow
def test_a_gltf_metallic_roughness_texture_is_read_per_corner_as_cycles_reads_it(empty_scene, materials):
    """Roughness against Cycles' Roughness bake of the same corners and Metallic against an
    Emission bake of the same chain (the blue channel linked to Emission Color too), within
    CORNER_ALBEDO_ATOL; the unlinked values are not what is read."""
    bpy.ops.mesh.primitive_uv_sphere_add(segments=24, ring_count=12)
    sphere = bpy.context.object
    image = _metal_rough_image()
    sphere.data.materials.append(_metal_rough_material(image))
    found = []
    ours = materials.corner_specular(sphere, sphere.data, found)
    assert not [w for w in found if "Roughness" in w or "Metallic" in w]
    roughness = scenes.cycles_vertex_bake(bpy, sphere.name, set(), 1, bake_type="ROUGHNESS", domain="CORNER")
    np.testing.assert_allclose(ours[:, 1], roughness[:, 0], atol=CORNER_ALBEDO_ATOL)
    sphere.data.materials[0] = _metal_rough_material(image, into="Emission Color")
    metallic = scenes.cycles_vertex_bake(bpy, sphere.name, set(), 1, bake_type="EMIT", domain="CORNER")
    np.testing.assert_allclose(ours[:, 0], metallic[:, 0], atol=CORNER_ALBEDO_ATOL)
    assert np.ptp(ours[:, 0]) > 0.9 and np.ptp(ours[:, 1]) > 0.5  # the maps do vary


def test_specular_textures_on_some_slots_and_not_others(empty_scene, materials):
    """A textured Roughness on one slot, constants on the other: each triangle its slot's; a
    node the walk does not follow (Noise) keeps the unlinked value with a warning naming it."""
    grid = _two_material_grid()
    textured = _metal_rough_material(_metal_rough_image())
    grid.data.materials[0] = textured
    plain = grid.data.materials[1].node_tree.nodes["Principled BSDF"]
    plain.inputs["Roughness"].default_value = 0.3
    plain.inputs["Metallic"].default_value = 0.0
    grid.data.calc_loop_triangles()
    rows = materials.triangle_specular(grid, grid.data)
    slot = np.empty(len(grid.data.loop_triangles), dtype=np.int64)
    grid.data.loop_triangles.foreach_get("material_index", slot)
    np.testing.assert_allclose(rows[slot == 1, :2], [[0.0, 0.3]] * int((slot == 1).sum()))
    corners = materials.corner_specular(grid, grid.data)
    loops = np.empty(len(grid.data.loop_triangles) * 3, dtype=np.int64)
    grid.data.loop_triangles.foreach_get("loops", loops)
    want = corners[loops.reshape(-1, 3)].mean(axis=1)
    np.testing.assert_allclose(rows, want, atol=1e-12)
    nodes = textured.node_tree.nodes
    noise = nodes.new("ShaderNodeTexNoise")
    textured.node_tree.links.new(noise.outputs["Fac"], nodes["Principled BSDF"].inputs["Roughness"])
    nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.45
    found = []
    rows = materials.triangle_specular(grid, grid.data, found)
    np.testing.assert_allclose(rows[slot == 0, 1], 0.45)
    assert any("Roughness" in w and "Noise Texture" in w and textured.name in w for w in found)
