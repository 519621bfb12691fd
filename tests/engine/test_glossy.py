"""Glossy transfer: the Principled specular lobe (prt_addon.principled) and transfer matrices
(prt_addon.methods.glossy.matrices), each against an independent reference (closed forms, brute-force
quadrature of the microfacet BRDF, a second quadrature of the matrices)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import ggx_on_grid

from prt_addon import principled as brdf
from prt_addon import sh
from prt_addon.methods.glossy import matrices as glossy


def _snell_fresnel(cos_i, eta):
    """Fresnel from the s and p amplitudes via Snell's law (independent of the closed form)."""
    sin_t = math.sqrt(max(0.0, 1.0 - cos_i**2)) / eta
    if sin_t >= 1.0:
        return 1.0
    cos_t = math.sqrt(1.0 - sin_t**2)
    rs = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    rp = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (rs * rs + rp * rp)


@pytest.mark.parametrize("eta", [1.0, 1.33, 1.5, 2.4, 0.7])
def test_dielectric_fresnel_matches_snell(eta):
    cos = np.linspace(0.0, 1.0, 41)
    got = brdf.fresnel_dielectric(cos, eta)
    want = np.array([_snell_fresnel(c, eta) if c > 0 else 1.0 for c in cos])
    if eta == 1.0:
        want[0] = got[0]  # 0/0 at grazing for a non-boundary: either limit is fine
        assert np.abs(got[1:]).max() < 1e-12  # IOR 1: no reflection
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert brdf.fresnel_dielectric(1.0, eta) == pytest.approx(float(brdf.f0_from_ior(eta)), abs=1e-12)


def test_f82_tint_meets_its_definition():
    f0 = np.array([0.9, 0.6, 0.2])
    tint = np.array([1.0, 0.5, 0.0])
    np.testing.assert_allclose(brdf.f82_tint(f0, tint, 1.0), f0, atol=1e-12)
    np.testing.assert_allclose(brdf.f82_tint(f0, tint, 1 / 7), tint * brdf.schlick(f0, 1 / 7), atol=1e-12)
    np.testing.assert_allclose(brdf.f82_tint(f0, np.ones(3), 0.3), brdf.schlick(f0, 0.3), atol=1e-12)
    assert float(brdf.ior_from_f0(brdf.f0_from_ior(1.45))) == pytest.approx(1.45)


def _albedo_brute_force(mu_o, roughness, n=1200):
    """Single-scatter GGX albedo (F = 1) on a uniform (cos theta_i, phi) grid of incident
    directions (:func:`helpers.ggx_on_grid`)."""
    _, f_cos = ggx_on_grid(mu_o, roughness, n)
    return float(f_cos.sum() * 2 * np.pi / len(f_cos))


@pytest.mark.parametrize("roughness", [0.5, 0.8, 1.0])
@pytest.mark.parametrize("mu_o", [0.3, 0.7, 1.0])
def test_single_scatter_albedo_matches_brute_force(roughness, mu_o):
    # tolerance 2e-3: the brute-force grid's own error (it converges as 1/n at these roughnesses)
    assert brdf.single_scatter(mu_o, roughness) == pytest.approx(
        _albedo_brute_force(mu_o, roughness), abs=2e-3
    )


def _smooth_light(lmax=2, seed=3):
    rng = np.random.default_rng(seed)
    light = np.zeros((sh.n_coeffs(6), 3))
    light[0] = 3.0
    light[1:4] = rng.normal(size=(3, 3)) * 0.8
    light[4:9] = rng.normal(size=(5, 3)) * 0.4
    return light


UP = np.array([[0.0, 0.0, 1.0]])
ORIGIN = np.zeros((1, 3))


@pytest.fixture(scope="module")
def open_matrix():
    matrices, _ = glossy.transfer_matrices(ORIGIN, UP, 6, samples=4096)
    return matrices


