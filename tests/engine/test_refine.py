"""Subdividing bounce sources (prt_addon/refine.py) against geometry computed directly."""

import numpy as np
import pytest

from prt_addon import planning, raytrace, refine
from prt_addon.request import Request
from prt_addon.scene import SceneArrays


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


def test_an_object_given_adaptive_detail_is_its_own_bounce_source_not_split_again():
    """A 2-triangle ground under a finely tessellated sheet is split for the bounces (refine
    on); once the bake gave the ground adaptive detail, that detail is its bounce source and the
    uniform split is not added on top. An object without detail is split as before."""
    n, half = 41, 0.5
    x = np.linspace(-half, half, n)
    gx, gy = np.meshgrid(x, x, indexing="ij")
    sheet = np.column_stack([gx.ravel(), gy.ravel(), np.full(n * n, 0.3)])
    k = np.arange(n * n).reshape(n, n)
    a, b, c, d = k[:-1, :-1].ravel(), k[1:, :-1].ravel(), k[1:, 1:].ravel(), k[:-1, 1:].ravel()
    sheet_tris = np.concatenate([np.column_stack([a, c, b]), np.column_stack([a, d, c])]) + 4  # facing down
    ground = np.array([[-4.0, -4.0, 0.0], [4.0, -4.0, 0.0], [4.0, 4.0, 0.0], [-4.0, 4.0, 0.0]])
    points = np.concatenate([ground, sheet])
    normals = np.concatenate([np.tile([0.0, 0.0, 1.0], (4, 1)), np.tile([0.0, 0.0, -1.0], (n * n, 1))])
    triangles = np.concatenate([[[0, 1, 2], [0, 2, 3]], sheet_tris])
    scene = SceneArrays(
        points, normals, triangles, {"albedo": np.full((len(triangles), 3), 0.5)},
        {"Ground": (0, 4), "Sheet": (4, 4 + n * n)},
    )  # fmt: skip
    request = Request(["Ground", "Sheet"], method="INTERREFLECTED", refine=True)
    tracer = raytrace.EmbreeOccluder(points, triangles)
    split, _, notes, _, _ = planning.bounce_sources(
        scene, ["Ground", "Sheet"], request, tracer, raytrace.EmbreeOccluder, None
    )
    assert len(split.points) > len(points) and [r.code for r in notes] == ["refine_split"]
    kept, kept_tracer, notes, warnings, _ = planning.bounce_sources(
        scene,
        ["Ground", "Sheet"],
        request,
        tracer,
        raytrace.EmbreeOccluder,
        None,
        refined={"Ground": object()},
    )
    assert kept is scene and kept_tracer is tracer and not notes and not warnings
