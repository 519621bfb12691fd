"""Per-pixel lights (prt_addon/shadowmap.py): which lights get a shadow map, the map's frame
against closed forms on hard cases (poles, tiny and huge scales, one point), a light's angular
size from the map, and adaptive detail leaving the per-pixel lights' direct light out."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_adaptive import ground_under_box, sky

from prt_addon import adaptive, raytrace, shadowmap, transfer
from prt_addon.bases import cube


def _drawn(energy, share, **kw):
    """The per-pixel lights of lights far apart (each its own group), as indices."""
    directions = (
        np.eye(3)[np.arange(len(energy)) % 3] * np.where(np.arange(len(energy)) >= 3, -1.0, 1.0)[:, None]
    )
    members, groups = shadowmap.pixel_lights(directions, energy, None, share, **kw)
    order = [int(np.flatnonzero((directions == g).all(axis=1))[0]) for g in groups[0]]
    assert sorted(order) == np.flatnonzero(members).tolist()
    return order


def test_the_lights_with_a_large_share_of_the_map_are_drawn_per_pixel_the_brightest_first():
    energy = np.array([[1.0, 1.0, 1.0], [30.0, 30.0, 30.0], [6.0, 6.0, 6.0], [20.0, 20.0, 20.0]])
    # the lights hold 57 of a map of 100: 30, 20 and 6 are at least 5% of it, 1 is not
    assert _drawn(energy, 0.57) == [1, 3, 2]
    assert _drawn(energy, 0.57, limit=2) == [1, 3]
    assert _drawn(energy, 0.57, limit=0) == []
    # a map of 390: only 30 and 20 reach 5%
    assert _drawn(energy, 57.0 / 390.0) == [1, 3]
    for share in (0.0, float("nan")):
        assert _drawn(energy, share) == []
    assert shadowmap.pixel_lights(np.zeros((0, 3)), np.zeros((0, 3)), None, 0.5)[0].tolist() == []
    assert _drawn(np.zeros((2, 3)), 0.5) == []


def test_a_sun_across_two_texels_is_one_light_of_their_energy_direction_and_size():
    """Two lights 1.4 degrees apart (a sun across two cube texels) are one group: their summed
    energy, the luminance-weighted mean direction, and the RMS angle about it of both their own
    sizes and their offsets (closed form); a light 10 degrees away keeps its own map."""
    a, b = math.radians(0.0), math.radians(1.4)
    far = math.radians(10.0)
    directions = np.array([[math.cos(t), math.sin(t), 0.0] for t in (a, b, far)])
    energy = np.array([[30.0] * 3, [10.0] * 3, [20.0] * 3])
    spread = np.array([0.004, 0.002, 0.003])
    members, (dirs, energies, spreads) = shadowmap.pixel_lights(directions, energy, spread, 0.6)
    assert members.tolist() == [True, True, True] and len(dirs) == 2
    np.testing.assert_allclose(energies, [[40.0] * 3, [20.0] * 3])
    mean = 0.75 * directions[0] + 0.25 * directions[1]
    np.testing.assert_allclose(dirs[0], mean / np.linalg.norm(mean), atol=1e-12)
    offsets = np.arccos(np.clip(directions[:2] @ dirs[0], -1.0, 1.0))
    np.testing.assert_allclose(
        spreads[0], math.sqrt(0.75 * (0.004**2 + offsets[0] ** 2) + 0.25 * (0.002**2 + offsets[1] ** 2))
    )
    np.testing.assert_allclose(dirs[1], directions[2])
    np.testing.assert_allclose(spreads[1], 0.003)


@pytest.mark.parametrize(
    "direction, scale",
    [((0.3, -0.5, 0.8), 1.0), ((0.0, 0.0, 1.0), 1.0), ((0.0, 0.0, -1.0), 1e-4), ((1.0, 2.0, 0.1), 1e4)],
)
def test_the_maps_frame_covers_the_casters_and_orders_depth_from_the_light(direction, scale):
    rng = np.random.default_rng(4)
    corners = rng.uniform(-1.0, 1.0, size=(40, 3)) * scale + 3.0 * scale
    clip, lookup, texel = shadowmap.light_matrices(direction, corners, size=512)
    q = shadowmap.lookup(lookup, corners)
    assert np.all((q > 0.0) & (q < 1.0)), (q.min(axis=0), q.max(axis=0))
    d = np.asarray(direction) / np.linalg.norm(direction)
    # a point moved towards the light by t is nearer by t in depth units per world unit
    moved = shadowmap.lookup(lookup, corners + 0.1 * scale * d)
    np.testing.assert_allclose(q[:, :2], moved[:, :2], atol=1e-9)
    step = np.linalg.norm(lookup[2, :3])
    np.testing.assert_allclose(q[:, 2] - moved[:, 2], 0.1 * scale * step, rtol=1e-9)
    # clip space is the lookup's [0, 1] as [-1, 1]; a texel is the extent over the size
    homogeneous = np.concatenate([corners, np.ones((len(corners), 1))], axis=1)
    np.testing.assert_allclose((homogeneous @ clip.T)[:, :3], 2.0 * q - 1.0, atol=1e-9)
    spans = np.ptp(corners @ shadowmap.light_basis(d)[:2].T, axis=0)
    across = spans.max()
    assert across / 512 <= texel <= 1.01 * across / 510
    # each axis's own texel: its span over the size (the larger one is ``texel``)
    sizes = shadowmap.texel_sizes(lookup, 512)
    for size, span in zip(sizes, spans, strict=True):
        assert span / 512 <= size <= 1.01 * span / 510
    assert max(sizes) == pytest.approx(texel, rel=1e-12)
    basis = shadowmap.light_basis(d)
    np.testing.assert_allclose(basis @ basis.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(basis), 1.0, atol=1e-12)


def test_a_low_suns_map_over_a_ground_has_texels_7_times_finer_across_than_along():
    """A 20 m ground under a sun 8 degrees up: across the light the map spans the ground's
    width, up the light its depth times sin 8 degrees, so the texels differ by 1 / sin 8."""
    e = math.radians(8.0)
    corners = np.array([[x, y, 0.0] for x in (-10.0, 10.0) for y in (-10.0, 10.0)])
    _, lookup, texel = shadowmap.light_matrices((math.cos(e), 0.0, math.sin(e)), corners, size=2048)
    small, large = sorted(shadowmap.texel_sizes(lookup, 2048))
    assert large == pytest.approx(texel) and large == pytest.approx(20.0 / 2046, rel=2e-3)
    assert large / small == pytest.approx(1.0 / math.sin(e), rel=2e-3)


def test_a_map_of_one_point_is_finite_and_a_bad_direction_is_refused():
    clip, lookup, texel = shadowmap.light_matrices((0.0, 0.0, 1.0), np.ones((8, 3)))
    assert np.isfinite(clip).all() and np.isfinite(lookup).all() and texel > 0.0
    with pytest.raises(ValueError, match="finite non-zero"):
        shadowmap.light_basis((0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="finite caster bounds"):
        shadowmap.light_matrices((0.0, 0.0, 1.0), np.full((8, 3), np.nan))


def test_a_lights_angular_size_is_read_from_the_map():
    """A disc of 2 degrees' radius on a dim sky: one light, its RMS angle r / sqrt 2 within 6%,
    and the disc's tan r back from it."""
    h, w = 512, 1024
    theta = (np.arange(h) + 0.5) / h * math.pi  # from the top
    phi = (0.5 - (np.arange(w) + 0.5) / w) * 2.0 * math.pi
    x = np.sin(theta)[:, None] * np.cos(phi)[None, :]
    y = np.sin(theta)[:, None] * np.sin(phi)[None, :]
    z = np.broadcast_to(np.cos(theta)[:, None], x.shape)
    radius = math.radians(2.0)
    centre = cube.face_directions(8)[0, 4, 4]  # a texel's centre (its 11 degrees hold the disc)
    centre = centre / np.linalg.norm(centre)
    disc = x * centre[0] + y * centre[1] + z * centre[2] > math.cos(radius)
    image = np.where(disc[..., None], 1e4, 0.2) * np.ones(3)
    lights, _ = cube.bright_lights(image, 4, n=8)
    assert len(lights.energy) == 1, lights
    assert lights.spread[0] == pytest.approx(radius / math.sqrt(2.0), rel=0.06)
    assert shadowmap.disc_tangent(lights.spread[0]) == pytest.approx(math.tan(radius), rel=0.06)
    assert shadowmap.disc_tangent(float("nan")) == 0.0 and shadowmap.disc_tangent(-1.0) == 0.0
    np.testing.assert_allclose(lights.directions[0], centre, atol=2e-3)