# Worst relative error of the specular part against brute force over the view angles 0, 30, 60
# and 80 degrees (this smooth light, unshadowed), measured with the lobe written as zonal
# harmonics about fixed directions: metals 2.0% at roughness 0.4 and 0.05% at 0.8, dielectrics
# 1.5% at 0.4 and 0.6% at 0.8 (the sharper lobe's share of the Monte Carlo transfer's noise and
# of the horizon rescaling). The zonal lobe about the mean direction this replaced measured 2.7,
# 5.8, 3.0 and 8.8%.
TOLERANCE = {(0.4, 1.0): 0.025, (0.8, 1.0): 0.002, (0.4, 0.0): 0.02, (0.8, 0.0): 0.01}


@pytest.mark.parametrize("roughness,metallic", list(TOLERANCE))
@pytest.mark.parametrize("theta", [0, 30, 60, 80])
def test_lobe_matches_the_microfacet_brdf(open_matrix, roughness, metallic, theta):
    material = brdf.Principled(base_color=(0.9, 0.6, 0.3), metallic=metallic, roughness=roughness)
    table = brdf.lobe_table(material, 6)
    light = _smooth_light()
    t = math.radians(theta)
    view = np.array([[math.sin(t), 0.0, math.cos(t)]])
    got = glossy.specular(open_matrix, light, glossy.view_terms(UP, ORIGIN, view, [table], [0]))[0]
    want = brdf.specular_reference(
        material, view[0], UP[0], lambda d: (sh.evaluate_basis(d, 6) @ light) * (d[:, 2:3] > 0)
    )
    err = np.abs(got - want).max() / np.abs(want).max()
    if theta == 0:
        assert err < 0.025  # at normal view: truncation and sampling only
    assert err < TOLERANCE[(roughness, metallic)]


def test_lobe_at_lmax_8_matches_the_microfacet_brdf():
    """The highest glossy band limit: a metal at roughness 0.5 under a light with bands to 8,
    against brute force with the same light. Measured: at most 2.1% over the four angles (at
    roughness 0.3, sharper than band 8 holds by `brdf.min_roughness`, 6.6%)."""
    matrices, _ = glossy.transfer_matrices(ORIGIN, UP, 8, samples=8192)
    rng = np.random.default_rng(5)
    light = rng.normal(size=(sh.n_coeffs(8), 3)) * 0.15
    light[0] = 3.0
    material = brdf.Principled(base_color=(0.9, 0.6, 0.3), metallic=1.0, roughness=0.5)
    table = brdf.lobe_table(material, 8)
    assert table.weights.shape[1] == len(brdf.lobe_directions(8)) >= 17
    errors = []
    for theta in (0, 30, 60, 80):
        t = math.radians(theta)
        view = np.array([[math.sin(t), 0.0, math.cos(t)]])
        got = glossy.specular(matrices, light, glossy.view_terms(UP, ORIGIN, view, [table], [0]))[0]
        want = brdf.specular_reference(
            material, view[0], UP[0], lambda d: (sh.evaluate_basis(d, 8) @ light) * (d[:, 2:3] > 0)
        )
        errors.append(np.abs(got - want).max() / np.abs(want).max())
    assert max(errors) < 0.03, errors


@pytest.mark.parametrize("roughness", [0.02, 0.3, 0.7, 1.0])
def test_white_furnace_returns_the_light(open_matrix, roughness):
    """A white metal (F = 1 everywhere) under a constant light, unshadowed: energy compensation
    and the horizon normalization give back the light at every view angle (Monte Carlo T)."""
    material = brdf.Principled(
        base_color=(1, 1, 1), metallic=1.0, roughness=roughness, specular_tint=(1, 1, 1)
    )
    table = brdf.lobe_table(material, 6)
    light = np.zeros((49, 3))
    light[0] = 2.0 * math.sqrt(4 * math.pi)  # radiance 2 everywhere
    for theta in (0, 45, 75):
        t = math.radians(theta)
        view = np.array([[math.sin(t), 0.0, math.cos(t)]])
        got = glossy.specular(open_matrix, light, glossy.view_terms(UP, ORIGIN, view, [table], [0]))[0]
        np.testing.assert_allclose(got, 2.0, rtol=0.01)


