"""The artist's workflow around a bake: Edit Mode, Load HDRI, Delete Bake, the UI bake that lets
Blender work on, lighting exported to a colour attribute (and through glTF), the overlay's modes."""

import importlib
import json
import os
import struct
import types

import bpy
import numpy as np
import pytest
import scenes
from helpers import bundled_hdris


@pytest.fixture
def small_scene(empty_scene):
    monkey, plane = scenes.suzanne_on_plane(bpy, subdivisions=0)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    return monkey, plane


def mesh_state(obj):
    mesh = obj.data
    co = np.empty(3 * len(mesh.vertices), dtype=np.float64)
    mesh.vertices.foreach_get("co", co)
    return len(mesh.vertices), sorted(a.name for a in mesh.attributes), co.tobytes(), obj.prt.bake_record


# -- Edit Mode --------------------------------------------------------------------------------


def test_a_mesh_in_edit_mode_is_refused_and_left_as_it_was(api, small_scene):
    monkey, _ = small_scene
    obj = bpy.data.objects[monkey]
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    before = mesh_state(obj)
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        with pytest.raises(ValueError, match=f"object '{monkey}' is in Edit Mode"):
            api.bake([monkey], method="SHADOWED", lmax=2, samples=8)
        assert not bpy.ops.prt.bake.poll()
        with pytest.raises(RuntimeError, match="Leave Edit Mode"):
            bpy.ops.prt.bake(target="SELECTED")
        with pytest.raises(ValueError, match="Edit Mode"):
            api.delete_bake(monkey)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
    assert mesh_state(obj) == before


def test_the_bake_operator_refuses_without_an_hdri(empty_scene):
    scenes.suzanne_on_plane(bpy, subdivisions=0)
    assert not bpy.ops.prt.bake.poll()
    with pytest.raises(RuntimeError, match="The World has no HDRI"):
        bpy.ops.prt.bake(target="ALL")


# -- Delete Bake ------------------------------------------------------------------------------


def test_delete_bake_removes_the_selected_or_every_bake(api, small_scene):
    monkey, plane = small_scene
    api.bake([monkey, plane], method="SHADOWED", lmax=2, samples=8)
    bpy.ops.object.select_all(action="DESELECT")
    bpy.data.objects[monkey].select_set(True)
    assert bpy.ops.prt.delete_bake(target="SELECTED") == {"FINISHED"}
    assert api.bake_status(monkey)[0] == "NOT_BAKED" and api.bake_status(plane)[0] == "BAKED"
    assert not any(a.name.startswith("prt_") for a in bpy.data.objects[monkey].data.attributes)
    assert bpy.ops.prt.delete_bake(target="ALL") == {"FINISHED"}
    assert api.bake_status(plane)[0] == "NOT_BAKED"
    assert bpy.ops.prt.delete_bake(target="ALL") == {"CANCELLED"}  # nothing left: says so


# -- Load HDRI --------------------------------------------------------------------------------


def environment_nodes(scene):
    return sorted(n.bl_idname for n in scene.world.node_tree.nodes)


def test_load_hdri_builds_the_world_in_a_file_without_one(api, empty_scene, addon):
    world = importlib.import_module(addon.__name__ + ".bridge.world")
    empty_scene.world = None
    result = api.load_hdri(bundled_hdris()["forest"])
    assert "World" in result["created"]
    found = world.find(empty_scene)
    assert found is not None and found.image.name == result["image"] and found.rotation_reaches_render
    empty_scene.prt.env_rotation = 0.7  # the slider reaches the Mapping node, which renders read
    mapping = empty_scene.world.node_tree.nodes[found.mapping]
    assert mapping.inputs["Rotation"].default_value[2] == pytest.approx(0.7)
    nodes = environment_nodes(empty_scene)
    assert bpy.ops.prt.load_hdri(filepath=bundled_hdris()["city"]) == {"FINISHED"}  # reuses the chain
    assert environment_nodes(empty_scene) == nodes
    assert world.find(empty_scene).image.name.startswith("city")
    assert empty_scene.prt.env_rotation == pytest.approx(0.7)  # the rotation is kept


