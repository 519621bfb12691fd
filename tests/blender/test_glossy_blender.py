"""The glossy method in Blender: Auto picks it for a metal, relighting toward a camera or a
point, the tables surviving save and reload, staleness on a roughness change, the roughness
clamp's warning, the panels' sizes and reasons, and clear errors."""

import bpy
import numpy as np
import pytest
import scenes
from helpers import bundled_hdris


def gold(roughness=0.4):
    material = scenes.principled(bpy, "Gold", (1.0, 0.766, 0.336))
    bsdf = material.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Metallic"].default_value = 1.0
    bsdf.inputs["Roughness"].default_value = roughness
    return material


@pytest.fixture
def gold_scene(empty_scene):
    monkey, plane = scenes.suzanne_on_plane(bpy, subdivisions=0)
    bpy.data.objects[monkey].data.materials[0] = gold()
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    bpy.ops.object.camera_add(location=(1.7, -3.6, 1.4), rotation=(np.radians(75), 0, np.radians(25)))
    bpy.context.scene.camera = bpy.context.object
    return monkey, plane


def test_auto_bakes_the_metal_glossy_and_relights_it_toward_the_camera(api, gold_scene, tmp_path):
    monkey, plane = gold_scene
    report = api.bake([monkey, plane], lmax=4, samples=64, bounces=1)
    entry = report["objects"][monkey]
    assert entry["method"] == "GLOSSY", entry["reasons"]
    assert "a metal" in entry["reasons"]["surface"]
    assert "glossy band limit" in entry["reasons"]["glossy_lmax"]
    assert "clusters x" in entry["reasons"]["compression"] and "MB" in entry["reasons"]["compression"]
    # the ground is a rough dielectric: diffuse transfer, with its reason
    assert report["objects"][plane]["method"] != "GLOSSY"
    assert "diffuse transfer suffices" in report["objects"][plane]["reasons"]["surface"]

    camera = bpy.context.scene.camera
    toward_camera = api.relight(monkey)
    np.testing.assert_array_equal(api.relight(monkey, view=camera), toward_camera)
    np.testing.assert_array_equal(api.relight(monkey, view=camera.name), toward_camera)
    np.testing.assert_allclose(api.relight(monkey, view=tuple(camera.location)), toward_camera, rtol=1e-6)
    elsewhere = api.relight(monkey, view=(-3.0, 2.0, 1.0))
    assert np.abs(elsewhere - toward_camera).max() > 0.05 * toward_camera.max()
    ground = api.relight(plane)
    np.testing.assert_array_equal(api.relight(plane, view=(-3.0, 2.0, 1.0)), ground)  # diffuse: no view

    path = str(tmp_path / "glossy.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    assert api.bake_status(monkey)[0] == "BAKED"
    np.testing.assert_array_equal(api.relight(monkey), toward_camera)

    bsdf = bpy.data.materials["Gold"].node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Roughness"].default_value = 0.7
    state, reason = api.bake_status(monkey)
    assert state == "STALE" and "Roughness" in reason
    assert api.bake_status(plane)[0] == "BAKED"  # the ground's own materials did not change

    bpy.context.scene.camera = None
    with pytest.raises(ValueError, match=f"object '{monkey}'.*view"):
        api.relight(monkey)
    api.relight(plane)  # a diffuse object needs no camera


def test_a_mirror_reflects_sharply_or_is_clamped_with_a_warning_and_the_panels_show_its_sizes(
    addon, api, gold_scene
):
    monkey, _ = gold_scene
    bpy.data.materials["Gold"].node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 0.0
    report = api.bake([monkey], method="GLOSSY", lmax=4, samples=32, bounces=0)
    assert not [w for w in report["warnings"] if "sharper than glossy lmax" in w]
    assert "prefiltered lookup" in report["objects"][monkey]["reasons"]["glossy_lmax"]
    assert api.read_bake(monkey)["options"]["sharp"] is True
    options = {"sharp_reflections": False}
    report = api.bake([monkey], method="GLOSSY", lmax=4, samples=32, bounces=0, options=options)
    warnings = [w for w in report["warnings"] if "sharper than glossy lmax" in w]
    assert len(warnings) == 1 and f"'{monkey}'" in warnings[0]
    options = api.read_bake(monkey)["options"]
    assert options["compressed_mb"] > 0 and options["matrices_mb"] > 0

    from test_addon import _FakeLayout

    bpy.context.view_layer.objects.active = bpy.data.objects[monkey]
    texts = []
    for name in ("PRT_PT_display", "PRT_PT_object"):
        fake = type("FakePanel", (), {"layout": _FakeLayout()})()
        getattr(bpy.types, name).draw(fake, bpy.context)
        texts += [kw.get("text", "") for kind, _, kw in fake.layout.calls if kind == "label"]
    assert any("of transfer matrices before compression" in t for t in texts), texts
    assert any(t.startswith("Glossy lmax:") or "glossy band limit" in t for t in texts), texts


def test_a_textured_metallic_roughness_map_reaches_the_glossy_bake(api, gold_scene):
    """glTF's metallic-roughness image (Separate Color, a Math factor) on Suzanne: the bake
    reads it per corner (no warning that it is textured), keeps at most MAX_LOBE_ROWS lobes
    and relights differently from the material's unlinked values; editing the image's chain
    makes the bake stale."""
    from test_textures import _metal_rough_image, _metal_rough_material

    monkey, _ = gold_scene
    obj = bpy.data.objects[monkey]
    flat = api.bake([monkey], method="GLOSSY", lmax=4, samples=32, bounces=0)
    assert not [w for w in flat["warnings"] if "textured" in w]
    plain = api.relight(monkey)
    material = _metal_rough_material(_metal_rough_image())
    bsdf = material.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (1.0, 0.766, 0.336, 1.0)
    obj.data.materials[0] = material
    report = api.bake([monkey], method="GLOSSY", lmax=4, samples=32, bounces=0)
    assert not [w for w in report["warnings"] if "Metallic" in w or "Roughness" in w], report["warnings"]
    textured = api.relight(monkey)
    assert np.isfinite(textured).all() and (textured >= 0).all()
    assert np.abs(textured - plain).mean() > 0.05 * plain.mean()
    assert api.bake_status(monkey)[0] == "BAKED"
    material.node_tree.nodes["Math"].inputs[1].default_value = 0.3
    assert api.bake_status(monkey)[0] == "STALE"
