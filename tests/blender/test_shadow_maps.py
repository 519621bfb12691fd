"""Per-pixel shadows of the brightest lights (prt_addon/shadowmap.py, gpu_shaders/shadows.py):
a sun's shadow on a 4-vertex ground, where no vertex can hold it, drawn where a ray to the sun
is blocked (against a ray-box reference), without acne under a grazing sun, following a moved
caster, and left per vertex with ``shadow_maps`` 0 (the control: no shadow at all)."""

import math

import bpy
import numpy as np
import pytest
import scenes

SIZE = 96  # the frame's side in pixels; the ortho camera sees the 6 m ground edge to edge
BOX = (np.array([-0.5, -0.5, 0.1]), np.array([0.5, 0.5, 1.1]))


@pytest.fixture
def ground_under_box(empty_scene):
    bpy.ops.mesh.primitive_plane_add(size=6.0)
    bpy.context.object.name = "Ground"
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(0.0, 0.0, 0.6))
    bpy.context.object.name = "Box"
    grey = scenes.principled(bpy, "Grey", (0.5, 0.5, 0.5))
    for name in ("Ground", "Box"):
        scenes.assign(bpy.data.objects[name], grey)
    camera = bpy.data.objects.new("Top", bpy.data.cameras.new("Top"))
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 6.0
    camera.location = (0.0, 0.0, 10.0)
    bpy.context.scene.collection.objects.link(camera)
    bpy.context.scene.camera = camera
    return camera


def _sun(elevation, azimuth):
    el, az = math.radians(elevation), math.radians(azimuth)
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def _blocked(points, direction, low, high):
    """Whether the ray from each point along ``direction`` hits the box ``[low, high]``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (low - points) / direction
        t2 = (high - points) / direction
    near = np.nanmax(np.minimum(t1, t2), axis=1)
    far = np.nanmin(np.maximum(t1, t2), axis=1)
    return (far >= np.maximum(near, 0.0)) & (far > 0.0)


def _classes(elevation, azimuth, offset=(0.0, 0.0, 0.0), margin=2.5):
    """Per pixel of the top view: the ground point, and whether it is clearly lit or clearly
    shadowed (every ray within ``margin`` degrees of the sun's centre agrees; the sun is a disc
    of about 1.7 degrees), off the box's own pixels."""
    centres = -3.0 + (np.arange(SIZE) + 0.5) * 6.0 / SIZE
    x, y = np.meshgrid(centres, -centres)  # row 0 at the top: +y
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    low, high = BOX[0] + offset, BOX[1] + offset
    sun = _sun(elevation, azimuth)
    rays = [sun]
    for k in range(8):
        a = 2.0 * math.pi * k / 8.0
        rays.append(
            _sun(
                elevation + margin * math.cos(a),
                azimuth + margin * math.sin(a) / math.cos(math.radians(elevation)),
            )
        )
    hits = np.stack([_blocked(points, d, low, high) for d in rays])
    under_box = (np.abs(points[:, 0] - offset[0]) <= 0.55) & (np.abs(points[:, 1] - offset[1]) <= 0.55)
    lit = ~hits.any(axis=0) & ~under_box
    shadowed = hits.all(axis=0) & ~under_box
    return lit.reshape(SIZE, SIZE), shadowed.reshape(SIZE, SIZE)


def _bake_and_render(api, **options):
    report = api.bake(
        ["Ground", "Box"], method="ALL_FREQUENCY", adaptive=False, options={"cube_size": 32, **options}
    )
    assert report["objects"]["Ground"]["vertices"] == 4
    frame = api.render(["Ground", "Box"], width=SIZE, height=SIZE, background="NONE", samples=1)
    return frame[..., :3] @ np.array([0.2126, 0.7152, 0.0722])


