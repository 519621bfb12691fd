"""The bright lights' exact first bounce (prt_addon/methods/allfreq/light_bounce.py) against a
closed form and brute force: a low sun's light bounced by a wide ground to a small surface
facing down (``rho sin(elevation)`` per unit sun, which SH at order 6 rounds off), the table's
linear interpolation between azimuths against a table 4 times as fine, the heights chosen, and
the half-float storage."""

import math

import numpy as np
import pytest

from prt_addon import methods, pipeline, raytrace, sh
from prt_addon.bases import cube
from prt_addon.methods.allfreq import cube_bits, light_bounce
from prt_addon.progress import Cancelled, Progress
from prt_addon.scene import SceneArrays

GROUND_ALBEDO = 0.8
RECEIVER_ALBEDO = 0.5
HALF = 400.0  # the ground's half side (m): seen from 1 m, it fills the hemisphere below to 3e-6


def _sun_map(elevation_deg: float, azimuth_deg: float = 30.0, h: int = 256, w: int = 512, sun: float = 3e4):
    """Black but for one pixel, the one nearest the given direction: the sun alone."""
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    target = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    directions = sh.equirect_directions(h, w).reshape(-1, 3)
    image = np.zeros((h * w, 3))
    image[int(np.argmax(directions @ target))] = sun
    return image.reshape(h, w, 3)


def _ground_and_patch(size: float = 0.01):
    """A ground of 2 triangles (normals up) and, 1 m above it, a tiny square facing down."""
    g = HALF
    ground = np.array([[-g, -g, 0.0], [g, -g, 0.0], [g, g, 0.0], [-g, g, 0.0]])
    s = size / 2
    patch = np.array([[-s, -s, 1.0], [-s, s, 1.0], [s, s, 1.0], [s, -s, 1.0]])
    vertices = np.concatenate([ground, patch])
    triangles = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    normals = np.concatenate([np.tile([0.0, 0.0, 1.0], (4, 1)), np.tile([0.0, 0.0, -1.0], (4, 1))])
    albedo = np.array([[GROUND_ALBEDO] * 3] * 2 + [[RECEIVER_ALBEDO] * 3] * 2)
    scene = SceneArrays(vertices, normals, triangles, {"albedo": albedo}, {"Ground": (0, 4), "Patch": (4, 8)})
    return scene


def _bake(scene, image, names=("Patch",), **options):
    request = pipeline.Request(
        list(names), method="ALL_FREQUENCY_INTERREFLECTED", lmax=6, samples=4096, bounces=1,
        options=options, environment=image, adaptive=False, refine=False,
    )  # fmt: skip
    outcome = pipeline.run(scene, request, raytrace.EmbreeOccluder)
    af = methods.get("ALL_FREQUENCY_INTERREFLECTED")
    lighting = af.project(image, 6, outcome.plan.groups[0].settings.options)
    return af, outcome, lighting


def _relight(af, outcome, lighting, name, normals, albedo, rotation=0.0):
    values = af.decode(outcome.encoded[name])
    surface = {"albedo": np.full((len(normals), 3), albedo), "normals": normals}
    return af.relight(values, lighting, rotation=rotation, surface=surface), values


#: The patch's light against ``rho_r / pi * E * rho_g * sin(e)`` (the ground's radiance
#: ``rho_g E sin e / pi`` filling the hemisphere below it). Measured: within 0.05% with the table
#: (the bounce pass's 4096 directions); through SH alone 7.0% over at 5 degrees, 3.7% and 3.3%
#: short at 8 and 20.
EXACT = 0.01
SH_OFF = 0.025


@pytest.mark.parametrize("elevation", [5.0, 8.0, 20.0])
def test_a_low_suns_bounce_off_a_wide_ground_is_exact_with_the_table(elevation):
    scene = _ground_and_patch()
    image = _sun_map(elevation)
    down = np.tile([0.0, 0.0, -1.0], (4, 1))
    for rotation in (0.0, 1.1):  # the sun turned: the table's azimuths between its columns
        af, outcome, lighting = _bake(scene, image)
        light, values = _relight(af, outcome, lighting, "Patch", down, RECEIVER_ALBEDO, rotation)
        sun_dir = lighting.lights.directions[0]
        energy = lighting.bounce_energy.sum(axis=0)
        expected = RECEIVER_ALBEDO / math.pi * energy * GROUND_ALBEDO * sun_dir[2]
        assert values.light_bounce is not None and values.light_bounce.shape[1:] == (1, light_bounce.AZIMUTHS)
        assert values.options["bounce_heights"] == pytest.approx([sun_dir[2]], abs=1e-5)
        error = np.abs(light / expected - 1.0).max()
        assert error < EXACT, (elevation, rotation, error)
    # through SH alone (the table off) the grazing cosine is rounded off
    af, outcome, lighting = _bake(scene, image, bounce_azimuths=0)
    light, values = _relight(af, outcome, lighting, "Patch", down, RECEIVER_ALBEDO)
    assert values.light_bounce is None and values.options["bounce_heights"] == []
    assert np.abs(light / expected - 1.0).min() > SH_OFF


