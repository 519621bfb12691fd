"""Baking transfer in Blender: storage, staleness, modifiers, duplicates, cancel, undo, hard cases."""

import importlib
import math
import os
import re

import bpy
import numpy as np
import pytest
import scenes
from helpers import bundled_hdris


@pytest.fixture
def job_module(addon):
    return importlib.import_module(addon.__name__ + ".bridge.job")


def record(obj):
    """The object's bake record (bridge/storage.py)."""
    storage = importlib.import_module(obj.prt.__module__.rsplit(".", 1)[0] + ".bridge.storage")
    return storage.read_record(obj)


@pytest.fixture
def small_scene(empty_scene):
    monkey, plane = scenes.suzanne_on_plane(bpy, subdivisions=0)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    return monkey, plane


def attributes(obj_or_mesh):
    mesh = obj_or_mesh.data if hasattr(obj_or_mesh, "data") else obj_or_mesh
    return sorted(a.name for a in mesh.attributes if a.name.startswith("prt_"))


def test_shadowed_bake_writes_attributes_and_relights(api, small_scene):
    monkey, plane = small_scene
    report = api.bake([monkey], method="SHADOWED", lmax=4, samples=128, adaptive=False)
    obj = bpy.data.objects[monkey]
    assert report["objects"][monkey]["storage"] == "MESH"
    assert report["rays"] > 0.4 * 128 * len(obj.data.vertices) and report["rays_per_second"] > 0
    assert report["lmax"] == 4 and report["lmax_reason"] == "set by the user"
    assert attributes(obj) == ["prt_T0", "prt_T1"]  # 25 coefficients in two FLOAT4X4
    assert obj.data.attributes["prt_T0"].data_type == "FLOAT4X4"
    assert obj.data.attributes["prt_T0"].domain == "POINT"
    assert obj.prt.is_baked and record(obj).method == "SHADOWED" and record(obj).lmax == 4
    storage = importlib.import_module(api.__name__.rsplit(".", 1)[0] + ".bridge.storage")
    assert storage.transfer_bytes(obj) == len(obj.data.vertices) * 2 * 16 * 4  # two FLOAT4X4 per vertex
    assert report["objects"][monkey]["bytes"] == storage.transfer_bytes(obj)
    assert api.bake_status(monkey)[0] == "BAKED"
    radiance = api.relight(monkey)
    assert radiance.shape == (len(obj.data.vertices), 3) and radiance.dtype == np.float32
    assert np.isfinite(radiance).all() and (radiance >= 0).all() and radiance.max() > 0.1


def test_automatic_lmax_follows_the_world(api, small_scene):
    monkey, _ = small_scene
    report = api.bake([monkey], method="UNSHADOWED", samples=16, adaptive=False)
    assert report["lmax_reason"].startswith("chosen for forest.exr")
    assert 2 <= report["lmax"] <= 10 and report["rays"] == 0


def test_contact_shadow_on_the_plane(api, small_scene):
    monkey, plane = small_scene
    report = api.bake([plane], method="SHADOWED", lmax=2, samples=256)  # the default: with detail
    radiance = api.relight(plane).mean(axis=1)
    co = api.read_bake(plane)["positions"]  # the refined plane's vertices, its own first
    assert report["objects"][plane]["detail"]["added"] > 0 and len(co) == len(radiance)
    near = np.linalg.norm(co[:, :2], axis=1) < 0.4
    far = np.linalg.norm(co[:, :2], axis=1) > 3.0
    assert radiance[near].mean() < 0.6 * radiance[far].mean()


