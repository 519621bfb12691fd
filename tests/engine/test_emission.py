"""Light from emitters (prt_addon/emission.py) against the closed form of a disc and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest

from prt_addon import emission, raytrace

# The irradiance of a disc of emitters on its axis: the 4096-ray gather within 1% (quasi-Monte
# Carlo on a smooth integrand; the 256-gon disc holds 99.99% of the circle's area).
DISC_RTOL = 0.01
# A small disc (1% of the sky's cosine-weighted solid angle): the half of the rays aimed at the
# emitters find it, within 2% (the cosine-weighted half alone sees it by about 20 rays).
SMALL_DISC_RTOL = 0.02
# A small lamp (0.05% of a far corner's cosine-weighted sky) by a 256-ray gather: within 3%.
SMALL_LAMP_RTOL = 0.03
# The gather (2048 rays) against a 64 x 128 midpoint quadrature of the same integral: within 2%
# of the largest irradiance (both resolve the occluder's and the disc's edges to about a ray).
BRUTE_ATOL_SHARE = 0.02


def disc(radius, height, segments=256, flip=False):
    angles = np.linspace(0.0, 2.0 * math.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(angles), radius * np.sin(angles), np.full(segments, height)], axis=1)
    vertices = np.concatenate([[[0.0, 0.0, height]], ring])
    k = np.arange(segments)
    triangles = np.stack([np.zeros(segments, dtype=np.int64), 1 + k, 1 + (k + 1) % segments], axis=1)
    return vertices, triangles[:, [0, 2, 1]] if flip else triangles


def test_cosine_disc_is_cosine_distributed_on_the_upper_hemisphere():
    d = emission.cosine_disc(4096)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert (d[:, 2] > 0).all()
    assert d[:, 2].mean() == pytest.approx(2.0 / 3.0, abs=1e-3)  # E[cos] under a cosine density
    with pytest.raises(ValueError, match="positive"):
        emission.cosine_disc(0)


def test_a_small_far_lamp_lights_every_corner_of_a_ground():
    """Four corners far from a small lamp: each sees it as the closed form of a disc off its axis
    says (the light samples find it; cosine rays alone would hit it with one ray in 256, or none)."""
    radius, height = 0.2, 1.0
    lamp, lamp_tris = disc(radius, height, segments=128)
    floor = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0.0]])
    tracer = raytrace.EmbreeOccluder(lamp, lamp_tris)
    radiance = np.full((len(lamp_tris), 3), 100.0)
    got = emission.gather(floor, np.tile([0, 0, 1.0], (4, 1)), lamp, lamp_tris, radiance, tracer.intersect)
    d = math.hypot(2.0, 2.0)  # a parallel disc seen from d off its axis (Howell's catalogue, B-13)
    h, r = height / d, radius / d
    form = 0.5 * (1.0 - (1.0 + h * h - r * r) / math.sqrt((1.0 + h * h + r * r) ** 2 - 4.0 * r * r))
    np.testing.assert_allclose(got, math.pi * 100.0 * form, rtol=SMALL_LAMP_RTOL)


@pytest.mark.parametrize("flip", [False, True])  # either side emits (Cycles' mesh emission)
@pytest.mark.parametrize("radius, height", [(1.0, 1.0), (3.0, 0.5), (0.2, 2.0)])
def test_a_disc_of_emitters_on_its_axis_is_the_closed_form(radius, height, flip):
    vertices, triangles = disc(radius, height, flip=flip)
    tracer = raytrace.EmbreeOccluder(vertices, triangles)
    radiance = np.tile([2.0, 1.0, 0.5], (len(triangles), 1))
    got = emission.gather(
        [[0.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]], vertices, triangles, radiance, tracer.intersect, samples=4096
    )
    seen = radius**2 / (radius**2 + height**2)  # the disc's share of the cosine-weighted sky
    expected = math.pi * radiance[0] * seen
    np.testing.assert_allclose(got[0], expected, rtol=DISC_RTOL if seen > 0.1 else SMALL_DISC_RTOL)


def test_the_gather_matches_brute_force_with_an_occluder_and_huge_and_bad_inputs():
    vertices, triangles = disc(1.0, 1.0, segments=32)
    blocker = np.array([[-0.3, -0.3, 0.5], [0.6, -0.3, 0.5], [-0.3, 0.6, 0.5]])
    vertices = np.concatenate([vertices, blocker])
    triangles = np.concatenate([triangles, [[33, 34, 35]]])
    radiance = np.zeros((len(triangles), 3))
    radiance[:32] = 3e4  # a sun-bright lamp
    points = np.array(
        [[0.0, 0.0, 0.0], [0.5, 0.5, 0.0], [2.0, 0.0, 0.2], [np.nan, 0.0, 0.0], [0.0, 0.0, 0.0]]
    )
    normals = np.array([[0, 0, 1], [0, 0, 1], [-0.6, 0, 0.8], [0, 0, 1], [0, 0, 0]], dtype=float)
    tracer = raytrace.EmbreeOccluder(vertices, triangles)
    got = emission.gather(
        points, normals, vertices, triangles, radiance, tracer.intersect, samples=2048, threads=2
    )
    assert np.isfinite(got).all() and (got[3:] == 0).all()  # a NaN point, a zero normal: nothing
    expected = emission.gather_reference(points[:3], normals[:3], triangles, vertices, radiance)
    np.testing.assert_allclose(got[:3], expected, atol=BRUTE_ATOL_SHARE * expected.max())
    assert got[0, 0] < 0.95 * math.pi * 3e4 * 0.5  # the blocker shades the point under it


def test_shed_keeps_emitters_that_light_an_object_and_says_why():
    from prt_addon.scene import SceneArrays

    lamp, lamp_tris = disc(0.5, 1.0, segments=16)
    floor = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0.0]])
    vertices = np.concatenate([floor, lamp])
    triangles = np.concatenate([[[0, 1, 2], [0, 2, 3]], lamp_tris + 4])
    normals = np.concatenate([np.tile([0, 0, 1.0], (4, 1)), np.tile([0, 0, -1.0], (len(lamp), 1))])
    glow = np.zeros((len(triangles), 3))
    tracer = raytrace.EmbreeOccluder(vertices, triangles)
    for strength, code in ((50.0, "emission_gathered"), (0.001, "emission_negligible")):
        glow[2:] = strength
        scene = SceneArrays(vertices, normals, triangles, {"albedo": np.full((len(triangles), 3), 0.5), "emission": glow},
                            {"Floor": (0, 4), "Lamp": (4, len(vertices))})  # fmt: skip
        light, reasons = emission.shed(
            scene, ["Floor"], tracer.intersect, threshold=0.01, names_of=lambda m: "Lamp"
        )
        assert reasons["Floor"][0].code == code and "Lamp" in reasons["Floor"][0].text()
        assert ("Floor" in light) == (code == "emission_gathered")
    glow[:] = 0.0
    assert emission.shed(scene, ["Floor"], tracer.intersect, threshold=0.01) == ({}, {})


def test_a_bake_gathers_the_emitters_light_for_every_method_and_records_it():
    from prt_addon import pipeline
    from prt_addon.scene import SceneArrays

    lamp, lamp_tris = disc(0.5, 1.0, segments=16)
    floor = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0.0]])
    vertices = np.concatenate([floor, lamp])
    triangles = np.concatenate([[[0, 1, 2], [0, 2, 3]], lamp_tris + 4])
    normals = np.concatenate([np.tile([0, 0, 1.0], (4, 1)), np.tile([0, 0, -1.0], (len(lamp), 1))])
    glow = np.zeros((len(triangles), 3))
    glow[2:] = 40.0
    surface = {"albedo": np.full((len(triangles), 3), 0.5), "emission": glow}
    scene = SceneArrays(vertices, normals, triangles, surface, {"Floor": (0, 4), "Lamp": (4, len(vertices))})
    for method in ("UNSHADOWED", "SHADOWED"):
        request = pipeline.Request(["Floor"], method=method, lmax=2, samples=32, adaptive=False)
        outcome = pipeline.run(scene, request, raytrace.EmbreeOccluder)
        light = outcome.emitted["Floor"]
        assert light.shape == (4, 3) and light.dtype == np.float32 and (light > 0).all()
        tracer = raytrace.EmbreeOccluder(vertices, triangles)
        expected = emission.gather(floor, normals[:4], vertices, triangles, glow, tracer.intersect)
        np.testing.assert_allclose(light, expected, rtol=1e-5)
        assert outcome.records["Floor"].emitted
        reason = outcome.plan.groups[0].reasons["Floor"]["emission"][0]
        assert reason.code == "emission_gathered" and "Lamp" in reason.text()
