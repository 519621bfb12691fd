"""Adaptive detail in Blender: a refined object's transfer on a companion mesh built from the
artist's mesh (positions, UVs, colour attributes, materials carried; the artist's mesh
untouched), that stays valid (status, a rigid move, a deformation, a farm sidecar), and a bake
that fails or is cancelled leaves the scene as it was."""

import importlib
import math

import bpy
import numpy as np
import pytest
import scenes


@pytest.fixture
def ground_and_box(empty_scene):
    """Add > Mesh > Plane (4 vertices, 6 m) under a 1 m cube floating 0.6 m above it, lit by a
    sun of 3e4 next to a sky of 0.3 (the hard case of SH, here for the shadow it casts)."""
    bpy.ops.mesh.primitive_plane_add(size=6.0)
    ground = bpy.context.object
    ground.name = "Ground"
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.0, 0.0, 1.1))
    bpy.context.object.name = "Box"
    grey = scenes.principled(bpy, "Grey", (0.5, 0.5, 0.5))
    for name in ("Ground", "Box"):
        scenes.assign(bpy.data.objects[name], grey)
    scenes.sun_world(bpy, elevation=55.0, azimuth=30.0)
    return ground


def bake_ground(api, budget=600, **settings):
    return api.bake(
        ["Ground"], method="SHADOWED", lmax=4, samples=64, limits={"Ground": (budget, 0.0)}, **settings
    )


def test_a_4_vertex_ground_is_refined_on_a_companion_with_its_uvs_and_material(api, storage, ground_and_box):
    ground = ground_and_box
    uv_before = np.empty(8, dtype=np.float32)
    ground.data.uv_layers.active.uv.foreach_get("vector", uv_before)
    report = bake_ground(api)
    detail = report["objects"]["Ground"]["detail"]
    assert detail["original"] == 4 and 0 < detail["added"] <= 600, report["objects"]["Ground"]["reasons"]
    reason = report["objects"]["Ground"]["reasons"]["detail"]
    assert reason.startswith("interpolating between its vertices changed its light by")
    # the artist's mesh is untouched; the companion holds the refined vertices
    assert len(ground.data.vertices) == 4 and not any(
        a.name.startswith("prt_") for a in ground.data.attributes
    )
    record = storage.read_record(ground)
    companion = storage.holder(ground, record)
    assert record.storage == "COMPANION" and companion is ground.prt.transfer_mesh
    assert len(companion.vertices) == 4 + detail["added"] == record.vertices
    # each refined corner's UV is the plane's UV at its position (the plane maps x, y linearly)
    co = np.empty(len(companion.vertices) * 3, dtype=np.float32)
    companion.vertices.foreach_get("co", co)
    loops = np.empty(len(companion.loops), dtype=np.int32)
    companion.loops.foreach_get("vertex_index", loops)
    uv = np.empty(len(companion.loops) * 2, dtype=np.float32)
    companion.uv_layers.active.uv.foreach_get("vector", uv)
    expected = co.reshape(-1, 3)[loops, :2] / 6.0 + 0.5
    np.testing.assert_allclose(uv.reshape(-1, 2), expected, atol=1e-5)
    np.testing.assert_allclose(np.sort(uv_before), np.sort(np.tile([0.0, 1.0], 4)))
    assert list(companion.materials) == list(ground.data.materials)
    # faces up, as the plane's, and no crack: every edge inside the square is in two faces
    normals = np.empty(len(companion.polygons) * 3, dtype=np.float32)
    companion.polygons.foreach_get("normal", normals)
    assert np.all(normals.reshape(-1, 3)[:, 2] > 0.999)
    area = np.empty(len(companion.polygons), dtype=np.float32)
    companion.polygons.foreach_get("area", area)
    assert area.sum() == pytest.approx(36.0, rel=1e-5)
    assert api.bake_status("Ground")[0] == "BAKED"
    # the refined ground holds the box's shadow: under the sun's path the relit ground is dark
    light = api.relight("Ground").mean(axis=1)
    assert light.shape == (len(companion.vertices),) and np.isfinite(light).all()
    assert light.min() < 0.5 * np.median(light)


