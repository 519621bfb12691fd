"""prt_addon.texturing against its definitions: bilinear sampling written out point by point,
sRGB's closed form, HSV conversions, Mix blend modes and the Color Ramp at known points; the hard
cases (texel edges, wrap-around, outside CLIP, NaN coordinates, 1x1 images, float32)."""

import math

import numpy as np
import pytest

from prt_addon import texturing

ATOL = 1e-12  # float64 arithmetic on the same formulas


@pytest.fixture
def image():
    rng = np.random.default_rng(3)
    return rng.uniform(0.0, 1.0, size=(5, 7, 4))


@pytest.mark.parametrize("extension", ["REPEAT", "EXTEND"])
def test_linear_sampling_matches_the_pointwise_definition(image, extension):
    rng = np.random.default_rng(4)
    uv = rng.uniform(-1.5, 2.5, size=(200, 2))
    uv[:4] = [[0.0, 0.0], [1.0, 1.0], [0.5 / 7, 0.5 / 5], [1.0 - 1e-9, 0.0]]  # corners and a centre
    fast = texturing.sample_image(image, uv, extension=extension)
    slow = np.array([texturing.sample_image_reference(image, u, v, extension=extension) for u, v in uv])
    np.testing.assert_allclose(fast, slow, atol=ATOL)


def test_a_texel_centre_gives_that_texel_and_closest_holds_it(image):
    j, i = 3, 5
    centre = [[(i + 0.5) / 7, (j + 0.5) / 5]]
    np.testing.assert_allclose(texturing.sample_image(image, centre)[0], image[j, i], atol=ATOL)
    inside = [[(i + 0.9) / 7, (j + 0.1) / 5]]
    np.testing.assert_allclose(texturing.sample_image(image, inside, interpolation="Closest")[0], image[j, i])


def test_extensions_outside_the_unit_square(image):
    uv = np.array([[1.25, 0.5], [-0.25, 0.5]])
    clip = texturing.sample_image(image, uv, extension="CLIP")
    np.testing.assert_array_equal(clip, 0.0)
    repeat = texturing.sample_image(image, uv, extension="REPEAT")
    np.testing.assert_allclose(repeat, texturing.sample_image(image, uv - np.floor(uv)), atol=ATOL)
    mirror = texturing.sample_image(image, [[1.25, 0.5]], extension="MIRROR", interpolation="Closest")
    np.testing.assert_allclose(
        mirror[0], texturing.sample_image(image, [[0.75, 0.5]], interpolation="Closest")[0]
    )


def test_bad_coordinates_and_tiny_images():
    one = np.full((1, 1, 3), 0.25, dtype=np.float32)  # float32 in, float64 out
    out = texturing.sample_image(one, [[np.nan, 0.5], [0.3, np.inf], [7.7, -3.2]])
    assert out.dtype == np.float64
    np.testing.assert_allclose(out, [[0, 0, 0], [0, 0, 0], [0.25, 0.25, 0.25]])
    with pytest.raises(ValueError, match="shape"):
        texturing.sample_image(np.zeros((0, 4, 3)), [[0.5, 0.5]])
    with pytest.raises(ValueError, match="extension"):
        texturing.sample_image(one, [[0.5, 0.5]], extension="WRAP")


def test_srgb_decoding_closed_form():
    values = np.array([0.0, 0.04045, 0.5, 1.0])
    expected = [0.0, 0.04045 / 12.92, ((0.5 + 0.055) / 1.055) ** 2.4, 1.0]
    np.testing.assert_allclose(texturing.srgb_to_linear(values), expected, atol=ATOL)
    # continuous at the joint of the two pieces (within float rounding of the standard's constants)
    below, above = texturing.srgb_to_linear(np.array([0.04045 - 1e-9, 0.04045 + 1e-9]))
    assert abs(above - below) < 1e-6


def test_hue_saturation_value_known_points():
    red = np.array([[1.0, 0.0, 0.0]])
    np.testing.assert_allclose(texturing.hue_saturation_value(red), red, atol=ATOL)  # defaults: identity
    green = texturing.hue_saturation_value(red, hue=0.5 + 1.0 / 3.0)
    np.testing.assert_allclose(green, [[0.0, 1.0, 0.0]], atol=1e-9)
    grey = texturing.hue_saturation_value(np.array([[0.8, 0.4, 0.2]]), saturation=0.0)
    np.testing.assert_allclose(grey, [[0.8, 0.8, 0.8]], atol=1e-9)  # value is the largest channel
    half = texturing.hue_saturation_value(red, hue=0.5 + 1.0 / 3.0, factor=0.5)
    np.testing.assert_allclose(half, [[0.5, 0.5, 0.0]], atol=1e-9)
    rng = np.random.default_rng(5)
    colours = rng.uniform(0.0, 1.0, size=(100, 3))
    np.testing.assert_allclose(texturing.hue_saturation_value(colours), colours, atol=1e-12)