def test_the_ground_itself_keeps_its_direct_light_and_gains_only_what_it_gathers():
    """The ground faces up and sees only the sky (and the tiny patch): its table is about zero,
    so its light is the sun's direct light as before."""
    scene = _ground_and_patch()
    image = _sun_map(8.0)
    up = np.tile([0.0, 0.0, 1.0], (4, 1))
    af, outcome, lighting = _bake(scene, image, names=("Ground", "Patch"))
    with_table, values = _relight(af, outcome, lighting, "Ground", up, GROUND_ALBEDO)
    assert np.abs(values.light_bounce).max() < 1e-6
    af, outcome, lighting = _bake(scene, image, names=("Ground", "Patch"), bounce_azimuths=0)
    without, _ = _relight(af, outcome, lighting, "Ground", up, GROUND_ALBEDO)
    np.testing.assert_allclose(with_table, without, rtol=1e-5)


def _wall_scene():
    """Receivers on a wall's face (normals -y) next to a box on the ground: the light the
    ground bounces to them changes with the box's shadow as the sun turns."""
    ground = np.array([[-6.0, -6.0, 0.0], [6.0, -6.0, 0.0], [6.0, 6.0, 0.0], [-6.0, 6.0, 0.0]])
    box = np.array([[x, y, z] for z in (0.0, 0.8) for y in (-1.6, -1.0) for x in (-0.3, 0.3)])
    box_tris = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # fmt: skip
    xs, zs = np.meshgrid(np.linspace(-1.5, 1.5, 13), np.linspace(0.05, 1.5, 7))
    wall = np.stack([xs.ravel(), np.zeros(xs.size), zs.ravel()], axis=1)
    grid = np.arange(xs.size).reshape(xs.shape)
    a, b, c, d = grid[:-1, :-1].ravel(), grid[:-1, 1:].ravel(), grid[1:, 1:].ravel(), grid[1:, :-1].ravel()
    wall_tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    vertices = np.concatenate([ground, box, wall])
    triangles = np.concatenate([[[0, 1, 2], [0, 2, 3]], box_tris + 4, wall_tris + 12])
    normals = np.concatenate([np.tile([0, 0, 1.0], (4, 1)), box / np.linalg.norm(box, axis=1, keepdims=True),
                              np.tile([0, -1.0, 0], (len(wall), 1))])  # fmt: skip
    albedo = np.full((len(triangles), 3), 0.7)
    return SceneArrays(vertices, normals, triangles, {"albedo": albedo},
                       {"Ground": (0, 4), "Box": (4, 12), "Wall": (12, 12 + len(wall))})  # fmt: skip


#: Linear interpolation between 32 azimuths against the bounce at the azimuths between (a
#: table 4 times as fine, its own columns there): RMS over the wall's vertices relative to the
#: RMS of their first bounce (SH plus table) there, worst over the columns between. Measured
#: 0.14% (1.9% of the table's own RMS; 64 azimuths 0.05%).
INTERPOLATION = 0.005


def test_interpolation_between_azimuths_against_a_table_four_times_as_fine():
    scene = _wall_scene()
    image = _sun_map(12.0, azimuth_deg=-90.0)
    tables = {}
    for n in (32, 128):
        _af, outcome, _lighting = _bake(scene, image, names=("Wall",), bounce_azimuths=n)
        tables[n] = methods.get("ALL_FREQUENCY_INTERREFLECTED").decode(outcome.encoded["Wall"])
    coarse, fine = tables[32], tables[128]
    heights = coarse.options["bounce_heights"]
    z = heights[0]
    r = math.sqrt(1 - z * z)
    worst, shares = 0.0, []
    for k in range(1, 128, 2):  # the fine table's columns between the coarse table's
        phi = 2 * math.pi * k / 128
        d = np.array([[r * math.cos(phi), r * math.sin(phi), z]])
        got = light_bounce.lookup(coarse.light_bounce, heights, d, np.ones((1, 3)))[:, 0]
        want = fine.light_bounce[:, 0, k]
        first = fine.bounce @ sh.evaluate_basis(d, 6)[0] + want  # the first bounce, exact
        scale = math.sqrt(np.mean(first**2))
        worst = max(worst, math.sqrt(np.mean((got - want) ** 2)) / scale)
        shares.append(math.sqrt(np.mean(want**2)) / scale)
    assert 0.0 < worst < INTERPOLATION
    # what the table adds is not small here (the box's shadow on the ground, the low sun): the
    # interpolation is tested on a table that matters
    assert np.mean(shares) > 0.03


