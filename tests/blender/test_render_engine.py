"""The "PRT" render engine: F12 and Render Animation give what ``api.render`` gives."""

import os

import bpy
import numpy as np
import pytest
import scenes
from helpers import bundled_hdris

pytestmark = pytest.mark.gpu

WIDTH, HEIGHT = 80, 60


@pytest.fixture
def baked_scene(empty_scene, gpu_backend, api):
    monkey, plane = scenes.suzanne_on_plane(bpy, subdivisions=0)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    bpy.ops.object.camera_add(location=(0.6, -5.5, 2.2), rotation=(np.radians(72), 0, np.radians(6)))
    scene = bpy.context.scene
    scene.camera = bpy.context.object
    api.bake([monkey, plane], method="SHADOWED", lmax=4, samples=64)
    scene.render.engine = "PRT"
    scene.render.resolution_x, scene.render.resolution_y = 2 * WIDTH, 2 * HEIGHT
    scene.render.resolution_percentage = 50  # the output size is the resolution times this
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    return scene


def read_exr(path):
    image = bpy.data.images.load(path, check_existing=False)
    try:
        width, height = image.size
        return np.array(image.pixels[:], dtype=np.float32).reshape(height, width, 4)[::-1]
    finally:
        bpy.data.images.remove(image)


def test_prt_is_a_render_engine_with_blenders_output_panels(empty_scene):
    empty_scene.render.engine = "PRT"  # an unknown engine would raise
    assert empty_scene.render.engine == "PRT"
    assert "PRT" in bpy.types.RENDER_PT_format.COMPAT_ENGINES
    assert "PRT" in bpy.types.RENDER_PT_color_management.COMPAT_ENGINES


def test_f12_written_as_exr_equals_api_render(api, baked_scene, tmp_path):
    scene = baked_scene
    scene.render.filepath = str(tmp_path / "still.exr")
    bpy.ops.render.render(write_still=True)
    frame = read_exr(str(tmp_path / "still.exr"))
    expected = api.render(width=WIDTH, height=HEIGHT)
    assert frame.shape == (HEIGHT, WIDTH, 4)
    assert (expected[..., 3] > 0).mean() > 0.3  # the objects cover the frame
    np.testing.assert_allclose(frame, expected, rtol=0, atol=1e-3 * expected[..., :3].max())


def test_f12_draws_the_display_background_and_names_a_missing_camera(api, baked_scene, tmp_path):
    scene = baked_scene
    scene.prt.display_background = "MAP"
    scene.render.filepath = str(tmp_path / "map.exr")
    bpy.ops.render.render(write_still=True)
    frame = read_exr(str(tmp_path / "map.exr"))
    np.testing.assert_allclose(frame, api.render(width=WIDTH, height=HEIGHT), rtol=0, atol=1e-3 * frame.max())
    assert (frame[..., 3] == 1).all()  # the map covers every pixel
    scene.camera = None
    with pytest.raises(RuntimeError, match="no camera"):
        bpy.ops.render.render(write_still=True)


def test_f12_with_film_transparent_draws_no_background_and_alpha_0_around_the_objects(
    api, baked_scene, tmp_path
):
    """Render Properties > Film > Transparent: alpha 0 where no object is (compositing needs it),
    the objects unchanged, whatever Scene.prt.display_background asks for."""
    scene = baked_scene
    scene.prt.display_background = "MAP"
    scene.render.filepath = str(tmp_path / "opaque.exr")
    bpy.ops.render.render(write_still=True)
    opaque = read_exr(str(tmp_path / "opaque.exr"))
    scene.render.film_transparent = True
    scene.render.filepath = str(tmp_path / "transparent.exr")
    bpy.ops.render.render(write_still=True)
    frame = read_exr(str(tmp_path / "transparent.exr"))
    objects = api.render(width=WIDTH, height=HEIGHT, background="NONE")
    covered = objects[..., 3] >= 1.0 - 1e-6  # wholly covered (anti-aliased edges are partly)
    empty = objects[..., 3] == 0.0
    assert 0.3 < covered.mean() < 0.95 and empty.mean() > 0.05  # objects and empty pixels both
    assert (opaque[..., 3] == 1).all()  # without Transparent the map is behind them
    assert (frame[empty] == 0).all()  # nothing behind: RGB and alpha 0 (premultiplied)
    np.testing.assert_allclose(frame, objects, rtol=0, atol=1e-3 * objects[..., :3].max())
    np.testing.assert_allclose(
        frame[covered], opaque[covered], rtol=0, atol=1e-3 * objects[..., :3].max()
    )  # the objects as before
    np.testing.assert_array_equal(api.render(width=WIDTH, height=HEIGHT)[..., 3], frame[..., 3])


