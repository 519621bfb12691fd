"""Metal on metal: a blocked direction that meets a metal brings the metal's specular reflection
of the light reaching it (prt_addon.methods.glossy.bounces), checked against the Principled
lobe by brute force (principled.specular_reference) and against an explicit per-hit sum."""

from __future__ import annotations

import numpy as np
import pytest

from prt_addon import principled as brdf
from prt_addon import sh
from prt_addon.methods.glossy import bounce_rows, bounces

GOLD = (1.0, 0.766, 0.336, 1.0, 0.5, 1.5, 0.5, 1.0, 1.0, 1.0)  # Base Color, Metallic 1, ...
LMAX = 4
#: A triangle in the z = 0 plane facing +Z, its vertex normals tilted (smooth shading).
POINTS = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
FACE_UP = np.tile([0.0, 0.0, 1.0], (3, 1))


def _light(seed=0, lmax=LMAX):
    rng = np.random.default_rng(seed)
    light = rng.normal(size=(sh.n_coeffs(lmax), 3)) * 0.3
    light[0] += 2.0
    return light


@pytest.mark.parametrize(("roughness", "tolerance"), [(0.3, 0.09), (0.5, 0.03), (0.8, 0.03)])
@pytest.mark.parametrize("theta", [0.0, 0.5, 1.0])
def test_a_hit_reflects_the_light_as_the_principled_lobe_by_brute_force(roughness, tolerance, theta):
    """Under a band-limited light the row's product is the lobe's integral against it
    (Parseval), so it meets a half-vector quadrature of the same BRDF within the lobe table's
    truncation at lmax 6: 3% from roughness 0.5, 9% at 0.3 (measured 7.8%: the truncated lobe,
    rescaled to its albedo, is the one relighting uses)."""
    row = np.array(GOLD)
    row[4] = roughness
    bounce = bounces.SpecularBounce(POINTS, FACE_UP, [[0, 1, 2]], row[None], 6)
    light = _light(lmax=6)
    light[sh.n_coeffs(2) :] = 0.0  # a smooth light: the lobe's ringing below the horizon sees little
    to_origin = np.array([np.sin(theta), 0.0, np.cos(theta)])
    rows = bounce.rows(np.array([0]), np.array([0.2]), np.array([0.3]), -to_origin[None])
    got = np.einsum("nic,ic->nc", rows, light)[0]
    want = brdf.specular_reference(
        brdf.Principled.from_row(tuple(row)), to_origin, np.array([0.0, 0.0, 1.0]),
        lambda d: sh.evaluate_basis(d, 6) @ light,
    )  # fmt: skip
    assert np.all(want > 0.0)
    np.testing.assert_allclose(got, want, rtol=tolerance)


def test_the_back_of_a_triangle_reflects_nothing_and_a_grazing_front_takes_the_face_normal():
    bounce = bounces.SpecularBounce(POINTS, FACE_UP, [[0, 1, 2]], np.array(GOLD)[None], LMAX)
    up = bounce.rows(np.array([0]), np.array([0.2]), np.array([0.3]), np.array([[0.0, 0.0, 1.0]]))
    assert np.all(up == 0.0)  # a ray going up meets the triangle's back
    # smooth shading bends the normals 80 degrees away from a ray that meets the front
    tilted = np.tile([np.sin(1.4), 0.0, np.cos(1.4)], (3, 1))
    bent = bounces.SpecularBounce(POINTS, tilted, [[0, 1, 2]], np.array(GOLD)[None], LMAX)
    ray = np.array([[np.sin(1.2), 0.0, -np.cos(1.2)]])  # toward +x and down: below the bent horizon
    got = bent.rows(np.array([0]), np.array([0.2]), np.array([0.3]), ray)
    flat = bounce.rows(np.array([0]), np.array([0.2]), np.array([0.3]), ray)
    assert np.abs(flat).max() > 0.0
    np.testing.assert_allclose(got, flat, rtol=1e-12)  # the face's own normal