def test_detail_leaves_the_per_pixel_suns_direct_light_out_but_keeps_it_in_the_scale():
    """A 4-vertex floor under a box and a 3e4 sun: as a sharp light the sun's shadow is refined;
    drawn per pixel, only the sky's soft shading is, with far fewer vertices, and the errors are
    relative to the light with the sun in it (a smaller relative error for the same miss)."""
    vertices, triangles, normals = ground_under_box(lift=0.5)
    tracer = raytrace.EmbreeOccluder(vertices, triangles)
    offset = transfer.default_offset(vertices)
    sun = (np.array([[0.3, 0.2, 0.93]]), np.array([[3e4, 3e4, 3e4]]) * 1e-3)
    sharp = adaptive.Probe(sky(4), 4, tracer.occluded, offset, lights=sun, threads=2)
    pixel = adaptive.Probe(sky(4), 4, tracer.occluded, offset, pixel_lights=sun, threads=2)
    plain = adaptive.Probe(sky(4), 4, tracer.occluded, offset, threads=2)
    floor, up = vertices[:4], normals[:4]
    values = pixel.values(floor, up)
    assert values.shape[1] == plain.values(floor, up).shape[1] + adaptive.PROBE_TURNS
    np.testing.assert_array_equal(pixel.scaled(values)[:, -adaptive.PROBE_TURNS :], 0.0)
    # the scale holds the sun's unshadowed irradiance at each turn: E max(0, n . d)
    sun_part = 3e4 * 1e-3 * 0.2126 + 3e4 * 1e-3 * 0.7152 + 3e4 * 1e-3 * 0.0722
    expected = math.sqrt(plain.scale(plain.values(floor, up)) ** 2 + (sun_part * 0.93) ** 2)
    assert pixel.scale(values) == pytest.approx(expected, rel=1e-9)
    limits = adaptive.Limits(400, 0.0)
    with_sun = adaptive.refine(floor, up, triangles[:2], sharp, target=0.02, limits=limits)
    without = adaptive.refine(floor, up, triangles[:2], pixel, target=0.02, limits=limits)
    assert with_sun.added > 3 * max(without.added, 1), (with_sun.added, without.added)
    assert adaptive.detail_error(floor, up, triangles[:2], pixel) < adaptive.detail_error(
        floor, up, triangles[:2], plain
    )


def test_disc_directions_cover_the_lights_disc_evenly():
    d = np.array([0.3, -0.4, 0.866])
    d /= np.linalg.norm(d)
    spread = math.radians(2.0) / math.sqrt(2.0)  # a disc of 2 degrees' radius
    disc = shadowmap.disc_directions(d, spread, 64)
    angle = np.degrees(np.arccos(np.clip(disc @ d, -1.0, 1.0)))
    assert disc.shape == (64, 3) and angle.max() <= 2.0 + 1e-9 and angle.min() < 0.3
    np.testing.assert_allclose(np.linalg.norm(disc, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(disc.mean(axis=0) / np.linalg.norm(disc.mean(axis=0)), d, atol=2e-3)
    # equal areas: the share within half the radius is a quarter
    assert abs(np.mean(angle <= 1.0) - 0.25) <= 2 / 64
    np.testing.assert_allclose(shadowmap.disc_directions(d, 0.0), d[None, :], atol=1e-12)