def test_transfer_matrices_match_a_second_quadrature():
    """Fibonacci rays with a random twist against a stratified (z, phi) grid, unoccluded and
    behind a half-space blocker; lmax 8 (81 x 81 matrices). Measured: 0.6% (open), 1.5%
    (blocked) relative Frobenius error at 2048 rays."""
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(5, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    points = rng.normal(size=(5, 3))
    blocker = np.array([0.6, -0.8, 0.0])

    def occluded(origins, directions):
        return directions @ blocker.astype(np.float32) > 0

    for occ, vis, tol in (
        (None, lambda v, d: np.ones(len(d), bool), 0.01),
        (occluded, lambda v, d: d @ blocker <= 0, 0.03),
    ):
        got, vectors = glossy.transfer_matrices(
            points, normals, 8, samples=2048, occluded=occ, diffuse_lmax=4
        )
        want = glossy.transfer_matrices_reference(normals, vis, 8, samples=16384)
        for v in range(len(points)):
            assert np.linalg.norm(got[v] - want[v]) / np.linalg.norm(want[v]) < tol
        # symmetric and positive semi-definite, as an integral of y y^T with weights >= 0
        np.testing.assert_allclose(got, got.transpose(0, 2, 1), atol=1e-6)
        assert np.linalg.eigvalsh(got.astype(np.float64)).min() > -1e-4
        assert vectors.shape == (5, 25)  # their values: test_shadowed_diffuse_vectors_match_transfer_vectors
    open_t, _ = glossy.transfer_matrices(points, normals, 2, samples=512)
    # a hemisphere of y_00^2: exact up to float32 sums over 512 rays (about 512 x 6e-8)
    np.testing.assert_allclose(open_t[:, 0, 0], 0.5, atol=3e-5)


def test_shadowed_diffuse_vectors_match_transfer_vectors():
    from prt_addon import transfer

    rng = np.random.default_rng(2)
    normals = rng.normal(size=(40, 3))
    points = rng.normal(size=(40, 3))
    blocker = np.array([0.0, 0.6, 0.8], dtype=np.float32)

    def occluded(origins, directions):
        return directions @ blocker > 0.3

    _, got = glossy.transfer_matrices(points, normals, 2, samples=1024, occluded=occluded, diffuse_lmax=4)
    want = transfer.transfer_vectors(points, normals, 4, samples=1024, occluded=occluded)
    np.testing.assert_allclose(got, want, atol=2e-5)  # same rays, same twist: the same sums


def test_hard_views_and_materials(open_matrix):
    light = _smooth_light()
    cases = {
        "ior 1": brdf.Principled(ior=1.0, roughness=0.5),
        "black metal": brdf.Principled(base_color=(0, 0, 0), metallic=1.0, roughness=0.5),
        "mirror": brdf.Principled(metallic=1.0, roughness=0.0),
        "level 0": brdf.Principled(specular_ior_level=0.0),
    }
    views = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1e-4], [0.3, 0.0, -1.0]])  # normal, grazing, behind
    views /= np.linalg.norm(views, axis=1, keepdims=True)
    for label, material in cases.items():
        table = brdf.lobe_table(material, 6)
        assert np.isfinite(table.albedo).all() and np.isfinite(table.weights).all(), label
        n = np.repeat(UP, 3, axis=0)
        terms = glossy.view_terms(n, np.zeros((3, 3)), views, [table], [0, 0, 0])
        out = glossy.relight(
            np.repeat(open_matrix, 3, axis=0),
            np.ones((3, 25)),  # a diffuse transfer vector of ones: the diffuse part stays finite too
            light,
            terms,
            np.full((3, 3), material.base_color),
            np.full(3, material.metallic),
        )
        assert np.isfinite(out).all() and (out >= 0).all(), label
        assert terms["albedo"][2].max() == 0.0, label  # a view behind the surface: no specular
    ior1 = brdf.lobe_table(cases["ior 1"], 4)
    assert np.abs(ior1.dielectric).max() == 0.0  # IOR 1: no specular, the diffuse base in full
    black = brdf.lobe_table(cases["black metal"], 4)
    assert (
        black.albedo[-1].max() < 1e-3 and black.albedo[0].max() > 0.01
    )  # dark at normal view, an edge at grazing


