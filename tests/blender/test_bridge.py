"""The Blender bridge: the World walker, the image and projection caches, the bake record and
its schema versions, deleting a bake, and Ctrl-C during a background bake."""

import importlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import bpy
import numpy as np
import pytest
import scenes
from helpers import ROOT, bundled_hdris

DATA = os.path.join(ROOT, "tests", "data")


@pytest.fixture
def world(addon):
    return importlib.import_module(addon.__name__ + ".bridge.world")


@pytest.fixture(autouse=True)
def _quiet_negative_pixels():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the bundled maps have a few negative pixels
        yield


def tree():
    return bpy.context.scene.world.node_tree


# -- the World walker -------------------------------------------------------------------------


def test_the_walker_follows_the_chain_the_render_uses(empty_scene, world):
    scenes.environment_world(bpy, bundled_hdris()["forest"], rotation_z=0.3, strength=2.5)
    nodes, links = tree().nodes, tree().links
    # an Environment Texture that nothing renders, before the one the World shows in node order
    decoy = nodes.new("ShaderNodeTexEnvironment")
    decoy.image = bpy.data.images.load(bundled_hdris()["city"])
    old = next(n for n in nodes if n.type == "TEX_ENVIRONMENT" and n != decoy)
    shown = nodes.new("ShaderNodeTexEnvironment")
    shown.image = old.image
    links.new(old.inputs["Vector"].links[0].from_socket, shown.inputs["Vector"])
    links.new(shown.outputs["Color"], nodes["Background"].inputs["Color"])
    nodes.remove(old)
    assert [n for n in nodes if n.type == "TEX_ENVIRONMENT"][0] == decoy
    env = world.find(empty_scene)
    assert env.image.name == "forest.exr" and env.mapping is not None
    assert env.mapping_z == pytest.approx(0.3) and env.strength == 2.5 and env.ignored == []
    empty_scene.prt.env_rotation = 1.25  # the slider moves the Mapping node the lighting reads
    mapping = tree().nodes[env.mapping]
    assert mapping.inputs["Rotation"].default_value[2] == pytest.approx(1.25)
    assert world.find(empty_scene).mapping_z == pytest.approx(1.25)


def test_a_mix_of_backgrounds_uses_the_environment_and_says_what_it_ignores(empty_scene, world):
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    nodes, links = tree().nodes, tree().links
    output = next(n for n in nodes if n.type == "OUTPUT_WORLD")
    plain = nodes.new("ShaderNodeBackground")
    mix = nodes.new("ShaderNodeMixShader")
    links.new(plain.outputs["Background"], mix.inputs[1])
    links.new(nodes["Background"].outputs["Background"], mix.inputs[2])
    links.new(mix.outputs["Shader"], output.inputs["Surface"])
    env = world.find(empty_scene)
    assert env.image.name == "forest.exr"
    assert any("mix of backgrounds" in note for note in env.ignored)


def test_texture_mapping_turns_the_other_way_and_linked_rotations_are_named(empty_scene, world):
    scenes.environment_world(bpy, bundled_hdris()["forest"], rotation_z=0.4)
    mapping = next(n for n in tree().nodes if n.type == "MAPPING")
    mapping.vector_type = "TEXTURE"  # applies the inverse transform (checked against Cycles elsewhere)
    assert world.find(empty_scene).mapping_z == pytest.approx(-0.4)
    empty_scene.prt.env_rotation = 0.9
    assert mapping.inputs["Rotation"].default_value[2] == pytest.approx(-0.9)
    mapping.vector_type = "POINT"
    mapping.inputs["Rotation"].default_value = (0.2, 0.0, 0.4)
    assert any("X and Y rotations" in note for note in world.find(empty_scene).ignored)
    value = tree().nodes.new("ShaderNodeCombineXYZ")
    tree().links.new(value.outputs[0], mapping.inputs["Rotation"])
    env = world.find(empty_scene)
    assert env.mapping_z == 0.0 and any("driven by a link" in note for note in env.ignored)
    assert world.set_mapping_rotation(empty_scene, 1.0) is False  # the rotation cannot reach it


def test_no_world_output_or_image_means_no_environment(empty_scene, world):
    assert world.find(empty_scene) is None  # the empty factory scene has no World
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    texture = next(n for n in tree().nodes if n.type == "TEX_ENVIRONMENT")
    texture.image = None
    assert world.find(empty_scene).image is None
    with pytest.raises(ValueError, match="no Environment Texture with an image"):
        world.source(empty_scene)
    output = next(n for n in tree().nodes if n.type == "OUTPUT_WORLD")
    tree().links.remove(output.inputs["Surface"].links[0])
    assert world.find(empty_scene) is None


# -- caches ----------------------------------------------------------------------------------------


def test_caches_are_bounded_and_cleared_on_load_and_unregister(empty_scene, world, addon):
    import blender_session

    for name in list(bundled_hdris())[:6]:
        world.image_array(bpy.data.images.load(bundled_hdris()[name]))
    assert world.cache_sizes()[0] == world.MAX_IMAGES
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert world.cache_sizes() == (0, 0)
    world.image_array(bpy.data.images.load(bundled_hdris()["forest"]))
    assert world.cache_sizes()[0] == 1
    blender_session.disable(addon.__name__)
    try:
        assert world.cache_sizes() == (0, 0)
    finally:
        blender_session.enable(addon.__name__)