@pytest.mark.parametrize("elevation", [55.0, 8.0])
def test_a_suns_shadow_on_a_4_vertex_ground_is_drawn_per_pixel_where_the_sun_is_blocked(
    api, ground_under_box, elevation
):
    """A ray-box reference per pixel: clearly shadowed pixels keep only the sky (under 10% of
    the lit level), clearly lit ones are within 2% of it (no acne, also at a grazing 8 degrees,
    where the ground's depth changes by 7 texels per texel of the map)."""
    scenes.sun_world(bpy, elevation=elevation, azimuth=30.0)
    value = _bake_and_render(api)
    lit, shadowed = _classes(elevation, 30.0)
    assert lit.sum() > 500 and shadowed.sum() > 100
    level = float(np.median(value[lit]))
    assert level > 0.0
    bad_lit = np.abs(value[lit] / level - 1.0) > 0.02
    assert bad_lit.mean() == 0.0, f"{bad_lit.sum()} of {lit.sum()} lit pixels off by over 2%"
    assert float(value[shadowed].max()) < 0.1 * level, value[shadowed].max() / level


def _disc_blocked(points, direction, radius_deg, low, high, count=400):
    """The share of a uniform disc of ``radius_deg`` about ``direction`` each point's rays to it
    find blocked by the box (a Vogel spiral of ``count`` directions, equal areas)."""
    d = direction / np.linalg.norm(direction)
    u = np.cross([0.0, 0.0, 1.0], d)
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    k = np.arange(count) + 0.5
    r = math.tan(math.radians(radius_deg)) * np.sqrt(k / count)
    a = k * math.pi * (3.0 - math.sqrt(5.0))
    rays = d[None] + (r * np.cos(a))[:, None] * u + (r * np.sin(a))[:, None] * v
    return np.mean([_blocked(points, ray / np.linalg.norm(ray), low, high) for ray in rays], axis=0)


#: The soft edge under a grazing sun against the traced disc: RMS over the penumbra's pixels of
#: the drawn visibility less the disc's share lit, at the shadow's end and along its sides
#: (measured 0.050 and 0.061; the end 0.134 when the filter took one texel size for the map's
#: two axes, which differ 3 times here, and offset the receiver by the larger).
SOFT_EDGE = 0.09


def test_a_grazing_suns_soft_edge_is_as_wide_along_the_shadow_as_the_disc_makes_it(api, ground_under_box):
    """The sun of ``scenes.sun_world`` is a disc of about 1.7 degrees; 8 degrees above the
    ground, the edge across the shadow's end (the shadow of the box's bottom, 0.1 m up) is
    smeared along the ground by 1 / sin 8 degrees. The per-pixel drawn visibility (``(value -
    shadowed) / (lit - shadowed)``) against the share of the disc each pixel sees past the box."""
    elevation, azimuth = 8.0, 30.0
    scenes.sun_world(bpy, elevation=elevation, azimuth=azimuth)
    value = _bake_and_render(api)
    lit, shadowed = _classes(elevation, azimuth)
    centres = -3.0 + (np.arange(SIZE) + 0.5) * 6.0 / SIZE
    x, y = np.meshgrid(centres, -centres)
    points = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    seen = 1.0 - _disc_blocked(points, _sun(elevation, azimuth), 1.0 + 180.0 / 256, *BOX).reshape(SIZE, SIZE)
    under_box = (np.abs(x) <= 0.55) & (np.abs(y) <= 0.55)
    edge = (seen > 0.05) & (seen < 0.95) & ~under_box
    low, high = float(np.median(value[shadowed])), float(np.median(value[lit]))
    drawn = (value - low) / (high - low)
    away = -np.array([math.cos(math.radians(azimuth)), math.sin(math.radians(azimuth))])
    along = x * away[0] + y * away[1]  # from the box's centre away from the sun, on the ground
    for part in (edge & (along < 1.4), edge & (along >= 1.4)):  # the shadow's end, its sides
        assert part.sum() > 40
        rms = float(np.sqrt(np.mean((drawn[part] - seen[part]) ** 2)))
        assert rms < SOFT_EDGE, rms


def test_with_shadow_maps_off_the_4_vertex_ground_shows_no_shadow(api, ground_under_box):
    """The control: the sun per vertex, whose 4 vertices are lit, leaves the ground unshadowed."""
    scenes.sun_world(bpy, elevation=55.0, azimuth=30.0)
    value = _bake_and_render(api, shadow_maps=0)
    lit, shadowed = _classes(55.0, 30.0)
    assert float(np.median(value[shadowed])) > 0.7 * float(np.median(value[lit]))


