"""The add-on's own GPU code: create-info shader, uniform buffer, offscreen draw, read-back."""

import importlib

import bpy
import numpy as np
import pytest

pytestmark = pytest.mark.gpu


@pytest.fixture
def gpu_mod(addon, gpu_backend):
    base = addon.__name__ + ".gpu_shaders."
    return importlib.import_module(base + "render"), importlib.import_module(base + "shaders")


def draw_triangles(render, shaders, triangles, size=32, **params):
    """Draw triangles given as (pos (3,3), normal (3,), colours (3,3)) with identity matrices."""
    from gpu_extras.batch import batch_for_shader

    shader = shaders.get("clay")
    draws = []
    for pos, normal, colors in triangles:
        batch = batch_for_shader(
            shader,
            "TRIS",
            {
                "pos": np.asarray(pos, np.float32),
                "nor": np.tile(np.float32(normal), (3, 1)),
                "color": np.asarray(colors, np.float32),
            },
        )
        draws.append(
            render.MeshDraw("tri", batch, np.eye(4, dtype=np.float32), np.eye(4, dtype=np.float32), 3)
        )
    params.setdefault("light_color", (1.0, 1.0, 1.0))
    return render.render_offscreen(size, size, draws, render.clay_params(np.eye(4), **params))


def pixel_center(col, row, size):
    """NDC of a pixel centre; row counts from the top of the returned image."""
    return -1 + 2 * (col + 0.5) / size, 1 - 2 * (row + 0.5) / size


def test_triangle_pixels_match_the_shading_formula(gpu_mod):
    render, shaders = gpu_mod
    size = 32
    corners = np.array([[-1, -1, 0], [1, -1, 0], [-1, 1, 0]], dtype=np.float64)  # lower-left half
    colors = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64)
    light = np.array([0.0, 0.6, 0.8])
    ambient, exposure = 0.25, 1.0
    image = draw_triangles(
        render,
        shaders,
        [(corners, (0, 0, 1), colors)],
        size,
        light_direction=light,
        ambient=ambient,
        exposure=exposure,
    )
    assert image.shape == (size, size, 4) and image.dtype == np.float32

    factor = (ambient + 0.8) * 2.0**exposure  # n . l = 0.8 for n = +Z
    checked = 0
    for row in range(size):
        for col in range(size):
            x, y = pixel_center(col, row, size)
            if x + y < -0.1:  # well inside: interpolated colour times the shading factor
                b = np.linalg.solve(np.array([[1, 1, 1], corners[:, 0], corners[:, 1]]), [1, x, y])
                expected = factor * (b @ colors)
                np.testing.assert_allclose(
                    image[row, col, :3], expected, atol=2e-3, err_msg=f"pixel {row},{col}"
                )
                assert image[row, col, 3] == 1.0
                checked += 1
            elif x + y > 0.1:  # well outside: the clear colour
                assert np.all(image[row, col] == 0.0), f"pixel {row},{col}"
    assert checked > 300
    # Orientation: row 0 is the top of the image; the triangle covers the lower-left half.
    assert image[-1, 0, 3] == 1.0 and image[0, -1, 3] == 0.0


def test_depth_test_keeps_the_nearer_triangle(gpu_mod):
    render, shaders = gpu_mod
    big = np.array([[-1, -1, 0.5], [3, -1, 0.5], [-1, 3, 0.5]])
    near = np.array([[-1, -1, -0.5], [3, -1, -0.5], [-1, 3, -0.5]])
    red, green = np.tile([1.0, 0, 0], (3, 1)), np.tile([0, 1.0, 0], (3, 1))
    for order in ([(big, red), (near, green)], [(near, green), (big, red)]):
        image = draw_triangles(
            render, shaders, [(p, (0, 0, 1), c) for p, c in order], 8, light_direction=(0, 0, 1), ambient=0.0
        )
        np.testing.assert_allclose(image[..., :3].reshape(-1, 3), np.tile([0, 1.0, 0], (64, 1)), atol=1e-6)


def test_gpu_state_is_restored(gpu_mod):
    import gpu

    render, shaders = gpu_mod
    gpu.state.depth_test_set("NONE")
    gpu.state.depth_mask_set(False)
    draw_triangles(render, shaders, [(np.eye(3), (0, 0, 1), np.ones((3, 3)))], 4)
    assert gpu.state.depth_test_get() == "NONE"
    assert gpu.state.depth_mask_get() is False


