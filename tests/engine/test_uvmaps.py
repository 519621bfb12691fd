"""UV-space rasterization and padding (prt_addon/uvmaps.py) against brute force."""

from __future__ import annotations

import numpy as np
import pytest

from prt_addon import uvmaps


def brute_force(uv, width, height):
    """Per texel centre, the first triangle holding it (barycentric coordinates by solving)."""
    found = {}
    for row in range(height):
        for col in range(width):
            p = np.array([(col + 0.5) / width, (row + 0.5) / height])
            for t, (a, b, c) in enumerate(uv):
                m = np.column_stack([b - a, c - a])
                if not np.isfinite(m).all() or abs(np.linalg.det(m)) < 1e-14:
                    continue
                b1, b2 = np.linalg.solve(m, p - a)
                if min(1 - b1 - b2, b1, b2) >= -1e-9:
                    found[row * width + col] = (t, np.array([1 - b1 - b2, b1, b2]))
                    break
    return found


def test_rasterize_matches_brute_force_on_random_triangles(monkeypatch):
    rng = np.random.default_rng(4)
    uv = rng.uniform(-0.1, 1.1, size=(12, 3, 2))
    uv[3] = uv[3, [0, 0, 0]]  # degenerate: covers nothing
    uv[5, 1] = np.nan  # not finite: covers nothing
    expected = brute_force(uv, 23, 17)
    for chunk in (uvmaps.MAX_CANDIDATES, 7):  # one chunk, and many small ones
        monkeypatch.setattr(uvmaps, "MAX_CANDIDATES", chunk)
        got = uvmaps.rasterize(uv, 23, 17)
        assert sorted(expected) == list(got.texel)
        for texel, triangle, bary in zip(got.texel, got.triangle, got.bary, strict=True):
            t, b = expected[texel]
            assert triangle == t
            np.testing.assert_allclose(bary, b, atol=1e-9)
    assert 3 not in got.triangle and 5 not in got.triangle


def test_two_triangles_of_a_square_cover_every_texel_once_and_interpolate_its_centre():
    square = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], dtype=float)
    got = uvmaps.rasterize(square, 32, 16)
    assert len(got.texel) == 32 * 16 and got.mask.all()  # nothing lost along the diagonal
    centres = np.einsum("kc,kcd->kd", got.bary, square[got.triangle])
    rows, cols = np.divmod(got.texel, 32)
    np.testing.assert_allclose(centres, np.column_stack([(cols + 0.5) / 32, (rows + 0.5) / 16]), atol=1e-12)
    image = got.image(np.ones((len(got.texel), 1)))
    assert image.shape == (16, 32, 1) and image.dtype == np.float32


def test_pad_spreads_the_charts_colours_ring_by_ring():
    image = np.zeros((7, 7, 3), dtype=np.float32)
    mask = np.zeros((7, 7), dtype=bool)
    image[3, 3] = (1.0, 0.5, 0.25)
    mask[3, 3] = True
    one, covered = uvmaps.pad(image, mask, 1)
    assert covered.sum() == 9 and np.allclose(one[2:5, 2:5], (1.0, 0.5, 0.25))
    assert (one[0] == 0).all()  # only one ring
    image[3, 4] = (0.0, 0.0, 1.0)
    mask[3, 4] = True
    two, covered = uvmaps.pad(image, mask, 8)
    assert covered.all()
    np.testing.assert_allclose(two[2, 3], (0.5, 0.25, 0.625))  # the mean of its two covered neighbours
    np.testing.assert_array_equal(two[mask], image[mask])  # covered texels keep their values


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError, match="positive size"):
        uvmaps.rasterize(np.zeros((1, 3, 2)), 0, 4)
