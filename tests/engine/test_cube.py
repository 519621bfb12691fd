"""The cube-map grid and Haar basis (prt_addon/bases/cube.py) against brute force and closed
forms: directions, exact solid angles, energy-conserving binning, the orthonormal Haar transform,
area-weighted term selection, and the bright lights."""

import math

import numpy as np
import pytest

from prt_addon import sh
from prt_addon.bases import cube


@pytest.mark.parametrize("n", [1, 2, 8, 32, 64])
def test_texel_solid_angles_are_exact_and_sum_to_the_sphere(n):
    solid = cube.texel_solid_angles(n)
    assert solid.shape == (6, n, n) and solid.sum() == pytest.approx(4 * math.pi, rel=1e-12)
    if n == 8:  # against a fine numerical integration of one texel: dOmega = du dv / (1 + u^2 + v^2)^1.5
        k = 400
        u = -1 + (np.arange(k) + 0.5) / k * 0.25  # texel (i, j) = (0, 0) spans [-1, -0.75]^2
        uu, vv = np.meshgrid(u, u)
        numeric = (1.0 / (1 + uu**2 + vv**2) ** 1.5).sum() * (0.25 / k) ** 2
        assert solid[0, 0, 0] == pytest.approx(numeric, rel=1e-5)


def test_directions_and_texel_lookup_round_trip_including_edges_and_corners():
    n = 16
    d = cube.face_directions(n)
    assert np.allclose(np.linalg.norm(d, axis=-1), 1.0)
    face, i, j, _, _ = cube.direction_to_texel(d.reshape(-1, 3), n)
    expected = np.indices((6, n, n)).reshape(3, -1)
    np.testing.assert_array_equal(np.stack([face, i, j]), expected)
    # exact cube edges and corners land in a valid texel of one of the faces they touch
    hard = np.array([[1, 1, 0], [1, 1, 1], [-1, -1, -1], [0, 0, 1], [0, 0, -1], [1, -1, 0]], dtype=float)
    face, i, j, _, _ = cube.direction_to_texel(hard, n)
    assert ((0 <= i) & (i < n) & (0 <= j) & (j < n)).all() and ((0 <= face) & (face < 6)).all()
    assert face[3] == 4 and face[4] == 5  # zenith on +Z, nadir on -Z


def test_binning_conserves_the_energy_of_a_constant_and_of_a_one_pixel_sun():
    constant = cube.CubeLighting(cube.equirect_to_cube(np.full((512, 1024, 3), 0.7), 32))
    np.testing.assert_allclose(constant.energy().sum(axis=(0, 1, 2)), 0.7 * 4 * math.pi, rtol=1e-12)
    # Binning by pixel centre leaves each texel within a pixel row or column of its true share:
    # measured 10.5% at most, 4.0% RMS, for a 1024 x 512 map on 6 x 32 x 32 texels (relighting
    # sums thousands of texels, so this averages out; the total is exact).
    deviation = constant.texels / 0.7 - 1.0
    assert np.abs(deviation).max() < 0.11 and np.sqrt((deviation**2).mean()) < 0.045
    h, w = 64, 128
    sun = np.zeros((h, w, 3))
    sun[10, 37] = 3e4
    pixel = sh.equirect_solid_angles(h, w)[10]
    for angle in (0.0, 0.3, 2.0):
        binned = cube.CubeLighting(cube.equirect_to_cube(sun, 32, angle=angle))
        energy = binned.energy().sum(axis=(0, 1, 2))
        np.testing.assert_allclose(energy, 3e4 * pixel, rtol=1e-12)
        assert np.count_nonzero(binned.texels[..., 0]) == 1  # all of it in one texel


def test_turning_the_map_follows_the_mapping_node():
    """A map turned by `angle` shows at direction d what it showed at Rz(angle) d."""
    h, w = 64, 128
    sun = np.zeros((h, w, 3))
    sun[20, 40] = 1.0
    d0 = sh.equirect_directions(h, w)[20, 40]
    angle = 0.9
    grid = cube.equirect_to_cube(sun, 32, angle=angle)
    where = np.unravel_index(np.argmax(grid[..., 0]), grid.shape[:3])
    c, s = math.cos(angle), math.sin(angle)
    expected = np.array([c * d0[0] + s * d0[1], -s * d0[0] + c * d0[1], d0[2]])  # Rz(-angle) d0
    f, i, j, _, _ = cube.direction_to_texel(expected[None], 32)
    assert (f[0], i[0], j[0]) == tuple(int(x) for x in where)


