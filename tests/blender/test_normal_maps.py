"""Normal maps (a Principled BSDF's Normal from a Normal Map node) against Cycles: the shading
normal at each corner against Cycles' Normal bake, what is not followed named in a warning, and
the per-pixel sharp reflection turned by the map."""

import importlib

import bpy
import numpy as np
import pytest
import scenes
from helpers import mirror_plane_under_the_sun, pixel_rays

# Named tolerance: the largest angle between our shading normal and Cycles' Normal bake (object
# space) of the same corner. Both read the same byte texels (a step is about 0.45 degrees) and
# interpolate them in float32; the bake's colour is stored in a float attribute.
NORMAL_DEGREES = 0.25


def _bumpy_image(name="bumps", width=32, height=16):
    """A Non-Color byte image of smoothly varying tangent-space normals, tilted up to ~35
    degrees, packed so that Cycles reads the same pixels."""
    image = bpy.data.images.new(name, width, height, alpha=True)
    y, x = np.mgrid[0:height, 0:width]
    tilt_x = 0.6 * np.sin(2 * np.pi * 2 * x / width)
    tilt_y = 0.4 * np.cos(2 * np.pi * y / height)
    n = np.stack([tilt_x, tilt_y, np.ones_like(tilt_x)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rgba = np.ones((height, width, 4), dtype=np.float32)
    rgba[..., :3] = 0.5 * n + 0.5
    image.pixels.foreach_set(rgba.ravel())
    image.pack()
    image.colorspace_settings.name = "Non-Color"
    return image


def _normal_mapped(name: str, image, *, space="TANGENT", strength=1.0, node_type="ShaderNodeNormalMap"):
    material = scenes.principled(bpy, name, (0.7, 0.7, 0.7))
    nodes, links = material.node_tree.nodes, material.node_tree.links
    bsdf = nodes["Principled BSDF"]
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = image
    node = nodes.new(node_type)
    if node_type == "ShaderNodeNormalMap":
        node.space = space
        node.inputs["Strength"].default_value = strength
        links.new(tex.outputs["Color"], node.inputs["Color"])
    else:  # a Bump node: not followed
        links.new(tex.outputs["Color"], node.inputs["Height"])
    links.new(node.outputs["Normal"], bsdf.inputs["Normal"])
    return material


def _corner_normals(obj):
    """Our shading normal at every corner of ``obj``'s mesh, ``(L, 3)``."""
    normal_map = importlib.import_module("bl_ext.prt_source.prt.bridge.normal_map")
    mesh = obj.data
    mesh.calc_loop_triangles()
    loops = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("loops", loops)
    loops = loops.reshape(-1, 3)
    corners = np.repeat(loops, 3, axis=0)  # each triangle three times: once at each corner
    bary = np.tile(np.eye(3), (len(loops), 1))
    warnings = []
    got = normal_map.point_normals(obj, mesh, corners, bary, warnings)
    out = np.zeros((len(mesh.loops), 3))
    out[loops.ravel()] = got
    return out, warnings


def _face_normals(mesh) -> np.ndarray:
    """Each corner's face normal, ``(L, 3)``."""
    normals = np.empty(len(mesh.polygons) * 3, dtype=np.float32)
    mesh.polygons.foreach_get("normal", normals)
    totals = np.empty(len(mesh.polygons), dtype=np.int64)
    mesh.polygons.foreach_get("loop_total", totals)
    return np.repeat(normals.reshape(-1, 3).astype(np.float64), totals, axis=0)


@pytest.mark.parametrize("space, strength", [("TANGENT", 1.0), ("TANGENT", 0.6), ("OBJECT", 1.0)])
def test_the_shading_normal_at_each_corner_matches_cycles_normal_bake(empty_scene, space, strength):
    """A metal (its only closure is specular, so Cycles' Normal bake is that closure's normal):
    ours, bent where its reflection of the bake's view (the mesh's normal) would fall below the
    surface (``normals.valid_reflection``), against Cycles' Normal bake in object space. The
    object-space map points many corners below their horizon."""
    from prt_addon import normals

    bpy.ops.mesh.primitive_uv_sphere_add(segments=24, ring_count=12, calc_uvs=True)
    sphere = bpy.context.object
    bpy.ops.object.shade_smooth()
    sphere.rotation_euler = (0.4, 0.2, 0.9)  # object space is not world space
    material = _normal_mapped("mapped", _bumpy_image(), space=space, strength=strength)
    material.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    sphere.data.materials.append(material)
    ours, warnings = _corner_normals(sphere)
    assert warnings == []
    smooth = np.empty(len(sphere.data.loops) * 3, dtype=np.float32)
    sphere.data.corner_normals.foreach_get("vector", smooth)
    smooth = smooth.reshape(-1, 3).astype(np.float64)
    geometric = _face_normals(sphere.data)
    bent = normals.valid_reflection(ours, geometric, smooth)
    below = (ours * geometric).sum(axis=1) < 0.0
    assert below.mean() > 0.2 if space == "OBJECT" else not below.any()
    bpy.context.scene.render.bake.normal_space = "OBJECT"
    cycles = scenes.cycles_vertex_bake(bpy, sphere.name, set(), 1, bake_type="NORMAL", domain="CORNER")
    cycles = 2.0 * cycles.astype(np.float64) - 1.0
    cycles /= np.linalg.norm(cycles, axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip((bent * cycles).sum(axis=1), -1.0, 1.0)))
    assert angle.max() < NORMAL_DEGREES, angle.max()
    # the map matters: against the mesh's own corner normals the same corners differ a lot
    plain = np.degrees(np.arccos(np.clip((smooth * cycles).sum(axis=1), -1.0, 1.0)))
    assert plain.max() > 15.0 * strength


def test_a_bump_node_is_named_in_the_bakes_warnings_and_the_mesh_normals_are_used(api, empty_scene):
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.object
    plane.data.materials.append(_normal_mapped("bumped", _bumpy_image(), node_type="ShaderNodeBump"))
    ours, _ = _corner_normals(plane)
    np.testing.assert_allclose(ours, np.tile([0.0, 0.0, 1.0], (4, 1)), atol=1e-6)
    report = api.bake([plane.name], method="UNSHADOWED", lmax=2)
    text = " ".join(report["warnings"])
    assert "'bumped'" in text and "Bump" in text and "not modelled" in text


@pytest.mark.gpu
def test_a_normal_map_turns_a_mirror_planes_sun_reflection_per_pixel(api, empty_scene, gpu_backend):
    """Add > Mesh > Plane in gold at roughness 0.05 under sunset.exr, its Normal Map tilting the
    normal 3 degrees along the plane's U: the sun's reflection is drawn where the tilted
    normal mirrors it (within 2 pixels), 8 or more pixels from where the mesh's normal would."""
    tilt = np.radians(3.0)
    tilted = bpy.data.images.new("tilt", 4, 4, alpha=True)
    rgba = np.ones((4, 4, 4), dtype=np.float32)
    rgba[..., :3] = 0.5 * np.array([np.sin(tilt), 0.0, np.cos(tilt)]) + 0.5
    tilted.pixels.foreach_set(rgba.ravel())
    tilted.pack()
    tilted.colorspace_settings.name = "Non-Color"
    stored = np.empty(64, dtype=np.float32)
    tilted.pixels.foreach_get(stored)
    local = 2.0 * stored[:3].astype(np.float64) - 1.0  # the byte texel's normal, as stored
    tilt = np.arctan2(local[0], local[2])
    gold = _normal_mapped("Mirror", tilted)
    bsdf = gold.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (1.0, 0.766, 0.336, 1.0)
    bsdf.inputs["Metallic"].default_value = 1.0
    bsdf.inputs["Roughness"].default_value = 0.05
    plane, camera, eye, sun, normal = mirror_plane_under_the_sun(bpy, gold)
    api.bake([plane.name], method="GLOSSY", lmax=4, samples=64, bounces=0, adaptive=False)
    width, height = 64, 48
    frame = api.render([plane.name], camera=camera.name, width=width, height=height, background="NONE")
    covered = frame[..., 3] > 0.99
    luminance = frame[..., :3].sum(axis=2) * covered
    ray = pixel_rays(bpy, camera, eye, width, height)
    rotation = np.array(plane.matrix_world)[:3, :3]
    u_axis = rotation[:, 0] / np.linalg.norm(rotation[:, 0])  # the plane's tangent: its UV's u
    mapped = np.cos(tilt) * normal + np.sin(tilt) * u_axis

    def spot(n):
        reflect = ray - 2.0 * (ray @ n)[:, None] * n
        return np.unravel_index(np.argmax((reflect @ sun).reshape(height, width) * covered), (height, width))

    want, plain, got = spot(mapped), spot(normal), np.unravel_index(np.argmax(luminance), luminance.shape)
    assert max(abs(want[0] - plain[0]), abs(want[1] - plain[1])) >= 8, (want, plain)
    assert abs(want[0] - got[0]) <= 2 and abs(want[1] - got[1]) <= 2, (want, got, plain)


def test_what_a_normal_map_cannot_follow_is_reported_and_its_edits_reach_the_draw(api, empty_scene):
    """A cylinder's n-gon caps (MikkTSpace needs triangles and quads) and a mesh without a UV map
    are named in the bake's warnings; Shade Flat, or switching the node to Object space, makes
    the shading-normal image again."""
    albedo_map = importlib.import_module("bl_ext.prt_source.prt.bridge.albedo_map")
    bpy.ops.mesh.primitive_cylinder_add(vertices=12)
    cylinder = bpy.context.object
    cylinder.data.materials.append(_normal_mapped("capped", _bumpy_image()))
    report = api.bake([cylinder.name], method="UNSHADOWED", lmax=2)
    assert any("'capped'" in w and "n-gons" in w for w in report["warnings"]), report["warnings"]
    bpy.ops.mesh.primitive_plane_add(size=2.0, location=(4.0, 0.0, 0.0))
    plane = bpy.context.object
    plane.data.uv_layers.remove(plane.data.uv_layers[0])
    plane.data.materials.append(_normal_mapped("unwrapped", _bumpy_image("bumps2")))
    report = api.bake([plane.name], method="UNSHADOWED", lmax=2)
    assert any("'unwrapped'" in w and "UV map" in w for w in report["warnings"]), report["warnings"]
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8, calc_uvs=True, location=(-4.0, 0.0, 0.0))
    sphere = bpy.context.object
    bpy.ops.object.shade_smooth()
    material = _normal_mapped("edited", _bumpy_image("bumps3"))
    sphere.data.materials.append(material)
    first = albedo_map.albedo_map(sphere, sphere.data)
    assert first is not None and first.normal is not None
    assert albedo_map.albedo_map(sphere, sphere.data) is first  # cached while nothing changes
    bpy.ops.object.shade_flat()  # the tangent frame's normal is the face's now
    second = albedo_map.albedo_map(sphere, sphere.data)
    assert second is not first and not np.allclose(second.normal, first.normal)
    next(n for n in material.node_tree.nodes if n.type == "NORMAL_MAP").space = "OBJECT"
    third = albedo_map.albedo_map(sphere, sphere.data)
    assert third is not second and not np.allclose(third.normal, second.normal)
