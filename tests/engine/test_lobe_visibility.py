"""The lookup's shadowing ``v(R)`` (``methods/glossy/sharp.py``): its taps against the GGX lobe's
weight in closed form, its World weighting against a dense quadrature of the lobe's light, and
its edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from prt_addon import prefilter
from prt_addon import principled as brdf
from prt_addon import sh as shmath
from prt_addon.methods.glossy import sharp

UP = np.array([[0.0, 0.0, 1.0]])
ORIGIN = np.zeros((1, 3))


def _bits(blocked):
    """One vertex at the origin facing +Z, its bits on the 32-grid from ``blocked(d) -> bool``."""
    words, _ = sharp.trace(
        ORIGIN, UP, lambda origins, d: blocked(np.asarray(d, dtype=np.float64)), n=sharp.GRID
    )
    return words


def _lobe_directions(roughness, n_u=256, n_phi=64):
    """Reflected directions of the GGX lobe about +Z with the normal and view along it (the
    prefiltering's lobe), equally weighted: the half vector's ``tan^2`` at the midpoints of its
    distribution ``t / (alpha^2 + t)``, those below the horizon left out."""
    a = float(brdf.alpha(roughness))
    u = (np.arange(n_u) + 0.5) / n_u
    theta_h = np.arctan(a * np.sqrt(u / (1.0 - u)))
    phi = 2.0 * math.pi * (np.arange(n_phi) + 0.5) / n_phi
    th, ph = np.meshgrid(theta_h, phi, indexing="ij")
    h = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1).reshape(-1, 3)
    d = 2.0 * h[:, 2:3] * h - np.array([0.0, 0.0, 1.0])
    return d[d[:, 2] > 0.0]


@pytest.mark.parametrize("share", [0.3, 0.5, 0.8])
def test_the_rings_follow_the_ggx_lobes_weight(share):
    """Under a uniform World, a cone about R blocked beyond the angle holding ``share`` of the GGX
    lobe's weight (closed form: ``tan^2(theta / 2) = alpha^2 q / (1 - q)``) leaves ``share`` of
    the lobe seen: within half a ring's share (the rings quantise it) and the bilinear edge."""
    roughness = 0.4
    a = float(brdf.alpha(roughness))
    cone = 2.0 * math.atan(a * math.sqrt(share / (1.0 - share)))
    words = _bits(lambda d: d[:, 2] < math.cos(cone))
    v = sharp.lobe_visibility(words, sharp.GRID, UP, [roughness], UP)[0]
    assert abs(v - share) <= 0.5 / sharp.RINGS + 0.03, v


# |v - the lobe's seen share of light| where the lobe's bright half is blocked: the rings' six
# azimuths, the bits' bilinear edge and the weighting level's blur; measured 0.033 to 0.058 over
# the edge's azimuths below (0.079 with the edge through two taps, at 0 degrees).
WEIGHTED_TOLERANCE = 0.07


@pytest.mark.parametrize("azimuth", [7.0, 20.0, 45.0])
def test_the_taps_weigh_the_light_where_the_bright_half_of_the_lobe_is_blocked(azimuth):
    """A World ten times brighter on the blocked side of a plane through R than on the open one:
    the share of the lobe's light that is seen (1/11 by symmetry; here by a dense quadrature of
    the lobe against the World and exact visibility) within :data:`WEIGHTED_TOLERANCE`, where the
    share of its directions (the unweighted taps) is a half."""
    roughness = 0.4
    edge = np.array([math.cos(math.radians(azimuth)), math.sin(math.radians(azimuth)), 0.0])
    dirs = shmath.equirect_directions(64, 128)
    image = np.where((dirs @ edge)[..., None] > 0.0, 10.0, 1.0) * np.ones(3)
    levels = prefilter.prefilter(image.astype(np.float32))
    words = _bits(lambda d: d @ edge > 0.0)

    def lookup(directions, r):
        return prefilter.lookup(levels, directions, r)

    got = sharp.lobe_visibility(words, sharp.GRID, UP, [roughness], UP, lookup)[0]
    d = _lobe_directions(roughness)
    light = np.where(d @ edge > 0.0, 10.0, 1.0)  # the World the image samples
    want = float((light * (d @ edge <= 0.0)).sum() / light.sum())
    assert abs(want - 1.0 / 11.0) < 0.01  # the quadrature itself
    assert abs(got - want) < WEIGHTED_TOLERANCE, (got, want)
    plain = sharp.lobe_visibility(words, sharp.GRID, UP, [roughness], UP)[0]
    assert abs(plain - 0.5) < 0.05


def test_edge_cases_of_the_taps():
    """A black World weighs the taps equally; a mirror reads the bits at R; a vertex whose every
    tap is below its horizon reads the bits at R; a lobe wider than the hemisphere stays in
    [0, 1]; each tap's weighting level is a blurred level's own roughness."""
    words = _bits(lambda d: d[:, 0] > 0.0)

    def black(directions, r):
        return np.zeros((len(directions), 3))

    plain = sharp.lobe_visibility(words, sharp.GRID, UP, [0.4], UP)
    assert sharp.lobe_visibility(words, sharp.GRID, UP, [0.4], UP, black) == pytest.approx(plain)
    toward_open = np.array([[-0.6, 0.0, 0.8]])
    toward_blocked = np.array([[0.6, 0.0, 0.8]])
    assert sharp.lobe_visibility(words, sharp.GRID, toward_open, [0.0], UP)[0] == pytest.approx(1.0)
    assert sharp.lobe_visibility(words, sharp.GRID, toward_blocked, [0.0], UP)[0] == pytest.approx(0.0)
    below = np.array([[0.0, 0.0, -1.0]])  # every tap of a sharp lobe about -Z is below +Z's horizon
    assert sharp.lobe_visibility(words, sharp.GRID, toward_open, [0.05], below)[0] == pytest.approx(1.0)
    wide = sharp.lobe_visibility(words, sharp.GRID, toward_open, [1.0], UP)[0]
    assert 0.0 <= wide <= 1.0
    levels = sharp.weight_roughness(np.array([0.0, 0.05, 0.4, 1.0]))
    assert set(levels.tolist()) <= set(prefilter.ROUGHNESS_LEVELS[1:])
    assert levels[2] == pytest.approx(0.15)


def _blocked_share(roughness, inside):
    """The share of the GGX lobe about +Z (dense quadrature) in the blocked set ``inside(d)``."""
    d = _lobe_directions(roughness)
    return float(inside(d).mean())


@pytest.mark.parametrize("share", [0.4, 0.6])
def test_the_blocked_part_scales_by_the_sharp_lobes_blocked_share_over_the_wide_ones(share):
    """An occluder filling a cone about R that holds ``share`` of the SH lobe's weight (roughness
    0.3) and all of the sharp lobe's (0.05): the scale is the ratio of the two lobes' blocked
    shares by a dense quadrature, within half a ring's share of the wide lobe's (the rings
    quantise it) and the bilinear edge."""
    sharp_r, wide_r = 0.05, 0.3
    a = float(brdf.alpha(wide_r))
    cone = 2.0 * math.atan(a * math.sqrt(share / (1.0 - share)))

    def inside(d):
        return d[:, 2] >= math.cos(cone)

    words = _bits(inside)
    got = sharp.blocked_scale(words, sharp.GRID, UP, [sharp_r], [wide_r], UP)[0]
    sharp_blocked, wide_blocked = _blocked_share(sharp_r, inside), _blocked_share(wide_r, inside)
    assert sharp_blocked == pytest.approx(1.0, abs=1e-3) and wide_blocked == pytest.approx(share, abs=0.01)
    want = sharp_blocked / wide_blocked
    assert abs(sharp_blocked / got - wide_blocked) <= 0.5 / sharp.RINGS + 0.03, (got, want)


def test_edge_cases_of_the_blocked_scale():
    """1 where the lookup's roughness is the SH lobe's or there is no lookup, and where both
    lobes are blocked alike (all, or half through R); 0 where nothing blocks the sharp lobe; at
    most :data:`BLOCKED_SCALE_MAX` where the sharp lobe is blocked and the wide one barely."""
    half = _bits(lambda d: d[:, 0] > 0.0)
    everything = _bits(lambda d: np.ones(len(d), dtype=bool))
    nothing = _bits(lambda d: np.zeros(len(d), dtype=bool))

    def scale(words, own, lobe):
        return sharp.blocked_scale(words, sharp.GRID, UP, [own], [lobe], UP)[0]

    assert scale(half, 0.3, 0.3) == 1.0 and scale(half, -1.0, 0.3) == 1.0 and scale(half, 0.4, 0.3) == 1.0
    assert scale(everything, 0.05, 0.3) == pytest.approx(1.0)
    assert scale(half, 0.05, 0.3) == pytest.approx(1.0, abs=0.05)
    assert scale(nothing, 0.05, 0.3) == pytest.approx(0.0)
    tiny = _bits(lambda d: d[:, 2] > math.cos(math.radians(6.0)))  # inside the wide lobe's first ring
    assert scale(tiny, 0.0, 0.6) == pytest.approx(sharp.BLOCKED_SCALE_MAX)
    many = np.repeat(half, 3, axis=0)
    out = sharp.blocked_scale(
        many, sharp.GRID, np.repeat(UP, 3, axis=0), [0.05, 0.3, -1.0], 0.3, np.repeat(UP, 3, axis=0)
    )
    assert out[1] == 1.0 and out[2] == 1.0 and np.isfinite(out).all()