def test_load_hdri_replaces_a_sky_texture_and_says_so(api, empty_scene, addon):
    world = importlib.import_module(addon.__name__ + ".bridge.world")
    data = bpy.data.worlds.new("Sky")
    if bpy.app.version < (5, 0, 0):
        data.use_nodes = True
    empty_scene.world = data
    tree = data.node_tree
    sky = tree.nodes.new("ShaderNodeTexSky")
    tree.links.new(sky.outputs["Color"], tree.nodes["Background"].inputs["Color"])
    result = api.load_hdri(bundled_hdris()["forest"])
    assert any("Sky Texture node, replaced" in note for note in result["notes"])
    assert world.find(empty_scene).image is not None and sky.name in tree.nodes  # kept, unlinked


@pytest.mark.parametrize("bad", ["missing.exr", "picture.png", "broken.hdr"])
def test_a_bad_hdri_is_a_clear_error_and_changes_nothing(api, empty_scene, tmp_path, bad):
    path = tmp_path / bad
    if bad != "missing.exr":
        path.write_bytes(b"not an image")
    before = (len(bpy.data.worlds), len(bpy.data.images), empty_scene.world)
    with pytest.raises(ValueError, match=bad):
        api.load_hdri(str(path))
    with pytest.raises(RuntimeError, match=bad):
        bpy.ops.prt.load_hdri(filepath=str(path))
    assert (len(bpy.data.worlds), len(bpy.data.images), empty_scene.world) == before


# -- the UI bake ------------------------------------------------------------------------------


def test_the_ui_bake_passes_events_on_and_esc_stops_it(addon, api, small_scene):
    """The modal bake: every event but Esc goes on to Blender; Esc cancels the job; the status
    bar draws a progress bar with the phase and the time left."""
    bake = importlib.import_module(addon.__name__ + ".operators.bake")
    job_module = importlib.import_module(addon.__name__ + ".bridge.job")
    monkey, _ = small_scene
    job = job_module.BakeJob(bpy.context, api.bake_request([monkey], method="SHADOWED", lmax=2, samples=8))
    operator = types.SimpleNamespace(_job=job, _timer=object())
    for kind in ("MOUSEMOVE", "LEFTMOUSE", "G", "WHEELUPMOUSE"):
        event = types.SimpleNamespace(type=kind, value="PRESS", timer=None)
        assert bpy.types.PRT_OT_bake.modal(operator, bpy.context, event) == {"PASS_THROUGH"}, kind
    assert not job.progress.cancelled
    esc = types.SimpleNamespace(type="ESC", value="PRESS", timer=None)
    assert bpy.types.PRT_OT_bake.modal(operator, bpy.context, esc) == {"RUNNING_MODAL"}
    assert job.progress.cancelled
    drawn = []
    layout = types.SimpleNamespace(progress=lambda **kw: drawn.append(kw))
    bake._running["job"] = job
    try:
        assert not bpy.ops.prt.bake.poll()  # one bake at a time
        bake._draw_status(types.SimpleNamespace(layout=layout), bpy.context)
    finally:
        bake._running.clear()
    assert drawn and 0.0 <= drawn[0]["factor"] <= 1.0 and drawn[0]["text"].startswith("Bake:")
    assert "REGISTER" not in bpy.types.PRT_OT_bake.bl_options  # F9 cannot re-run a bake


