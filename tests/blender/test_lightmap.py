"""Lighting to Image: the relit radiance baked into a UV map's image, with the detail of a
refined object and the albedo per texel, padded across charts."""

import os

import bpy
import numpy as np
import pytest
import scenes

# A checker on a plane under a uniform sky of 1: each texel's radiance is its albedo (an
# unshadowed plane's irradiance is pi); away from the squares' edges exactly, in float32.
CHECKER_RTOL = 1e-4


def checker_plane(size=64, square=8):
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.object
    image, rgba = scenes.checker(bpy, "checker", size, square, tint=(1.0, 0.7, 0.4))
    material = bpy.data.materials.new("checker")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    scenes.link_image(material, image, "Base Color")
    scenes.assign(plane, material)
    return plane, rgba


def pixels(name):
    image = bpy.data.images[name]
    width, height = image.size
    values = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(values)
    return values.reshape(height, width, 4)


def test_a_checker_is_baked_per_texel_into_the_planes_own_uv_map(api, empty_scene, tmp_path):
    plane, rgba = checker_plane()
    scenes.sun_world(bpy, sun=1.0, sky=1.0, width=64)
    api.bake([plane.name], method="UNSHADOWED", lmax=2)
    path = str(tmp_path / "lighting.exr")
    result = api.export_image(plane.name, size=256, uv_map="UVMap", path=path)
    assert result["uv_map"] == "UVMap" and not result["made_uv_map"] and result["coverage"] == 1.0
    assert os.path.getsize(path) > 0
    baked = pixels(result["image"])[..., :3]
    expected = np.repeat(np.repeat(rgba[..., :3], 4, axis=0), 4, axis=1)  # 64 texels to 256
    y, x = np.mgrid[0:256, 0:256]
    inner = ((x % 32) > 1) & ((x % 32) < 30) & ((y % 32) > 1) & ((y % 32) < 30)
    np.testing.assert_allclose(baked[inner], expected[inner], rtol=CHECKER_RTOL)


def test_a_refined_ground_keeps_its_shadow_in_a_lightmap_pack_uv_map(api, empty_scene):
    bpy.ops.mesh.primitive_plane_add(size=6.0)
    ground = bpy.context.object
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.0, 0.0, 1.1))
    scenes.sun_world(bpy, elevation=55.0, azimuth=30.0)
    report = api.bake([ground.name], method="SHADOWED", lmax=4, samples=64, limits={ground.name: (600, 0.0)})
    assert report["objects"][ground.name]["detail"]["added"] > 0
    result = api.export_image(ground.name, size=256)
    assert result["made_uv_map"] and result["uv_map"] == "PRT Lightmap"
    assert ground.data.uv_layers.active.name == "UVMap"  # the artist's textures keep their map
    assert result["padding"] == 2 and result["coverage"] > 0.5
    light = pixels(result["image"])[..., :3].mean(axis=-1)
    inside = light > 0
    # the box's shadow, between the plane's 4 corners: only the refined vertices hold it
    assert light[inside].min() < 0.5 * np.median(light[inside])
    again = api.export_image(ground.name, size=256)  # the map made before is used again
    assert not again["made_uv_map"] and len(ground.data.uv_layers) == 2


def test_padding_grows_each_chart_and_bad_requests_are_refused(api, empty_scene, tmp_path):
    bpy.ops.mesh.primitive_cube_add()  # six charts in a lightmap pack
    cube = bpy.context.object
    scenes.sun_world(bpy, sun=1.0, sky=1.0, width=64)
    api.bake([cube.name], method="UNSHADOWED", lmax=2)
    # a file that cannot be written: refused after the UV map was made, which goes again
    (tmp_path / "taken").write_text("a file, not a folder")
    images = set(bpy.data.images.keys())
    with pytest.raises(OSError):
        api.export_image(cube.name, size=256, path=str(tmp_path / "taken" / "lighting.exr"))
    assert [layer.name for layer in cube.data.uv_layers] == ["UVMap"]
    assert set(bpy.data.images.keys()) == images
    result = api.export_image(cube.name, size=512)
    image = pixels(result["image"])
    assert result["padding"] == 4 and 0.3 < result["coverage"] < 1.0
    assert (image[..., :3].max(axis=-1) > 0).mean() > result["coverage"]  # the padding beyond the charts
    with pytest.raises(ValueError, match="size must be one of"):
        api.export_image(cube.name, size=300)
    with pytest.raises(ValueError, match=rf"object '{cube.name}' has no UV map 'Nope'"):
        api.export_image(cube.name, uv_map="Nope")
    with pytest.raises(ValueError, match="writes .exr or .png"):
        api.export_image(cube.name, path="lighting.jpg")
    bpy.ops.mesh.primitive_plane_add()
    with pytest.raises(ValueError, match="has no PRT bake"):
        api.export_image(bpy.context.object.name)
