"""The prefiltered environment (prt_addon.prefilter) against the brute force over every source
pixel (prefilter.reference), a constant light's closed form, the mirror level, and the turn of
the HDRI against the SH rotation's sense."""

from __future__ import annotations

import math

import numpy as np
import pytest

from prt_addon import prefilter, sh

# Named tolerances: a lookup against the brute force, relative to the brute force's value, under
# a sun 100 times the sky (6 degrees across) on a 256-pixel-wide map, roughness 0.2 to 1: measured
# at most 5.0% toward the sun (the level's texels and the linear blend between two levels'
# roughness), 3.2% elsewhere. Sharper lobes are narrower than this map's pixels, where the brute
# force itself is coarse.
NEAR_SUN = 0.06
TAIL = 0.04
# Roughness 0.05 toward the centre of a sun of 1 degree radius on a 1024-texel map (the lobe under
# a texel): the level at 0.05, summed over the rows about each texel, measured +0.8% against the
# brute force over every pixel.
SHARP_SUN = 0.02
# the same 0.9 and 1.6 degrees from the sun's centre (its rim, and the sky its tails light):
# measured -5.2% and +1.0%.
SHARP_RIM = 0.06


@pytest.fixture(scope="module")
def sky():
    h, w = 128, 256
    dirs = sh.equirect_directions(h, w)
    sun = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    image = np.full((h, w, 3), 0.5, dtype=np.float32)
    image[..., 2] += 0.4 * (dirs[..., 2] > 0)  # a bluer upper half
    image[dirs @ sun > math.cos(math.radians(3.0))] = (60.0, 50.0, 40.0)
    return image, sun, prefilter.prefilter(image)


@pytest.mark.parametrize("roughness", [0.2, 0.3, 0.45, 0.7, 1.0])
def test_lookups_match_the_brute_force_over_every_pixel(sky, roughness):
    image, sun, levels = sky
    near = [sun, sun + np.array([0.05, -0.03, 0.0])]
    far = [np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, -0.2]), np.array([-0.4, -0.6, 0.3])]
    for tolerance, directions in ((NEAR_SUN, near), (TAIL, far)):
        for d in directions:
            d = d / np.linalg.norm(d)
            got = prefilter.lookup(levels, d[None], roughness)[0]
            want = prefilter.reference(image, d, roughness)
            np.testing.assert_allclose(got, want, rtol=tolerance)


def test_a_constant_light_is_itself_at_every_roughness_and_the_mirror_is_the_image():
    image = np.full((32, 64, 3), 2.5, dtype=np.float32)
    levels = prefilter.prefilter(image)
    rng = np.random.default_rng(1)
    d = rng.normal(size=(50, 3))
    for r in (0.0, 0.05, 0.12, 0.33, 0.6, 1.0):
        np.testing.assert_allclose(prefilter.lookup(levels, d, r), 2.5, rtol=1e-5)
    ramp = np.random.default_rng(2).uniform(0.0, 1.0, size=(32, 64, 3)).astype(np.float32)
    mirror = prefilter.prefilter(ramp)
    centres = sh.equirect_directions(32, 64).reshape(-1, 3)
    np.testing.assert_allclose(prefilter.lookup(mirror, centres, 0.0), ramp.reshape(-1, 3), atol=1e-6)


def test_turning_the_light_turns_the_lookup_as_sh_rotation_does(sky):
    image, sun, levels = sky
    angle = 0.7
    c, s = math.cos(angle), math.sin(angle)
    turned_sun = np.array([c * sun[0] - s * sun[1], s * sun[0] + c * sun[1], sun[2]])
    np.testing.assert_allclose(
        prefilter.lookup(levels, turned_sun[None], 0.3, angle),
        prefilter.lookup(levels, sun[None], 0.3),
        rtol=1e-9,
    )
    # the SH of the image turned by the same angle is brightest toward the turned sun
    coeffs = sh.rotation_matrix_z(angle, 6) @ sh.project_equirect(image, 6)
    candidates = np.stack([sun, turned_sun])
    values = sh.evaluate_basis(candidates, 6) @ coeffs[:, 0]
    assert values[1] > 2.0 * values[0]


def test_bad_environments_are_refused():
    with pytest.raises(ValueError, match="equirect"):
        prefilter.prefilter(np.zeros((10, 20)))
    bad = np.ones((8, 16, 3))
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="sanitize"):
        prefilter.prefilter(bad)


def test_a_sharp_lobe_blends_the_mirror_and_the_next_level_by_its_tails():
    """Toward the centre of a sun two degrees across on a 1024-texel map, roughness 0.05 (a lobe
    of half-weight radius 0.29 degrees, under a texel; 7.6% of its weight beyond the sun's rim):
    within :data:`SHARP_SUN` of the brute force over every pixel, where a blend linear in
    roughness (half the roughness-0.1 level, a lobe 1.15 degrees across) lost a fifth of it."""
    h, w = 512, 1024
    dirs = sh.equirect_directions(h, w)
    sun = np.array([0.2, -0.4, 0.7]) / np.linalg.norm([0.2, -0.4, 0.7])
    image = np.full((h, w, 3), 0.3, dtype=np.float32)
    image[dirs @ sun > math.cos(math.radians(1.0))] = (900.0, 600.0, 300.0)
    levels = prefilter.prefilter(image)
    want = prefilter.reference(image, sun, 0.05)
    got = prefilter.lookup(levels, sun[None], 0.05)[0]
    print(f"roughness 0.05 toward a small sun against the brute force: {got[0] / want[0] - 1:+.1%}")
    np.testing.assert_allclose(got, want, rtol=SHARP_SUN)
    # its rim, and the sky beside it (the sun's tails)
    side = np.cross(sun, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    for degrees in (0.9, 1.6):
        d = math.cos(math.radians(degrees)) * sun + math.sin(math.radians(degrees)) * side
        np.testing.assert_allclose(
            prefilter.lookup(levels, d[None], 0.05)[0], prefilter.reference(image, d, 0.05), rtol=SHARP_RIM
        )
    linear = (
        0.5 * prefilter.lookup(levels, sun[None], 0.0)[0] + 0.5 * prefilter.lookup(levels, sun[None], 0.1)[0]
    )
    assert (linear < 0.85 * want).all()
    # between blurred levels the blend stays within the levels about it
    r = np.array([0.12, 0.45, 0.9])
    lo = prefilter.lookup(levels, np.repeat(sun[None], 3, 0), np.array([0.1, 0.4, 0.85]))
    hi = prefilter.lookup(levels, np.repeat(sun[None], 3, 0), np.array([0.15, 0.5, 1.0]))
    mid = prefilter.lookup(levels, np.repeat(sun[None], 3, 0), r)
    assert ((mid <= np.maximum(lo, hi) + 1e-9) & (mid >= np.minimum(lo, hi) - 1e-9)).all()
