"""The SH core on the 8 real HDRIs of the bpy wheel: irradiance against brute force, band-limit
choice, ringing and deringing (engine only; slow)."""

import math
import warnings

import numpy as np
import pytest
from helpers import bundled_hdris

from prt_addon import envmap, sh, windowing
from prt_addon.bases import bandlimit

pytestmark = pytest.mark.slow
MAPS = bundled_hdris()
LMAXES = (1, 2, 4, 6, 8)
SUNS = ("city", "interior", "sunrise")


@pytest.fixture(scope="module")
def hdris():
    if len(MAPS) != 8:
        pytest.fail(f"expected the 8 HDRIs of the bpy wheel, found {sorted(MAPS)}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", envmap.EnvmapWarning)
        return {name: envmap.load(path) for name, path in MAPS.items()}


@pytest.fixture(scope="module")
def normals():
    return windowing.fibonacci_sphere(256)


def relative_rms(estimate, reference):
    return float(np.sqrt(((estimate - reference) ** 2).sum() / (reference**2).sum()))


@pytest.mark.slow
def test_irradiance_against_brute_force_for_every_hdri(hdris, normals, capsys):
    rows = []
    for name, image in hdris.items():
        reference = sh.irradiance_reference(image, normals)
        coeffs = sh.project_equirect(image, max(LMAXES))
        errors = [
            relative_rms(sh.reconstruct(sh.irradiance(coeffs[: (l + 1) ** 2]), normals), reference)
            for l in LMAXES
        ]
        choice = bandlimit.choose_lmax(image, 0.01)
        rows.append((name, errors, choice))
        # Truncation error falls with lmax (odd bands >= 3 add nothing: A_l = 0).
        assert all(b <= a * 1.001 for a, b in zip(errors, errors[1:], strict=False)), (name, errors)
        assert errors[1] < 0.10, name  # 9 coefficients: under 10% for every bundled map
        assert errors[-1] < 0.015, name  # lmax 8: under 1.5%
        # The Parseval estimate tracks the brute-force error (it is an upper bound up to the
        # pixel-centre versus pixel-integral difference of the reference).
        for lmax, err in zip(LMAXES, errors, strict=True):
            assert choice.errors[lmax] >= 0.9 * err - 1e-3, (name, lmax)
            assert choice.errors[lmax] <= 1.5 * err + 0.004, (name, lmax)
    with capsys.disabled():
        print("\nirradiance relative RMS error (%) against brute force, 256 normals; lmax for 1%:")
        print("hdri       " + " ".join(f"l={l:<5d}" for l in LMAXES) + " lmax(1%)")
        for name, errors, choice in rows:
            print(f"{name:10s} " + " ".join(f"{100 * e:<7.2f}" for e in errors) + f" {choice.lmax}")


def test_band_choice_is_the_smallest_meeting_the_target(hdris):
    for image in hdris.values():
        for target in (0.05, 0.02, 0.01):
            choice = bandlimit.choose_lmax(image, target)
            if choice.reached:
                assert choice.errors[choice.lmax] <= target
                assert choice.lmax == 0 or choice.errors[choice.lmax - 1] > target
            assert choice.band_fraction.sum() <= 1.0 + 1e-12
        radiance = bandlimit.choose_lmax(image, 0.5, kind="radiance")
        assert np.all(np.diff(radiance.errors) <= 1e-15)


def test_reconstruction_converges_as_lmax_grows(hdris):
    image = hdris["forest"]
    h, w = image.shape[:2]
    directions = sh.equirect_directions(h, w)[::4, ::4].reshape(-1, 3)
    weights = np.repeat(sh.equirect_solid_angles(h, w)[::4], w // 4)
    target = image[::4, ::4].reshape(-1, 3)
    coeffs = sh.project_equirect(image, 32)
    errors = []
    for lmax in (2, 4, 8, 16, 32):
        rec = sh.reconstruct(coeffs[: (lmax + 1) ** 2], directions)
        errors.append(
            math.sqrt((weights[:, None] * (rec - target) ** 2).sum() / (weights[:, None] * target**2).sum())
        )
    assert all(b < a for a, b in zip(errors, errors[1:], strict=False)), errors


@pytest.mark.parametrize("name", SUNS)
def test_deringing_keeps_lighting_non_negative_and_dc_unchanged(hdris, normals, name):
    lmax = 8
    coeffs = sh.project_equirect(hdris[name], lmax)
    dense = np.concatenate(
        [
            windowing.fibonacci_sphere(60000, rotation=sh.mapping_node_rotation(0.3)),
            sh.equirect_directions(64, 128).reshape(-1, 3),
        ]
    )
    raw = sh.reconstruct(coeffs, dense)
    assert raw.min() < 0  # a sun rings
    w = windowing.dering_window(coeffs)
    assert w[0] == 1.0 and np.any(w < 1)
    deringed = windowing.apply_window(coeffs, w)
    np.testing.assert_array_equal(deringed[0], coeffs[0])  # DC unchanged
    assert sh.reconstruct(deringed, dense).min() >= 0.0
    for kind in ("hann", "lanczos"):  # they shrink the negative lobes but need not remove them
        smoothed = sh.reconstruct(coeffs, dense, window=windowing.window(kind, lmax))
        assert smoothed.min() > raw.min()
    # What deringing costs in irradiance accuracy (reported; bounded here).
    reference = sh.irradiance_reference(hdris[name], normals)
    plain = relative_rms(sh.reconstruct(sh.irradiance(coeffs), normals), reference)
    cost = relative_rms(sh.reconstruct(sh.irradiance(deringed), normals), reference)
    assert cost < 0.12, (name, plain, cost)
    print(
        f"{name}: irradiance error {100 * plain:.2f}% plain, {100 * cost:.2f}% deringed, window {np.round(w, 3)}"
    )


def test_dering_needs_nothing_for_smooth_lighting():
    coeffs = np.zeros((9, 3))
    coeffs[0] = 1.0
    coeffs[2] = 0.1  # a gentle gradient stays positive
    assert np.all(windowing.dering_window(coeffs) == 1.0)
    with pytest.raises(ValueError, match="negative mean"):
        windowing.dering_window(-coeffs)


def test_windows():
    for kind in windowing.WINDOWS:
        w = windowing.window(kind, 6, strength=0.01)
        assert w[0] == 1.0 and np.all(np.diff(w) <= 1e-15) and np.all(w >= 0)
    with pytest.raises(ValueError, match="unknown window"):
        windowing.window("gauss", 3)