def test_stale_after_moving_the_object_or_an_occluder(api, small_scene):
    monkey, plane = small_scene
    api.bake([monkey], method="SHADOWED", lmax=2, samples=64, adaptive=False)
    bpy.data.objects[plane].location.z -= 0.3
    state, reason = api.bake_status(monkey)
    assert (state, reason) == ("STALE", f"{plane} changed (moved, edited or its material)")  # names it
    bpy.data.objects[plane].location.z += 0.3
    assert api.bake_status(monkey)[0] == "BAKED"
    bpy.data.objects[monkey].rotation_euler.z += 0.5  # the ground shadows it: turning it is a change
    state, reason = api.bake_status(monkey)
    assert (
        state == "STALE"
        and reason.startswith("it moved relative to the objects that shadow")
        and plane in reason
    )
    bpy.data.objects[monkey].rotation_euler.z -= 0.5
    bpy.data.objects[monkey].data.vertices[0].co.z += 0.1
    bpy.data.objects[monkey].data.update()
    state, reason = api.bake_status(monkey)
    assert state == "STALE" and "its mesh changed" in reason
    bpy.data.objects[monkey].data.vertices[0].co.z -= 0.1
    bpy.data.objects[monkey].data.update()
    api.bake([monkey], method="UNSHADOWED", lmax=2, samples=1, adaptive=False)
    bpy.data.objects[plane].location.z -= 0.3
    assert api.bake_status(monkey)[0] == "BAKED"  # unshadowed transfer ignores occluders