def test_the_shadow_follows_a_caster_moved_after_the_bake(api, ground_under_box):
    """The maps are drawn each frame from every drawn object where it is now: the box moved by
    1 m after the bake casts its sun shadow from where it is (the ground's sky light, baked,
    stays as it was)."""
    scenes.sun_world(bpy, elevation=55.0, azimuth=30.0)
    _bake_and_render(api)
    bpy.data.objects["Box"].location.x += 1.0
    bpy.context.view_layer.update()
    frame = api.render(["Ground", "Box"], width=SIZE, height=SIZE, background="NONE", samples=1)
    value = frame[..., :3] @ np.array([0.2126, 0.7152, 0.0722])
    lit, shadowed = _classes(55.0, 30.0, offset=(1.0, 0.0, 0.0))
    level = float(np.median(value[lit]))
    assert float(np.percentile(value[shadowed], 99)) < 0.1 * level
    assert float(np.percentile(value[lit], 1)) > 0.9 * level


def test_the_viewport_draws_the_shadow_as_a_render_and_redraws_the_maps_when_the_sun_turns(
    addon, api, ground_under_box
):
    """The viewport keeps its maps while nothing moves (an orbit) and draws them again when the
    HDRI turns: each draw equals ``api.render`` at that rotation."""
    import importlib

    import gpu

    viewport = importlib.import_module(addon.__name__ + ".gpu_shaders.viewport")
    render = importlib.import_module(addon.__name__ + ".gpu_shaders.render")
    scenes.sun_world(bpy, elevation=55.0, azimuth=30.0)
    _bake_and_render(api)
    view_projection = render.camera_view_projection(
        bpy.context.evaluated_depsgraph_get(), bpy.context.scene.camera, SIZE, SIZE
    )
    offscreen = gpu.types.GPUOffScreen(SIZE, SIZE, format="RGBA32F")
    frames = []
    try:
        for rotation in (0.0, 0.0, 1.0):
            with offscreen.bind():
                framebuffer = gpu.state.active_framebuffer_get()
                framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
                viewport.draw_scene(bpy.context, view_projection, rotation=rotation, background="NONE")
                frames.append(
                    np.array(
                        framebuffer.read_color(0, 0, SIZE, SIZE, 4, 0, "FLOAT").to_list(), dtype=np.float32
                    ).reshape(SIZE, SIZE, 4)[::-1]
                )
    finally:
        offscreen.free()
    np.testing.assert_array_equal(frames[0], frames[1])
    for frame, rotation in ((frames[0], 0.0), (frames[2], 1.0)):
        expected = api.render(  # one sample a pixel, as the viewport draws
            ["Ground", "Box"], width=SIZE, height=SIZE, rotation=rotation, background="NONE", samples=1
        )
        np.testing.assert_allclose(frame, expected, atol=1e-4)
    # the turned sun's shadow is elsewhere
    assert np.abs(frames[2] - frames[0]).max() > 0.5 * float(np.median(frames[0][..., 1]))