@pytest.mark.parametrize("keyed", ["SCENE", "MAPPING"])
def test_render_animation_turns_the_keyframed_hdri_frame_by_frame(api, baked_scene, tmp_path, keyed):
    scene = baked_scene
    mapping = next(n for n in scene.world.node_tree.nodes if n.type == "MAPPING")
    for frame, angle in ((1, 0.0), (3, 2.0)):
        if keyed == "SCENE":
            scene.prt.env_rotation = angle
            scene.keyframe_insert("prt.env_rotation", frame=frame)
        else:
            mapping.inputs["Rotation"].default_value[2] = angle
            mapping.inputs["Rotation"].keyframe_insert("default_value", index=2, frame=frame)
    scene.frame_start, scene.frame_end = 1, 3
    scene.render.film_transparent = keyed == "MAPPING"  # Render Animation honours it too
    scene.render.filepath = str(tmp_path / "turn_")
    bpy.ops.render.render(animation=True)
    frames = []
    for frame in (1, 2, 3):
        scene.frame_set(frame)
        assert abs(mapping.inputs["Rotation"].default_value[2] - scene.prt.env_rotation) < 1e-6  # in step
        image = read_exr(str(tmp_path / f"turn_{frame:04d}.exr"))
        # api.render at the frame's rotation, given explicitly on top of an unturned World
        angle = scene.prt.env_rotation
        mapping.inputs["Rotation"].default_value[2] = 0.0
        expected = api.render(width=WIDTH, height=HEIGHT, rotation=angle)
        scene.frame_set(frame)  # the keyframes again
        np.testing.assert_allclose(image, expected, rtol=0, atol=1e-3 * expected[..., :3].max())
        assert (image[..., 3] == 0).any() == scene.render.film_transparent
        frames.append(image)
    assert np.abs(frames[0] - frames[2]).max() > 0.05 * frames[0].max()  # the light did turn
    assert scene.prt.env_rotation == pytest.approx(2.0)
    assert os.path.exists(tmp_path / "turn_0002.exr")


def test_renders_are_anti_aliased_each_pixel_the_mean_over_its_area(api, empty_scene, gpu_backend, tmp_path):
    """Scene.prt.render_samples (Anti-Aliasing): a pixel is the mean of an n x n grid over it,
    so an edge's pixels hold the share of their area the object covers (alpha is coverage): a
    square seen by an orthographic camera, its edges at known fractions of a pixel, against
    the covered area in closed form, within 1 / (2 n) of a pixel's area per axis; one sample a
    pixel (n = 1) is all or nothing; F12 draws with the scene's setting."""
    bpy.ops.mesh.primitive_plane_add(size=1.0)
    square = bpy.context.object
    camera = bpy.data.objects.new("Top", bpy.data.cameras.new("Top"))
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 2.0  # 16 pixels over 2 m: a pixel is 0.125 m
    camera.location = (0.03, -0.055, 5.0)  # the square's edges cut pixels at known fractions
    bpy.context.scene.collection.objects.link(camera)
    bpy.context.scene.camera = camera
    scenes.sun_world(bpy, elevation=60.0, azimuth=10.0)
    api.bake([square.name], method="UNSHADOWED", lmax=2)
    size = 16
    centres = -1.0 + (np.arange(size) + 0.5) * 2.0 / size  # pixel centres in metres from the camera
    x = centres + 0.03
    y = -centres - 0.055  # row 0 at the top
    half = 1.0 / size  # half a pixel in metres

    def share(c):  # how much of each pixel [c - half, c + half] lies within the square [-0.5, 0.5]
        return np.clip((np.minimum(c + half, 0.5) - np.maximum(c - half, -0.5)) / (2 * half), 0.0, 1.0)

    want = share(y)[:, None] * share(x)[None, :]
    for n in (2, 4):
        alpha = api.render([square.name], width=size, height=size, background="NONE", samples=n)[..., 3]
        assert np.abs(alpha - want).max() <= 1.0 / n + 1e-6
        edges = (want > 0.0) & (want < 1.0)
        assert np.abs(alpha - want)[edges].mean() < 0.5 / n
    single = api.render([square.name], width=size, height=size, background="NONE", samples=1)[..., 3]
    assert set(np.unique(single)) <= {0.0, 1.0}
    scene = bpy.context.scene
    scene.prt.render_samples = 4
    scene.render.engine = "PRT"
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = str(tmp_path / "aa.exr")
    bpy.ops.render.render(write_still=True)
    frame = read_exr(str(tmp_path / "aa.exr"))
    expected = api.render([square.name], width=size, height=size, background="NONE", samples=4)
    np.testing.assert_allclose(frame[..., 3], expected[..., 3], atol=1e-3)