def test_metal_hits_take_the_lobe_applied_to_their_incident_light_and_the_others_the_stand_in():
    """reflected_rows against an explicit per-hit sum: a metal hit's row is its diffuse part
    plus sum_i lobe_i T[c, i, :] of its nearest corner among those that see light (a corner
    that sees none, as one sunk inside another surface, is passed over); a dielectric hit or a
    corner without a first-pass row gets the stand-in's."""
    rng = np.random.default_rng(3)
    points = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    tris = np.array([[0, 1, 2], [1, 3, 2]])
    rows = np.array([GOLD, (0.8, 0.2, 0.1, 0.0, 0.5, 1.5, 0.5, 1.0, 1.0, 1.0)])
    lobes = bounces.SpecularBounce(points, normals, tris, rows, LMAX)
    n = sh.n_coeffs(LMAX)
    incident = rng.normal(size=(4, 3, n, n)).astype(np.float32)
    incident[:, :, 0, 0] = [[0.4] * 3, [0.3] * 3, [0.5] * 3, [0.0] * 3]  # row 3 sees nothing
    full = rng.normal(size=(4, n))
    stand_in = bounce_rows(points, tris, np.array([[0.9, 0.7, 0.3], [0.6, 0.2, 0.1]]), full)
    under = bounce_rows(points, tris, np.array([[0.0, 0.0, 0.0], [0.5, 0.1, 0.05]]), full)
    metal = np.array([True, False])
    prim = np.array([0, 0, 1, 0, 0])
    u = np.array([0.9, 0.04, 0.3, 0.05, 0.1])  # nearest corners 1, 2 (then 0), -, 0, 2 (then 0)
    v = np.array([0.05, 0.9, 0.3, 0.05, 0.6])
    d = np.tile([0.3, 0.1, -0.9], (5, 1))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    lobe = lobes.rows(prim, u, v, d)
    for rows_of, expected in (
        (np.array([0, 1, 3, 2]), {0: 1, 1: 0, 3: 0, 4: 0}),  # vertex 2 sees nothing: passed over
        (np.array([0, 1, -1, 2]), {0: 1, 1: 0, 3: 0, 4: 0}),  # vertex 2 without a row: passed over
        (np.array([-1, -1, -1, 2]), {}),  # no corner of triangle 0 has a row: the stand-in
    ):
        bounced = bounces.reflected_rows(incident, rows_of, lobes, metal, under, stand_in)
        got = bounced(prim, u, v, d)
        assert got.shape == (5, n, 3) and bounced.channels == 3
        fallback = np.asarray(stand_in(prim, u, v, d))
        for k in range(5):
            if k in expected:
                row = incident[rows_of[expected[k]]].astype(np.float64)
                want = np.einsum("ic,cij->jc", lobe[k], row)  # gold: no diffuse part
                np.testing.assert_allclose(got[k], want, rtol=1e-4, atol=1e-5)
            else:  # a dielectric; a corner without a row
                np.testing.assert_allclose(got[k], fallback[k], rtol=1e-6)


def test_a_scene_without_metal_keeps_the_stand_in_and_traces_no_first_pass():
    class Scene:
        points, normals, triangles = POINTS, FACE_UP, np.array([[0, 1, 2]])

    dielectric = np.array([(0.8, 0.2, 0.1, 0.0, 0.5, 1.5, 0.5, 1.0, 1.0, 1.0)])
    full = np.ones((3, sh.n_coeffs(LMAX)))
    blocked = bounces.BlockedLight(Scene, dielectric, np.array([[0.8, 0.2, 0.1]]), full, 6, bounce_rows)

    def never(*_args):
        raise AssertionError("no first pass is traced without a metal")

    assert blocked.lobes is None
    assert blocked.for_sites([0, 1, 2], intersect=never) is blocked.stand_in
    gold = bounces.BlockedLight(Scene, np.array([GOLD]), np.array([[0.9, 0.7, 0.3]]), full, 6, bounce_rows)
    assert gold.lobes.lmax == bounces.INCIDENT_LMAX  # the hits' band limit, below the matrices'


def test_the_first_pass_is_traced_only_at_a_metals_corners():
    """Two triangles, one gold and one dielectric: the first pass runs at the gold one's
    corners among the sites, and not at all for sites that are no metal's corner."""
    points = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 0, 0], [6, 0, 0], [5, 1, 0]])

    class Scene:
        normals = np.tile([0.0, 0.0, 1.0], (6, 1))
        triangles = np.array([[0, 1, 2], [3, 4, 5]])

    Scene.points = points
    rows = np.array([GOLD, (0.8, 0.2, 0.1, 0.0, 0.5, 1.5, 0.5, 1.0, 1.0, 1.0)])
    full = np.ones((6, sh.n_coeffs(LMAX)))
    blocked = bounces.BlockedLight(
        Scene, rows, np.array([[0.9, 0.7, 0.3], [0.8, 0.2, 0.1]]), full, 6, bounce_rows
    )
    traced = []

    def intersect(origins, directions):
        traced.append(np.unique(np.round(origins[:, :2], 3), axis=0))
        return np.full(len(origins), -1), np.zeros(len(origins)), np.zeros(len(origins))

    assert blocked.for_sites([3, 4, 5], intersect=intersect, samples=8, offset=1e-4) is blocked.stand_in
    assert traced == []
    bounced = blocked.for_sites([1, 2, 3, 4], intersect=intersect, samples=8, offset=1e-4)
    assert bounced is not blocked.stand_in and bounced.channels == 3
    origins = np.unique(np.concatenate(traced), axis=0)
    np.testing.assert_allclose(origins, [[0.0, 1.0], [1.0, 0.0]])  # vertices 2 and 1 only


