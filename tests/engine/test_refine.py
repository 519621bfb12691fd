"""Subdividing bounce sources (prt_addon/refine.py) against geometry computed directly."""

import numpy as np
import pytest

from prt_addon import refine


def areas(points, triangles):
    a, b, c = (points[triangles[:, k]] for k in range(3))
    return np.cross(b - a, c - a)


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_lattice_tiles_the_triangle(n):
    ij, tris = refine.lattice(n)
    assert len(ij) == (n + 1) * (n + 2) // 2 and len(tris) == n * n
    corners = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    points = (
        corners[0] + ij[:, :1] / n * (corners[1] - corners[0]) + ij[:, 1:] / n * (corners[2] - corners[0])
    )
    cross = areas(points, tris)
    assert (cross[:, 2] > 0).all()  # every sub-triangle wound like the parent
    assert np.isclose(0.5 * cross[:, 2].sum(), 0.5)  # they tile it exactly


def test_a_split_square_shares_its_edges_and_keeps_the_surface():
    points = np.array([[0.0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]])
    normals = np.tile([0.0, 0, 1], (4, 1))
    triangles = np.array([[0, 1, 2], [0, 2, 3]])
    albedo = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    p, n, t, rho = refine.subdivide(points, normals, triangles, albedo, [3, 3])
    np.testing.assert_array_equal(p[:4], points)  # the originals keep their indices
    assert len(p) == 16  # a 4 x 4 grid: the shared diagonal's 2 inner points exist once
    assert len(t) == 18 and np.isclose(0.5 * np.linalg.norm(areas(p, t), axis=1).sum(), 4.0)
    assert (areas(p, t)[:, 2] > 0).all() and np.allclose(p[:, 2], 0.0) and np.allclose(n, [0, 0, 1])
    np.testing.assert_array_equal(rho[:9], np.tile(albedo[0], (9, 1)))  # each part keeps its albedo
    assert len(np.unique(np.round(p, 9), axis=0)) == len(p)  # no duplicate vertices


def test_unsplit_triangles_are_kept_and_bad_counts_are_errors():
    points = np.eye(3)
    p, n, t, rho = refine.subdivide(points, np.eye(3), np.array([[0, 1, 2]]), np.ones((1, 3)), [1])
    np.testing.assert_array_equal(t, [[0, 1, 2]])
    assert len(p) == 3
    with pytest.raises(ValueError, match="split count"):
        refine.subdivide(points, np.eye(3), np.array([[0, 1, 2]]), np.ones((1, 3)), [0])
