"""The Blender BVH fallback gives the same occlusion and transfer as Embree on the same rays."""

import importlib

import numpy as np
import pytest
from helpers import box_on_floor

from prt_addon import raytrace, transfer


@pytest.fixture
def bvh(addon):
    return importlib.import_module(addon.__name__ + ".bridge.bvh")


def test_bvh_occlusion_matches_brute_force(bvh):
    vertices, triangles, _ = box_on_floor()
    rng = np.random.default_rng(3)
    origins = rng.uniform(-1.5, 1.5, size=(300, 3)) + [0, 0, 0.6]
    directions = rng.normal(size=(300, 3))
    got = bvh.BVHOccluder(vertices, triangles).occluded(origins, directions)
    want = raytrace.occluded_reference(vertices, triangles, origins, directions)
    assert 0.1 < want.mean() < 0.9
    assert np.count_nonzero(got != want) <= 1  # grazing rays may flip
    occ = bvh.BVHOccluder(vertices, triangles)
    up = np.array([[0.2, 0.2, -1.0]]), np.array([[0.0, 0.0, 1.0]])
    assert (
        occ.occluded(*up)[0] and not occ.occluded(*up, t_far=0.9)[0] and not occ.occluded(*up, t_near=1.1)[0]
    )


def test_bvh_and_embree_give_the_same_transfer(bvh):
    vertices, triangles, _ = box_on_floor()
    rng = np.random.default_rng(8)
    points = np.concatenate([rng.uniform(-1.5, 0.2, size=(24, 2)), np.zeros((24, 1))], 1)
    normals = np.tile([0.0, 0.0, 1.0], (24, 1))
    kwargs = {"samples": 256, "threads": 1}
    fast = transfer.transfer_vectors(
        points, normals, 4, occluded=raytrace.EmbreeOccluder(vertices, triangles).occluded, **kwargs
    )
    slow = transfer.transfer_vectors(
        points, normals, 4, occluded=bvh.BVHOccluder(vertices, triangles).occluded, **kwargs
    )
    # Same directions, same offsets: equal up to float32 ray precision (a grazing ray or two).
    np.testing.assert_allclose(slow, fast, atol=0.02 * np.abs(fast).max())
    assert np.abs(slow - fast).mean() < 1e-4 * np.abs(fast).max() + 1e-6


def test_bvh_rejects_bad_meshes(bvh):
    with pytest.raises(ValueError, match="triangle indices"):
        bvh.BVHOccluder(np.zeros((3, 3)), [[0, 1, 5]])
    with pytest.raises(ValueError, match=r"need \(V, 3\) vertices"):
        bvh.BVHOccluder(np.zeros((3, 3)), np.zeros((0, 3), dtype=int))