def test_a_scene_changed_during_the_bake_keeps_what_can_be_stored(addon, api, small_scene):
    """Objects deleted or re-meshed while the bake ran are named in a warning; the others are
    stored and, since the scene changed after it was read, stale."""
    job_module = importlib.import_module(addon.__name__ + ".bridge.job")
    monkey, plane = small_scene
    bpy.ops.mesh.primitive_cube_add(location=(3.0, 0.0, 1.0))
    cube = bpy.context.object.name
    job = job_module.BakeJob(
        bpy.context, api.bake_request([monkey, plane, cube], method="SHADOWED", lmax=2, samples=8)
    )
    job.run()
    bpy.data.objects[plane].location.x += 0.5  # moved: stored, stale
    bpy.data.objects.remove(bpy.data.objects[cube])  # deleted
    obj = bpy.data.objects[monkey]
    obj.data.vertices.add(1)  # other vertices: not stored
    obj.data.update()
    report = job.finish(bpy.context)
    assert set(report["objects"]) == {plane}
    assert any(f"{cube} was deleted during the bake" in w for w in report["warnings"])
    assert any(f"{monkey} changed its vertices" in w for w in report["warnings"])
    assert not obj.prt.is_baked
    assert api.bake_status(plane)[0] == "STALE"


# -- export -----------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["BYTE", "FLOAT"])
def test_lighting_exported_to_a_colour_attribute_is_the_relit_radiance(api, small_scene, kind):
    monkey, _ = small_scene
    report = api.bake([monkey], method="SHADOWED", lmax=4, samples=64)  # the default: with detail
    assert report["objects"][monkey]["detail"]["added"] > 0
    mesh = bpy.data.objects[monkey].data
    radiance = api.relight(monkey, rotation=0.4)[: len(mesh.vertices)]  # the refined rows: its own first
    name = api.export_colors(monkey, kind=kind, rotation=0.4)
    attribute = mesh.color_attributes[name]
    assert attribute.data_type == ("BYTE_COLOR" if kind == "BYTE" else "FLOAT_COLOR")
    assert attribute.domain == "POINT" and mesh.color_attributes.active_color.name == name
    rgba = np.empty(4 * len(mesh.vertices), dtype=np.float32)
    attribute.data.foreach_get("color", rgba)
    got = rgba.reshape(-1, 4)[:, :3]
    if kind == "FLOAT":
        np.testing.assert_allclose(got, radiance, rtol=1e-6, atol=1e-7)
    else:  # 8-bit sRGB: half a step of the encoding, above 1 clipped
        np.testing.assert_allclose(got, np.clip(radiance, 0, 1), rtol=0.03, atol=2e-3)
    assert api.bake_status(monkey)[0] == "BAKED"  # the colours do not make the bake stale


def test_export_refuses_what_it_cannot_write(api, small_scene):
    monkey, plane = small_scene
    with pytest.raises(ValueError, match="has no PRT bake"):
        api.export_colors(monkey)
    bpy.data.objects[monkey].modifiers.new("Subdivision", "SUBSURF").levels = 1
    api.bake([monkey], method="SHADOWED", lmax=2, samples=8)
    with pytest.raises(ValueError, match="apply the modifiers"):
        api.export_colors(monkey)
    with pytest.raises(ValueError, match="kind must be"):
        api.export_colors(plane, kind="HALF")


def read_gltf_colours(path):
    """POSITION and COLOR_0 of every primitive of a .gltf with its .bin beside it."""
    with open(path) as f:
        doc = json.load(f)
    buffers = [open(os.path.join(os.path.dirname(path), b["uri"]), "rb").read() for b in doc["buffers"]]
    sizes = {"VEC3": 3, "VEC4": 4}
    formats = {5126: ("f", 4, 1.0), 5123: ("H", 2, 65535.0), 5121: ("B", 1, 255.0)}

    def accessor(index):
        acc = doc["accessors"][index]
        view = doc["bufferViews"][acc["bufferView"]]
        fmt, width, scale = formats[acc["componentType"]]
        count, n = acc["count"], sizes[acc["type"]]
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        stride = view.get("byteStride", width * n)
        data = buffers[view["buffer"]]
        rows = [struct.unpack_from(f"<{n}{fmt}", data, start + k * stride) for k in range(count)]
        values = np.array(rows, dtype=np.float64)
        return values / scale if acc.get("normalized") else values

    positions, colours = [], []
    for mesh in doc["meshes"]:
        for primitive in mesh["primitives"]:
            positions.append(accessor(primitive["attributes"]["POSITION"]))
            colours.append(accessor(primitive["attributes"]["COLOR_0"])[:, :3])
    return np.concatenate(positions), np.concatenate(colours)


