"""Automatic bake settings (prt_addon/auto.py): each choice against what the scene needs."""

import numpy as np
import pytest
from helpers import box_on_floor

from prt_addon import auto, raytrace

pytestmark = pytest.mark.skipif(not raytrace.embree_status().available, reason="embreex not installed")


def sphere(n=400, centre=(0.0, 0.0, 0.0), radius=0.5):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    normals = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    return np.asarray(centre) + radius * normals, normals


def sky_coeffs(lmax=10, sun=0.0):
    """A sky brighter at the zenith, and optionally a sun (as SH of a narrow lobe)."""
    from prt_addon import sh as _sh

    height, width = 64, 128
    d = _sh.equirect_directions(height, width)
    image = np.repeat((0.3 + 0.7 * np.clip(d[..., 2:3], 0, 1)), 3, axis=2).astype(np.float32)
    if sun:
        image[20:22, 40:42] = sun
    return _sh.project_equirect(image, lmax)


def scene_with(points_normals, *, albedo=0.8, floor=True):
    """An object's vertices (and a closed surface through them: not needed for the queries here)
    plus, with ``floor``, the box-on-floor scene as occluder."""
    vertices, triangles, normals = box_on_floor()
    extra_p, extra_n = points_normals
    points = np.concatenate([vertices, extra_p]) if floor else extra_p
    normals_all = np.concatenate([normals, extra_n]) if floor else extra_n
    tris = triangles if floor else np.zeros((0, 3), dtype=np.int64)
    tracer = raytrace.EmbreeOccluder(
        vertices if floor else np.zeros((3, 3)), tris if floor else np.array([[0, 1, 2]])
    )
    lo = len(vertices) if floor else 0
    ranges = {"object": (lo, len(points))}
    rho = np.full((len(tris), 3), albedo)
    return points, normals_all, tris, rho, ranges, tracer


def test_an_isolated_convex_object_is_baked_unshadowed():
    points, normals, tris, rho, ranges, tracer = scene_with(sphere(centre=(0, 0, 5)), floor=False)
    plan = auto.choose(
        points,
        normals,
        tris,
        rho,
        ranges,
        ["object"],
        sky_coeffs(),
        occluded=tracer.occluded,
        intersect=tracer.intersect,
    )
    choice = plan.choices["object"]
    assert choice.mode == "UNSHADOWED" and choice.samples == 0
    assert choice.measures["shadow_effect"] < 0.005 and "convex" in choice.reasons["mode"]


def test_floor_points_beside_a_box_are_shadowed_and_bounce_when_the_box_is_bright():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-1.9, 0.3, size=(300, 2))  # on the floor, left of the box (x in 0.5..1.5)
    floor_points = (np.concatenate([xy, np.zeros((300, 1))], 1), np.tile([0, 0, 1.0], (300, 1)))
    for albedo, expected in ((0.9, "INTERREFLECTED"), (0.0, "SHADOWED")):
        points, normals, tris, rho, ranges, tracer = scene_with(floor_points, albedo=albedo)
        plan = auto.choose(
            points,
            normals,
            tris,
            rho,
            ranges,
            ["object"],
            sky_coeffs(),
            occluded=tracer.occluded,
            intersect=tracer.intersect,
        )
        choice = plan.choices["object"]
        assert choice.mode == expected, (albedo, choice.reasons)
        assert choice.measures["shadow_effect"] > 0.005
        if expected == "SHADOWED":
            assert choice.measures["bounce_share"] == 0.0  # black surfaces reflect nothing
        else:
            assert choice.bounces is None and choice.measures["bounce_share"] > 0.01


def test_samples_grow_with_a_tighter_target_and_the_noise_estimate_is_right():
    rng = np.random.default_rng(2)
    xy = rng.uniform(-1.9, 0.3, size=(300, 2))
    floor_points = (np.concatenate([xy, np.zeros((300, 1))], 1), np.tile([0, 0, 1.0], (300, 1)))
    points, normals, tris, rho, ranges, tracer = scene_with(floor_points, albedo=0.0)
    coeffs = sky_coeffs()
    counts = {}
    for target in (0.08, 0.02, 0.005):
        plan = auto.choose(
            points,
            normals,
            tris,
            rho,
            ranges,
            ["object"],
            coeffs,
            occluded=tracer.occluded,
            intersect=tracer.intersect,
            target=target,
            mode="SHADOWED",
            lmax=4,
        )
        counts[target] = plan.choices["object"].samples
        noise = plan.choices["object"].measures["noise_at_pilot"]
    assert counts[0.08] <= counts[0.02] <= counts[0.005] and counts[0.08] < counts[0.005]
    # The estimated noise at 64 rays against the spread of independent 64-ray bakes.
    from prt_addon import transfer

    idx = np.arange(ranges["object"][0], ranges["object"][1])
    lit = [
        transfer.transfer_vectors(
            points[idx], normals[idx], 4, samples=64, occluded=tracer.occluded, seed=s
        ).astype(np.float64)
        @ coeffs[:25]
        for s in range(6)
    ]
    mean = np.mean(lit, axis=0)
    spread = np.sqrt(np.mean([np.sum((x - mean) ** 2) for x in lit]) * 6 / 5) / np.linalg.norm(mean)
    assert 0.5 * spread < noise < 2.0 * spread


def test_lmax_follows_the_lighting():
    rng = np.random.default_rng(3)
    xy = rng.uniform(-1.9, 0.3, size=(200, 2))
    floor_points = (np.concatenate([xy, np.zeros((200, 1))], 1), np.tile([0, 0, 1.0], (200, 1)))
    points, normals, tris, rho, ranges, tracer = scene_with(floor_points, albedo=0.0)
    smooth = auto.choose(
        points,
        normals,
        tris,
        rho,
        ranges,
        ["object"],
        sky_coeffs(),
        occluded=tracer.occluded,
        intersect=tracer.intersect,
        mode="SHADOWED",
        samples=256,
    )
    sunny = auto.choose(
        points,
        normals,
        tris,
        rho,
        ranges,
        ["object"],
        sky_coeffs(sun=2000.0),
        occluded=tracer.occluded,
        intersect=tracer.intersect,
        mode="SHADOWED",
        samples=256,
    )
    assert smooth.lmax < sunny.lmax
    assert smooth.choices["object"].measures["truncation_error"] <= 0.02 / np.sqrt(2)
    assert "lmax" in smooth.lmax_reason


def test_bad_target_is_a_clear_error():
    points, normals, tris, rho, ranges, tracer = scene_with(sphere(), floor=False)
    with pytest.raises(ValueError, match="error target"):
        auto.choose(
            points,
            normals,
            tris,
            rho,
            ranges,
            ["object"],
            sky_coeffs(),
            occluded=tracer.occluded,
            intersect=tracer.intersect,
            target=0.0,
        )
