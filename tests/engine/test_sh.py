"""Spherical harmonics core against independent references (engine only, no bpy)."""

import math

import numpy as np
import pytest

from prt_addon import sh, windowing

RNG = np.random.default_rng(1234)


def random_directions(n, rng=RNG):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1)[:, None]


def random_rotation(rng=RNG):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


# --- evaluation ------------------------------------------------------------------------------

HARD_DIRECTIONS = np.array(
    [
        [0.3, 0.4, 0.5],
        [-0.7, 0.1, -0.2],
        [0.0, 0.0, 1.0],  # poles
        [0.0, 0.0, -1.0],
        [math.sqrt(2e-7 - 1e-14), 0.0, 1.0 - 1e-7],  # 1 - |z| = 1e-7
        [0.0, -math.sqrt(2e-7 - 1e-14), -(1.0 - 1e-7)],
        [1.0, 0.0, 0.0],  # equator, on the axes
        [0.0, -1.0, 0.0],
    ]
)


@pytest.fixture(scope="module")
def mp_reference():
    pytest.importorskip("mpmath")
    return np.array([[float(v) for v in sh.evaluate_basis_reference(d, 30)] for d in HARD_DIRECTIONS])


def test_float64_matches_mpmath_to_lmax_30(mp_reference):
    values = sh.evaluate_basis(HARD_DIRECTIONS, 30)
    assert values.dtype == np.float64 and values.shape == (len(HARD_DIRECTIONS), 961)
    np.testing.assert_allclose(values, mp_reference, rtol=0, atol=2e-13)  # |Y| <= 2.2 here


def test_float32_matches_mpmath_to_lmax_30(mp_reference):
    values = sh.evaluate_basis(HARD_DIRECTIONS.astype(np.float32), 30, dtype=np.float32)
    assert values.dtype == np.float32
    np.testing.assert_allclose(values, mp_reference, rtol=0, atol=3e-5)


def test_poles_have_no_nan_and_exact_zonal_values():
    values = sh.evaluate_basis(np.array([[0, 0, 1.0], [0, 0, -1.0]]), 60)
    assert np.isfinite(values).all()
    ls, ms = sh.degrees_orders(60)
    zonal = np.sqrt((2 * ls + 1) / (4 * np.pi))
    np.testing.assert_allclose(values[0, ms == 0], zonal[ms == 0], rtol=1e-13)
    np.testing.assert_allclose(values[1, ms == 0], zonal[ms == 0] * (-1.0) ** ls[ms == 0], rtol=1e-13)
    assert np.all(values[:, ms != 0] == 0.0)


def test_band_one_is_the_documented_phase_convention():
    d = random_directions(5)
    values = sh.evaluate_basis(d, 1)
    c = math.sqrt(3 / (4 * math.pi))
    np.testing.assert_allclose(values[:, 1:], c * d[:, [1, 2, 0]], atol=1e-15)  # (y, z, x), no sign


def test_convert_phase_matches_condon_shortley_and_is_an_involution():
    mpmath = pytest.importorskip("mpmath")
    d = HARD_DIRECTIONS[0]
    ours = sh.evaluate_basis(d[None], 6)[0]
    converted = sh.convert_phase(ours)
    # Condon-Shortley reference: mpmath.legenp includes the (-1)^m phase.
    theta, phi = math.acos(d[2] / np.linalg.norm(d)), math.atan2(d[1], d[0])
    for l in range(7):
        for m in range(-l, l + 1):
            am = abs(m)
            norm = math.sqrt((2 * l + 1) / (4 * math.pi) * math.factorial(l - am) / math.factorial(l + am))
            p = float(mpmath.legenp(l, am, math.cos(theta)))
            value = (
                norm * p
                if m == 0
                else math.sqrt(2) * norm * p * (math.cos(am * phi) if m > 0 else math.sin(am * phi))
            )
            assert converted[sh.index(l, m)] == pytest.approx(value, abs=1e-13)
    coeffs = RNG.normal(size=(49, 3))
    np.testing.assert_array_equal(sh.convert_phase(sh.convert_phase(coeffs)), coeffs)
    with pytest.raises(ValueError, match=r"not \(lmax \+ 1\) \*\* 2"):
        sh.convert_phase(np.ones(10))


