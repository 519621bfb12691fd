"""The PRT shader: per-vertex radiance on the GPU against the CPU relight, and offscreen renders."""

import importlib
import pathlib

import bpy
import numpy as np
import pytest
import scenes
from helpers import bundled_hdris, mirror_plane_under_the_sun, pixel_rays

pytestmark = pytest.mark.gpu


@pytest.fixture
def baked_scene(empty_scene, gpu_backend, api):
    monkey, plane = scenes.suzanne_on_plane(bpy, subdivisions=0)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    bpy.ops.object.camera_add(location=(0.6, -5.5, 2.2), rotation=(np.radians(72), 0, np.radians(6)))
    bpy.context.scene.camera = bpy.context.object
    return monkey, plane


def registered_methods():
    """Every transfer method of the engine's registry (the read-back covers each)."""
    from prt_addon import methods

    return methods.names()


@pytest.mark.parametrize("method", registered_methods())
@pytest.mark.parametrize("rotation", [0.0, 1.3])
def test_gpu_vertex_radiance_equals_the_cpu_relight(api, baked_scene, rotation, method):
    monkey, _ = baked_scene
    report = api.bake([monkey], method=method, lmax=4, samples=64)
    assert report["objects"][monkey]["method"] == method
    cpu = api.relight(monkey, rotation=rotation)
    gpu = api.gpu_relight(monkey, rotation=rotation)
    assert gpu.shape == cpu.shape
    np.testing.assert_allclose(gpu, cpu, rtol=0, atol=1e-5 * cpu.max())


