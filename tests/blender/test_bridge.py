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
    assert world.mapping_rotation(empty_scene) is None
    empty_scene.prt.env_rotation = 0.6  # so the slider turns PRT drawing only, and says so
    assert empty_scene.prt.env_rotation == pytest.approx(0.6)


def test_reroutes_are_followed_and_muted_links_are_not(empty_scene, world):
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    nodes, links = tree().nodes, tree().links
    texture = next(n for n in nodes if n.type == "TEX_ENVIRONMENT")
    reroute = nodes.new("NodeReroute")
    links.new(texture.outputs["Color"], reroute.inputs[0])
    link = links.new(reroute.outputs[0], nodes["Background"].inputs["Color"])
    assert world.find(empty_scene).image.name == "forest.exr"
    link.is_muted = True  # the render sees no texture
    assert world.find(empty_scene) is None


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
    api.bake([monkey], method="UNSHADOWED", lmax=2)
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
    assert api.bake_status("Ball") == ("BAKED", "interreflected, 3 SH bands, 64 rays, 1 bounce")
    expected = np.load(os.path.join(DATA, "legacy_v1.relight.npy"))
    # the file's World pointed at the bundled courtyard.exr, turned 0.4 by its Mapping node
    relit = api.relight("Ball", environment=bundled_hdris()["courtyard"], rotation=0.7)
    np.testing.assert_allclose(relit, expected, rtol=1e-5, atol=1e-6)
    api.bake(["Ball"], method="SHADOWED", lmax=2, samples=16)  # a new bake writes schema 2
    assert storage.read_record(ball).schema == storage.records.SCHEMA == 2


def test_a_record_from_a_newer_add_on_is_refused_clearly(empty_scene, api, storage):
    monkey, _ = scenes.suzanne_on_plane(bpy, subdivisions=0)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    api.bake([monkey], method="UNSHADOWED", lmax=2)
    obj = bpy.data.objects[monkey]
    data = json.loads(obj.prt.bake_record)
    data["schema"] = storage.records.SCHEMA + 1
    obj.prt.bake_record = json.dumps(data)
    with pytest.raises(ValueError, match=f"object '{monkey}': its bake was made by a newer add-on"):
        api.relight(monkey)
    state, reason = api.bake_status(monkey)
    assert state == "STALE" and "newer add-on" in reason


def test_bake_settings_saved_under_their_old_names_carry_over(empty_scene, tmp_path):
    """A file saved when Bake Type was ``bake_mode`` and Shadows ``bake_basis`` opens with the
    same choices under the new names (the stored numbers are the same)."""
    settings = bpy.context.scene.prt
    settings["bake_mode"] = 2  # SHADOWED's number
    settings["bake_basis"] = 2  # the third item: always sharp
    path = str(tmp_path / "old_settings.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    settings = bpy.context.scene.prt
    assert settings.bake_method == "SHADOWED" and settings.bake_shadows == "SHARP"
    assert "bake_mode" not in settings.keys() and "bake_basis" not in settings.keys()


def test_codec_tables_are_stored_with_the_mesh_and_survive_save_and_reload(
    empty_scene, api, storage, tmp_path
):
    """Per-object tables of a codec (cluster bases, say) live in an ID property of the mesh."""
    codecs = importlib.import_module(storage.__name__.rsplit(".", 2)[0] + ".prt_addon.codecs")
    monkey, _ = scenes.suzanne_on_plane(bpy, subdivisions=0)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    api.bake([monkey], method="UNSHADOWED", lmax=2)
    obj = bpy.data.objects[monkey]
    record, encoded = storage.read_encoded(obj)
    rng = np.random.default_rng(3)
    tables = {"basis": rng.normal(size=(4, 9, 3)).astype(np.float32), "ids": np.arange(7, dtype=np.int32)}
    with_tables = codecs.Encoded(encoded.codec, encoded.version, encoded.blocks, encoded.meta, tables)
    storage.write(obj, bpy.context.evaluated_depsgraph_get(), with_tables, record)
    before = storage.transfer_bytes(obj)
    path = str(tmp_path / "tables.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects[monkey]
    _, read = storage.read_encoded(obj)
    for name, table in tables.items():
        assert read.tables[name].dtype == table.dtype
        np.testing.assert_array_equal(read.tables[name], table)
    assert (
        storage.transfer_bytes(obj) == before == len(obj.data.vertices) * 64 + 4 * 108 + 4 * 7
    )  # 1 block, 2 tables
    del obj.data[storage.TABLES]
    with pytest.raises(ValueError, match="tables are missing"):
        storage.read_encoded(obj)


def test_delete_bake_removes_attributes_companion_and_record(empty_scene, api):
    monkey, plane = scenes.suzanne_on_plane(bpy, subdivisions=0)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    bpy.data.objects[monkey].modifiers.new("Subdivision", "SUBSURF").levels = 1
    api.bake([monkey, plane], method="SHADOWED", lmax=2, samples=16)  # the plane refined: a companion too
    meshes = len(bpy.data.meshes)
    companions = [bpy.data.objects[name].prt.transfer_mesh for name in (monkey, plane)]
    assert all(companions)
    assert api.delete_bake(monkey) is True and api.delete_bake(plane) is True
    assert len(bpy.data.meshes) == meshes - 2  # the companion meshes are gone
    for name in (monkey, plane):
        obj = bpy.data.objects[name]
        assert not obj.prt.is_baked and obj.prt.bake_record == "" and obj.prt.transfer_mesh is None
        assert not [a for a in obj.data.attributes if a.name.startswith("prt_")]
        assert api.bake_status(name)[0] == "NOT_BAKED"
    assert api.delete_bake(monkey) is False


# -- Ctrl-C in background Blender ---------------------------------------------------------------------

SCRIPT = """
import ctypes
import ctypes.util
import signal
import sys
import bpy
import scenes
from bundled import bundled_hdris

c_signal = ctypes.CDLL(ctypes.util.find_library("c")).signal
c_signal.restype, c_signal.argtypes = ctypes.c_size_t, [ctypes.c_int, ctypes.c_size_t]
if BLENDER_HANDLER:
    # as in `blender -b`: a handler installed in C, under which Ctrl-C raises nothing in Python
    c_signal(signal.SIGINT, signal.SIG_IGN)

bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
scenes.environment_world(bpy, bundled_hdris()["forest"])
scenes.suzanne_on_plane(bpy, subdivisions=3)
settings = bpy.context.scene.prt
settings.bake_method, settings.bake_auto_lmax, settings.bake_lmax = "SHADOWED", False, 6
settings.bake_auto_samples, settings.bake_samples = False, 4096
try:
    bpy.ops.prt.bake(target="ALL")
finally:
    print("baked objects:", [o.name for o in bpy.data.objects if o.prt.is_baked], flush=True)
    if BLENDER_HANDLER:
        print("C handler restored:", c_signal(signal.SIGINT, signal.SIG_IGN) == signal.SIG_IGN, flush=True)
print("the script went on", flush=True)
"""


@pytest.mark.slow
@pytest.mark.parametrize("blender_handler", [False, True], ids=["python-handler", "blender-c-handler"])
def test_ctrl_c_during_a_background_bake_stops_the_script_and_changes_nothing(tmp_path, blender_handler):
    script = tmp_path / "bake.py"
    script.write_text(f"BLENDER_HANDLER = {blender_handler}\n" + textwrap.dedent(SCRIPT))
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
    if blender_handler:
        assert "C handler restored: True" in out  # Blender's own handler is back after the bake
