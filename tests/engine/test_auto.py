"""Automatic bake settings (prt_addon/auto.py): each choice against what the scene needs."""

import numpy as np
import pytest
from helpers import box_on_floor

from prt_addon import auto, planning, raytrace, transfer
from prt_addon.scene import SceneArrays


def sphere(n=400, centre=(0.0, 0.0, 0.0), radius=0.5):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    normals = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], 1)
    return np.asarray(centre) + radius * normals, normals


def floor_beside_box(count=300, seed=1):
    """Points on the floor left of the box (x in 0.5..1.5), normals up."""
    xy = np.random.default_rng(seed).uniform(-1.9, 0.3, size=(count, 2))
    return np.concatenate([xy, np.zeros((count, 1))], 1), np.tile([0, 0, 1.0], (count, 1))


def sky_coeffs(lmax=10, sun=0.0):
    """A sky brighter at the zenith, and optionally a 2 x 2-pixel sun."""
    from prt_addon import sh

    d = sh.equirect_directions(64, 128)
    image = np.repeat((0.3 + 0.7 * np.clip(d[..., 2:3], 0, 1)), 3, axis=2).astype(np.float32)
    if sun:
        image[20:22, 40:42] = sun
    return sh.project_equirect(image, lmax)


class Scene:
    """An object's vertices ("object") with, when ``floor``, the box-on-floor scene as occluder."""

    def __init__(self, object_points, *, albedo=0.8, floor=True):
        vertices, triangles, normals = box_on_floor()
        points, point_normals = object_points
        if not floor:  # nothing but the object: an occluder that no ray can reach
            vertices, triangles, normals = np.full((3, 3), 1e6) + np.eye(3), np.array([[0, 1, 2]]), np.eye(3)
        self.points = np.concatenate([vertices, points])
        self.normals = np.concatenate([normals, point_normals])
        self.triangles = triangles
        self.albedo = np.full((len(triangles), 3), albedo)
        self.ranges = {"object": (len(vertices), len(self.points))}
        self.tracer = raytrace.EmbreeOccluder(vertices, triangles)

    def choose(self, coeffs=None, **kwargs):
        scene = SceneArrays(self.points, self.normals, self.triangles, {"albedo": self.albedo}, self.ranges)
        coeffs = sky_coeffs() if coeffs is None else coeffs
        return planning.choose(scene, ["object"], coeffs, tracer=self.tracer, **kwargs)


def test_an_isolated_convex_object_is_baked_unshadowed():
    choice = Scene(sphere(centre=(0, 0, 5)), floor=False).choose().choices["object"]
    assert choice.method == "UNSHADOWED" and choice.samples == 0
    assert choice.measures["shadow_effect"] < 0.005 and "convex" in choice.text("method")


@pytest.mark.parametrize("albedo, expected", [(0.9, "INTERREFLECTED"), (0.0, "SHADOWED")])
def test_floor_points_beside_a_box_are_shadowed_and_bounce_when_surfaces_are_bright(albedo, expected):
    choice = Scene(floor_beside_box(), albedo=albedo).choose().choices["object"]
    assert choice.method == expected, choice.reasons
    assert choice.measures["shadow_effect"] > 0.005
    if expected == "SHADOWED":
        assert choice.measures["bounce_share"] == 0.0  # black surfaces reflect nothing
    else:
        assert choice.bounces is None and choice.measures["bounce_share"] > 0.01


def test_samples_grow_with_a_tighter_target_and_the_noise_estimate_is_right():
    scene = Scene(floor_beside_box(seed=2), albedo=0.0)
    coeffs = sky_coeffs()
    counts = {}
    for target in (0.08, 0.02, 0.005):
        choice = scene.choose(coeffs, target=target, method="SHADOWED", lmax=4).choices["object"]
        counts[target] = choice.samples
        noise = choice.measures["noise_at_pilot"]
    assert counts[0.08] <= counts[0.02] <= counts[0.005] and counts[0.08] < counts[0.005]
    assert all(count % auto.SAMPLE_STEP == 0 for count in counts.values())
    # The estimated noise at 64 rays against the spread of independent 64-ray bakes.
    lo, hi = scene.ranges["object"]
    lit = [
        transfer.transfer_vectors(
            scene.points[lo:hi],
            scene.normals[lo:hi],
            4,
            samples=64,
            occluded=scene.tracer.occluded,
            seed=seed,
        ).astype(np.float64)
        @ coeffs[:25]
        for seed in range(6)
    ]
    mean = np.mean(lit, axis=0)
    spread = np.sqrt(np.mean([np.sum((x - mean) ** 2) for x in lit]) * 6 / 5) / np.linalg.norm(mean)
    assert 0.5 * spread < noise < 2.0 * spread