def test_a_budget_too_small_is_a_clear_warning_and_a_rebake_replaces_the_companion(
    api, storage, ground_and_box
):
    ground = ground_and_box
    report = bake_ground(api, budget=8)
    assert report["objects"]["Ground"]["detail"]["added"] <= 8
    assert any("its detail budget of 8 vertices was reached" in w for w in report["warnings"]), report[
        "warnings"
    ]
    first = ground.prt.transfer_mesh.name
    bake_ground(api, budget=0)  # no detail: the transfer is at the 4 vertices again
    assert ground.prt.transfer_mesh is None and first not in bpy.data.meshes
    assert len(storage.holder(ground).vertices) == 4
    assert api.bake_status("Ground")[0] == "BAKED"


def test_esc_during_the_refinement_leaves_the_scene_untouched(addon, api, ground_and_box):
    job_module = importlib.import_module(addon.__name__ + ".bridge.job")
    Cancelled = importlib.import_module(addon.__name__ + ".prt_addon.progress").Cancelled
    request = api.bake_request(["Ground"], method="SHADOWED", lmax=4, samples=64)
    job = job_module.BakeJob(bpy.context, request)
    seen = []

    def escape(progress):
        seen.append(progress.phase)
        if progress.phase == "adapt" and progress.fraction > 0:
            progress.cancel()

    job.progress._on_update = escape
    meshes = set(bpy.data.meshes.keys())
    job.run()
    with pytest.raises(Cancelled):
        job.finish(bpy.context)
    assert "adapt" in seen and job.cancelled
    assert set(bpy.data.meshes.keys()) == meshes and not ground_and_box.prt.is_baked


def test_a_refined_lone_object_moves_and_deforms_with_its_bake(addon, api, storage, empty_scene):
    drawing = importlib.import_module(addon.__name__ + ".bridge.drawing")
    bpy.ops.mesh.primitive_monkey_add()
    monkey = bpy.context.object
    bpy.ops.object.shade_smooth()
    scenes.sun_world(bpy, elevation=40.0)
    key = monkey.shape_key_add(name="Basis")
    raised = monkey.shape_key_add(name="Raised")
    co = np.empty(len(monkey.data.vertices) * 3, dtype=np.float32)
    key.data.foreach_get("co", co)
    raised.data.foreach_set("co", (co.reshape(-1, 3) + [0.0, 0.0, 0.5]).ravel())
    raised.value = 0.0  # a new key starts at 1 in Blender 5
    report = api.bake([monkey.name], method="SHADOWED", lmax=4, samples=64, limits={monkey.name: (300, 0.0)})
    added = report["objects"][monkey.name]["detail"]["added"]
    assert 0 < added <= 300
    before = api.relight(monkey.name)
    # turned by pi/3 about Z, it sees what the HDRI turned by pi/3 shows it (rotation is the
    # Mapping node's, which turns the lookup direction): its bake's SH turns with it
    expected = api.relight(monkey.name, rotation=math.pi / 3)
    rest = drawing.draw_data(monkey).positions
    raised.value = 1.0  # the refined vertices follow the vertices they blend
    bpy.context.view_layer.update()
    moved = drawing.draw_data(monkey).positions
    np.testing.assert_allclose(moved - rest, np.tile([0.0, 0.0, 0.5], (len(rest), 1)), atol=1e-5)
    raised.value = 0.0
    monkey.rotation_euler.z = math.pi / 3  # a rigid turn: alone, it keeps its bake
    monkey.location = (1.0, 2.0, 0.0)
    bpy.context.view_layer.update()
    status = api.bake_status(monkey.name)
    assert status[0] == "BAKED" and status[1].endswith("moved with its bake"), status
    turned = api.relight(monkey.name)
    assert turned.shape == before.shape == (len(storage.holder(monkey).vertices), 3)
    np.testing.assert_allclose(turned, expected, rtol=1e-4, atol=1e-6 * float(expected.max()))
    assert np.abs(turned - before).max() > 0.05 * float(before.max())  # the turn matters


