"""Embree occlusion against the brute-force float64 reference (engine only, no bpy)."""

import numpy as np
import pytest

from prt_addon import raytrace


def height_field(n=8, scale=1.0):
    """An n x n grid of quads (2 triangles each) over [0, 1]^2 with a bumpy height, scaled."""
    xs = np.linspace(0.0, 1.0, n + 1)
    x, y = np.meshgrid(xs, xs, indexing="ij")
    z = 0.5 + 0.1 * np.sin(6 * x) * np.cos(5 * y)
    vertices = np.stack([x, y, z], axis=-1).reshape(-1, 3) * scale
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    triangles = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return vertices, triangles


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e3])
def test_vertical_rays_match_reference_exactly(scale):
    vertices, triangles = height_field(scale=scale)
    rng = np.random.default_rng(1)
    # Rays away from triangle edges: inside cells and off the diagonal, so float32 cannot flip them.
    cells = rng.integers(0, 8, size=(400, 2))
    frac = rng.uniform(0.1, 0.9, size=(400, 2))
    frac[:, 1] = np.where(np.abs(frac[:, 0] - frac[:, 1]) < 0.05, 1.0 - frac[:, 0], frac[:, 1])
    xy = (cells + frac) / 8.0
    inside = np.concatenate([xy, np.full((400, 1), -1.0)], 1) * scale
    outside = inside + np.array([2.0, 0.0, 0.0]) * scale  # beside the grid
    origins = np.concatenate([inside, outside])
    directions = np.tile([0.0, 0.0, 1.0], (len(origins), 1))
    embree = raytrace.EmbreeOccluder(vertices, triangles).occluded(origins, directions)
    reference = raytrace.occluded_reference(vertices, triangles, origins, directions)
    np.testing.assert_array_equal(embree, reference)
    assert embree[:400].all() and not embree[400:].any()


def test_random_rays_agree_within_tolerance():
    """Random rays include grazing, near-edge ones; float32 may flip at most 0.2% of them."""
    vertices, triangles = height_field(n=6)
    rng = np.random.default_rng(7)
    origins = rng.uniform(-0.5, 1.5, size=(2000, 3))
    directions = rng.normal(size=(2000, 3))
    embree = raytrace.EmbreeOccluder(vertices, triangles).occluded(origins, directions)
    reference = raytrace.occluded_reference(vertices, triangles, origins, directions)
    assert 0.05 < reference.mean() < 0.95  # the test is not trivially all-hit or all-miss
    assert np.count_nonzero(embree != reference) <= 4


def test_interval_limits():
    vertices = np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1.0]])
    triangles = np.array([[0, 1, 2]])
    occ = raytrace.EmbreeOccluder(vertices, triangles)
    origin, up = np.array([[0.2, 0.2, 0.0]]), np.array([[0.0, 0.0, 1.0]])
    assert occ.occluded(origin, up)[0]
    assert not occ.occluded(origin, up, t_far=0.99)[0]
    assert occ.occluded(origin, up, t_far=1.01)[0]
    assert not occ.occluded(origin, up, t_near=1.01)[0]
    assert not occ.occluded(origin, -up)[0]
    for kwargs in ({"t_far": 0.99}, {"t_near": 1.01}, {}):
        assert (
            occ.occluded(origin, up, **kwargs)[0]
            == raytrace.occluded_reference(vertices, triangles, origin, up, **kwargs)[0]
        )


def test_degenerate_triangles_never_hit_and_do_not_break_others():
    vertices = np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1.0], [2, 2, 1], [3, 3, 1], [2, 2, 1]])
    triangles = np.array([[0, 1, 2], [3, 4, 5], [3, 3, 3]])  # a line and a point
    origins = np.array([[0.2, 0.2, 0], [2.5, 2.5, 0], [2.0, 2.0, 0]])
    up = np.tile([0.0, 0.0, 1.0], (3, 1))
    expected = [True, False, False]
    assert raytrace.EmbreeOccluder(vertices, triangles).occluded(origins, up).tolist() == expected
    assert raytrace.occluded_reference(vertices, triangles, origins, up).tolist() == expected


def test_empty_ray_batch():
    vertices, triangles = height_field(n=2)
    assert raytrace.EmbreeOccluder(vertices, triangles).occluded(
        np.zeros((0, 3)), np.zeros((0, 3))
    ).shape == (0,)


@pytest.mark.parametrize(
    ("vertices", "triangles", "message"),
    [
        (np.zeros((3, 2)), [[0, 1, 2]], r"vertices must have shape \(V, 3\)"),
        (np.zeros((3, 3)), [[0, 1]], r"triangles must have shape \(T, 3\)"),
        (np.zeros((3, 3)), np.zeros((0, 3)), "no triangles"),
        (np.zeros((3, 3)), [[0, 1, 3]], r"indices must lie in \[0, 2\]"),
        (np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), [[0, 1, 2]], "NaN or infinite"),
    ],
)
def test_bad_meshes_are_rejected(vertices, triangles, message):
    with pytest.raises(ValueError, match=message):
        raytrace.EmbreeOccluder(vertices, triangles)


def test_bad_rays_are_rejected():
    vertices, triangles = height_field(n=2)
    with pytest.raises(ValueError, match="origins and directions"):
        raytrace.EmbreeOccluder(vertices, triangles).occluded(np.zeros((2, 3)), np.zeros((3, 3)))