def test_shaders_are_built_lazily_and_kept_for_the_session(gpu_mod, empty_scene):
    render, shaders = gpu_mod
    shaders.free_all()
    assert shaders.cached_names() == []
    draw_triangles(render, shaders, [(np.eye(3), (0, 0, 1), np.ones((3, 3)))], 4)
    assert shaders.cached_names() == ["clay"]  # built by the first draw
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    assert shaders.cached_names() == ["clay"]  # a file load keeps compiled shaders (unregister frees them)


def demo_scene():
    bpy.ops.mesh.primitive_plane_add(size=6)
    bpy.ops.mesh.primitive_monkey_add(location=(0, 0, 1))
    monkey = bpy.context.object
    monkey.modifiers.new("Subdivision", "SUBSURF").levels = 1
    bpy.ops.object.camera_add(location=(0, -6, 3), rotation=(np.radians(70), 0, 0))
    bpy.context.scene.camera = bpy.context.object
    return monkey


def test_render_preview_draws_evaluated_meshes_and_writes_png(addon, empty_scene, gpu_backend, tmp_path):
    monkey = demo_scene()
    api = importlib.import_module(addon.__name__ + ".api")
    path = tmp_path / "sub" / "frame.png"
    pixels = api.render_preview(width=96, height=64, path=str(path))
    assert pixels.shape == (64, 96, 4)
    coverage = (pixels[..., 3] > 0).mean()
    assert 0.3 < coverage < 1.0  # the plane and Suzanne fill part of the frame
    assert np.isfinite(pixels).all() and pixels[..., :3].max() > 0.1

    only_monkey = api.render_preview([monkey.name], width=96, height=64)
    assert 0.02 < (only_monkey[..., 3] > 0).mean() < coverage

    # The PNG holds the sRGB encoding of the linear pixels (Blender rows are bottom-up).
    image = bpy.data.images.load(str(path))
    try:
        stored = np.empty(96 * 64 * 4, dtype=np.float32)
        image.pixels.foreach_get(stored)
    finally:
        bpy.data.images.remove(image)
    stored = stored.reshape(64, 96, 4)[::-1]
    render = importlib.import_module(addon.__name__ + ".gpu_shaders.render")
    np.testing.assert_allclose(stored[..., :3], render.linear_to_srgb(pixels[..., :3]), atol=0.6 / 255)
    np.testing.assert_allclose(stored[..., 3], pixels[..., 3], atol=0.6 / 255)


def test_srgb_encoding_reference_values(addon):
    render = importlib.import_module(addon.__name__ + ".gpu_shaders.render")
    # IEC 61966-2-1 reference points: 0 -> 0, 0.0031308 -> 0.04045, 0.18 -> 0.4614, 1 -> 1; NaN -> 0.
    values = render.linear_to_srgb(np.array([0.0, 0.0031308, 0.18, 1.0, 4.0, -1.0, np.nan]))
    np.testing.assert_allclose(values, [0, 0.040449936, 0.461356, 1, 1, 0, 0], atol=1e-6)


def test_render_preview_rejects_bad_input(addon, empty_scene, gpu_backend):
    api = importlib.import_module(addon.__name__ + ".api")
    demo_scene()
    with pytest.raises(ValueError, match="no object named 'Nope'"):
        api.render_preview(["Nope"])
    with pytest.raises(ValueError, match="is a mesh, not a camera"):
        api.render_preview(camera="Suzanne")
    with pytest.raises(ValueError, match="between 1 and 16384"):
        api.render_preview(width=0)


CONTEXT = """
import json
import blender_session
blender_session.prepare_environment()
import bpy
module = blender_session.enable_source_addon()
context = blender_session.addon_module(module + ".gpu_shaders.context")
def snapshot():
    scene = bpy.context.scene
    return [len(bpy.data.scenes), len(bpy.data.objects), len(bpy.data.cameras), scene.name,
            scene.render.engine, scene.render.resolution_x, scene.camera.name if scene.camera else None]
before = snapshot()
available_before = context.gpu_available()
context.ensure_gpu_context()
print(json.dumps({"before": before, "after": snapshot(), "available": [available_before, context.gpu_available()],
                  "backend": context.backend_description(), "has_init": hasattr(__import__("gpu"), "init")}))
"""


def test_gpu_context_creation_leaves_the_file_as_it_was(gpu_backend):
    from helpers import run_python

    result = run_python(CONTEXT)
    assert result["available"] == [False, True]
    assert result["after"] == result["before"]
    assert result["backend"].startswith(gpu_backend + ": ")