def test_modifier_objects_use_a_companion_mesh_that_survives_save_and_reload(api, small_scene, tmp_path):
    monkey, _ = small_scene
    obj = bpy.data.objects[monkey]
    obj.modifiers.new("Subdivision", "SUBSURF").levels = 1
    report = api.bake([monkey], method="SHADOWED", lmax=2, samples=64, adaptive=False)
    assert report["objects"][monkey]["storage"] == "COMPANION"
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
    n_eval = len(evaluated.vertices)
    obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh_clear()
    assert n_eval > len(obj.data.vertices)
    assert obj.prt.transfer_mesh is not None and attributes(obj.prt.transfer_mesh) == ["prt_T0"]
    assert attributes(obj) == []  # the original mesh is untouched
    before = api.relight(monkey)
    assert before.shape == (n_eval, 3)
    path = str(tmp_path / "baked.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    assert api.bake_status(monkey)[0] == "BAKED"
    np.testing.assert_array_equal(api.relight(monkey), before)


def test_linked_duplicates_keep_their_own_transfer(api, small_scene):
    monkey, plane = small_scene
    original = bpy.data.objects[monkey]
    twin = original.copy()  # shares the mesh
    twin.name = "Twin"
    twin.location = (2.5, 2.5, 0.72)
    bpy.context.scene.collection.objects.link(twin)
    # a roof over the twin only
    bpy.ops.mesh.primitive_plane_add(size=4.0, location=(2.5, 2.5, 1.6))
    report = api.bake([monkey, "Twin"], method="SHADOWED", lmax=2, samples=128, adaptive=False)
    assert report["objects"][monkey]["storage"] == report["objects"]["Twin"]["storage"] == "COMPANION"
    a, b = api.relight(monkey), api.relight("Twin")
    assert a.shape == b.shape and a.mean() > 1.5 * b.mean()  # the roof darkens the twin
    assert attributes(original.data) == []


def test_cancel_and_failure_leave_every_mesh_as_it_was(addon, api, small_scene, job_module, monkeypatch):
    monkey, plane = small_scene
    api.bake([plane], method="SHADOWED", lmax=2, samples=32, adaptive=False)
    plane_before = np.empty(len(bpy.data.objects[plane].data.vertices) * 16, dtype=np.float32)
    bpy.data.objects[plane].data.attributes["prt_T0"].data.foreach_get("value", plane_before)
    job = job_module.BakeJob(
        bpy.context, api.bake_request([monkey, plane], method="SHADOWED", lmax=4, samples=64, backend="AUTO")
    )
    job.cancel()
    job.run()
    with pytest.raises(job_module.Cancelled, match="nothing was changed"):
        job.finish(bpy.context)
    assert attributes(bpy.data.objects[monkey]) == [] and not bpy.data.objects[monkey].prt.is_baked
    after = np.empty_like(plane_before)
    bpy.data.objects[plane].data.attributes["prt_T0"].data.foreach_get("value", after)
    np.testing.assert_array_equal(after, plane_before)
    assert record(bpy.data.objects[plane]).lmax == 2

    def broken(*args, **kwargs):
        raise MemoryError("simulated")

    engine_transfer = importlib.import_module(addon.__name__ + ".prt_addon.transfer")
    monkeypatch.setattr(engine_transfer, "transfer_vectors", broken)
    with pytest.raises(
        RuntimeError, match="bake failed, nothing was changed: MemoryError: simulated"
    ) as failed:
        api.bake([monkey], method="SHADOWED", lmax=4, samples=64, adaptive=False)
    assert isinstance(failed.value.__cause__, MemoryError)  # the traceback of the cause is kept
    assert attributes(bpy.data.objects[monkey]) == []


def test_undo_after_a_bake_restores_the_old_state(small_scene, api):
    monkey, plane = small_scene
    settings = bpy.context.scene.prt
    settings.bake_auto_lmax, settings.bake_lmax, settings.bake_samples = False, 2, 32
    settings.bake_adaptive = (
        "OFF"  # the plane's transfer on its own mesh (tests/blender/test_detail.py: with detail)
    )
    bpy.data.objects[monkey].modifiers.new("Subdivision", "SUBSURF").levels = 1  # a companion mesh too
    bpy.ops.object.select_all(action="DESELECT")
    bpy.data.objects[monkey].select_set(True)
    bpy.data.objects[plane].select_set(True)
    assert set(bpy.types.PRT_OT_bake.bl_options) == {"UNDO"}  # undoable; F9 cannot re-run it (no REGISTER)
    window = bpy.context.window_manager.windows[0]  # the bpy module has one window; undo needs it
    with bpy.context.temp_override(window=window, screen=window.screen):
        bpy.ops.ed.undo_push(message="before the bake")
        assert bpy.ops.prt.bake(target="SELECTED") == {"FINISHED"}
        # Called from Python an operator pushes no undo step; the UI pushes one for UNDO operators.
        bpy.ops.ed.undo_push(message="Bake PRT Transfer")
        assert attributes(bpy.data.objects[plane]) == ["prt_T0"]
        assert bpy.data.objects[monkey].prt.transfer_mesh is not None
        meshes = len(bpy.data.meshes)
        bpy.ops.ed.undo()
        assert attributes(bpy.data.objects[plane]) == [] and not bpy.data.objects[plane].prt.is_baked
        assert bpy.data.objects[monkey].prt.transfer_mesh is None and len(bpy.data.meshes) == meshes - 1
        bpy.ops.ed.redo()
        assert attributes(bpy.data.objects[plane]) == ["prt_T0"]
        assert api.bake_status(monkey)[0] == "BAKED"


def test_operator_bakes_selected_and_all(small_scene):
    monkey, plane = small_scene
    settings = bpy.context.scene.prt
    settings.bake_auto_lmax = False
    settings.bake_lmax = 2
    settings.bake_samples = 32
    settings.bake_adaptive = "OFF"  # the transfer on the object's own mesh (no detail companion)
    bpy.ops.object.select_all(action="DESELECT")
    bpy.data.objects[monkey].select_set(True)
    assert set(bpy.types.PRT_OT_bake.bl_options) == {"UNDO"}  # undoable; F9 cannot re-run it (no REGISTER)
    assert bpy.ops.prt.bake(target="SELECTED") == {"FINISHED"}
    assert attributes(bpy.data.objects[monkey]) == ["prt_T0"]
    assert attributes(bpy.data.objects[plane]) == []
    assert bpy.ops.prt.bake(target="ALL") == {"FINISHED"}
    assert attributes(bpy.data.objects[plane]) == ["prt_T0"]
    bpy.ops.object.camera_add()  # selected with Suzanne: skipped with a warning, not an error
    bpy.data.objects[monkey].select_set(True)
    assert bpy.ops.prt.bake(target="SELECTED") == {"FINISHED"}
    bpy.ops.object.select_all(action="DESELECT")
    with pytest.raises(RuntimeError, match="no objects to bake"):
        bpy.ops.prt.bake(target="SELECTED")  # an ERROR report raises in background mode


def test_bad_objects_are_clear_errors(api, small_scene):
    monkey, _ = small_scene
    bpy.ops.object.camera_add()
    camera = bpy.context.object.name
    with pytest.raises(ValueError, match=f"object '{camera}' is a camera, not a mesh"):
        api.bake([monkey, camera], samples=8)
    with pytest.raises(ValueError, match="no object named 'Nope'"):
        api.bake(["Nope"], samples=8)
    bpy.data.objects[monkey].hide_set(True)
    with pytest.raises(ValueError, match="is hidden"):
        api.bake([monkey], samples=8)
    bpy.data.objects[monkey].hide_set(False)
    empty = bpy.data.objects.new("Empty mesh", bpy.data.meshes.new("empty"))
    bpy.context.scene.collection.objects.link(empty)
    with pytest.raises(ValueError, match="'Empty mesh' has no vertices"):
        api.bake(["Empty mesh"], samples=8)
    with pytest.raises(ValueError, match=r"bounces > 0 needs a method that interreflects \(INTERREFLECTED"):
        api.bake([monkey], method="SHADOWED", bounces=2, samples=8)
    with pytest.raises(ValueError, match="method must be one of"):
        api.bake([monkey], method="SPECULAR", samples=8)
    with pytest.raises(ValueError, match="unknown bake setting 'mode'; the settings are "):
        api.bake([monkey], mode="SHADOWED", samples=8)
    assert attributes(bpy.data.objects[monkey]) == []
    with pytest.raises(ValueError, match="has no PRT bake"):
        api.relight(monkey)
    api.bake([monkey], method="UNSHADOWED", lmax=2, samples=1, adaptive=False)
    bpy.context.scene.world = None
    with pytest.raises(ValueError, match="no Environment Texture"):
        api.relight(monkey)
    with pytest.raises(FileNotFoundError, match="missing.exr"):
        api.relight(monkey, environment="/nonexistent/missing.exr")


def test_hard_meshes_never_get_nan(api, empty_scene):
    verts = [
        (0, 0, 0),
        (1, 0, 0),
        (0, 1, 0),
        (2, 0, 0),
        (3, 0, 0),
        (4, 0, 0),
        (0, 0, 0.0),
        (5, 5, 5),
        (6, 6, 6),
    ]
    faces = [
        (0, 1, 2),
        (3, 4, 5),
        (0, 1, 6),
    ]  # a triangle, a collinear (zero-area) one, a sliver on a repeated point
    mesh = bpy.data.meshes.new("hard")
    mesh.from_pydata(verts, [], faces)  # vertices 7 and 8 are loose
    obj = bpy.data.objects.new("Hard", mesh)
    bpy.context.scene.collection.objects.link(obj)
    # an inside-out closed cube next to it
    bpy.ops.mesh.primitive_cube_add(location=(0, 3, 0))
    cube = bpy.context.object
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.mesh.flip_normals()
    bpy.ops.object.mode_set(mode="OBJECT")
    outward = [p.normal.dot(p.center) for p in cube.data.polygons]  # the cube is centred on its origin
    assert max(outward) < 0  # really inside out
    for mode in ("UNSHADOWED", "SHADOWED", "INTERREFLECTED"):
        api.bake(["Hard", cube.name], method=mode, lmax=2, samples=32, adaptive=False)
        for name in ("Hard", cube.name):
            radiance = api.relight(name, environment=bundled_hdris()["courtyard"])
            assert np.isfinite(radiance).all(), (mode, name)
            assert np.isfinite(api.read_bake(name)["values"]).all()  # what is stored (the cube's split sites)


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_tiny_and_huge_scenes_bake_the_same(api, empty_scene, scale):
    monkey, plane = scenes.suzanne_on_plane(bpy, subdivisions=0)
    api.bake([monkey], method="SHADOWED", lmax=2, samples=128, adaptive=False)
    reference = api.relight(monkey, environment=bundled_hdris()["forest"])
    for name in (monkey, plane):
        obj = bpy.data.objects[name]
        obj.location = tuple(c * scale for c in obj.location)
        obj.scale = (scale,) * 3
    api.bake([monkey], method="SHADOWED", lmax=2, samples=128, adaptive=False)
    scaled = api.relight(monkey, environment=bundled_hdris()["forest"])
    assert np.abs(scaled - reference).mean() < 0.01 * reference.mean()


def test_embree_and_bvh_bakes_agree(api, small_scene):
    monkey, _ = small_scene
    report = api.bake([monkey], method="SHADOWED", lmax=2, samples=32, backend="EMBREE", adaptive=False)
    embree = api.relight(monkey)
    report_bvh = api.bake([monkey], method="SHADOWED", lmax=2, samples=32, backend="BVH", adaptive=False)
    bvh = api.relight(monkey)
    assert report["backend"] == "EMBREE" and report_bvh["backend"] == "BVH"
    assert np.abs(bvh - embree).max() < 0.02 * embree.max()
    assert np.abs(bvh - embree).mean() < 1e-3 * embree.mean()


def test_embree_and_bvh_interreflect_alike(api, small_scene):
    # the BVH's hits carry no geometric normal: its front test reads the triangles' own
    monkey, _ = small_scene
    api.bake(
        [monkey], method="INTERREFLECTED", lmax=2, samples=32, bounces=1, backend="EMBREE", adaptive=False
    )
    embree = api.relight(monkey)
    report = api.bake(
        [monkey], method="INTERREFLECTED", lmax=2, samples=32, bounces=1, backend="BVH", adaptive=False
    )
    bvh = api.relight(monkey)
    assert report["backend"] == "BVH" and report["objects"][monkey]["bounces"] == 1
    assert np.abs(bvh - embree).max() < 0.02 * embree.max()
    assert np.abs(bvh - embree).mean() < 1e-3 * embree.mean()


def test_interreflection_bleeds_colour(api, small_scene):
    monkey, plane = small_scene
    red = scenes.principled(bpy, "Red", (0.9, 0.05, 0.05))
    bpy.data.objects[plane].data.materials.clear()
    bpy.data.objects[plane].data.materials.append(red)
    report = api.bake([monkey], method="INTERREFLECTED", lmax=2, samples=128, adaptive=False)
    obj = bpy.data.objects[monkey]
    assert record(obj).channels == 3 and attributes(obj) == ["prt_B0", "prt_G0", "prt_R0"]
    assert report["objects"][monkey]["bounces"] >= 1
    shadowed = api.bake([monkey], method="SHADOWED", lmax=2, samples=128, adaptive=False) and api.relight(
        monkey
    )
    api.bake([monkey], method="INTERREFLECTED", lmax=2, samples=128, adaptive=False)
    bounced = api.relight(monkey)
    low = np.array([v.co.z for v in obj.data.vertices]) < np.percentile(
        [v.co.z for v in obj.data.vertices], 20
    )
    gain = bounced[low].mean(axis=0) - shadowed[low].mean(axis=0)
    assert gain[0] > 5 * max(gain[1], gain[2], 1e-6)  # the red floor lights the chin red


def test_relight_rotation_follows_the_mapping_node(api, small_scene):
    monkey, _ = small_scene
    api.bake([monkey], method="SHADOWED", lmax=4, samples=64, adaptive=False)
    turned = api.relight(monkey, rotation=0.7)
    world = bpy.context.scene.world
    mapping = next(n for n in world.node_tree.nodes if n.type == "MAPPING")
    mapping.inputs["Rotation"].default_value[2] = 0.7
    np.testing.assert_allclose(api.relight(monkey), turned, rtol=1e-5, atol=1e-6)
    assert not np.allclose(api.relight(monkey, rotation=-0.7), turned)
    mapping.inputs["Rotation"].default_value[2] = 0.0
    full_turn = api.relight(monkey, rotation=2 * math.pi)
    np.testing.assert_allclose(full_turn, api.relight(monkey), rtol=1e-5, atol=1e-6)


def test_grey_interreflection_is_stored_as_scalar(api, small_scene):
    monkey, _ = small_scene
    report = api.bake([monkey], method="INTERREFLECTED", lmax=2, samples=64, adaptive=False)
    obj = bpy.data.objects[monkey]
    assert record(obj).channels == 1 and attributes(obj) == ["prt_T0"]
    assert report["objects"][monkey]["bounces"] >= 1 and report["objects"][monkey]["bounce_energy"][1] > 0.01


def test_bounce_memory_bounds_the_interreflected_bake_and_keeps_its_result(api, small_scene):
    monkey, _ = small_scene
    kept = api.bake([monkey], method="INTERREFLECTED", lmax=2, samples=64, bounces=2, adaptive=False)
    lit = api.relight(monkey)
    traced = api.bake(
        [monkey], method="INTERREFLECTED", lmax=2, samples=64, bounces=2, memory=1, adaptive=False
    )
    # one byte keeps no hit: the rays are traced again for each bounce, to the same light
    assert abs(traced["rays"] - 3 * kept["rays"]) <= 3  # (each object's share of them, rounded)
    np.testing.assert_allclose(api.relight(monkey), lit, rtol=0, atol=2e-3 * lit.max())
    prefs = bpy.context.preferences.addons[api.__package__].preferences
    prefs.bounce_memory = 0  # the preference's automatic default: the small scene keeps its hits
    assert (
        api.bake([monkey], method="INTERREFLECTED", lmax=2, samples=64, bounces=2, adaptive=False)["rays"]
        == kept["rays"]
    )
    with pytest.raises(ValueError, match="memory must be 0 or more"):
        api.bake([monkey], method="INTERREFLECTED", lmax=2, samples=64, memory=-1, adaptive=False)


def test_render_disabled_objects_do_not_occlude(api, small_scene):
    monkey, plane = small_scene
    api.bake([monkey], method="SHADOWED", lmax=2, samples=128, adaptive=False)
    with_plane = api.relight(monkey)
    bpy.data.objects[plane].hide_render = True
    assert api.bake_status(monkey)[0] == "STALE"
    api.bake([monkey], method="SHADOWED", lmax=2, samples=128, adaptive=False)
    without = api.relight(monkey)
    low = np.array([v.co.z for v in bpy.data.objects[monkey].data.vertices]) < -0.3
    assert without[low].mean() > 1.08 * with_plane[low].mean()  # no floor: the chin sees the lower sky


def test_textured_base_color_is_reported(api, small_scene):
    monkey, plane = small_scene
    material = bpy.data.objects[plane].data.materials[0].copy()
    tree = material.node_tree
    texture = tree.nodes.new("ShaderNodeTexChecker")
    tree.links.new(texture.outputs["Color"], tree.nodes["Principled BSDF"].inputs["Base Color"])
    material.diffuse_color = (0.2, 0.4, 0.6, 1.0)
    bpy.data.objects[plane].data.materials[0] = material
    report = api.bake([monkey], method="INTERREFLECTED", lmax=2, samples=32, adaptive=False)
    assert any(
        "Base Color comes through node 'Checker Texture'" in w and "viewport display colour" in w
        for w in report["warnings"]
    )  # a procedural texture is not evaluated (image textures are: tests/blender/test_textures.py)
    assert record(bpy.data.objects[monkey]).channels == 3  # the plane's display colour is not grey


def test_background_bake_prints_progress(api, small_scene, capfd):
    monkey, _ = small_scene
    api.bake([monkey], method="SHADOWED", lmax=2, samples=32, adaptive=False)
    out = capfd.readouterr().out
    assert "Baking 1 object(s), shadowed, lmax 2, 32 samples" in out
    assert "Bake: baking 100%" in out


def test_a_job_cancelled_from_another_thread_changes_nothing(api, small_scene, job_module):
    """What the modal operator does: run in a worker thread, Esc calls cancel()."""
    import threading
    import time

    monkey, _ = small_scene
    bpy.data.objects[monkey].modifiers.new(
        "Subdivision", "SUBSURF"
    ).levels = 2  # 7,958 vertices: many batches
    job = job_module.BakeJob(
        bpy.context, api.bake_request([monkey], method="SHADOWED", lmax=4, samples=2048, backend="EMBREE")
    )
    assert job.status_line() == "Bake: choosing settings 0% (Esc to cancel)"
    worker = threading.Thread(target=job.run)
    worker.start()
    deadline = time.time() + 30
    while not (job.progress.phase == "compute" and job.progress.fraction > 0) and time.time() < deadline:
        time.sleep(0.005)
    line = job.status_line()
    job.cancel()
    worker.join(60)
    assert line.startswith("Bake: baking ") and "left (Esc to cancel)" in line
    assert job.progress.fraction < 1.0  # stopped part-way, not after the last batch
    with pytest.raises(job_module.Cancelled):
        job.finish(bpy.context)
    assert attributes(bpy.data.objects[monkey]) == [] and not bpy.data.objects[monkey].prt.is_baked


def test_panel_status_is_cached_until_the_depsgraph_changes(addon, small_scene, api):
    panels = importlib.import_module(addon.__name__ + ".panels")
    monkey, plane = small_scene
    obj = bpy.data.objects[monkey]
    assert panels.object_status(bpy.context, obj)[0] == "NOT_BAKED"
    api.bake([monkey], method="SHADOWED", lmax=2, samples=16, adaptive=False)
    bpy.context.view_layer.update()  # runs depsgraph_update_post, which clears the cache
    assert panels.object_status(bpy.context, obj)[0] == "BAKED"
    bpy.data.objects[plane].location.x += 1.0
    bpy.context.view_layer.update()
    assert panels.object_status(bpy.context, obj)[0] == "STALE"


def test_status_ignores_render_disabled_objects_it_includes(addon, api, small_scene):
    panels = importlib.import_module(addon.__name__ + ".panels")
    monkey, _ = small_scene
    bpy.ops.mesh.primitive_cube_add(location=(3, 3, 0.5))
    bpy.context.object.hide_render = True  # not an occluder; the panel's status check includes it
    api.bake([monkey], method="SHADOWED", lmax=2, samples=16, adaptive=False)
    bpy.context.view_layer.update()
    assert panels.object_status(bpy.context, bpy.data.objects[monkey]) == api.bake_status(monkey)
    assert api.bake_status(monkey)[0] == "BAKED"


def test_auto_backend_follows_the_preferences(addon, small_scene):
    monkey, _ = small_scene
    prefs = bpy.context.preferences.addons[addon.__name__].preferences
    settings = bpy.context.scene.prt
    settings.bake_auto_lmax, settings.bake_lmax, settings.bake_samples = False, 2, 8
    bpy.ops.object.select_all(action="DESELECT")
    bpy.data.objects[monkey].select_set(True)
    try:
        prefs.default_backend = "BVH"
        assert bpy.ops.prt.bake(target="SELECTED") == {"FINISHED"}
        assert record(bpy.data.objects[monkey]).backend == "BVH"
        # Blender's BVH casts rays one by one: Auto adds no detail there, and says why
        assert any("BVH" in line for line in record(bpy.data.objects[monkey]).reason_text("detail"))
        settings.ray_backend = "EMBREE"  # an explicit scene choice wins
        assert bpy.ops.prt.bake(target="SELECTED") == {"FINISHED"}
        assert record(bpy.data.objects[monkey]).backend == "EMBREE"
    finally:
        prefs.default_backend = "AUTO"


def test_auto_bake_chooses_per_object_and_says_why(api, small_scene):
    monkey, plane = small_scene
    bpy.ops.mesh.primitive_uv_sphere_add(location=(0.0, 300.0, 5.0))  # far away: nothing near it
    ball = bpy.context.object.name
    report = api.bake([monkey, plane, ball])  # the defaults: method='AUTO', lmax=None, samples=None
    assert report["method"] == "AUTO" and report["samples"] == "AUTO"
    assert report["lmax"] >= 2 and report["lmax_reason"].startswith(f"lmax {report['lmax']}")
    entries = report["objects"]
    assert entries[ball]["method"] == "UNSHADOWED" and entries[ball]["samples"] == 0
    assert "changes its radiance by only 0.00%" in entries[ball]["reasons"]["surface"]  # no material
    assert entries[monkey]["method"] in ("SHADOWED", "INTERREFLECTED") and entries[monkey]["samples"] >= 64
    for name, entry in entries.items():
        topics = {"method", "samples", "bounces", "surface", "detail"} | (
            {"lighting"} if entry["method"] != "UNSHADOWED" else set()
        )
        assert set(entry["reasons"]) == topics, name
        assert "shadow_effect" in entry["measures"]
        stored = record(bpy.data.objects[name])
        assert stored.method == entry["method"] and set(stored.reasons) == topics
        expected = {"UNSHADOWED": "shadows_negligible", "SHADOWED": "shadows_no_bounces"}
        assert [r["code"] for r in stored.reasons["method"]] == [
            expected.get(entry["method"], "shadows_and_bounces")
        ]
    assert api.bake_status(monkey)[0] == "BAKED"
    assert np.isfinite(api.relight(ball)).all()


def test_operator_default_is_auto(small_scene):
    monkey, _ = small_scene
    settings = bpy.context.scene.prt
    assert settings.bake_method == "AUTO" and settings.bake_auto_samples and settings.bake_auto_lmax
    bpy.ops.object.select_all(action="DESELECT")
    bpy.data.objects[monkey].select_set(True)
    settings.bake_target = 0.08  # a loose target keeps the test fast
    assert bpy.ops.prt.bake(target="SELECTED") == {"FINISHED"}
    assert record(bpy.data.objects[monkey]).reasons["method"]


def test_coarse_bounce_sources_are_reported(api, empty_scene):
    monkey, plane = scenes.suzanne_on_plane(bpy, subdivisions=2)  # a fine Suzanne on a coarse plane
    vertices = len(bpy.data.objects[plane].data.vertices)
    refined = api.bake([monkey], method="INTERREFLECTED", lmax=2, samples=32, adaptive=False)
    assert len(refined["notes"]) == 1
    pattern = (
        rf"{plane}: split (\d) x \1 for the bounces \(its triangles near {monkey} are 16 times larger than"
        rf" {monkey}'s; bounced light is interpolated from the vertices it hits; it changes the lighting of"
        rf" {monkey} by ([0-9.]+)%\)"
    )
    match = re.fullmatch(pattern, refined["notes"][0])
    assert match and float(match.group(2)) > 0.5, refined["notes"]  # a quarter of the 2% target
    assert not refined["warnings"]
    assert len(bpy.data.objects[plane].data.vertices) == vertices  # the split is for the bake only
    loose = api.bake([monkey], method="INTERREFLECTED", lmax=2, samples=32, target=0.4, adaptive=False)
    assert loose["notes"][0].startswith(f"bounce sources not split: splitting {plane} changes the lighting")
    forced = api.bake(
        [monkey], method="INTERREFLECTED", lmax=2, samples=32, target=0.4, refine=True, adaptive=False
    )
    assert forced["notes"][0].startswith(f"{plane}: split")
    report = api.bake([monkey], method="INTERREFLECTED", lmax=2, samples=32, refine=False, adaptive=False)
    assert any(w.startswith(f"{plane}: its triangles near {monkey} are") for w in report["warnings"])
    assert not api.bake([monkey], method="SHADOWED", lmax=2, samples=32, adaptive=False)[
        "warnings"
    ]  # no bounces, no warning


def test_bake_threads_follow_the_preference(addon, api, small_scene):
    monkey, _ = small_scene
    prefs = bpy.context.preferences.addons[addon.__name__].preferences
    try:
        prefs.threads = 1
        assert api.bake([monkey], method="SHADOWED", lmax=2, samples=16, adaptive=False)["threads"] == 1
        assert (
            api.bake([monkey], method="SHADOWED", lmax=2, samples=16, threads=2, adaptive=False)["threads"]
            == 2
        )  # explicit wins
        prefs.threads = 0
        assert api.bake([monkey], method="SHADOWED", lmax=2, samples=16, adaptive=False)["threads"] == (
            os.cpu_count() or 1
        )
    finally:
        prefs.threads = 0
