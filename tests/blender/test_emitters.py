"""Emission in Blender: an object's own Emission Color x Strength drawn as Cycles renders it
(per corner, and per pixel where it is textured), and the light an emissive panel sheds on a
floor gathered by the bake, against Cycles' bake of the same floor."""

import bpy
import numpy as np
import pytest
import scenes

# The floor lit by a panel: the bake's 256-ray gather a vertex against Cycles' 512-sample
# DIFFUSE (direct, indirect, colour) bake of the same vertices: relative RMSE within 5% (both
# are Monte Carlo estimates; measured 3.5%).
PANEL_FLOOR_RMSE = 0.05
# An emitter's own radiance, drawn: Emission Color x Strength exactly (float32 rounding).
OWN_EMISSION_RTOL = 1e-5


def emitter(name: str, colour, strength: float, base=(0.0, 0.0, 0.0)):
    material = scenes.principled(bpy, name, base)
    bsdf = material.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Emission Color"].default_value = (*colour, 1.0)
    bsdf.inputs["Emission Strength"].default_value = strength
    return material


@pytest.fixture
def panel_over_floor(empty_scene):
    """A grey floor (4 m, 13 x 13 vertices) under a downward 1 m panel emitting 8 x (1, 0.8, 0.5),
    in a world of almost nothing (a sky of 1e-4)."""
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=12, y_subdivisions=12, size=4.0)
    floor = bpy.context.object
    floor.name = "Floor"
    scenes.assign(floor, scenes.principled(bpy, "Grey", (0.6, 0.6, 0.6)))
    bpy.ops.mesh.primitive_plane_add(size=1.0, location=(0.3, -0.2, 1.0), rotation=(np.pi, 0.0, 0.0))
    panel = bpy.context.object
    panel.name = "Panel"
    scenes.assign(panel, emitter("Glow", (1.0, 0.8, 0.5), 8.0))
    scenes.sun_world(bpy, sun=1e-4, sky=1e-4, width=64)
    return floor, panel


def test_an_emissive_panel_lights_the_floor_as_cycles_bakes_it(api, panel_over_floor):
    floor, panel = panel_over_floor
    report = api.bake([floor.name, panel.name], method="SHADOWED", lmax=2, samples=64, adaptive=False)
    entry = report["objects"]["Floor"]
    assert entry["emitted"] and entry["reasons"]["emission"].startswith(
        "the scene's emitters (Panel) light it by"
    )
    prt = api.relight("Floor")
    cycles = scenes.cycles_vertex_bake(bpy, "Floor", {"DIRECT", "INDIRECT", "COLOR"}, 512)
    rmse = float(np.sqrt(((prt - cycles) ** 2).sum() / (cycles**2).sum()))
    assert rmse < PANEL_FLOOR_RMSE, rmse
    assert cycles.max() > 0.1 * 8.0 * 0.6 / np.pi  # the floor under the panel is lit: the test can fail
    # the panel's own radiance, as Cycles shows an emitter (the sky it reflects is nothing)
    np.testing.assert_allclose(api.relight("Panel"), np.tile([8.0, 6.4, 4.0], (4, 1)), rtol=1e-3)


def test_emitters_too_dim_to_matter_are_left_out_with_a_reason(api, panel_over_floor):
    floor, panel = panel_over_floor
    bpy.data.materials["Glow"].node_tree.nodes["Principled BSDF"].inputs[
        "Emission Strength"
    ].default_value = 1e-6
    scenes.sun_world(bpy, sun=1.0, sky=1.0, width=64)
    report = api.bake([floor.name], method="SHADOWED", lmax=2, samples=32, adaptive=False)
    entry = report["objects"]["Floor"]
    assert not entry["emitted"] and "left out" in entry["reasons"]["emission"]
    assert "prt_emitted" not in (floor.prt.transfer_mesh or floor.data).attributes


@pytest.mark.gpu
def test_own_emission_is_drawn_per_corner_and_textured_per_pixel(api, empty_scene, gpu_backend):
    size, square = 32, 8
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.object
    image, rgba = scenes.checker(bpy, "glow checker", size, square, values=(1.0, 0.25))
    y, x = np.mgrid[0:size, 0:size]
    material = emitter("Textured glow", (1.0, 1.0, 1.0), 3.0)
    scenes.link_image(material, image, "Emission Color")
    scenes.assign(plane, material)
    scenes.sun_world(bpy, sun=1e-4, sky=1e-4, width=64)
    api.bake([plane.name], method="UNSHADOWED", lmax=2)
    bpy.ops.object.camera_add(location=(0.0, 0.0, 5.0))
    camera = bpy.context.object
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 2.0
    bpy.context.scene.camera = camera
    drawn = api.render([plane.name], width=size, height=size, background="NONE")[::-1, :, :3]
    inner = (
        ((x % square) > 0) & ((x % square) < square - 1) & ((y % square) > 0) & ((y % square) < square - 1)
    )
    np.testing.assert_allclose(drawn[inner], 3.0 * rgba[..., :3][inner], rtol=5e-3)  # half-float image
    # untextured: the emission per corner, drawn and relit on the CPU alike
    material.node_tree.links.remove(
        material.node_tree.nodes["Principled BSDF"].inputs["Emission Color"].links[0]
    )
    bpy.context.view_layer.update()
    flat = api.render([plane.name], width=size, height=size, background="NONE")[..., :3]
    np.testing.assert_allclose(flat, 3.0, rtol=OWN_EMISSION_RTOL)
    np.testing.assert_allclose(api.relight(plane.name), 3.0, rtol=OWN_EMISSION_RTOL)