def test_lmax_follows_the_lighting():
    scene = Scene(floor_beside_box(200, seed=3), albedo=0.0)
    smooth = scene.choose(method="SHADOWED", samples=256)
    sunny = scene.choose(sky_coeffs(sun=2000.0), method="SHADOWED", samples=256)
    assert smooth.lmax < sunny.lmax
    assert smooth.choices["object"].measures["truncation_error"] <= 0.02 / np.sqrt(2)
    assert smooth.lmax_reason[0].text().startswith(f"lmax {smooth.lmax}:")


def test_bad_target_is_a_clear_error():
    with pytest.raises(ValueError, match="error target"):
        Scene(sphere(), floor=False).choose(target=0.0)


def grid_mesh(n, size, z=0.0, offset=0):
    """An n x n vertex grid of side ``size`` at height z: (points, triangles) with indices + offset."""
    xs = np.linspace(-size / 2, size / 2, n)
    x, y = np.meshgrid(xs, xs)
    points = np.stack([x.ravel(), y.ravel(), np.full(n * n, z)], 1)
    quads = [
        (i * n + j, i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j)
        for i in range(n - 1)
        for j in range(n - 1)
    ]
    triangles = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]) + offset
    return points, triangles


@pytest.mark.parametrize("floor_vertices, warned", [(2, True), (41, False)])
def test_coarse_bounce_sources_are_named(floor_vertices, warned):
    floor, floor_tris = grid_mesh(floor_vertices, 8.0)
    patch, patch_tris = grid_mesh(11, 0.5, z=0.2, offset=len(floor))
    points = np.concatenate([floor, patch])
    triangles = np.concatenate([floor_tris, patch_tris])
    ranges = {"Ground": (0, len(floor)), "Patch": (len(floor), len(points))}
    found = auto.coarse_bounce_sources(points, triangles, ranges, ["Patch"])
    assert bool(found) == warned
    if warned:
        assert found[0]["source"] == "Ground" and found[0]["receiver"] == "Patch"
        assert found[0]["source_edge"] > 8 * found[0]["receiver_edge"]
    assert auto.coarse_bounce_sources(points, triangles, ranges, []) == []


def test_refinement_effect_is_zero_without_a_split_and_seen_with_one():
    from prt_addon import refine

    vertices, triangles, normals = box_on_floor()
    # receivers just above the floor beside the box, facing down: they see only the floor's light
    ring = np.array([[1.0 + 0.7 * np.cos(a), 0.7 * np.sin(a), 0.05] for a in np.linspace(0, 2 * np.pi, 24)])
    points = np.concatenate([vertices, ring])
    point_normals = np.concatenate([normals, np.tile([0.0, 0.0, -1.0], (len(ring), 1))])
    albedo = np.full((len(triangles), 3), 0.8)
    ranges = {"ring": (len(vertices), len(points))}
    tracer = raytrace.EmbreeOccluder(vertices, triangles)
    coarse = (points, point_normals, triangles, albedo)

    def effect(fine, fine_tracer):
        return auto.refinement_effect(
            coarse,
            fine,
            ranges,
            ["ring"],
            sky_coeffs(),
            coarse_intersect=tracer.intersect,
            fine_intersect=fine_tracer.intersect,
        )["ring"]

    assert effect(coarse, tracer) == 0.0  # the same directions on the same scene
    splits = np.where(np.arange(len(triangles)) < 2, 8, 1)  # the floor's two triangles, 8 x 8
    fine = refine.subdivide(points, point_normals, triangles, albedo, splits)
    # the floor's 4 corners, far from the box, miss the box's shadow that the split floor sees
    assert effect(fine, raytrace.EmbreeOccluder(fine[0], fine[2])) > 0.05