def test_band_limit_follows_roughness_and_light():
    flat = 2.0 * np.arange(33) + 1.0  # a point light's band powers: equal per coefficient
    constant = np.zeros(33)
    constant[0] = 1.0
    limits = [brdf.band_limit(r, flat, 0.05, lmax_cap=32)[0] for r in (0.3, 0.5, 0.7)]
    assert limits[0] > limits[1] > limits[2]  # measured 26, 9, 5 (the horizon's cut keeps ~5)
    assert brdf.band_limit(0.3, constant, 0.05)[0] == 0  # a constant light needs one band
    lmax, err = brdf.band_limit(0.05, flat, 0.05, lmax_cap=8)
    assert lmax == 8 and err > 0.05  # a near-mirror is beyond the cap: reported, not hidden


def test_lobe_rows_keep_one_lobe_per_material_under_a_texture():
    """A textured Base Color must not make a lobe per texel colour: a dielectric's lobe does not
    read the Base Color at all (checked on the tables), a metal's is keyed by a rounded colour."""
    rng = np.random.default_rng(11)
    n = 500
    colours = rng.uniform(0.0, 1.0, size=(n, 3))
    spec = np.tile([0.0, 0.5, 1.5, 0.5, 1.0, 1.0, 1.0], (n, 1))
    dielectric = np.concatenate([colours, spec], axis=1)
    keyed = brdf.lobe_rows(dielectric)
    assert len(np.unique(keyed, axis=0)) == 1
    a, b = (brdf.Principled.from_row(row) for row in dielectric[:2])
    ta, tb = brdf.lobe_table(a, 2), brdf.lobe_table(b, 2)
    np.testing.assert_array_equal(ta.weights, tb.weights)
    np.testing.assert_array_equal(ta.albedo, tb.albedo)
    metal = dielectric.copy()
    metal[:, 3] = 1.0
    keyed = brdf.lobe_rows(metal)
    assert len(np.unique(np.round(keyed, 6), axis=0)) <= brdf.MAX_LOBE_ROWS
    np.testing.assert_allclose(keyed[:, :3], np.tile(colours.mean(axis=0), (n, 1)))  # 500 random colours
    near = metal.copy()
    near[:, :3] = np.array([0.9, 0.6, 0.2]) + rng.uniform(-0.04, 0.04, size=(n, 3))  # a textured gold
    keyed = brdf.lobe_rows(near)
    assert len(np.unique(np.round(keyed, 6), axis=0)) <= brdf.MAX_LOBE_ROWS
    assert np.abs(keyed[:, :3] - near[:, :3]).max() <= brdf.LOBE_COLOUR_STEPS[1] / 2 + 1e-12
    few = metal[:3]
    np.testing.assert_array_equal(brdf.lobe_rows(few), few)  # untextured metals keep their colour


def _hemisphere(n):
    """Midpoint nodes over the upper hemisphere, uniform in cos(theta) and phi: ``(N, 3)`` and
    the solid angle of each node."""
    ct = (np.arange(n) + 0.5) / n
    ph = (np.arange(2 * n) + 0.5) / (2 * n) * 2.0 * np.pi
    c, p = np.meshgrid(ct, ph, indexing="ij")
    s = np.sqrt(1.0 - c * c)
    d = np.stack([s * np.cos(p), s * np.sin(p), c], axis=-1).reshape(-1, 3)
    return d, (1.0 / n) * (np.pi / n)