def test_table_heights_group_the_lights_and_keep_the_bright_ones():
    dirs = np.array([[1.0, 0.0, 0.140], [0.9, 0.1, 0.150], [0.0, 1.0, 0.60], [0.5, 0.5, -0.3]])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    energy = np.array([[100.0] * 3, [300.0] * 3, [150.0] * 3, [10.0] * 3])
    lights = cube.BrightLights(dirs, energy, 0.9)
    heights = light_bounce.table_heights(lights)
    assert len(heights) == 2  # the sun's two texels as one height, the second light, not the faint
    expected = (100 * dirs[0, 2] + 300 * dirs[1, 2]) / 400
    assert heights[0] == pytest.approx(expected, abs=1e-6) and heights[1] == pytest.approx(
        dirs[2, 2], abs=1e-6
    )
    assert light_bounce.slots(heights, dirs).tolist() == [0, 0, 1, -1]
    assert light_bounce.table_heights(cube.BrightLights(np.zeros((0, 3)), np.zeros((0, 3)), 0.0)) == ()


def test_the_table_survives_storage_as_half_floats():
    rng = np.random.default_rng(3)
    table = rng.normal(0.0, 0.05, size=(50, 2, 32, 3)).astype(np.float32)
    values = cube_bits.AFValues(
        np.zeros((50, 4), np.uint32), np.zeros((50, 49, 3), np.float32), np.zeros((50, 49, 3), np.float32),
        64, 6, 6, {"bounce_heights": [0.1, 0.5]}, light_bounce=table,
    )  # fmt: skip
    back = cube_bits.decode(cube_bits.encode(values))
    np.testing.assert_allclose(back.light_bounce, table, atol=1e-4, rtol=1e-3)
    grey = cube_bits.AFValues(values.words, values.residual[..., 0], values.bounce[..., 0], 64, 6, 6, {})
    assert cube_bits.decode(cube_bits.encode(grey)).light_bounce is None  # older bakes: none


def test_esc_while_the_tables_shadow_rays_are_cast_stops_the_bake(monkeypatch):
    """The table's pass hears a cancel: the bake raises Cancelled from its shadow rays (nothing
    returned), not only from a later pass."""
    scene = _ground_and_patch()
    image = _sun_map(8.0)
    progress = Progress()
    original = light_bounce.source_values
    heard = []

    def cancelling(*args, **kwargs):
        progress.cancel()  # Esc, as the shadow rays begin
        try:
            return original(*args, **kwargs)
        except Cancelled:
            heard.append(True)  # by the table's own pass, not a later one
            raise

    monkeypatch.setattr(light_bounce, "source_values", cancelling)
    request = pipeline.Request(
        ["Patch"], method="ALL_FREQUENCY_INTERREFLECTED", lmax=6, samples=256, bounces=1,
        environment=image, adaptive=False, refine=False,
    )  # fmt: skip
    with pytest.raises(Cancelled):
        pipeline.run(scene, request, raytrace.EmbreeOccluder, progress)
    assert heard


def _wall_on_fine_ground(n=49):
    """_wall_scene with its ground split into an n x n vertex grid: bounce sources fine enough
    that interpolating their light between vertices misses little of the box's shadow."""
    coarse = _wall_scene()
    x = np.linspace(-6.0, 6.0, n)
    gx, gy = np.meshgrid(x, x, indexing="ij")
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(n * n)])
    k = np.arange(n * n).reshape(n, n)
    a, b, c, d = k[:-1, :-1].ravel(), k[1:, :-1].ravel(), k[1:, 1:].ravel(), k[:-1, 1:].ravel()
    ground_tris = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    # the box flat-shaded (a vertex per face corner with the face's normal), the wall as before
    box_points, box_normals, box_tris = [], [], []
    centre = coarse.points[4:12].mean(axis=0)
    for tri in coarse.triangles[2:14] - 4:
        a, b, c = coarse.points[4 + tri]
        normal = np.cross(b - a, c - a)
        if normal @ ((a + b + c) / 3 - centre) < 0:  # wound outwards: the side a ray sees
            b, c, normal = c, b, -normal
        box_tris.append(np.arange(3) + len(box_points))
        box_points += [a, b, c]
        box_normals += [normal / np.linalg.norm(normal)] * 3
    wall_lo = coarse.ranges["Wall"][0]
    vertices = np.concatenate([ground, box_points, coarse.points[wall_lo:]])
    box_end = len(ground) + len(box_points)
    triangles = np.concatenate(
        [ground_tris, np.array(box_tris) + len(ground), coarse.triangles[14:] - wall_lo + box_end]
    )
    normals = np.concatenate(
        [np.tile([0.0, 0.0, 1.0], (len(ground), 1)), box_normals, coarse.normals[wall_lo:]]
    )
    ranges = {"Ground": (0, len(ground)), "Box": (len(ground), box_end), "Wall": (box_end, len(vertices))}
    albedo = np.full((len(triangles), 3), 0.7)
    return SceneArrays(vertices, normals, triangles, {"albedo": albedo}, ranges)


