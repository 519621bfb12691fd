"""Rigid objects (Sloan 2002's "rigid objects"): a bake kept in the frame it was made in, the
light and the eye turned into it. A lone object turns and moves without a re-bake and relights
as a new bake at its new place does; an object others shadow goes stale, naming them."""

import math

import bpy
import numpy as np
import pytest
import scenes
from helpers import bundled_hdris


def relative_rmse(a, b):
    return float(np.sqrt(((a - b) ** 2).mean()) / np.sqrt((b**2).mean()))


@pytest.fixture
def lone_suzanne(empty_scene):
    bpy.ops.mesh.primitive_monkey_add()
    monkey = bpy.context.object
    monkey.modifiers.new("Subdivision", "SUBSURF").levels = 1
    bpy.ops.object.modifier_apply(modifier="Subdivision")
    scenes.environment_world(bpy, bundled_hdris()["forest"], rotation_z=0.3)
    return monkey.name


def turned_and_rebaked(api, name, *, method, move, **bake):
    """Bake, move the object, relight (the bake kept in its frame), then bake again where it is
    now: the two relights, the status in between, and what relighting without turning the light
    into the bake's frame would give."""
    obj = bpy.data.objects[name]
    api.bake([name], method=method, **bake, adaptive=False)
    before = api.relight(name)
    move(obj)
    bpy.context.view_layer.update()
    status = api.bake_status(name)
    kept = api.relight(name)
    api.bake([name], method=method, **bake, adaptive=False)
    fresh = api.relight(name)
    assert relative_rmse(kept, before) > 0.1  # the turn changed its light: the test can fail
    return kept, fresh, status


@pytest.mark.parametrize("mode, lmax", [("SHADOWED", 6), ("INTERREFLECTED", 4), ("ALL_FREQUENCY", 4)])
def test_a_lone_object_turned_about_z_relights_as_a_new_bake(api, lone_suzanne, mode, lmax):
    def move(obj):
        obj.rotation_euler.z += math.pi / 2
        obj.location = (2.0, -1.0, 0.5)

    kept, fresh, status = turned_and_rebaked(
        api,
        lone_suzanne,
        method=mode,
        move=move,
        lmax=lmax,
        samples=256,
        **({"bounces": 1} if mode == "INTERREFLECTED" else {}),
    )
    assert status[0] == "BAKED" and status[1].endswith("moved with its bake"), status
    error = relative_rmse(kept, fresh)
    print(f"{mode}: kept bake against a new bake after a 90-degree turn: {error:.2%}")
    assert error < 0.05  # two bakes' sampling noise (256 rays)


def test_a_lone_object_tilted_relights_as_a_new_bake_in_sh(api, lone_suzanne):
    def move(obj):
        obj.rotation_euler = (0.9, -0.4, 2.0)

    obj = bpy.data.objects[lone_suzanne]
    api.bake([lone_suzanne], method="SHADOWED", lmax=6, samples=256, adaptive=False)
    record = api.read_bake(lone_suzanne)
    move(obj)
    bpy.context.view_layer.update()
    kept = api.relight(lone_suzanne)
    # what the relight was before bakes kept their frame: the baked transfer under the unturned light
    from importlib import import_module

    package = api.__name__.rsplit(".", 1)[0]
    methods = import_module(package + ".prt_addon.methods")
    world = import_module(package + ".bridge.world")
    src = world.source(bpy.context.scene)
    method = methods.get("SHADOWED")
    unturned = method.relight(
        record["values"],
        src.lighting(method, 6),
        rotation=src.mapping_z,
        surface={"albedo": record["albedo"]},
    )
    api.bake([lone_suzanne], method="SHADOWED", lmax=6, samples=256, adaptive=False)
    fresh = api.relight(lone_suzanne)
    error, before = relative_rmse(kept, fresh), relative_rmse(unturned, fresh)
    print(f"tilted: kept bake {error:.2%} against a new bake; without turning the light {before:.2%}")
    assert error < 0.05 and before > 5 * error


def test_an_all_frequency_bake_tilted_is_stale(api, lone_suzanne):
    api.bake([lone_suzanne], method="ALL_FREQUENCY", lmax=4, samples=64, adaptive=False)
    bpy.data.objects[lone_suzanne].rotation_euler.x = 0.5
    state, reason = api.bake_status(lone_suzanne)
    assert state == "STALE" and "tilted" in reason


def test_an_object_others_shadow_goes_stale_when_it_moves_naming_them(api, empty_scene):
    monkey, plane = scenes.suzanne_on_plane(bpy, subdivisions=0)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    api.bake([monkey, plane], method="SHADOWED", lmax=2, samples=64, adaptive=False)
    record = api.read_bake(monkey)
    assert api.bake_status(monkey)[0] == "BAKED"
    bpy.data.objects[monkey].rotation_euler.z += 1.0
    state, reason = api.bake_status(monkey)
    assert state == "STALE" and plane in reason
    assert state == "STALE" and api.bake_status(plane) == (
        "STALE",
        f"{monkey} changed (moved, edited or its material)",
    )
    assert record["method"] == "SHADOWED"


def test_a_lone_object_goes_stale_when_it_moves_next_to_another(api, lone_suzanne):
    api.bake([lone_suzanne], method="SHADOWED", lmax=2, samples=64, adaptive=False)
    bpy.ops.mesh.primitive_cube_add(location=(30.0, 0.0, 0.0))  # far away: no change
    assert api.bake_status(lone_suzanne)[0] == "BAKED"
    bpy.data.objects[lone_suzanne].location.x = 29.0  # now beside the cube
    state, reason = api.bake_status(lone_suzanne)
    assert state == "STALE" and "moved near Cube" in reason


@pytest.mark.gpu
def test_the_gpu_draws_a_moved_bake_as_the_cpu_relights_it(api, lone_suzanne, gpu_backend):
    bpy.ops.object.camera_add(location=(0.0, -6.0, 1.0), rotation=(math.radians(85), 0.0, 0.0))
    bpy.context.scene.camera = bpy.context.object
    gold = scenes.principled_with(
        bpy, "Gold", {"Base Color": (1.0, 0.77, 0.34, 1.0), "Metallic": 1.0, "Roughness": 0.5}
    )
    scenes.assign(bpy.data.objects[lone_suzanne], gold)
    for mode in ("SHADOWED", "GLOSSY"):
        api.bake(
            [lone_suzanne],
            method=mode,
            lmax=4,
            samples=64,
            adaptive=False,
            **({"bounces": 0} if mode == "GLOSSY" else {}),
        )
        obj = bpy.data.objects[lone_suzanne]
        obj.rotation_euler = (0.3, 0.2, 1.1)
        obj.location = (0.5, 0.2, -0.3)
        bpy.context.view_layer.update()
        cpu = api.relight(lone_suzanne, rotation=0.4)
        gpu = api.gpu_relight(lone_suzanne, rotation=0.4)
        np.testing.assert_allclose(gpu, cpu, rtol=0, atol=1e-4 * cpu.max())
        image = api.render(width=40, height=30, background="NONE")
        assert (image[..., 3] > 0).mean() > 0.05  # drawn where it is now, in the camera's view
        obj.rotation_euler = (0.0, 0.0, 0.0)
        obj.location = (0.0, 0.0, 0.0)