@pytest.mark.parametrize("method", registered_methods())
@pytest.mark.parametrize("split", [False, True], ids=["one-texture", "parts"])
def test_transfer_across_texture_layers_draws_as_in_one(addon, api, baked_scene, method, split, monkeypatch):
    """The transfer textures are 2D arrays (a layer of at most LAYER_ROWS rows), split into
    textures of at most PART_LAYERS layers: with layers of 2 rows every method's textures span
    many layers, with parts of a third of the largest texture's layers several textures, and
    the GPU still equals the CPU."""
    shaders = importlib.import_module(addon.__name__ + ".gpu_shaders.shaders")
    prt_draw = importlib.import_module(addon.__name__ + ".gpu_shaders.prt_draw")
    drawing = importlib.import_module(addon.__name__ + ".bridge.drawing")
    monkey, plane = baked_scene
    # the sharp levels are lighting, one texture of as many layers as it needs: at layers of 2
    # rows of 256 their 1.3 million texels (two levels 1024 wide) would need 2669, over the
    # GPU's 2048; the transfer's own textures are what this splits
    options = {"sharp_reflections": False} if method == "GLOSSY" else None
    api.bake([monkey], method=method, lmax=4, samples=32, adaptive=False, options=options)
    cpu = api.relight(monkey, rotation=0.8)
    monkeypatch.setattr(shaders, "LAYER_ROWS", 2)
    monkeypatch.setattr(shaders, "TEXTURE_WIDTH", 256)  # a power of two: glossy blocks stay in a row
    vertices = len(bpy.data.objects[monkey].data.vertices)
    assert prt_draw.texture_layout(vertices * 7)[2] > 1
    payload = drawing.draw_data(bpy.data.objects[monkey]).payload
    layers = max(prt_draw.texture_layout(len(t))[2] for t in payload.textures.values())
    monkeypatch.setattr(shaders, "PART_LAYERS", -(-layers // 3) if split else layers)
    mesh = prt_draw.build(drawing.draw_data(bpy.data.objects[monkey]))
    biggest = max(len(parts) for parts in mesh.textures.values())
    assert biggest == (3 if split else 1), (layers, biggest)
    gpu = api.gpu_relight(monkey, rotation=0.8)
    np.testing.assert_allclose(gpu, cpu, rtol=0, atol=1e-5 * cpu.max())


@pytest.mark.parametrize("relight", ["SPLIT", "HAAR"])
def test_all_frequency_gpu_relight_equals_the_cpu_in_both_modes_and_under_a_sun(api, baked_scene, relight):
    monkey, plane = baked_scene
    scenes.environment_world(bpy, bundled_hdris()["city"], rotation_z=0.4)
    report = api.bake(
        [monkey, plane],
        method="ALL_FREQUENCY_INTERREFLECTED",
        lmax=4,
        samples=32,
        options={"relight": relight},
        adaptive=False,
    )
    assert report["objects"][monkey]["bytes"] <= 1024 * len(bpy.data.objects[monkey].data.vertices)
    # SPLIT tabulates the bright lights' first bounce (light_bounce.py): the shader reads it too
    assert (api.read_bake(monkey)["values"].light_bounce is not None) == (relight == "SPLIT")
    for rotation in (0.0, 2.1):
        cpu = api.relight(monkey, rotation=rotation)
        gpu = api.gpu_relight(monkey, rotation=rotation)
        np.testing.assert_allclose(gpu, cpu, rtol=0, atol=1e-4 * cpu.max())
    image = api.render(width=32, height=24, rotation=1.0)
    assert np.isfinite(image).all() and (image[..., 3] > 0).any()


def test_gpu_colour_transfer_equals_the_cpu_relight(api, baked_scene):
    monkey, plane = baked_scene
    red = scenes.principled(bpy, "Red", (0.9, 0.1, 0.05))
    bpy.data.objects[plane].data.materials[0] = red
    api.bake([monkey, plane], method="INTERREFLECTED", lmax=3, samples=64, adaptive=False)
    assert api.read_bake(monkey)["values"].ndim == 3  # per colour channel
    for name in (monkey, plane):
        cpu = api.relight(name, rotation=0.4)
        np.testing.assert_allclose(api.gpu_relight(name, rotation=0.4), cpu, rtol=0, atol=1e-5 * cpu.max())


def test_gpu_coloured_light_bounce_table_equals_the_cpu_relight(api, baked_scene):
    """Bounces off a red ground make the bright lights' first-bounce table per colour channel
    (light_bounce.py): the shader reads it as the numpy relight does, at two turns."""
    monkey, plane = baked_scene
    bpy.data.objects[plane].data.materials[0] = scenes.principled(bpy, "Red", (0.9, 0.1, 0.05))
    scenes.environment_world(bpy, bundled_hdris()["sunrise"])
    api.bake([monkey, plane], method="ALL_FREQUENCY_INTERREFLECTED", lmax=4, samples=32, adaptive=False)
    table = api.read_bake(monkey)["values"].light_bounce
    assert table is not None and table.ndim == 4 and np.abs(table[..., 0] - table[..., 2]).max() > 0
    for rotation in (0.3, 4.0):
        cpu = api.relight(monkey, rotation=rotation)
        np.testing.assert_allclose(
            api.gpu_relight(monkey, rotation=rotation), cpu, rtol=0, atol=1e-4 * cpu.max()
        )


def test_glossy_highlights_follow_the_view_on_the_gpu_as_on_the_cpu(api, baked_scene):
    """Gold Suzanne at roughness 0.3 on a glossy dielectric ground: per-vertex radiance toward two
    cameras equals the CPU relight toward each (1e-4 of the brightest vertex), the two views
    differ, and renders through each camera differ where the highlights moved."""
    monkey, plane = baked_scene
    gold = scenes.principled(bpy, "Gold", (1.0, 0.766, 0.336))
    gold.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    gold.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.3
    bpy.data.objects[monkey].data.materials[0] = gold
    api.bake([monkey, plane], method="GLOSSY", lmax=4, samples=64, bounces=1, adaptive=False)
    first = bpy.context.scene.camera
    bpy.ops.object.camera_add(location=(4.5, 2.0, 2.5), rotation=(np.radians(65), 0, np.radians(115)))
    second = bpy.context.object
    relit = {}
    for camera in (first, second):
        for rotation in (0.0, 1.3):
            cpu = api.relight(monkey, rotation=rotation, view=camera)
            gpu = api.gpu_relight(monkey, rotation=rotation, view=camera)
            np.testing.assert_allclose(gpu, cpu, rtol=0, atol=1e-4 * cpu.max())
            relit[camera.name, rotation] = gpu
        ground = api.relight(plane, view=camera)
        np.testing.assert_allclose(
            api.gpu_relight(plane, view=camera), ground, rtol=0, atol=1e-4 * ground.max()
        )
    moved = np.abs(relit[first.name, 0.0] - relit[second.name, 0.0]).max(axis=1)
    assert np.median(moved) > 0.02 * relit[first.name, 0.0].max()
    # a point eye and a camera there agree
    point = np.array(second.matrix_world.translation)
    np.testing.assert_allclose(api.gpu_relight(monkey, view=point), relit[second.name, 0.0], atol=1e-5)
    images = [
        api.render([monkey], camera=c.name, width=48, height=36, background="NONE") for c in (first, second)
    ]
    assert all((image[..., 3] > 0).any() for image in images)


def test_sharp_reflections_draw_on_the_gpu_as_the_cpu_relights_them(api, baked_scene):
    """Gold Suzanne at roughness 0.1, sharper than glossy lmax 4 holds: the World's reflection is
    the prefiltered lookup shadowed by the visibility bits, on the GPU as on the CPU per vertex
    (1e-4 of the brightest; the shader takes a direction's polar angle by atan, as acos loses
    float32's precision near the poles), turned with the HDRI; sharper than the clamped lobe of
    the bake without sharp reflections."""
    monkey, _ = baked_scene
    gold = scenes.principled(bpy, "Gold", (1.0, 0.766, 0.336))
    gold.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    gold.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.1
    bpy.data.objects[monkey].data.materials[0] = gold
    report = api.bake([monkey], method="GLOSSY", lmax=4, samples=64, bounces=1, adaptive=False)
    assert "prefiltered lookup" in report["objects"][monkey]["reasons"]["glossy_lmax"]
    assert not [w for w in report["warnings"] if "sharper than glossy lmax" in w]
    relit = {}
    for rotation in (0.0, 1.3):
        cpu = api.relight(monkey, rotation=rotation)
        gpu = api.gpu_relight(monkey, rotation=rotation)
        np.testing.assert_allclose(gpu, cpu, rtol=0, atol=1e-4 * cpu.max())
        relit[rotation] = cpu
    assert np.abs(relit[0.0] - relit[1.3]).mean() > 0.05 * relit[0.0].mean()  # it turns with the light
    api.bake(
        [monkey], method="GLOSSY", lmax=4, samples=64, bounces=1, adaptive=False,
        options={"sharp_reflections": False},
    )  # fmt: skip
    clamped = api.relight(monkey)
    # the sharp lookup keeps the HDRI's contrast that the clamped lobe blurs away
    assert np.std(relit[0.0].sum(axis=1)) > 1.1 * np.std(clamped.sum(axis=1))


def test_a_sharp_bake_prefilters_the_world_so_the_first_draw_does_not(addon, api, baked_scene, monkeypatch):
    """The prefiltered World (a few seconds at 1024 texels) is made by the bake, in its worker
    with its progress, not by the first draw in the viewport's callback."""
    prefilter = importlib.import_module(addon.__name__ + ".prt_addon.prefilter")  # the add-on's own
    importlib.import_module(addon.__name__ + ".bridge.world").clear()  # as a file load does
    monkey, _ = baked_scene
    gold = scenes.principled(bpy, "Chrome", (0.9, 0.9, 0.9))
    gold.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    gold.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.05
    bpy.data.objects[monkey].data.materials[0] = gold
    made = []
    original = prefilter.prefilter
    monkeypatch.setattr(prefilter, "prefilter", lambda *a, **k: made.append(1) or original(*a, **k))
    api.bake([monkey], method="GLOSSY", lmax=4, samples=32, bounces=0, adaptive=False)
    assert made == [1]
    frame = api.render([monkey], width=32, height=24, background="NONE")
    assert (frame[..., 3] > 0).any() and made == [1]  # drawn with the bake's levels


def test_a_metal_region_beside_a_rough_one_draws_on_the_gpu_as_the_cpu_relights_it(api, baked_scene):
    """Suzanne with a sharp gold material on half her faces and a rough dielectric on the rest:
    the bake models the gold region (sharp lookups too) and draws the rough one diffuse (no
    matrices, the appended zero cluster); the GPU agrees with the CPU per vertex."""
    monkey, _ = baked_scene
    obj = bpy.data.objects[monkey]
    gold = scenes.principled(bpy, "Gold", (1.0, 0.766, 0.336))
    gold.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    gold.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.15
    obj.data.materials.append(gold)
    centres = np.array([f.center.x for f in obj.data.polygons])
    indices = np.where(centres > 0.0, 1, 0).astype(np.int32)
    obj.data.polygons.foreach_set("material_index", indices)
    obj.data.update()
    report = api.bake([monkey], method="GLOSSY", lmax=4, samples=64, bounces=1, adaptive=False)
    reasons = report["objects"][monkey]["reasons"]
    assert "drawn diffuse" in reasons["regions"], reasons
    for rotation in (0.0, 1.1):
        cpu = api.relight(monkey, rotation=rotation)
        gpu = api.gpu_relight(monkey, rotation=rotation)
        np.testing.assert_allclose(gpu, cpu, rtol=0, atol=1e-4 * cpu.max())


def test_a_mirror_plane_of_four_vertices_shows_the_sun_per_pixel(api, empty_scene, gpu_backend):
    """Add > Mesh > Plane (4 vertices) in gold at roughness 0.05 under sunset.exr, seen so that
    the sun's mirror image falls inside it: no vertex's reflection meets the sun, yet the render
    draws the sun's reflection per pixel, brightest where the pixel's reflection vector is closest
    to the sun's direction (within 2 pixels)."""
    gold = scenes.principled(bpy, "Mirror", (1.0, 0.766, 0.336))
    gold.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    gold.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.05
    plane, camera, eye, sun, normal = mirror_plane_under_the_sun(bpy, gold)
    api.bake([plane.name], method="GLOSSY", lmax=4, samples=64, bounces=0, adaptive=False)
    per_vertex = api.relight(plane.name)
    width, height = 64, 48
    frame = api.render([plane.name], camera=camera.name, width=width, height=height, background="NONE")
    covered = frame[..., 3] > 0.99
    luminance = frame[..., :3].sum(axis=2) * covered
    assert luminance.max() > 5.0 * per_vertex.sum(axis=1).max()
    # where each pixel's reflection vector is closest to the sun
    ray = pixel_rays(bpy, camera, eye, width, height)
    reflect = ray - 2.0 * (ray @ normal)[:, None] * normal
    closeness = (reflect @ sun).reshape(height, width) * covered
    want = np.unravel_index(np.argmax(closeness), closeness.shape)
    got = np.unravel_index(np.argmax(luminance), luminance.shape)
    assert abs(want[0] - got[0]) <= 2 and abs(want[1] - got[1]) <= 2, (want, got)


@pytest.mark.parametrize("lookups", [True, False])
def test_a_rough_metal_plane_of_four_vertices_shows_the_suns_highlight_per_pixel(
    api, empty_scene, gpu_backend, lookups
):
    """The same plane at roughness 0.5, which the band limit holds (the SH lobe per vertex): the
    World's lookup at each pixel's reflection less the vertices' own adds what is finer than the
    four vertices, so the sun's highlight peaks inside the plane, brighter than every vertex;
    with the lookups off the render is the vertices' light interpolated, no brighter than the
    brightest of them."""
    gold = scenes.principled(bpy, "Gold", (1.0, 0.766, 0.336))
    gold.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    gold.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.5
    plane, camera, eye, sun, normal = mirror_plane_under_the_sun(bpy, gold)
    api.bake(
        [plane.name], method="GLOSSY", lmax=4, samples=64, bounces=0, adaptive=False,
        options={"sharp_reflections": lookups},
    )  # fmt: skip
    values = api.read_bake(plane.name)["values"]
    assert values.materials[0, 4] == pytest.approx(0.5)  # not clamped: the SH lobe is its own
    brightest_vertex = api.relight(plane.name).sum(axis=1).max()
    width, height = 64, 48
    frame = api.render([plane.name], camera=camera.name, width=width, height=height, background="NONE")
    covered = frame[..., 3] > 0.99
    inner = covered.copy()
    for axis in (0, 1):
        for step in (-2, -1, 1, 2):
            inner &= np.roll(covered, step, axis=axis)
    luminance = frame[..., :3].sum(axis=2) * covered
    peak = np.unravel_index(np.argmax(luminance), luminance.shape)
    print(
        f"lookups {lookups}: brightest pixel {luminance.max():.3f}, brightest vertex {brightest_vertex:.3f}"
    )
    if lookups:
        assert inner[peak] and luminance.max() > 1.05 * brightest_vertex, peak
    else:
        assert luminance.max() <= 1.01 * brightest_vertex


def test_glossy_matrices_at_lmax_8_bake_relight_and_draw(api, baked_scene):
    """The highest band limit glossy transfer allows by hand (81 x 81 matrices): the shader's
    arrays and loops at their largest still give the CPU relight."""
    monkey, _ = baked_scene
    gold = scenes.principled(bpy, "Gold", (1.0, 0.766, 0.336))
    gold.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    gold.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.35
    bpy.data.objects[monkey].data.materials[0] = gold
    api.bake(
        [monkey], method="GLOSSY", lmax=8, samples=64, bounces=0, options={"glossy_lmax": 8}, adaptive=False
    )
    assert api.read_bake(monkey)["options"]["glossy_lmax"] == 8
    cpu = api.relight(monkey, rotation=0.7)
    assert np.isfinite(cpu).all() and (cpu >= 0).all()
    np.testing.assert_allclose(api.gpu_relight(monkey, rotation=0.7), cpu, rtol=0, atol=1e-4 * cpu.max())


def test_render_draws_baked_objects_and_turns_with_the_light(api, baked_scene, tmp_path):
    monkey, plane = baked_scene
    api.bake([monkey, plane], method="SHADOWED", lmax=4, samples=64)
    bpy.context.scene.prt.display_background = "NONE"  # coverage: the objects only
    path = tmp_path / "prt.png"
    image = api.render(width=80, height=60, path=str(path))
    assert image.shape == (60, 80, 4) and path.exists()
    assert 0.3 < (image[..., 3] > 0).mean() < 1.0 and np.isfinite(image).all() and image.min() >= 0
    turned = api.render(width=80, height=60, rotation=2.0)
    covered = image[..., 3] > 0
    assert np.array_equal(covered, turned[..., 3] > 0)  # same geometry
    assert np.abs(turned[covered, :3] - image[covered, :3]).mean() > 0.02  # different light
    same = api.render(width=80, height=60, rotation=2.0 + 2 * np.pi)
    np.testing.assert_allclose(same, turned, atol=1e-5)
    only_monkey = api.render([monkey], width=80, height=60)
    assert (only_monkey[..., 3] > 0).mean() < covered.mean()
    bright = api.render(width=80, height=60, exposure=1.0)
    np.testing.assert_allclose(bright[covered, :3], 2 * image[covered, :3], rtol=1e-5, atol=1e-6)


def test_render_in_orthographic_view(api, baked_scene):
    monkey, _ = baked_scene
    api.bake([monkey], method="UNSHADOWED", lmax=2, samples=1, adaptive=False)
    bpy.context.scene.camera.data.type = "ORTHO"
    bpy.context.scene.camera.data.ortho_scale = 4.0
    image = api.render(width=40, height=30)
    assert (image[..., 3] > 0).mean() > 0.05


def test_render_errors(api, baked_scene):
    monkey, plane = baked_scene
    with pytest.raises(ValueError, match="has no PRT bake"):
        api.render([monkey])
    bpy.context.scene.camera = None
    with pytest.raises(ValueError, match="has no camera"):
        api.render()


def test_prt_shaders_are_built_on_first_draw(addon, api, baked_scene):
    shaders = importlib.import_module(addon.__name__ + ".gpu_shaders.shaders")
    drawing = importlib.import_module(addon.__name__ + ".bridge.drawing")
    monkey, _ = baked_scene
    api.bake([monkey], method="SHADOWED", lmax=5, samples=16, adaptive=False)  # a variant no other test draws
    variant = "prt_" + drawing.draw_data(bpy.data.objects[monkey]).payload.variant
    assert (
        variant.startswith("prt_sh_vector_") and variant not in shaders.cached_names()
    )  # baking compiles nothing
    api.render(width=16, height=16)
    assert variant in shaders.cached_names()


def test_viewport_draw_reuses_gpu_data_and_follows_bakes(addon, api, baked_scene):
    import gpu

    viewport = importlib.import_module(addon.__name__ + ".gpu_shaders.viewport")
    shaders = importlib.import_module(addon.__name__ + ".gpu_shaders.shaders")
    render = importlib.import_module(addon.__name__ + ".gpu_shaders.render")
    drawing = importlib.import_module(addon.__name__ + ".bridge.drawing")
    monkey, plane = baked_scene
    api.bake([monkey, plane], method="SHADOWED", lmax=2, samples=16, adaptive=False)
    variant = "prt_" + drawing.draw_data(bpy.data.objects[monkey]).payload.variant
    depsgraph = bpy.context.evaluated_depsgraph_get()
    view_projection = render.camera_view_projection(depsgraph, bpy.context.scene.camera, 32, 32)
    offscreen = gpu.types.GPUOffScreen(32, 32, format="RGBA32F")
    try:
        with offscreen.bind():
            assert viewport.draw_scene(bpy.context, view_projection) == 2
            first = {name: id(viewport._meshes[name][1]) for name in viewport.cached_objects()}
            compiled = shaders.cached_names()
            for _ in range(1000):  # a thousand redraws: nothing is rebuilt, nothing accumulates
                viewport.draw_scene(bpy.context, view_projection, rotation=0.01)
            assert {name: id(viewport._meshes[name][1]) for name in viewport.cached_objects()} == first
            assert shaders.cached_names() == compiled and variant in compiled
            api.bake(
                [monkey], method="SHADOWED", lmax=3, samples=16, adaptive=False
            )  # a re-bake rebuilds that object only
            viewport.draw_scene(bpy.context, view_projection)
            assert (
                id(viewport._meshes[monkey][1]) != first[monkey]
                and id(viewport._meshes[plane][1]) == first[plane]
            )
            bpy.data.objects.remove(bpy.data.objects[plane])  # deleting frees its resources
            assert viewport.draw_scene(bpy.context, view_projection) == 1
            assert viewport.cached_objects() == [monkey]
    finally:
        offscreen.free()


def test_draw_handler_survives_loading_another_file(addon, api, baked_scene, tmp_path):
    viewport = importlib.import_module(addon.__name__ + ".gpu_shaders.viewport")
    monkey, _ = baked_scene
    api.bake([monkey], method="SHADOWED", lmax=2, samples=16, adaptive=False)
    path = str(tmp_path / "scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    assert viewport.handler_count() == 1
    bpy.ops.wm.open_mainfile(filepath=path)
    assert (
        viewport.handler_count() == 1 and viewport.cached_objects() == []
    )  # removed, re-added, caches dropped
    np.testing.assert_allclose(
        api.gpu_relight(monkey), api.relight(monkey), atol=1e-5 * api.relight(monkey).max()
    )


def test_environment_rotation_lives_in_the_mapping_node(api, baked_scene):
    monkey, _ = baked_scene
    api.bake([monkey], method="SHADOWED", lmax=2, samples=16, adaptive=False)
    settings = bpy.context.scene.prt
    mapping = next(n for n in bpy.context.scene.world.node_tree.nodes if n.type == "MAPPING")
    settings.env_rotation = 0.8
    assert mapping.inputs["Rotation"].default_value[2] == pytest.approx(0.8)
    np.testing.assert_allclose(api.relight(monkey), api.relight(monkey, rotation=0.0), atol=0)
    mapping.inputs["Rotation"].default_value[2] = -0.25
    assert settings.env_rotation == pytest.approx(-0.25)
    bpy.context.scene.world = None  # no Mapping node: the setting is kept on the scene
    settings.env_rotation = 0.3
    assert settings.env_rotation == pytest.approx(0.3)


def test_background_shows_the_environment_in_the_mapping_node_sense(api, empty_scene, gpu_backend, tmp_path):
    import math

    OpenEXR = pytest.importorskip("OpenEXR")
    from prt_addon import sh

    # A smooth environment, so that texture filtering cannot matter: L(d) = 1 + 0.4 x + 0.3 y + 0.2 z.
    directions = sh.equirect_directions(256, 512)
    radiance = 1.0 + directions @ np.array([0.4, 0.3, 0.2])
    image = np.repeat(radiance[..., None], 3, axis=-1).astype(np.float32)
    path = str(tmp_path / "smooth.exr")
    with OpenEXR.File(
        {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, {"RGB": image}
    ) as exr:
        exr.write(path)
    bpy.ops.object.camera_add(location=(0, 0, 0), rotation=(math.radians(90), 0, math.radians(30)))
    camera = bpy.context.object
    bpy.context.scene.camera = camera
    forward = np.array(camera.matrix_world.to_3x3() @ __import__("mathutils").Vector((0, 0, -1)))
    for rotation in (0.0, 1.0):
        pixels = api.render([], width=33, height=33, environment=path, background="MAP", rotation=rotation)
        assert (pixels[..., 3] == 1.0).all()
        c, s = math.cos(rotation), math.sin(rotation)
        lookup = np.array([c * forward[0] - s * forward[1], s * forward[0] + c * forward[1], forward[2]])
        expected = 1.0 + lookup @ np.array([0.4, 0.3, 0.2])
        np.testing.assert_allclose(pixels[16, 16, :3], expected, rtol=0.01)
    sh_pixels = api.render([], width=33, height=33, environment=path, background="SH", rotation=0.0)
    np.testing.assert_allclose(
        sh_pixels[16, 16, :3], 1.0 + forward @ np.array([0.4, 0.3, 0.2]), rtol=0.01
    )  # band 1 is exact
    with pytest.raises(ValueError, match="background must be one of"):
        api.render([], width=8, height=8, environment=path, background="SKY")


def test_viewport_draws_the_background_behind_baked_objects(addon, api, baked_scene):
    import gpu

    viewport = importlib.import_module(addon.__name__ + ".gpu_shaders.viewport")
    render = importlib.import_module(addon.__name__ + ".gpu_shaders.render")
    monkey, plane = baked_scene
    api.bake([monkey], method="SHADOWED", lmax=2, samples=16, adaptive=False)
    bpy.context.scene.prt.display_background = "SH"
    view_projection = render.camera_view_projection(
        bpy.context.evaluated_depsgraph_get(), bpy.context.scene.camera, 24, 24
    )
    offscreen = gpu.types.GPUOffScreen(24, 24, format="RGBA32F")
    try:
        with offscreen.bind():
            framebuffer = gpu.state.active_framebuffer_get()
            framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            viewport.draw_scene(bpy.context, view_projection)
            pixels = np.array(
                framebuffer.read_color(0, 0, 24, 24, 4, 0, "FLOAT").to_list(), dtype=np.float32
            ).reshape(24, 24, 4)
    finally:
        offscreen.free()
    assert (pixels[..., 3] == 1.0).all()  # the object, and the environment everywhere else
    expected = api.render([monkey], width=24, height=24, background="SH", samples=1)[::-1]  # as the view
    np.testing.assert_allclose(pixels, expected, atol=1e-4)


def load_png(path, *, encoded=False):
    """Pixels of a PNG, row 0 at the top: linear (Blender's reading) or, ``encoded``, as stored."""
    image = bpy.data.images.load(path)
    if encoded:
        image.colorspace_settings.name = "Non-Color"
    try:
        data = np.empty(image.size[0] * image.size[1] * 4, dtype=np.float32)
        image.pixels.foreach_get(data)
        return data.reshape(image.size[1], image.size[0], 4)[::-1, :, :3]
    finally:
        bpy.data.images.remove(image)


@pytest.mark.slow
@pytest.mark.parametrize("view_transform", ["Standard", "AgX"])
def test_prt_render_looks_like_cycles_through_the_view_transform(
    api, empty_scene, gpu_backend, tmp_path, view_transform
):
    scene = empty_scene
    monkey, plane = scenes.suzanne_on_plane(bpy, subdivisions=1)
    scenes.environment_world(bpy, bundled_hdris()["forest"], rotation_z=0.6)
    bpy.ops.object.camera_add(location=(0.6, -5.5, 2.2), rotation=(np.radians(78), 0, np.radians(6)))
    scene.camera = bpy.context.object
    scene.view_settings.view_transform = view_transform
    api.bake([monkey, plane], method="INTERREFLECTED", lmax=6, samples=256, adaptive=False)
    prt_path = str(tmp_path / "prt.png")
    api.render(width=48, height=36, background="MAP", path=prt_path)
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 64
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 48, 36, 100
    scene.render.filter_size = 0.01  # like a rasterizer: no pixel filter blur
    bpy.ops.render.render()
    cycles_path = str(tmp_path / "cycles.png")
    bpy.data.images["Render Result"].save_render(cycles_path, scene=scene)
    prt, cycles = load_png(prt_path), load_png(cycles_path)
    difference = np.abs(prt - cycles)
    print(f"{view_transform}: mean |PRT - Cycles| = {difference.mean():.4f} in display values (0..1)")
    assert difference.mean() < 0.04
    assert np.percentile(difference, 90) < 0.08  # edges and noise aside, the images agree
    other = "AgX" if view_transform == "Standard" else "Standard"
    scene.view_settings.view_transform = other
    other_path = str(tmp_path / "prt_other.png")
    api.render(width=48, height=36, background="MAP", path=other_path)
    assert np.abs(load_png(other_path) - prt).mean() > 0.02  # the view transform really is applied


def test_display_follows_undo_of_a_bake(addon, api, baked_scene):
    import gpu

    viewport = importlib.import_module(addon.__name__ + ".gpu_shaders.viewport")
    render = importlib.import_module(addon.__name__ + ".gpu_shaders.render")
    monkey, _ = baked_scene
    view_projection = render.camera_view_projection(
        bpy.context.evaluated_depsgraph_get(), bpy.context.scene.camera, 16, 16
    )
    window = bpy.context.window_manager.windows[0]
    offscreen = gpu.types.GPUOffScreen(16, 16, format="RGBA32F")
    try:
        with bpy.context.temp_override(window=window, screen=window.screen), offscreen.bind():
            api.bake([monkey], method="SHADOWED", lmax=2, samples=16, adaptive=False)
            bpy.ops.ed.undo_push(message="lmax 2")
            assert viewport.draw_scene(bpy.context, view_projection) == 1
            assert viewport._meshes[monkey][1].lmax == 2
            api.bake([monkey], method="SHADOWED", lmax=4, samples=16, adaptive=False)
            bpy.ops.ed.undo_push(message="lmax 4")
            viewport.draw_scene(bpy.context, view_projection)
            assert viewport._meshes[monkey][1].lmax == 4
            bpy.ops.ed.undo()
            viewport.draw_scene(bpy.context, view_projection)
            assert viewport._meshes[monkey][1].lmax == 2  # the display follows the undone bake
    finally:
        offscreen.free()


@pytest.mark.parametrize("view_transform", ["Standard", "AgX", "Filmic"])
def test_viewport_shows_objects_through_the_scene_view_transform(
    addon, api, baked_scene, tmp_path, view_transform
):
    """The 3D view's overlay is shown as written^(1/2.2) without the view transform (Blender's
    OCIO_ProcessColor); drawn with the table, an object must look as ``save_render`` shows it."""
    import gpu

    viewport = importlib.import_module(addon.__name__ + ".gpu_shaders.viewport")
    render = importlib.import_module(addon.__name__ + ".gpu_shaders.render")
    display = importlib.import_module(addon.__name__ + ".gpu_shaders.display")
    scene = bpy.context.scene
    try:
        scene.view_settings.view_transform = view_transform
    except TypeError:
        pytest.skip(f"no {view_transform} view transform in this Blender")
    monkey, _ = baked_scene
    api.bake([monkey], method="SHADOWED", lmax=4, samples=64, adaptive=False)
    scene.prt.display_background = "MAP"
    scene.view_settings.exposure = 0.7  # the view's exposure is part of the transform too
    width, height = 40, 30
    view_projection = render.camera_view_projection(
        bpy.context.evaluated_depsgraph_get(), scene.camera, width, height
    )

    def draw(lut):
        offscreen = gpu.types.GPUOffScreen(width, height, format="RGBA32F")
        try:
            with offscreen.bind():
                framebuffer = gpu.state.active_framebuffer_get()
                framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
                viewport.draw_scene(bpy.context, view_projection, display_lut=lut)
                written = np.array(framebuffer.read_color(0, 0, width, height, 4, 0, "FLOAT").to_list())
        finally:
            offscreen.free()
        written = written.reshape(height, width, 4)[::-1, :, :3]  # row 0 at the top
        return np.clip(written, 0.0, 1.0) ** (1.0 / display.OVERLAY_GAMMA)  # what the 3D view shows

    lut = display.texture_for(scene, build=True)
    shown = draw(lut)
    linear = api.render([monkey], width=width, height=height, background="MAP", samples=1)  # as the view
    path = str(tmp_path / "expected.png")
    render.write_view_transformed(linear, path, scene, depth="16")
    expected = load_png(path, encoded=True)
    difference = np.abs(shown - expected)
    print(
        f"{view_transform}: viewport vs save_render, mean {difference.mean():.5f},"
        f" p99 {np.percentile(difference, 99):.5f}, max {difference.max():.5f} (display values)"
    )
    assert difference.mean() < 0.003  # 0.0003 to 0.0011 measured (llvmpipe, 5.3)
    assert np.percentile(difference, 99) < 0.01  # under 3/255
    untransformed = draw(None)  # what the 3D view would show without the table
    if view_transform == "Standard":  # near sRGB: only the exposure, which both paths apply
        assert np.abs(untransformed - expected).mean() < 0.02
    else:
        assert np.abs(untransformed - expected).mean() > 0.02
    assert display.texture_for(scene) is lut  # cached while the settings stay
    scene.view_settings.exposure = 0.0
    # In a draw callback the table cannot be made (it writes ID data): a timer makes it.
    assert display.texture_for(scene) is None
    assert bpy.app.timers.is_registered(display.run_pending)
    display.run_pending()
    assert display.texture_for(scene) is not None and display.texture_for(scene) is not lut
    bpy.app.timers.unregister(display.run_pending)


def test_lmax_20_bakes_stores_and_draws(api, baked_scene):
    """The hard case of a high order end to end: 441 coefficients in 28 attributes, a 441-entry
    uniform buffer, and the GPU equal to the CPU relight."""
    monkey, _ = baked_scene
    api.bake([monkey], method="SHADOWED", lmax=20, samples=128, adaptive=False)
    names = [a.name for a in bpy.data.objects[monkey].data.attributes if a.name.startswith("prt_")]
    assert len(names) == 28  # ceil(441 / 16) FLOAT4X4 attributes
    cpu, gpu_values = api.relight(monkey), api.gpu_relight(monkey)
    assert np.isfinite(cpu).all()
    np.testing.assert_allclose(gpu_values, cpu, atol=1e-5 * cpu.max())
    assert api.render([monkey], width=16, height=16)[..., 3].max() == 1.0


#: A toy method as a package of its own (docs/architecture.md walks through it).
TOY = pathlib.Path(__file__).parents[1] / "toy_method"


def test_a_method_package_bakes_under_auto_draws_saves_reloads_and_shows(addon, api, baked_scene, tmp_path):
    """docs/architecture.md's walk-through: a method is one package and the line that loads it.
    Auto bakes with it the object that needs its effect, the GPU draws it as its CPU relight, its
    rotation rule holds, it is saved, reloaded and shown, and the Bake button offers it."""
    methods = importlib.import_module(addon.__name__ + ".prt_addon.methods")
    loaded = methods.load(TOY)  # the one registration line
    try:
        monkey, _ = baked_scene
        bpy.ops.mesh.primitive_uv_sphere_add(location=(0.0, 300.0, 5.0))  # nothing near it
        bpy.context.object.data.materials.append(scenes.principled(bpy, "Red", (0.9, 0.05, 0.05)))
        ball = bpy.context.object.name
        report = api.bake([monkey, ball], target=0.05, adaptive=False)
        assert report["objects"][ball]["method"] == "TEST_POSTER", report["objects"][ball]["reasons"]
        assert report["objects"][ball]["reasons"]["poster"].startswith("one flat colour of saturation 94%")
        assert report["objects"][monkey]["method"] != "TEST_POSTER"
        cpu = api.relight(ball, rotation=0.3)
        np.testing.assert_allclose(api.gpu_relight(ball, rotation=0.3), cpu, rtol=0, atol=1e-5 * cpu.max())
        obj = bpy.data.objects[ball]
        obj.rotation_euler[2] += 0.7  # turned about Z: a lone object keeps its bake
        assert api.bake_status(ball)[0] == "BAKED"
        obj.rotation_euler[0] += 0.3  # tilted: the method turns about Z only
        state, why = api.bake_status(ball)
        assert state == "STALE" and "its Poster bake turns with it about Z only" in why
        obj.rotation_euler[0] -= 0.3
        obj.rotation_euler[2] -= 0.7
        path = tmp_path / "toy.blend"
        bpy.ops.wm.save_as_mainfile(filepath=str(path))
        bpy.ops.wm.open_mainfile(filepath=str(path))
        summary = f"poster, {report['lmax'] + 1} SH bands"
        assert api.bake_status(ball) == ("BAKED", summary)
        np.testing.assert_allclose(api.relight(ball, rotation=0.3), cpu, rtol=1e-6, atol=1e-7)
        bpy.context.view_layer.objects.active = bpy.data.objects[ball]
        layout = _Layout()
        for panel in ("PRT_PT_bake", "PRT_PT_display", "PRT_PT_object"):
            getattr(bpy.types, panel).draw(type("Panel", (), {"layout": layout})(), bpy.context)
        assert any(summary in text for text in layout.texts)
        assert any("Poster: one flat colour" in text for text in layout.texts)
        bpy.context.scene.prt.bake_method = "TEST_POSTER"  # the Bake panel's list has it
        bpy.ops.object.select_all(action="DESELECT")
        bpy.data.objects[monkey].select_set(True)
        assert bpy.ops.prt.bake(target="SELECTED") == {"FINISHED"}
        assert api.read_bake(monkey)["method"] == "TEST_POSTER"
        # against an independent value: the unshadowed bake's irradiance through E^2 / (E + 1)
        api.bake([ball], method="UNSHADOWED", lmax=report["lmax"], adaptive=False)
        albedo = api.read_bake(ball)["albedo"]
        irradiance = api.relight(ball, rotation=0.3) * np.pi / albedo
        expected = albedo / np.pi * irradiance**2 / (irradiance + 1.0)
        np.testing.assert_allclose(cpu, expected, rtol=1e-5, atol=1e-6 * expected.max())
    finally:
        methods.unload(loaded)


class _Layout:
    """Records the labels a panel draws."""

    def __init__(self):
        self.texts = []
        self.enabled = True

    def label(self, text="", **_kwargs):
        self.texts.append(text)

    def prop(self, *args, **kwargs):
        pass

    def operator(self, *args, **kwargs):
        return type("OperatorProperties", (), {})()

    def row(self, **kwargs):
        return self

    def column(self, **kwargs):
        return self

    def template_list(self, *args, **kwargs):
        pass