def _brute_first_bounce(scene, receivers, normals, sun, rays=4096, seed=5):
    """Per receiver the first bounce of a unit sun from ``sun``: ``rho E_cos[V(y) max(0, n_y .
    sun)]`` over cosine-distributed directions, ``y`` each ray's nearest hit, its visibility of
    the sun traced from the hit point itself (no interpolation between vertices)."""
    tracer = raytrace.EmbreeOccluder(scene.points, scene.triangles)
    rng = np.random.default_rng(seed)
    out = np.zeros(len(receivers))
    tris = np.asarray(scene.triangles)
    for i, (p, n) in enumerate(zip(receivers, normals, strict=True)):
        u1, u2 = rng.random(rays), rng.random(rays)
        r, phi = np.sqrt(u1), 2 * np.pi * u2
        t = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
        t /= np.linalg.norm(t)
        b = np.cross(n, t)
        dirs = (r * np.cos(phi))[:, None] * t + (r * np.sin(phi))[:, None] * b + np.sqrt(1 - u1)[:, None] * n
        origin = np.repeat((p + 1e-4 * n)[None], rays, axis=0).astype(np.float32)
        prim, u, v = tracer.intersect(origin, dirs.astype(np.float32))
        hit = prim >= 0
        corners = scene.points[tris[prim[hit]]]
        w = np.stack([1 - u[hit] - v[hit], u[hit], v[hit]], axis=1)
        y = np.einsum("hk,hkd->hd", w, corners)
        ny = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        ny /= np.linalg.norm(ny, axis=1, keepdims=True)
        ny *= np.where(np.einsum("hd,hd->h", ny, dirs[hit]) > 0, -1.0, 1.0)[:, None]  # its side seen
        cos_sun = np.maximum(ny @ sun, 0.0)
        lit = ~tracer.occluded(
            (y + 1e-4 * ny).astype(np.float32), np.repeat(sun[None], len(y), 0).astype(np.float32)
        )
        out[i] = 0.7 * np.sum(cos_sun * lit) / rays
    return out


#: The first bounce of a sun 12 degrees up, table plus SH, against brute force where the box's
#: shadow on the ground moves with the sun's azimuth: RMS over the wall's vertices relative to the
#: RMS of the reference (measured 2.9% and 3.8% at the two azimuths, SH alone 8.7% and 9.4%; what
#: is left is the bake's, not the table's: the sources' light interpolated between the ground's
#: vertices 0.25 m apart, where the brute force traces each hit point, 2.8% and 3.4% at 0.125 m).
AGAINST_BRUTE_FORCE = 0.05


def test_the_first_bounce_with_the_table_against_brute_force_as_the_sun_turns():
    scene = _wall_on_fine_ground()
    image = _sun_map(12.0, azimuth_deg=-90.0)
    af, outcome, lighting = _bake(scene, image, names=("Wall",))
    values = af.decode(outcome.encoded["Wall"])
    lo, hi = scene.ranges["Wall"]
    z = values.options["bounce_heights"][0]
    r = math.sqrt(1.0 - z * z)
    for azimuth in (-100.0, -75.0):  # the box's shadow on the ground between the wall and off it
        a = math.radians(azimuth)
        sun = np.array([r * math.cos(a), r * math.sin(a), z])
        reference = _brute_first_bounce(scene, scene.points[lo:hi], scene.normals[lo:hi], sun, rays=8192)
        through_sh = values.bounce @ sh.evaluate_basis(sun[None], 6)[0]
        with_table = (
            through_sh + light_bounce.lookup(values.light_bounce, [z], sun[None], np.ones((1, 3)))[:, 0]
        )
        scale = math.sqrt(np.mean(reference**2))
        error = math.sqrt(np.mean((with_table - reference) ** 2)) / scale
        sh_error = math.sqrt(np.mean((through_sh - reference) ** 2)) / scale
        assert error < AGAINST_BRUTE_FORCE and error < 0.5 * sh_error, (azimuth, error, sh_error)