def test_orthonormal_by_exact_quadrature_to_lmax_20():
    lmax = 20
    # Gauss-Legendre in z (exact for degree <= 2n - 1) times uniform azimuth (exact for |m| < n_phi).
    nodes, weights = np.polynomial.legendre.leggauss(lmax + 2)
    n_phi = 2 * lmax + 3
    phi = 2 * np.pi * np.arange(n_phi) / n_phi
    z = np.repeat(nodes, n_phi)
    s = np.sqrt(1 - z * z)
    p = np.tile(phi, len(nodes))
    d = np.stack([s * np.cos(p), s * np.sin(p), z], 1)
    w = np.repeat(weights, n_phi) * (2 * np.pi / n_phi)
    basis = sh.evaluate_basis(d, lmax)
    gram = basis.T @ (basis * w[:, None])
    np.testing.assert_allclose(gram, np.eye(gram.shape[0]), atol=1e-13)


def test_high_band_evaluation_is_stable():
    d = random_directions(200)
    values = sh.evaluate_basis(d, 120)
    assert np.isfinite(values).all()
    # addition theorem: sum_m Y_lm(d)^2 = (2l + 1) / 4 pi for every band
    ls, _ = sh.degrees_orders(120)
    sums = np.stack([(values[:, ls == l] ** 2).sum(1) for l in range(121)], 1)
    np.testing.assert_allclose(sums, np.tile((2 * np.arange(121) + 1) / (4 * np.pi), (200, 1)), rtol=1e-11)


@pytest.mark.parametrize(
    ("directions", "lmax", "message"),
    [
        (np.zeros((2, 3)), 2, "zero, NaN or infinite"),
        (np.array([[np.nan, 0, 1]]), 2, "zero, NaN or infinite"),
        (np.ones((2, 2)), 2, r"shape \(N, 3\)"),
        (np.ones((2, 3)), -1, "non-negative integer"),
        (np.ones((2, 3)), 2.5, "non-negative integer"),
    ],
)
def test_bad_evaluation_input(directions, lmax, message):
    with pytest.raises(ValueError, match=message):
        sh.evaluate_basis(directions, lmax)


# --- projection ------------------------------------------------------------------------------


def sample_on_grid(fn, height, width, supersample=1):
    """Pixel averages of fn (over directions) by supersampling each pixel in (u, v)."""
    total = np.zeros((height, width) + np.shape(fn(np.array([[0, 0, 1.0]])))[1:])
    for i in range(supersample):
        for j in range(supersample):
            v = 1 - (np.arange(height)[:, None] + (i + 0.5) / supersample) / height  # row 0 = top
            u = (np.arange(width)[None, :] + (j + 0.5) / supersample) / width
            elevation = (v - 0.5) * np.pi
            phi = (0.5 - u) * 2 * np.pi
            d = np.stack(
                np.broadcast_arrays(
                    np.cos(elevation) * np.cos(phi), np.cos(elevation) * np.sin(phi), np.sin(elevation)
                ),
                -1,
            )
            total += fn(d.reshape(-1, 3)).reshape(total.shape)
    return total / supersample**2


def band_limited(lmax, channels=3, rng=RNG):
    coeffs = rng.normal(size=(sh.n_coeffs(lmax), channels)) / (1 + np.arange(sh.n_coeffs(lmax)))[:, None]
    coeffs[0] += 10.0  # keep it positive-ish; projection does not require it but the image check does
    return coeffs


def test_projection_recovers_band_limited_coefficients():
    coeffs = band_limited(6)
    image = sample_on_grid(lambda d: sh.evaluate_basis(d, 6) @ coeffs, 128, 256, supersample=6)
    projected = sh.project_equirect(np.clip(image, 0, None), 8)
    np.testing.assert_allclose(projected[:49], coeffs, atol=2e-4)
    np.testing.assert_allclose(projected[49:], 0.0, atol=2e-4)