def test_exported_lighting_reaches_gltf(api, small_scene, tmp_path):
    """Blender's own glTF exporter writes the baked lighting as COLOR_0 (linear, per glTF)."""
    import addon_utils

    addon_utils.enable("io_scene_gltf2", default_set=True)
    monkey, _ = small_scene
    api.bake([monkey], method="SHADOWED", lmax=4, samples=64)
    radiance = np.clip(api.relight(monkey), 0.0, 1.0)
    api.export_colors(monkey, kind="FLOAT")
    obj = bpy.data.objects[monkey]
    bpy.ops.object.select_all(action="DESELECT")
    obj.select_set(True)
    path = str(tmp_path / "monkey.gltf")
    options = {"filepath": path, "export_format": "GLTF_SEPARATE", "use_selection": True}
    props = bpy.ops.export_scene.gltf.get_rna_type().properties
    if "export_vertex_color" in props:  # Blender 4.2+
        options["export_vertex_color"] = "ACTIVE"
    else:
        options["export_colors"] = True
    assert bpy.ops.export_scene.gltf(**options) == {"FINISHED"}
    positions, colours = read_gltf_colours(path)
    co = np.empty(3 * len(obj.data.vertices))
    obj.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    gltf_in_blender = positions[:, [0, 2, 1]] * np.array([1.0, -1.0, 1.0])  # glTF is Y-up
    distances = ((gltf_in_blender[:, None, :] - co[None, :, :]) ** 2).sum(axis=2)
    nearest = distances.argmin(axis=1)
    assert np.sqrt(distances.min(axis=1)).max() < 1e-4
    # Suzanne has vertices at the same place with different normals (and light): compare where
    # the position names one vertex
    apart = ((co[:, None, :] - co[None, :, :]) ** 2).sum(axis=2) + np.eye(len(co))
    unique = apart.min(axis=1)[nearest] > 1e-10
    assert unique.mean() > 0.9
    np.testing.assert_allclose(colours[unique], radiance[nearest[unique]], rtol=0, atol=2e-3)


# -- the overlay ------------------------------------------------------------------------------


def test_the_overlay_draws_in_solid_and_material_preview_only(addon, empty_scene):
    viewport = importlib.import_module(addon.__name__ + ".gpu_shaders.viewport")

    def space(shading, switch=True):
        return types.SimpleNamespace(
            type="VIEW_3D", shading=types.SimpleNamespace(type=shading, prt_relight=switch)
        )

    assert viewport.overlay_wanted(space("SOLID")) and viewport.overlay_wanted(space("MATERIAL"))
    assert not viewport.overlay_wanted(space("WIREFRAME"))
    assert not viewport.overlay_wanted(space("RENDERED"))  # another engine's render, or PRT's own
    assert not viewport.overlay_wanted(space("SOLID", switch=False))  # the view's own switch
    assert not viewport.overlay_wanted(None)
    views = [a.spaces[0] for s in bpy.data.screens for a in s.areas if a.type == "VIEW_3D"]
    if views:  # a real 3D view of the start-up file: the switch is per view and stored in it
        views[0].shading.prt_relight = False
        assert not viewport.overlay_wanted(views[0]) and all(v.shading.prt_relight for v in views[1:])
        views[0].shading.prt_relight = True


def test_the_display_background_defaults_to_the_map(empty_scene):
    assert empty_scene.prt.display_background == "MAP"
    assert empty_scene.prt.bake_target_percent == pytest.approx(100 * empty_scene.prt.bake_target)
    empty_scene.prt.bake_target_percent = 5.0
    assert empty_scene.prt.bake_target == pytest.approx(0.05)