def test_lighting_to_image_traces_the_per_pixel_sun_at_each_texel(api, ground_under_box):
    """The export has no shadow map: it traces the per-pixel sun at each texel of the 4-vertex
    ground (the plane's own UV map: texel (i, j) is the point x, y = 6 (j, i) / size - 3), so
    the shadow is where the ray-box reference puts it; with shadow_maps 0 the 4 vertices hold
    none."""
    scenes.sun_world(bpy, elevation=55.0, azimuth=30.0)
    values = {}
    for maps in (4, 0):
        api.bake(
            ["Ground", "Box"],
            method="ALL_FREQUENCY",
            adaptive=False,
            options={"cube_size": 32, "shadow_maps": maps},
        )
        result = api.export_image("Ground", size=256, uv_map="UVMap")
        image = bpy.data.images[result["image"]]
        data = np.empty(256 * 256 * 4, dtype=np.float32)
        image.pixels.foreach_get(data)
        rgba = data.reshape(256, 256, 4)[::-1]  # row 0 at the top: +y, as the classes' grid
        # the top view's pixels of SIZE: texels averaged in blocks (256 / SIZE is not whole:
        # nearest texel of each pixel centre)
        centres = ((np.arange(SIZE) + 0.5) * 256 / SIZE).astype(int)
        values[maps] = rgba[np.ix_(centres, centres)][..., :3] @ np.array([0.2126, 0.7152, 0.0722])
    lit, shadowed = _classes(55.0, 30.0)
    traced = values[4]
    level = float(np.median(traced[lit]))
    assert float(np.percentile(traced[shadowed], 99)) < 0.1 * level
    assert float(np.percentile(traced[lit], 1)) > 0.97 * level
    np.testing.assert_allclose(float(np.median(values[0][lit])), level, rtol=0.02)  # the same light
    assert float(np.median(values[0][shadowed])) > 0.7 * level  # per vertex: no shadow


@pytest.mark.parametrize(("roughness", "turn"), [(0.5, 0.0), (0.3, 25.0)])
def test_a_per_pixel_sun_draws_the_materials_specular_highlight_as_the_brdf_gives_it(
    api, empty_scene, roughness, turn
):
    """The specular layer over diffuse transfer (gpu_shaders/prt_layer.glsl) against its numpy
    reference (brdf.point_specular, brdf.layer_table): an open ground seen by a tilted
    orthographic camera (one view direction for every pixel), the sun at the mirror direction
    (and 25 degrees off it), rendered with Specular IOR Level 0.5 and 0. The frame without the
    layer gives the sun's irradiance; with it, the base weighted by 1 - max E(mu_o), the sky
    reflected by E and the sun's GGX highlight: within 2% (the median over the frame)."""
    from bl_ext.prt_source.prt.prt_addon import principled as brdf
    from mathutils import Vector

    bpy.ops.mesh.primitive_plane_add(size=200.0)
    ground = bpy.context.object
    material = scenes.principled(bpy, "Layer", (0.5, 0.5, 0.5))
    bsdf = material.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Roughness"].default_value = roughness
    scenes.assign(ground, material)
    elevation = 35.0
    scenes.sun_world(bpy, elevation=elevation, azimuth=90.0, sky=0.3)
    towards_viewer = _sun(elevation, -90.0 + turn)
    camera = bpy.data.objects.new("Tilted", bpy.data.cameras.new("Tilted"))
    camera.data.type = "ORTHO"
    camera.data.ortho_scale = 2.0
    camera.location = Vector(tuple(10.0 * towards_viewer))
    camera.rotation_euler = Vector(tuple(-towards_viewer)).to_track_quat("-Z", "Y").to_euler()
    bpy.context.scene.collection.objects.link(camera)
    bpy.context.scene.camera = camera
    api.bake([ground.name], method="ALL_FREQUENCY", adaptive=False, options={"cube_size": 32})

    def median(level):
        bsdf.inputs["Specular IOR Level"].default_value = level
        frame = api.render([ground.name], width=24, height=24, background="NONE")
        return np.median(frame[..., :3].reshape(-1, 3), axis=0)

    plain, layered = median(0.0), median(0.5)
    sky = 0.3  # the open ground's light from the sky, per unit albedo
    sun = _sun(elevation, 90.0)
    normal = np.array([0.0, 0.0, 1.0])
    irradiance = (plain / 0.5 - sky) * math.pi / float(sun @ normal)  # the sun's E, normal incidence
    row = brdf.Principled(roughness=roughness)
    albedo, _ = brdf.layer_table(row)
    mu = float(towards_viewer @ normal)
    e = np.array([np.interp(mu, brdf.MU_GRID, albedo[:, k]) for k in range(3)])
    highlight = brdf.point_specular(row, towards_viewer, normal, sun)[0]
    want = plain * (1.0 - e.max()) + e * sky + highlight * irradiance
    assert highlight[0] * irradiance[0] > 0.05 * want[0]  # the highlight is a visible part
    np.testing.assert_allclose(layered, want, rtol=0.02)
