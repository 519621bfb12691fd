"""Where a prefiltered lookup reads: the GGX lobe's mean direction, not the mirror one.

At grazing views the GGX lobe's reflected directions are cut by the horizon and its peak turns
toward the normal; a lookup along the mirror direction ``R`` then reads the horizon where the
lobe sees the sky above it. :attr:`principled.LobeTable.lookup_angle` tabulates the lobe's
mean direction; these tests hold it to an independent quadrature of the BRDF and the lookup
it gives to the brute-force integral of the lobe against a sky over a dark ground.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import ggx_on_grid

from prt_addon import prefilter, sh
from prt_addon import principled as brdf
from prt_addon.methods.glossy import sharp

WHITE_METAL = (1.0, 1.0, 1.0)  # F0 = 1 with a white tint: F = 1, the bare GGX lobe


def _mean_angle_brute_force(mu_o: float, roughness: float, n: int = 1500) -> float:
    """The polar angle of the single-scatter lobe's mean incident direction (F = 1) on a
    uniform (cos theta_i, phi) grid of incident directions (:func:`helpers.ggx_on_grid`):
    independent of the half-vector quadrature the table integrates over."""
    wi, f_cos = ggx_on_grid(mu_o, roughness, n)
    mean = f_cos @ wi
    return math.atan2(-mean[0], mean[2])


# Measured: at most 0.28 degrees from the brute force at these roughnesses and view cosines (the
# grids' own error); the tolerance is 0.5 degrees, a fiftieth of the turn at roughness 0.4 and
# mu 0.1 (25 degrees).
@pytest.mark.parametrize("roughness", [0.2, 0.4, 0.7])
@pytest.mark.parametrize("k", [1, 6, 14, 20])
def test_the_lookup_angle_is_the_lobes_mean_direction(roughness, k):
    table = brdf.lobe_table(brdf.Principled(WHITE_METAL, 1.0, roughness), 0)
    mu = float(brdf.MU_GRID[k])
    want = _mean_angle_brute_force(mu, roughness)
    assert math.degrees(float(table.lookup_angle[k])) == pytest.approx(math.degrees(want), abs=0.5)
    assert table.lookup_angle[k] <= math.acos(mu) + 1e-9  # toward the normal, never past R


def test_a_sharp_lobe_reads_along_the_mirror_direction_between_the_grid_cosines():
    # the turn is interpolated, not the angle: between two cosines acos is not linear, and a
    # roughness-0.05 lobe is a fraction of a degree wide
    table = brdf.lobe_table(brdf.Principled(WHITE_METAL, 1.0, 0.05), 0)
    mu = np.linspace(0.05, 1.0, 997)
    gap = np.degrees(table.turn_at(mu))
    assert np.all(table.lookup_turn >= -1e-9)  # the mean direction is never beyond R
    assert gap.max() < 0.1  # the horizon's cut at the most grazing views
    assert gap[mu > 0.3].max() < 0.01  # elsewhere along R: interpolating the angle was 0.9 degrees off
    assert table.lookup_turn[-1] == pytest.approx(0.0, abs=1e-6)  # normal view: the normal


def test_the_lookup_direction_lies_between_the_normal_and_the_mirror_direction():
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    reflect = np.array([[math.sin(1.2), 0.0, math.cos(1.2)], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    got = brdf.lookup_direction(normals, reflect, np.array([0.3, 0.3, math.pi / 2]))
    np.testing.assert_allclose(got[0], [math.sin(0.9), 0.0, math.cos(0.9)], atol=1e-12)
    np.testing.assert_allclose(got[1], [0.0, 0.0, 1.0], atol=1e-12)  # R is the normal: R
    np.testing.assert_allclose(got[2], [1.0, 0.0, 0.0], atol=1e-12)  # turned all the way
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)


def _sky(directions):
    """A bright sky over a dark ground: 0.2 below the horizon, rising to 6 at the zenith."""
    z = np.asarray(directions, dtype=np.float64)[..., 2]
    value = np.where(z > 0.0, 1.0 + 5.0 * np.sqrt(np.clip(z, 0.0, 1.0)), 0.2)
    return np.repeat(value[..., None], 3, axis=-1)


# Measured at roughness 0.4 (gold's case in glossy_cycles), E(mu) PF against the brute force of
# the lobe against the same sky: along R 33% low at mu 0.2, 18% at 0.35 and 1% at 0.8; along
# the lobe's mean direction at most 3.8% (blue at mu 0.2), 1.1% and 0.4%. Tolerance 6%.
@pytest.mark.parametrize("mu", [0.2, 0.35, 0.8])
def test_the_lookup_at_a_grazing_view_matches_the_brute_force_lobe(mu):
    image = _sky(sh.equirect_directions(128, 256)).astype(np.float32)
    levels = prefilter.prefilter(image)
    gold = brdf.Principled((1.0, 0.766, 0.336), 1.0, 0.4)
    row = (
        *gold.base_color,
        gold.metallic,
        gold.roughness,
        gold.ior,
        gold.specular_ior_level,
        *gold.specular_tint,
    )
    normal = np.array([0.0, 0.0, 1.0])
    view = np.array([math.sqrt(1 - mu * mu), 0.0, mu])
    want = brdf.specular_reference(gold, view, normal, _sky, n_u=256, n_phi=128)
    rows = np.array([row])
    reflect = (2 * mu * normal - view)[None]
    open_bits = np.full((1, 6 * sharp.GRID * sharp.GRID // 32), 0xFFFFFFFF, dtype=np.uint32)
    got = sharp.specular(
        open_bits, sharp.GRID, rows, np.array([0.4]), reflect, np.array([mu]),
        lambda d, r: prefilter.lookup(levels, d, r), normal[None],
    )[0]  # fmt: skip
    assert got == pytest.approx(want, rel=0.06)