def test_a_repainted_or_reloaded_image_is_read_again(empty_scene, api):
    monkey, _ = scenes.suzanne_on_plane(bpy, subdivisions=0)
    scenes.environment_world(bpy, bundled_hdris()["courtyard"])
    api.bake([monkey], mode="UNSHADOWED", lmax=2)
    before = api.relight(monkey)
    image = next(n for n in tree().nodes if n.type == "TEX_ENVIRONMENT").image
    pixels = np.empty(len(image.pixels), dtype=np.float32)
    image.pixels.foreach_get(pixels)
    image.pixels.foreach_set(pixels * 2.0)  # "repaint": twice as bright
    np.testing.assert_allclose(api.relight(monkey), 2.0 * before, rtol=1e-5, atol=1e-6)
    image.reload()  # back to the file
    np.testing.assert_allclose(api.relight(monkey), before, rtol=1e-6, atol=1e-7)


# -- the bake record --------------------------------------------------------------------------------


def test_a_file_baked_by_the_first_release_still_relights(addon, api, storage):
    """tests/data/legacy_v1.blend: a red ball on a grey plane baked INTERREFLECTED at lmax 2 by
    the first release (separate baked_* properties, record schema 1), with its relight saved."""
    bpy.ops.wm.open_mainfile(filepath=os.path.join(DATA, "legacy_v1.blend"))
    ball = bpy.data.objects["Ball"]
    record = storage.read_record(ball)
    assert (
        record.schema == 1 and record.method == "INTERREFLECTED" and record.lmax == 2 and record.channels == 3
    )
    assert [name for name, _ in record.blocks] == ["prt_R0", "prt_G0", "prt_B0"]
    assert api.bake_status("Ball") == ("BAKED", "interreflected, lmax 2, 64 samples, 1 bounce")
    expected = np.load(os.path.join(DATA, "legacy_v1.relight.npy"))
    # the file's World pointed at the bundled courtyard.exr, turned 0.4 by its Mapping node
    relit = api.relight("Ball", environment=bundled_hdris()["courtyard"], rotation=0.7)
    np.testing.assert_allclose(relit, expected, rtol=1e-5, atol=1e-6)
    api.bake(["Ball"], mode="SHADOWED", lmax=2, samples=16)  # a new bake writes schema 2
    assert storage.read_record(ball).schema == storage.SCHEMA == 2


def test_a_record_from_a_newer_add_on_is_refused_clearly(empty_scene, api, storage):
    monkey, _ = scenes.suzanne_on_plane(bpy, subdivisions=0)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    api.bake([monkey], mode="UNSHADOWED", lmax=2)
    obj = bpy.data.objects[monkey]
    data = json.loads(obj.prt.bake_record)
    data["schema"] = storage.SCHEMA + 1
    obj.prt.bake_record = json.dumps(data)
    with pytest.raises(ValueError, match=f"object '{monkey}': its bake was made by a newer add-on"):
        api.relight(monkey)
    state, reason = api.bake_status(monkey)
    assert state == "STALE" and "newer add-on" in reason


def test_delete_bake_removes_attributes_companion_and_record(empty_scene, api):
    monkey, plane = scenes.suzanne_on_plane(bpy, subdivisions=0)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    bpy.data.objects[monkey].modifiers.new("Subdivision", "SUBSURF").levels = 1
    api.bake([monkey, plane], mode="SHADOWED", lmax=2, samples=16)
    meshes = len(bpy.data.meshes)
    assert api.delete_bake(monkey) is True and api.delete_bake(plane) is True
    assert len(bpy.data.meshes) == meshes - 1  # the companion mesh is gone
    for name in (monkey, plane):
        obj = bpy.data.objects[name]
        assert not obj.prt.is_baked and obj.prt.bake_record == "" and obj.prt.transfer_mesh is None
        assert not [a for a in obj.data.attributes if a.name.startswith("prt_")]
        assert api.bake_status(name)[0] == "NOT_BAKED"
    assert api.delete_bake(monkey) is False


# -- Ctrl-C in background Blender ---------------------------------------------------------------------

SCRIPT = """
import sys
import bpy
import scenes
from bundled import bundled_hdris

bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
scenes.environment_world(bpy, bundled_hdris()["forest"])
scenes.suzanne_on_plane(bpy, subdivisions=3)
settings = bpy.context.scene.prt
settings.bake_mode, settings.bake_auto_lmax, settings.bake_lmax = "SHADOWED", False, 6
settings.bake_auto_samples, settings.bake_samples = False, 4096
try:
    bpy.ops.prt.bake(target="ALL")
finally:
    print("baked objects:", [o.name for o in bpy.data.objects if o.prt.is_baked], flush=True)
print("the script went on", flush=True)
"""


@pytest.mark.slow
def test_ctrl_c_during_a_background_bake_stops_the_script_and_changes_nothing(tmp_path):
    script = tmp_path / "bake.py"
    script.write_text(textwrap.dedent(SCRIPT))
    proc = subprocess.Popen(
        [sys.executable, os.path.join(ROOT, "tools", "run_script.py"), str(script)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines, sent = [], None
    for line in proc.stdout:
        lines.append(line)
        if line.startswith("Bake: baking"):  # the long part has started
            proc.send_signal(signal.SIGINT)
            sent = time.perf_counter()
            break
    out, err = proc.communicate(timeout=120)
    assert sent is not None, "".join(lines) + out + err
    stopped_after = time.perf_counter() - sent
    out = "".join(lines) + out
    assert proc.returncode != 0, out
    assert "Bake interrupted by Ctrl-C; nothing was changed" in err
    assert "baked objects: []" in out and "the script went on" not in out
    assert "Bake: baking 100%" not in out and stopped_after < 20