def test_haar_is_orthonormal_and_invertible():
    rng = np.random.default_rng(0)
    faces = rng.normal(size=(6, 16, 16, 3))
    coefficients = cube.haar_forward(faces)
    np.testing.assert_allclose(cube.haar_inverse(coefficients), faces, atol=1e-12)
    # orthonormal: the transform keeps dot products (Parseval), face by face
    other = rng.normal(size=(6, 16, 16, 3))
    np.testing.assert_allclose(
        (coefficients * cube.haar_forward(other)).sum(), (faces * other).sum(), rtol=1e-12
    )
    # the scaling coefficient of a face is its sum over n (orthonormal: 1/n per texel)
    np.testing.assert_allclose(coefficients[:, 0, 0], faces.sum(axis=(1, 2)) / 16, rtol=1e-12)
    support = cube.haar_support(16)
    assert support[0, 0] == support[0, 1] == support[1, 1] == 256  # the coarsest terms span the face
    assert support[2, 2] == 64 and support[8, 8] == 4


def test_keeping_every_term_reproduces_the_grid_and_fewer_terms_are_ordered_by_area_weight():
    rng = np.random.default_rng(1)
    grid = cube.CubeLighting(rng.uniform(size=(6, 8, 8, 3)))
    np.testing.assert_allclose(grid.approximated(6 * 64).texels, grid.texels, atol=1e-12)
    errors = [np.linalg.norm(grid.approximated(k).texels - grid.texels) for k in (6, 24, 96, 384)]
    assert errors == sorted(errors, reverse=True) and errors[-1] < 1e-12
    # a bright small spot on a dim sky: area weighting keeps the sky's coarse terms, which
    # magnitude alone drops for the spot's fine ones
    sky = np.full((6, 8, 8, 3), 1.0)
    sky[4, 3, 3] = 50.0
    approx = cube.CubeLighting(sky).approximated(6)
    assert abs(approx.texels[0].mean() - 1.0) < 0.2  # the six face averages are the terms kept


@pytest.mark.parametrize("error", [0.3, 0.1, 0.02, 0.005])
def test_terms_for_an_error_are_the_fewest_that_meet_it(error):
    """Against the reconstruction itself: the chosen K meets the error in the light (radiance
    times solid angle), K - 1 does not; a sun over a sky keeps the sky too, so it needs more than
    the sun's own terms, and far fewer than noise."""
    rng = np.random.default_rng(2)
    noise = rng.uniform(size=(6, 16, 16, 3))
    sun = np.full((6, 16, 16, 3), 0.3)
    sun[2, 5, 9] = 3e4
    counts = {}
    for name, texels in (("noise", noise), ("sun", sun)):
        coefficients = cube.haar_forward(texels)
        k = cube.terms_for_error(coefficients, error)
        counts[name] = k

        def relative(terms, texels=texels, coefficients=coefficients):
            rebuilt = cube.haar_inverse(cube.keep_terms(coefficients, terms))
            solid = cube.texel_solid_angles(16)[..., None]
            off = (np.abs(rebuilt - texels) * solid).sum(axis=(0, 1, 2))
            return float((off / (np.abs(texels) * solid).sum(axis=(0, 1, 2))).max())

        assert relative(k) <= error * (1 + 1e-9)
        assert k == 0 or relative(k - 1) > error
        assert cube.CubeLighting(texels).approximated(error=error).texels == pytest.approx(
            cube.haar_inverse(cube.keep_terms(coefficients, k))
        )
    assert counts["sun"] < counts["noise"] / 4
    assert cube.terms_for_error(cube.haar_forward(np.zeros((6, 4, 4, 3))), error) == 0


def test_bright_lights_take_the_sun_above_the_sky_and_leave_a_smooth_rest():
    h, w = 64, 128
    image = np.full((h, w, 3), 0.3)
    image[12:14, 50:52] = 3e4  # a 2 x 2-pixel sun
    lights, residual = cube.bright_lights(image, 8, n=32)
    solid = np.repeat(sh.equirect_solid_angles(h, w)[:, None], w, axis=1)
    total = (image * solid[..., None]).sum(axis=(0, 1))
    kept = lights.energy.sum(axis=0) + (residual * solid[..., None]).sum(axis=(0, 1))
    np.testing.assert_allclose(kept, total, rtol=1e-10)  # energy is only moved, never lost
    sun_energy = ((3e4 - 4 * 0.3) * solid[12:14, 50:52]).sum()  # above the sky level the lights take
    assert lights.share == pytest.approx(sun_energy / total @ cube.LUMINANCE * cube.LUMINANCE.sum(), rel=1e-9)
    assert len(lights.energy) <= 4
    sun_dir = sh.equirect_directions(h, w)[12:14, 50:52].reshape(-1, 3).mean(axis=0)
    sun_dir /= np.linalg.norm(sun_dir)
    weighted = (lights.directions * lights.energy[:, :1]).sum(axis=0)
    assert np.degrees(np.arccos(np.clip(weighted @ sun_dir / np.linalg.norm(weighted), -1, 1))) < 0.5
    assert residual.max() <= 4 * 0.3 + 1e-9  # the sky is left, the sun is gone
    none, rest = cube.bright_lights(image, 0)
    assert len(none.energy) == 0 and np.array_equal(rest, image)
