"""The SH core against Blender itself: images Blender writes and loads, and Cycles as the
reference for the equirectangular layout and the Mapping node's rotation sense."""

import importlib
import math
import warnings

import bpy
import numpy as np
import pytest
import scenes
from helpers import bundled_hdris

from prt_addon import envmap, sh


@pytest.fixture
def environment(addon):
    return importlib.import_module(addon.__name__ + ".bridge.world")


def test_blender_written_hdr_reads_back_as_blender_reads_it(empty_scene, tmp_path):
    rng = np.random.default_rng(2)
    w, h = 40, 20
    pixels = np.ones((h, w, 4), dtype=np.float32)
    pixels[..., :3] = rng.uniform(0.0, 80.0, size=(h, w, 3))
    pixels[3, :, :3] = [0.5, 0.25, 2.0]  # runs, for Blender's run-length encoder
    image = bpy.data.images.new("hdr", w, h, float_buffer=True)
    image.pixels.foreach_set(pixels.ravel())  # bottom-up
    path = str(tmp_path / "blender.hdr")
    empty_scene.render.image_settings.file_format = "HDR"
    image.save_render(path, scene=empty_scene)  # linear RGBE, run-length encoded
    loaded = envmap.load(path)
    reread = bpy.data.images.load(path)
    blender = np.empty(w * h * 4, dtype=np.float32)
    reread.pixels.foreach_get(blender)
    np.testing.assert_array_equal(
        loaded, blender.reshape(h, w, 4)[::-1, :, :3]
    )  # Blender's decoding, exactly
    step = pixels[::-1, :, :3].max(axis=-1, keepdims=True) / 128
    assert np.all(np.abs(loaded - pixels[::-1, :, :3]) <= step)


def test_image_datablock_matches_the_file_loader(empty_scene, environment):
    path = bundled_hdris()["courtyard"]
    image = bpy.data.images.load(path)
    with warnings.catch_warnings():
        # The add-on's copy of the engine has its own EnvmapWarning class; filter its base.
        warnings.simplefilter("ignore", UserWarning)
        from_datablock = environment.image_to_array(image)
        from_file = envmap.load(path)
    assert from_datablock.shape == (512, 1024, 3)
    np.testing.assert_allclose(from_datablock, from_file, rtol=1e-6, atol=1e-7)


def test_missing_image_file_is_a_clear_error(empty_scene, environment, tmp_path):
    image = bpy.data.images.new("placeholder", 4, 4, float_buffer=True)
    image.source = "FILE"
    image.filepath = str(tmp_path / "gone.exr")
    with pytest.raises(ValueError, match="image 'placeholder' has no pixels"):
        environment.image_to_array(image)


def cycles_diffuse_bake(hdri_path, mapping_z, samples=48, vector_type="POINT"):
    """Bake DIFFUSE (direct + indirect, no colour) of a lone sphere to vertex colours."""
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_uv_sphere_add(segments=24, ring_count=12, radius=1.0)
    sphere = bpy.context.object
    material = bpy.data.materials.new("white")
    sphere.data.materials.append(material)
    attribute = sphere.data.color_attributes.new("bake", "FLOAT_COLOR", "POINT")
    sphere.data.color_attributes.active_color = attribute

    world = scenes.environment_world(bpy, hdri_path, rotation_z=mapping_z)
    next(n for n in world.node_tree.nodes if n.type == "MAPPING").vector_type = vector_type
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.render.bake.target = "VERTEX_COLORS"
    bpy.ops.object.select_all(action="DESELECT")
    sphere.select_set(True)
    bpy.context.view_layer.objects.active = sphere
    assert bpy.ops.object.bake(
        type="DIFFUSE", pass_filter={"DIRECT", "INDIRECT"}, target="VERTEX_COLORS"
    ) == {"FINISHED"}
    mesh = sphere.data
    colors = np.empty(len(mesh.vertices) * 4, dtype=np.float32)
    attribute = mesh.color_attributes["bake"]
    attribute.data.foreach_get("color", colors)
    normals = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertex_normals.foreach_get("vector", normals)
    return normals.reshape(-1, 3).astype(np.float64), colors.reshape(-1, 4)[:, :3].astype(np.float64)


@pytest.mark.slow
def test_layout_and_mapping_rotation_sense_agree_with_cycles(empty_scene):
    path = bundled_hdris()["sunset"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", envmap.EnvmapWarning)
        coeffs = sh.project_equirect(envmap.load(path), 6)
    results = {}
    for angle in (0.0, 1.1):
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        normals, baked = cycles_diffuse_bake(path, angle)
        errors = {}
        for sense in (+1, -1):
            rotated = sh.rotation_matrix(sh.mapping_node_rotation(sense * angle), 6) @ coeffs
            predicted = sh.reconstruct(sh.irradiance(rotated), normals) / math.pi  # diffuse lighting = E / pi
            errors[sense] = float(np.sqrt(((predicted - baked) ** 2).sum() / (baked**2).sum()))
        results[angle] = errors
    print("relative RMS against Cycles (sense +1 = mapping_node_rotation, -1 = the opposite):", results)
    assert results[0.0][1] < 0.05  # the layout: +X at the centre, +Y a quarter to the left, +Z up
    assert results[1.1][1] < 0.05
    assert results[1.1][-1] > 3 * results[1.1][1]  # the other sense is clearly wrong


@pytest.mark.slow
def test_texture_type_mapping_is_read_in_the_sense_cycles_renders(empty_scene, environment):
    """A Mapping node of type Texture applies the inverse rotation; the World walker reports the
    rotation the lighting must turn by, checked against a Cycles bake."""
    path = bundled_hdris()["sunset"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", envmap.EnvmapWarning)
        coeffs = sh.project_equirect(envmap.load(path), 6)
    normals, baked = cycles_diffuse_bake(path, 1.1, vector_type="TEXTURE")
    found = environment.find(bpy.context.scene)
    assert found.mapping_z == pytest.approx(-1.1)
    errors = {}
    for angle in (found.mapping_z, -found.mapping_z):
        rotated = sh.rotation_matrix(sh.mapping_node_rotation(angle), 6) @ coeffs
        predicted = sh.reconstruct(sh.irradiance(rotated), normals) / math.pi
        errors[angle] = float(np.sqrt(((predicted - baked) ** 2).sum() / (baked**2).sum()))
    assert errors[found.mapping_z] < 0.05 and errors[-found.mapping_z] > 3 * errors[found.mapping_z], errors