def test_a_mirrored_flat_shaded_object_is_refined_with_its_faces_outwards(api, storage, empty_scene):
    bpy.ops.mesh.primitive_plane_add(size=8.0)
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.0, 0.0, 0.5))
    cube = bpy.context.object
    cube.scale = (-1.0, 1.0, 1.0)  # mirrored: the gathered triangles are wound the other way
    scenes.sun_world(bpy, elevation=35.0)
    bpy.context.view_layer.update()
    report = api.bake([cube.name], method="SHADOWED", lmax=4, samples=64, adaptive=True,
                      limits={cube.name: (200, 0.0)})  # fmt: skip
    assert report["objects"][cube.name]["detail"]["added"] > 0
    companion = storage.holder(cube)
    assert storage.read_record(cube).split  # flat faces: a site per corner normal, then refined
    co = np.empty(len(companion.vertices) * 3, dtype=np.float32)
    companion.vertices.foreach_get("co", co)
    centres = np.empty(len(companion.polygons) * 3, dtype=np.float32)
    normals = np.empty(len(companion.polygons) * 3, dtype=np.float32)
    companion.polygons.foreach_get("center", centres)
    companion.polygons.foreach_get("normal", normals)
    outwards = np.einsum("ij,ij->i", centres.reshape(-1, 3), normals.reshape(-1, 3))
    assert np.all(outwards > 0)  # object space, as the cube's own faces
    assert api.bake_status(cube.name)[0] == "BAKED"


def test_a_farm_task_carries_the_refinement_to_the_merge(api, storage, ground_and_box, tmp_path):
    ground = ground_and_box
    path = str(tmp_path / "ground.npz")
    report = bake_ground(api, sidecar=path)
    added = report["objects"]["Ground"]["detail"]["added"]
    assert added > 0 and not ground.prt.is_baked
    merged = api.merge_sidecars([path])
    assert merged["objects"]["Ground"] == "COMPANION"
    assert len(storage.holder(ground).vertices) == 4 + added
    direct = bake_ground(api)
    assert direct["objects"]["Ground"]["detail"]["added"] == added  # the same refinement
    assert api.bake_status("Ground")[0] == "BAKED"


def test_a_refined_bake_survives_save_and_reload_and_undo(api, storage, ground_and_box, tmp_path):
    ground = ground_and_box
    window = bpy.context.window_manager.windows[0]  # the bpy module has one window; undo needs it
    with bpy.context.temp_override(window=window, screen=window.screen):
        bpy.ops.ed.undo_push(message="before the bake")
        bake_ground(api)
        bpy.ops.ed.undo_push(message="Bake PRT Transfer")
        meshes = len(bpy.data.meshes)
        bpy.ops.ed.undo()
        assert not bpy.data.objects["Ground"].prt.is_baked and len(bpy.data.meshes) == meshes - 1
        bpy.ops.ed.redo()
    ground = bpy.data.objects["Ground"]
    assert api.bake_status("Ground")[0] == "BAKED"
    before = api.relight("Ground")
    path = str(tmp_path / "refined.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    ground = bpy.data.objects["Ground"]
    assert api.bake_status("Ground")[0] == "BAKED"
    assert storage.refined_geometry(storage.holder(ground)) is not None
    np.testing.assert_array_equal(api.relight("Ground"), before)


@pytest.mark.gpu
def test_a_refined_ground_draws_its_shadow_on_the_gpu_as_the_cpu_relights_it(
    api, ground_and_box, gpu_backend
):
    bake_ground(api)
    cpu, gpu = api.relight("Ground"), api.gpu_relight("Ground")
    np.testing.assert_allclose(gpu, cpu, rtol=2e-3, atol=1e-3 * cpu.max())
    bpy.ops.object.camera_add(location=(0.0, 0.0, 10.0))
    camera = bpy.context.object
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 6.0
    bpy.context.scene.camera = camera
    frame = api.render(["Ground"], width=48, height=48, background="NONE")[..., :3].mean(axis=-1)
    assert frame.min() < 0.5 * np.median(frame)  # the box's shadow, between the plane's 4 corners