def test_mix_modes_at_full_and_half_factor():
    a = np.array([[0.2, 0.6, 0.9]])
    b = np.array([[0.5, 0.25, 0.0]])
    expected = {
        "MIX": b,
        "MULTIPLY": a * b,
        "ADD": a + b,
        "SUBTRACT": a - b,
        "SCREEN": 1 - (1 - a) * (1 - b),
        "DIFFERENCE": np.abs(a - b),
        "DARKEN": np.minimum(a, b),
        "LIGHTEN": np.maximum(a, b),
        "DIVIDE": [[0.4, 2.4, 0.9]],  # a / 0 keeps a
        "OVERLAY": [[2 * 0.2 * 0.5, 1 - 2 * 0.4 * 0.75, 1 - 2 * 0.1 * 1.0]],
    }
    assert set(expected) == set(texturing.BLEND_MODES)
    for mode, full in expected.items():
        np.testing.assert_allclose(texturing.mix(mode, 1.0, a, b), full, atol=ATOL, err_msg=mode)
        np.testing.assert_allclose(texturing.mix(mode, 0.5, a, b), (a + np.asarray(full)) / 2, atol=ATOL)
    np.testing.assert_allclose(texturing.mix("ADD", 1.0, a, b, clamp=True), np.clip(a + b, 0, 1))
    np.testing.assert_allclose(texturing.mix("MIX", 2.0, a, b), b)  # the factor is clamped
    np.testing.assert_allclose(texturing.mix("MIX", 2.0, a, b, clamp_factor=False), 2 * b - a, atol=ATOL)
    with pytest.raises(ValueError, match="HUE"):
        texturing.mix("HUE", 1.0, a, b)


def test_color_ramp_stops_and_between():
    positions = [0.8, 0.2, 0.5]  # unsorted, as an artist may add stops
    colours = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    f = np.array([-1.0, 0.2, 0.35, 0.5, 0.65, 0.8, 2.0, np.nan])
    linear = texturing.color_ramp(f, positions, colours)
    np.testing.assert_allclose(
        linear,
        [[1, 0, 0], [1, 0, 0], [0.5, 0.5, 0], [0, 1, 0], [0, 0.5, 0.5], [0, 0, 1], [0, 0, 1], [1, 0, 0]],
        atol=1e-12,
    )
    ease = texturing.color_ramp([0.35], positions, colours, "EASE")
    np.testing.assert_allclose(ease, [[0.5, 0.5, 0.0]], atol=1e-12)  # the smoothstep's midpoint
    quarter = texturing.color_ramp([0.275], positions, colours, "EASE")
    t = 0.25 * 0.25 * (3 - 2 * 0.25)
    np.testing.assert_allclose(quarter, [[1 - t, t, 0.0]], atol=1e-12)
    constant = texturing.color_ramp([0.1, 0.2, 0.49, 0.5, 0.99], positions, colours, "CONSTANT")
    np.testing.assert_allclose(constant, [[1, 0, 0], [1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(ValueError, match="B_SPLINE"):
        texturing.color_ramp([0.5], positions, colours, "B_SPLINE")


def test_luminance_weights_sum_to_one():
    np.testing.assert_allclose(texturing.luminance(np.ones((2, 3))), [1.0, 1.0], atol=1e-12)


def test_invert_gamma_bright_contrast():
    c = np.array([[0.25, 0.5, 0.0]])
    np.testing.assert_allclose(texturing.invert(c), 1 - c)
    np.testing.assert_allclose(texturing.gamma(c, 2.0), c**2)
    np.testing.assert_allclose(texturing.bright_contrast(c, 0.1, 0.0), c + 0.1)
    np.testing.assert_allclose(texturing.bright_contrast(c, 0.0, 1.0), np.maximum(2 * c - 0.5, 0.0))


def test_separate_color_and_math_follow_blenders_definitions():
    """Separate Color: RGB gives the channels, HSV the Hue/Saturation/Value of known colours,
    HSL is refused; Math: the operations glTF's importer writes (multiply by a factor) and
    Blender's safe division and power, Clamp last."""
    rgb = np.array([[1.0, 0.0, 0.0], [0.0, 0.5, 1.0], [0.2, 0.2, 0.2]])
    np.testing.assert_array_equal(texturing.separate_color(rgb, "RGB"), rgb)
    hsv = texturing.separate_color(rgb, "HSV")
    np.testing.assert_allclose(hsv[0], [0.0, 1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(hsv[1], [7.0 / 12.0, 1.0, 1.0], atol=1e-12)  # 210 degrees
    np.testing.assert_allclose(hsv[2], [0.0, 0.0, 0.2], atol=1e-12)
    with pytest.raises(ValueError, match="HSL"):
        texturing.separate_color(rgb, "HSL")
    a = np.array([0.5, -2.0, 3.0, 0.0])
    b = np.array([0.5, 0.5, 0.0, 2.0])
    np.testing.assert_allclose(texturing.math("MULTIPLY", a, b), [0.25, -1.0, 0.0, 0.0])
    np.testing.assert_allclose(texturing.math("DIVIDE", a, b), [1.0, -4.0, 0.0, 0.0])
    np.testing.assert_allclose(texturing.math("POWER", a, b), [math.sqrt(0.5), 0.0, 1.0, 0.0])
    np.testing.assert_allclose(texturing.math("POWER", np.array([-2.0]), np.array([3.0])), [-8.0])
    np.testing.assert_allclose(texturing.math("ADD", a, b, clamp=True), [1.0, 0.0, 1.0, 1.0])
    np.testing.assert_allclose(texturing.math("MINIMUM", a, b), np.minimum(a, b))
    with pytest.raises(ValueError, match="SINE"):
        texturing.math("SINE", a, b)