def test_projection_layout_matches_blender_environment_texture():
    """A map that is bright only at +X (centre column) / +Y (quarter to the left) / +Z (top)."""
    height, width = 64, 128
    for row, col, direction in (
        (height // 2, width // 2, [1, 0, 0]),
        (height // 2, width // 4, [0, 1, 0]),
        (0, 0, [0, 0, 1]),
    ):
        image = np.zeros((height, width, 1))
        image[row, col] = 1.0
        c = sh.project_equirect(image, 1)[:, 0]
        band1 = c[[3, 1, 2]]  # (x, y, z) components
        assert np.argmax(band1 * np.sign(np.array(direction) + 1e-9)) == int(np.argmax(direction)), (row, col)


def test_constant_map_projects_exactly():
    c = sh.project_equirect(np.full((37, 53, 2), 2.5), 10)  # odd, non-2:1 size on purpose
    np.testing.assert_allclose(c[0], 2.5 * math.sqrt(4 * math.pi), rtol=1e-14)
    np.testing.assert_allclose(c[1:], 0.0, atol=1e-13)


def test_one_pixel_and_non_2_to_1_maps_are_exact():
    one = sh.project_equirect(np.full((1, 1, 3), 0.7), 4)
    np.testing.assert_allclose(one[0], 0.7 * math.sqrt(4 * math.pi), rtol=1e-14)
    np.testing.assert_allclose(one[1:], 0.0, atol=1e-14)
    coeffs = band_limited(3)
    square = sample_on_grid(lambda d: sh.evaluate_basis(d, 3) @ coeffs, 96, 96, supersample=6)
    np.testing.assert_allclose(sh.project_equirect(square, 3), coeffs, atol=5e-4)


def test_solid_angles_sum_to_the_sphere():
    for h, w in ((1, 1), (7, 3), (512, 1024)):
        assert sh.equirect_solid_angles(h, w).sum() * w == pytest.approx(4 * np.pi, rel=1e-14)


def test_projection_rejects_bad_pixels():
    image = np.ones((8, 16, 3))
    image[2, 3, 1] = np.nan
    with pytest.raises(ValueError, match="sanitize"):
        sh.project_equirect(image, 2)
    image[2, 3, 1] = -1.0
    with pytest.raises(ValueError, match="sanitize"):
        sh.project_equirect(image, 2)
    with pytest.raises(ValueError, match="shape"):
        sh.project_equirect(np.ones((4, 4, 3, 2)), 2)


def test_float32_input_accumulates_in_float64():
    """Summing a large float32 map sequentially loses ~8%; the projection must not."""
    rng = np.random.default_rng(5)
    image = rng.uniform(0.0, 2.0, size=(2048, 4096, 1)).astype(np.float32)
    image[100, 100] = 3.0e4  # a sun
    c = sh.project_equirect(image, 2)
    weights = np.repeat(sh.equirect_solid_angles(2048, 4096), 4096).reshape(2048, 4096)
    exact = math.fsum((image[..., 0].astype(np.float64) * weights).ravel())
    assert c[0, 0] * math.sqrt(4 * math.pi) == pytest.approx(exact, rel=1e-12)


# --- rotation --------------------------------------------------------------------------------


def test_identity_is_exact():
    np.testing.assert_array_equal(sh.rotation_matrix(np.eye(3), 20), np.eye(441))


@pytest.mark.parametrize("lmax", [1, 2, 5, 20])
def test_rotation_is_orthogonal_composes_and_rotates_the_basis(lmax):
    a, b = random_rotation(), random_rotation()
    ma, mb, mab = sh.rotation_matrix(a, lmax), sh.rotation_matrix(b, lmax), sh.rotation_matrix(a @ b, lmax)
    n = sh.n_coeffs(lmax)
    np.testing.assert_allclose(ma @ ma.T, np.eye(n), atol=1e-12)
    np.testing.assert_allclose(ma @ mb, mab, atol=1e-12)
    d = random_directions(50)
    np.testing.assert_allclose(
        ma @ sh.evaluate_basis(d, lmax).T, sh.evaluate_basis(d @ a.T, lmax).T, atol=1e-11
    )


def test_z_fast_path_agrees_with_the_general_recurrence():
    angle = 0.83
    c, s = math.cos(angle), math.sin(angle)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    fast = sh.rotation_matrix(rz, 12)
    general = np.zeros_like(fast)
    for l, block in enumerate(sh._rotation_blocks(rz, 12)):
        general[l * l : (l + 1) ** 2, l * l : (l + 1) ** 2] = block
    np.testing.assert_allclose(fast, general, atol=1e-12)
    np.testing.assert_allclose(fast, sh.rotation_matrix_z(angle, 12), atol=0)


def test_rotation_agrees_with_projecting_the_rotated_image():
    lmax = 5
    coeffs = band_limited(lmax)
    r = random_rotation()
    # g(d) = f(R^T d), sampled on the grid and projected, against M @ c.
    rotated = sample_on_grid(lambda d: sh.evaluate_basis(d @ r, lmax) @ coeffs, 128, 256, supersample=6)
    np.testing.assert_allclose(
        sh.project_equirect(rotated, lmax), sh.rotation_matrix(r, lmax) @ coeffs, atol=3e-4
    )


def test_z_rotation_by_whole_pixels_equals_rolling_the_image():
    rng = np.random.default_rng(3)
    image = rng.uniform(0, 1, size=(32, 64, 3))
    shift = 5  # columns; phi decreases with the column, so rolling right turns by -shift * 2 pi / W
    rolled = np.roll(image, shift, axis=1)
    angle = -shift * 2 * np.pi / 64
    np.testing.assert_allclose(
        sh.project_equirect(rolled, 8),
        sh.rotation_matrix_z(angle, 8) @ sh.project_equirect(image, 8),
        atol=1e-12,
    )


def test_mapping_node_rotation_is_the_inverse_z_turn():
    np.testing.assert_allclose(
        sh.mapping_node_rotation(0.4) @ np.array([1.0, 0, 0]), [math.cos(0.4), -math.sin(0.4), 0]
    )


@pytest.mark.parametrize(
    "matrix", [np.diag([1.0, 1.0, -1.0]), 2 * np.eye(3), np.ones((3, 3)), np.eye(4), np.full((3, 3), np.nan)]
)
def test_bad_rotations_are_rejected(matrix):
    with pytest.raises(ValueError, match="rotation|3x3|NaN"):
        sh.rotation_matrix(matrix, 2)


# --- clamped cosine --------------------------------------------------------------------------


def test_clamped_cosine_zonal_factors():
    a = sh.clamped_cosine_zonal(10)
    expected = np.pi * np.array([1, 2 / 3, 1 / 4, 0, -1 / 24, 0, 1 / 64, 0, -1 / 128, 0, 7 / 1536])
    np.testing.assert_allclose(a, expected, rtol=1e-14, atol=1e-16)
    # Independent: A_l = 2 pi int_0^1 P_l(t) t dt (Funk-Hecke), by Gauss-Legendre (rounding ~1e-14).
    nodes, weights = np.polynomial.legendre.leggauss(40)
    t, w = 0.5 * (nodes + 1), 0.5 * weights
    big = sh.clamped_cosine_zonal(30)
    for l in range(31):
        p = np.polynomial.legendre.Legendre.basis(l)(t)
        assert big[l] == pytest.approx(2 * np.pi * np.sum(w * p * t), abs=5e-14)
    assert np.isfinite(sh.clamped_cosine_zonal(400)).all()  # no factorial overflow


def test_irradiance_of_a_constant_sky_is_pi_times_radiance():
    c = sh.project_equirect(np.full((16, 32, 3), 0.3), 4)
    e = sh.reconstruct(sh.irradiance(c), random_directions(10))
    np.testing.assert_allclose(e, np.pi * 0.3, rtol=1e-12)


def test_fibonacci_sphere_is_uniform():
    d = windowing.fibonacci_sphere(4000)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-15)
    assert np.abs(d.mean(axis=0)).max() < 1e-3