def test_a_metal_of_black_base_colour_and_a_mirror_reflect_finite_rows():
    light = _light(1)
    for base, roughness in (((0.0, 0.0, 0.0), 0.5), ((1.0, 0.766, 0.336), 0.0)):
        row = np.array(GOLD)
        row[:3], row[4] = base, roughness
        bounce = bounces.SpecularBounce(POINTS, FACE_UP, [[0, 1, 2]], row[None], LMAX)
        rows = bounce.rows(np.array([0, 0]), np.array([0.2, 0.2]), np.array([0.3, 0.3]),
                           np.array([[0.0, 0.0, -1.0], [0.99, 0.0, -0.141]]))  # fmt: skip
        assert np.isfinite(rows).all()
        radiance = np.einsum("nic,ic->nc", rows, light)
        assert np.isfinite(radiance).all() and radiance.min() > -0.05 * np.abs(radiance).max() - 1e-9


def test_a_corner_sunk_inside_another_surface_is_left_out_of_a_hits_light():
    """lit_weights: a corner receiving under SUNK of its triangle's brightest corner's light is
    dropped and the others renormalized; lit triangles and all-dark ones keep their weights.
    bounce_rows (the diffuse stand-in) interpolates the same way."""
    bary = np.array([[0.2, 0.3, 0.5], [0.2, 0.3, 0.5], [0.2, 0.3, 0.5]])
    seen = np.array([[1.0, 0.9, 0.01], [1.0, 0.5, 0.3], [0.0, 0.0, 0.0]])
    got = bounces.lit_weights(bary, seen)
    np.testing.assert_allclose(got[0], [0.4, 0.6, 0.0])
    np.testing.assert_allclose(got[1:], bary[1:])
    full = np.zeros((3, sh.n_coeffs(LMAX)))
    full[:, 0] = [1.0, 0.8, 0.0]  # corner 2 sunk: no light reaches it
    full[:, 1] = [0.2, 0.4, 0.0]
    rows = bounce_rows(POINTS, [[0, 1, 2]], np.array([[0.5, 0.5, 0.5]]), full)
    got = rows(np.array([0]), np.array([0.25]), np.array([0.5]), np.array([[0.0, 0.0, -1.0]]))
    want = (0.25 * full[0] + 0.25 * full[1]) / 0.5 * 0.5 / np.pi  # corners 0 and 1, half each
    np.testing.assert_allclose(got[0], want, rtol=1e-6)


def test_bounce_parts_split_what_a_bsdf_reflects_into_its_lobe_and_the_base_under_it():
    """bounce_parts: a metal has no base part (its lobe is all it reflects), a dielectric's
    specular part is white (the layer does not read the Base Color) and its base part is the
    Base Color times the share under the layer; the parts sum to bounce_albedo."""
    dielectric = (0.8, 0.2, 0.1, 0.0, 0.5, 1.5, 0.5, 1.0, 1.0, 1.0)
    rows = np.array([GOLD, dielectric])
    specular, base = brdf.bounce_parts(rows)
    np.testing.assert_allclose(base[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(specular[1], specular[1, 0], rtol=1e-9)  # white
    assert 0.02 < specular[1, 0] < 0.1
    np.testing.assert_allclose(base[1] / base[1, 0], np.array([0.8, 0.2, 0.1]) / 0.8, rtol=1e-9)
    np.testing.assert_allclose(specular + base, brdf.bounce_albedo(rows), rtol=1e-12)


def test_a_black_triangle_and_a_triangles_back_bring_no_light():
    """bounce_rows: a hit on a triangle that reflects nothing (a metal's base under its layer) or
    on a triangle's back is 0; beside them a lit front hit keeps its row, grey and per channel;
    ``width`` is the rows' length."""
    points = np.concatenate([POINTS, POINTS + [0.0, 0.0, 1.0]])
    tris = [[0, 1, 2], [3, 4, 5]]
    full = np.zeros((6, sh.n_coeffs(LMAX)))
    full[:, 0] = 1.0
    full[:, 3] = 0.5
    down = np.array([[0.0, 0.0, -1.0]] * 3)  # toward the triangles' fronts (+Z)
    prim, u, v = np.array([0, 1, 1]), np.array([0.2, 0.2, 0.2]), np.array([0.3, 0.3, 0.3])
    for albedo in ([[0.0, 0.0, 0.0], [0.5, 0.5, 0.5]], [[0.0, 0.0, 0.0], [0.5, 0.3, 0.1]]):
        rows = bounce_rows(points, tris, np.array(albedo), full)
        assert rows.width == sh.n_coeffs(LMAX)
        got = rows(prim, u, v, np.array([down[0], down[1], -down[2]]))  # the third from below: its back
        assert got.shape[:2] == (3, rows.width)
        assert not got[0].any() and not got[2].any()
        lit = got[1].reshape(rows.width, -1)  # (n, 1) grey, (n, 3) per channel
        want = np.outer(full[3], albedo[1]) / np.pi
        np.testing.assert_allclose(lit, want[:, : lit.shape[1]], rtol=1e-6)