@pytest.mark.parametrize(
    "material",
    [
        brdf.Principled(roughness=0.5),
        brdf.Principled(roughness=0.25, ior=1.45, specular_ior_level=0.8, specular_tint=(1.0, 0.6, 0.3)),
        brdf.Principled(roughness=0.9, metallic=0.3),
    ],
)
def test_the_layers_point_light_response_integrates_to_its_albedo(material):
    """The per-pixel highlight's lobe (point_specular) summed over every direction of the
    hemisphere is the layer's directional albedo (layer_table), which the base is weighted
    by; 1.5% (quadrature of a peaked lobe), grazing to normal view."""
    directions, solid = _hemisphere(400)
    albedo, _ = brdf.layer_table(material)
    normal = np.array([0.0, 0.0, 1.0])
    for mu in (0.15, 0.5, 0.9, 1.0):
        view = np.array([math.sqrt(1.0 - mu * mu), 0.0, mu])
        f = brdf.point_specular(
            material,
            np.broadcast_to(view, directions.shape),
            np.broadcast_to(normal, directions.shape),
            directions,
        )
        got = f.sum(axis=0) * solid
        want = (1.0 - material.metallic) * np.array(
            [np.interp(mu, brdf.MU_GRID, albedo[:, k]) for k in range(3)]
        )
        np.testing.assert_allclose(got, want, rtol=0.015)


def test_the_layers_point_light_response_is_the_brute_force_lobe_under_a_small_disc():
    """Against specular_reference (half-vector quadrature of the same BRDF) lit by a disc of 2
    degrees whose radiance times its solid angle is 1, the point response averaged over the
    disc's directions: 2% (the reference samples the small disc with few half vectors)."""
    material = brdf.Principled(roughness=0.4)
    normal = np.array([0.0, 0.0, 1.0])
    radius = math.radians(2.0)
    solid = 2.0 * math.pi * (1.0 - math.cos(radius))
    for view, light in (((0.6, 0.0, 0.8), (-0.6, 0.0, 0.8)), ((0.9, 0.0, 0.436), (-0.3, 0.5, 0.81))):
        v = np.array(view) / np.linalg.norm(view)
        d = np.array(light) / np.linalg.norm(light)

        def radiance(w, d=d):
            return np.repeat((((w @ d) >= math.cos(radius)) / solid)[:, None], 3, axis=1)

        want = brdf.specular_reference(material, v, normal, radiance, n_u=2048, n_phi=1024)
        # the disc's directions: a polar grid about d, equal solid angle per node
        helper = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        t = np.cross(d, helper)
        t /= np.linalg.norm(t)
        b = np.cross(d, t)
        ring = (np.arange(24) + 0.5) / 24
        cos_r = 1.0 - ring * (1.0 - math.cos(radius))
        phi = (np.arange(48) + 0.5) / 48 * 2.0 * math.pi
        cr, ph = np.meshgrid(cos_r, phi, indexing="ij")
        sr = np.sqrt(1.0 - cr * cr)
        w = (
            cr.reshape(-1, 1) * d
            + (sr * np.cos(ph)).reshape(-1, 1) * t
            + (sr * np.sin(ph)).reshape(-1, 1) * b
        )
        got = brdf.point_specular(material, np.broadcast_to(v, w.shape), np.broadcast_to(normal, w.shape), w)
        np.testing.assert_allclose(got.mean(axis=0), want, rtol=0.02)


def test_a_layer_without_specular_is_no_layer():
    """Specular IOR Level 0 (or no material): a block whose albedo and Fresnel are 0, so the
    shader draws the diffuse transfer as it is."""
    block = brdf.layer_block(brdf.Principled(specular_ior_level=0.0))
    assert block[0, 2] == 0.0 and np.all(block[3:, :3] == 0.0)
    assert np.all(brdf.layer_block(None) == 0.0)
    assert brdf.layer_block(brdf.Principled()).shape == (3 + len(brdf.MU_GRID), 4)


def test_coloured_bounced_light_gives_a_matrix_per_channel():
    """A half-space blocker (directions with x > 0) whose hits send back a constant radiance of
    colour ``e`` times the light's ``L_00``: ``T^c = T_vis + e_c b 1_0^T`` with ``b_i`` the
    integral of ``y_i`` over the blocked part of the hemisphere. Against a stratified grid
    (the visible part: transfer_matrices_reference; ``b``: midpoint quadrature), 3% relative
    Frobenius error per channel at 2048 rays; grey rows give the scalar matrix of channel 0."""
    rng = np.random.default_rng(3)
    normals = rng.normal(size=(4, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    points = rng.normal(size=(4, 3))
    colour = np.array([1.0, 0.5, 0.1], dtype=np.float32)
    n = sh.n_coeffs(4)

    def intersect(origins, directions):
        hit = directions[:, 0] > 0
        zeros = np.zeros(len(directions), dtype=np.float32)
        return np.where(hit, 0, -1), zeros, zeros

    def coloured(prim, u, v, directions):
        rows = np.zeros((len(prim), n, 3), dtype=np.float32)
        rows[:, 0] = colour
        return rows

    coloured.channels = 3

    def grey(prim, u, v, directions):
        rows = np.zeros((len(prim), n), dtype=np.float32)
        rows[:, 0] = colour[0]
        return rows

    got, _ = glossy.transfer_matrices(points, normals, 4, samples=2048, intersect=intersect, bounced=coloured)
    scalar, _ = glossy.transfer_matrices(points, normals, 4, samples=2048, intersect=intersect, bounced=grey)
    assert got.shape == (4, 3, n, n) and scalar.shape == (4, n, n)
    np.testing.assert_allclose(got[:, 0], scalar, atol=1e-6)
    visible = glossy.transfer_matrices_reference(normals, lambda v, d: d[:, 0] <= 0, 4, samples=16384)
    dirs, solid = _hemisphere(256)
    for v, nv in enumerate(normals):
        helper = np.array([1.0, 0.0, 0.0]) if abs(nv[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        t = np.cross(nv, helper)
        t /= np.linalg.norm(t)
        world = dirs @ np.stack([t, np.cross(nv, t), nv])
        blocked = world[:, 0] > 0
        b = sh.evaluate_basis(world[blocked], 4).sum(axis=0) * solid
        for c in range(3):
            want = visible[v].copy()
            want[:, 0] += colour[c] * b
            assert np.linalg.norm(got[v, c] - want) / np.linalg.norm(want) < 0.03


def test_bounce_albedo_is_what_the_bsdf_reflects_of_uniform_light():
    """``bounce_albedo``: a white metal reflects all (the compensation's furnace, 1%); a
    dielectric its layer's reflection plus its Base Color under the layer, against the point
    response (point_specular) summed over a direction grid at 8 view cosines (1.5%); without
    a layer exactly its Base Color; half metallic the mean of the two exactly; a gold metal the
    cosine-weighted mean of its lobe's directional albedo (1%)."""
    white = (1.0, 1.0, 1.0, 1.0, 0.3, 1.5, 0.5, 1.0, 1.0, 1.0)
    np.testing.assert_allclose(brdf.bounce_albedo([white])[0], 1.0, rtol=0.01)
    base = (0.8, 0.2, 0.1)
    dielectric = brdf.Principled(base_color=base, roughness=0.5, ior=1.5)
    row = (*base, 0.0, 0.5, 1.5, 0.5, 1.0, 1.0, 1.0)
    directions, solid = _hemisphere(200)
    x, w = np.polynomial.legendre.leggauss(8)
    want = np.zeros(3)
    for mu, wk in zip(0.5 * (x + 1.0), 0.5 * w, strict=True):
        view = np.array([math.sqrt(1.0 - mu * mu), 0.0, mu])
        e_d = (
            brdf.point_specular(
                dielectric,
                np.broadcast_to(view, directions.shape),
                np.broadcast_to([0.0, 0.0, 1.0], directions.shape),
                directions,
            ).sum(axis=0)
            * solid
        )
        want += 2.0 * wk * mu * (e_d + np.array(base) * (1.0 - e_d.max()))
    np.testing.assert_allclose(brdf.bounce_albedo([row])[0], want, rtol=0.015)
    no_layer = (*base, 0.0, 0.5, 1.5, 0.0, 1.0, 1.0, 1.0)
    np.testing.assert_allclose(brdf.bounce_albedo([no_layer])[0], base, atol=1e-9)
    gold = (1.0, 0.766, 0.336, 1.0, 0.4, 1.5, 0.5, 1.0, 1.0, 1.0)
    half = (1.0, 0.766, 0.336, 0.5, 0.4, 1.5, 0.5, 1.0, 1.0, 1.0)
    dielectric_gold = (1.0, 0.766, 0.336, 0.0, 0.4, 1.5, 0.5, 1.0, 1.0, 1.0)
    got = brdf.bounce_albedo([gold, half, dielectric_gold])
    np.testing.assert_allclose(got[1], 0.5 * (got[0] + got[2]), atol=1e-9)
    table = brdf.lobe_table(brdf.Principled.from_row(gold), 2)
    mu = np.linspace(0.0, 1.0, 401)
    e = np.stack([np.interp(mu, brdf.MU_GRID, table.albedo[:, k]) for k in range(3)], axis=1)
    integrand = e * mu[:, None]  # the trapezoidal rule (numpy 1.x has no trapezoid)
    mean = (0.5 * (integrand[1:] + integrand[:-1]) * np.diff(mu)[:, None]).sum(axis=0)
    np.testing.assert_allclose(got[0], 2.0 * mean, rtol=0.01)
    assert got[0][0] > got[0][1] > got[0][2]  # gold bounces gold


def test_lobe_rows_key_textured_roughness_and_metallic_by_rounded_steps():
    """Textured Metallic and Roughness (continuous, and 0/1 edges averaged per triangle): at
    most MAX_LOBE_ROWS lobes, each row within half the step that fits of its exact inputs; a
    few distinct rows are kept exactly."""
    rng = np.random.default_rng(5)
    n = 2000
    rows = np.tile([0.9, 0.6, 0.2, 0.0, 0.5, 1.5, 0.5, 1.0, 1.0, 1.0], (n, 1))
    rows[:, 4] = rng.uniform(0.05, 0.9, size=n)  # a roughness map
    rows[:, 3] = rng.choice([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0], size=n)  # 0/1 metallic, averaged
    keyed = brdf.lobe_rows(rows)
    assert len(np.unique(np.round(keyed, 6), axis=0)) <= brdf.MAX_LOBE_ROWS
    error = np.abs(keyed[:, 3:5] - rows[:, 3:5]).max()
    assert 0 < error <= brdf.LOBE_INPUT_STEPS[-1] / 2 + 1e-12
    assert np.abs(keyed[:, 4] - rows[:, 4]).mean() < brdf.LOBE_INPUT_STEPS[-1] / 4
    wild = rng.uniform(0.0, 1.0, size=(n, 10))  # every input textured at random: the fallback
    wild[:, 5] = 1.5
    keyed = brdf.lobe_rows(wild)
    assert len(np.unique(np.round(keyed, 6), axis=0)) <= brdf.MAX_LOBE_ROWS
    assert np.isfinite(keyed).all()
