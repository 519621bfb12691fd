"""The glossy method (prt_addon.methods.glossy) through the pipeline: materials per vertex, the
codec round trip, the relight path through cluster products against the reconstructed matrices,
the view, bounces, Auto's choice of diffuse or glossy transfer and its reasons, the roughness
clamp, and the GPU payload's layouts against the CPU relight's inputs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from helpers import box_on_floor

from prt_addon import methods, pipeline, raytrace, sh
from prt_addon import principled as brdf
from prt_addon.methods import glossy
from prt_addon.methods.glossy import matrices as gt
from prt_addon.scene import SceneArrays

GOLD = (1.0, 0.766, 0.336, 1.0, 0.5, 1.5, 0.5, 1.0, 1.0, 1.0)  # Base Color + SPECULAR


@pytest.fixture
def registered():
    assert methods.get("GLOSSY") is glossy.METHOD
    return glossy.METHOD


def patch_scene(base=GOLD):
    """The box on the floor plus a 12 x 12 patch just above the floor beside it (the baked
    object), the patch in ``base``'s material, everything else grey and rough."""
    vertices, triangles, normals = box_on_floor()
    xs = np.linspace(-1.6, 0.3, 12)
    gx, gy = np.meshgrid(xs, np.linspace(-0.9, 0.9, 12), indexing="ij")
    patch = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 1e-3)], axis=1)
    idx = np.arange(144).reshape(12, 12) + len(vertices)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    patch_tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    points = np.concatenate([vertices, patch])
    tris = np.concatenate([triangles, patch_tris])
    rows = np.tile([0.6, 0.6, 0.6, 0.0, 1.0, 1.5, 0.5, 1.0, 1.0, 1.0], (len(tris), 1))
    rows[len(triangles) :] = base
    scene = SceneArrays(
        points,
        np.concatenate([normals, np.tile([0.0, 0.0, 1.0], (144, 1))]),
        tris,
        {"albedo": rows[:, :3], "specular": rows[:, 3:]},
        {"Patch": (len(vertices), len(points))},
    )
    return scene


def sky_with_sun():
    h, w = 32, 64
    image = np.full((h, w, 3), 0.5)
    image[4:7, 10:14] = 200.0
    return image


def bake(scene, image, **options):
    request = pipeline.Request(
        ["Patch"], method="GLOSSY", lmax=4, samples=64, bounces=options.pop("bounces", 1), options=options,
        environment=image, adaptive=False,
    )  # fmt: skip
    outcome = pipeline.run(scene, request, raytrace.EmbreeOccluder)
    method = methods.get("GLOSSY")
    return outcome, method.decode(outcome.encoded["Patch"]), outcome.results["Patch"].options


def surface(scene):
    lo, hi = scene.ranges["Patch"]
    return {
        "albedo": np.tile(GOLD[:3], (hi - lo, 1)),
        "positions": scene.points[lo:hi],
        "normals": scene.normals[lo:hi],
    }


def test_bake_stores_materials_and_compresses_within_its_target(registered):
    scene = patch_scene()
    outcome, values, _ = bake(scene, sky_with_sun(), glossy_lmax=3)
    record = outcome.results["Patch"].options
    assert record["glossy_lmax"] == 3 and record["cpca_error"] <= record["cpca_target"]
    np.testing.assert_allclose(values.materials[values.material], np.tile(GOLD, (144, 1)), atol=1e-6)
    assert values.model.means.shape[1] == 3 * sh.n_coeffs(3) ** 2  # gold bounces gold: per channel
    again = registered.decode(registered.encode(outcome.results["Patch"]))
    np.testing.assert_array_equal(again.model.weights, values.model.weights)
    np.testing.assert_array_equal(again.model.cluster, values.model.cluster)
    np.testing.assert_array_equal(again.diffuse, values.diffuse)


def test_relight_through_cluster_products_equals_the_reconstructed_matrices(registered):
    scene = patch_scene()
    image = sky_with_sun()
    _, values, options = bake(scene, image, glossy_lmax=3)
    lighting = registered.project(image, 4, options)
    surf = surface(scene)
    eye = np.array([-3.0, 0.5, 1.5])
    got = registered.relight(values, lighting, rotation=0.4, view=eye, surface=surf)
    # the same radiance from the matrices rebuilt per vertex (no cluster products)
    light = lighting.rotated(0.4, 4)
    n = sh.n_coeffs(values.lmax)
    matrices = values.model.reconstruct().reshape(-1, 3, n, n)  # gold: a matrix per channel
    table = brdf.row_lobe_table(tuple(float(x) for x in values.materials[0]), values.lmax)
    terms = gt.view_terms(
        surf["normals"], surf["positions"], eye, [table] * len(values.materials), values.material
    )
    want = np.maximum(gt.specular(matrices, light, terms), 0.0)  # metallic 1: no diffuse part
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    other = registered.relight(values, lighting, rotation=0.4, view=np.array([2.0, -3.0, 0.5]), surface=surf)
    assert np.abs(other - got).max() > 0.05 * np.abs(got).max()  # the highlight moves with the view
    with pytest.raises(ValueError, match="view"):
        registered.relight(values, lighting, rotation=0.4, view=None, surface=surf)


def test_bounced_light_reaches_the_reflection_of_the_box(registered):
    """A metal floor patch seen so that it mirrors the box's sunlit side: with a bounce the box's
    reflected light is in the transfer matrices; without, those directions are black."""
    scene = patch_scene()
    image = sky_with_sun()
    surf = surface(scene)
    eye = np.array([-3.0, 0.0, 0.6])  # low, looking past the patch at the box
    out = {}
    for bounces in (0, 1):
        _, values, options = bake(scene, image, glossy_lmax=3, bounces=bounces)
        lighting = registered.project(image, 4, options)
        out[bounces] = registered.relight(values, lighting, view=eye, surface=surf)
    assert out[1].sum() > out[0].sum()
    assert np.isfinite(out[1]).all() and (out[1] >= 0).all()


def test_glossy_band_limit_follows_roughness_and_bad_options_are_refused(registered):
    smooth = np.full((32, 64, 3), 0.5)
    smooth[:16] *= 2.0  # a brighter sky over a darker ground

    def limit(roughness, image):
        rows = np.array([GOLD[:4] + (roughness,) + GOLD[5:]])
        return glossy.auto_glossy_lmax(rows, glossy.band_powers(image), 0.02, "AUTO")[0]

    # measured: 1 at roughness 0.9 and 6 (the cap) at 0.3 under the smooth map; a sun needs the
    # cap already at 0.7, where the smooth map needs 1
    assert limit(0.9, smooth) < limit(0.3, smooth) <= glossy.AUTO_LMAX_CAP
    assert limit(0.7, smooth) < limit(0.7, sky_with_sun())
    for bad in ({"glossy_lmax": 9}, {"glossy_lmax": "high"}, {"cpca_target": 0.0}, {"cpca_target": "x"}):
        with pytest.raises(ValueError):
            registered.check_options(bad)


def test_matrix_probes_are_the_product_with_each_light():
    rng = np.random.default_rng(0)
    n, p = 9, 4
    t = rng.normal(size=(3, n, n))
    lights = rng.normal(size=(n, p))
    got = t.reshape(3, n * n) @ glossy._matrix_probes(lights, n)
    want = np.einsum("vij,jp->vip", t, lights).reshape(3, n * p)
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert math.isclose(float(np.abs(got).max()), float(np.abs(want).max()))
    # the compression error through the matrices' structure equals the codec's through the probes
    from prt_addon.methods.glossy import cpca

    packed = rng.normal(size=(40, n * n)).astype(np.float32)
    model = cpca.fit(packed, 4, 3)
    direct = glossy.matrix_error(packed, model, lights, np.arange(40))
    via_probes = cpca.shading_error(packed, model, glossy._matrix_probes(lights, n))
    assert direct == pytest.approx(via_probes, rel=1e-9)


#: open_light's 2048 Fibonacci directions against a fine midpoint rule: within 1% for low-order
#: lights (measured under 0.9% for random lights to lmax 6, about 1e-4 for these).
OPEN_LIGHT_RTOL = 0.01


def test_the_open_light_is_the_half_sphere_integral_of_the_squared_light():
    """``open_light`` against closed forms and a brute-force midpoint rule in (theta, phi): a
    constant light ``c Y_00`` gives ``c^2 / 2`` for every normal; a light ``Y_00 + Y_10``
    (brighter up) has a cross term that depends on the normal: more on the upper half sphere than
    the lower, the tilted normal in between."""
    lmax = 2
    n = (lmax + 1) ** 2
    lights = np.zeros((n, 2))
    lights[0, 0] = 3.0  # constant radiance 3 / sqrt(4 pi)
    lights[0, 1], lights[2, 1] = 1.0, 1.0  # Y_00 + Y_10 = (1 + sqrt(3) z) / sqrt(4 pi)
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.6, 0.0, 0.8]])
    got = glossy.open_light(normals, lights, lmax)
    t = (np.arange(800) + 0.5) * np.pi / 800
    f = (np.arange(1600) + 0.5) * 2 * np.pi / 1600
    tt, ff = np.meshgrid(t, f, indexing="ij")
    d = np.stack([np.sin(tt) * np.cos(ff), np.sin(tt) * np.sin(ff), np.cos(tt)], -1).reshape(-1, 3)
    w = (np.sin(tt) * (np.pi / 800) * (2 * np.pi / 1600)).ravel()
    squared = 9.0 / (4 * np.pi) + (1.0 + np.sqrt(3.0) * d[:, 2]) ** 2 / (4 * np.pi)
    want = [float((w * squared * (d @ nrm > 0)).sum()) for nrm in normals]
    np.testing.assert_allclose(got, want, rtol=OPEN_LIGHT_RTOL)
    # closed forms: c^2 / 2 from the constant; (1 + 3 z^2 +- 2 sqrt 3 z) over a half sphere
    # about +-Z gives (1 + 1 +- sqrt 3) / 2, and 1 about X (the cross term cancels)
    root3 = np.sqrt(3.0)
    closed = [4.5 + (2.0 + root3) / 2, 4.5 + (2.0 - root3) / 2, 4.5 + 1.0]
    np.testing.assert_allclose(got[:3], closed, rtol=OPEN_LIGHT_RTOL)
    assert got[0] > got[3] > got[2] > got[1]  # the normal matters: up, tilted, sideways, down


def test_the_compression_counts_the_light_left_to_the_lookups():
    """Matrices that hold a small share of the light (the blocked directions', the World through
    the lookups) are measured against all of it: the same fit's error falls by the light's
    share, so the target is met by a smaller model, and no floor gives back the plain error."""
    from prt_addon.methods.glossy import cpca

    rng = np.random.default_rng(4)
    n = 9
    shape = rng.normal(size=(6, n * n))  # six patterns, and noise of a tenth of their size
    packed = (rng.normal(size=(300, 6)) @ shape + 0.1 * rng.normal(size=(300, n * n))).astype(np.float32)
    lights = rng.normal(size=(n, 4))
    model = cpca.fit(packed, 4, 2)
    rows = np.arange(300)
    plain = glossy.matrix_error(packed, model, lights, rows)
    exact = glossy.apply_packed(packed, lights)
    floor = 99.0 * float(np.sum(exact * exact))  # the matrices' light is 1% of the squared total
    assert glossy.matrix_error(packed, model, lights, rows, floor=floor) == pytest.approx(
        plain / 10, rel=1e-9
    )
    assert glossy.matrix_error(packed, model, lights, rows, floor=0.0) == plain
    small, error, _ = glossy.compress(packed, lights, 0.05, open_norms=np.full(300, floor / 300))
    large, plain_error, _ = glossy.compress(packed, lights, 0.05)
    assert error <= 0.05 and plain_error <= 0.05
    assert (
        small.nbytes_per_vertex * 300 + small.table_nbytes
        < large.nbytes_per_vertex * 300 + large.table_nbytes
    )
    # on a mesh larger than the error rows, the floor is summed over the same rows as the error
    uneven = np.where(np.arange(300) % 2 == 0, 2.0 * floor / 300, 0.0)
    old_rows = glossy.ERROR_ROWS
    glossy.ERROR_ROWS = 120
    try:
        model, error, _ = glossy.compress(packed, lights, 0.05, open_norms=uneven)
    finally:
        glossy.ERROR_ROWS = old_rows
    rows = np.sort(np.random.default_rng(0).choice(300, 120, replace=False))
    want = glossy.matrix_error(packed, model, lights, rows, floor=float(uneven[rows].sum()))
    assert error == pytest.approx(want, rel=1e-12)


def test_the_bake_measures_only_lookup_rows_against_the_open_light(registered, monkeypatch):
    """The bake passes the open light for the rows whose World is the lookup alone (gold at 0.2)
    and none for rows over the SH lobe (gold at 0.5), each for its own normals."""
    seen = []
    original = glossy.compress

    def spy(packed, lights, target, *args, **kwargs):
        seen.append((len(packed), kwargs.get("open_norms"), lights))
        return original(packed, lights, target, *args, **kwargs)

    monkeypatch.setattr(glossy, "compress", spy)
    scene = patch_scene(GOLD[:4] + (0.2,) + GOLD[5:])
    bake(scene, sky_with_sun(), glossy_lmax=3)
    rows, norms, lights = seen[-1]
    lo, hi = scene.ranges["Patch"]
    assert norms is not None and len(norms) == rows == hi - lo
    np.testing.assert_allclose(norms, glossy.open_light(scene.normals[lo:hi], lights, 3), rtol=1e-12)
    bake(patch_scene(), sky_with_sun(), glossy_lmax=3)  # 0.5: the SH lobe, full matrices
    assert not np.any(seen[-1][1])


def test_a_cancel_stops_the_compression_between_two_fits():
    """Esc during CPCA (the longest part of a glossy bake) stops it before the next fit."""
    from prt_addon.progress import Cancelled

    rng = np.random.default_rng(1)
    packed = rng.normal(size=(600, 81)).astype(np.float32)
    lights = rng.normal(size=(9, 4))
    calls = []

    def checkpoint():
        calls.append(1)
        if len(calls) > 1:
            raise Cancelled("bake cancelled")

    with pytest.raises(Cancelled):
        glossy.compress(packed, lights, 1e-9, checkpoint=checkpoint)  # a target no fit meets: many fits
    assert len(calls) == 2  # one fit ran, the second was refused
    _model, _error, tried = glossy.compress(packed, lights, 1.0, checkpoint=lambda: None)
    assert tried  # without a cancel it runs to its answer


def auto_bake(scene, image, target=0.02):
    request = pipeline.Request(
        ["Patch"], method="AUTO", environment=image, target=target, lmax=4, adaptive=False
    )
    return pipeline.run(scene, request, raytrace.EmbreeOccluder)


def test_auto_bakes_a_metal_glossy_and_a_rough_dielectric_diffuse(registered):
    image = sky_with_sun()
    metal = auto_bake(patch_scene(), image)
    choice = metal.plan.choices["Patch"]
    assert choice.method == "GLOSSY" and choice.reasons["surface"][0].code == "surface_metal"
    result = metal.results["Patch"]
    assert result.method == "GLOSSY"
    assert {"glossy_lmax", "compression"} <= set(result.reasons)
    assert result.reasons["compression"][0].code == "cpca_chosen"
    # never more than the matrices stored whole (plus a cluster index a vertex)
    assert result.options["compressed_mb"] <= result.options["matrices_mb"] + 4 * 144 / 1e6
    rough = (0.6, 0.6, 0.6, 0.0, 1.0, 1.5, 0.5, 1.0, 1.0, 1.0)
    diffuse = auto_bake(patch_scene(rough), image)
    choice = diffuse.plan.choices["Patch"]
    assert choice.method != "GLOSSY" and choice.reasons["surface"][0].code == "surface_diffuse"
    assert choice.measures["specular_change"] < 0.02
    # the same surface at a tighter target is glossy: what is modelled follows the target
    tight = auto_bake(patch_scene(rough), image, target=0.004)
    assert tight.plan.choices["Patch"].method == "GLOSSY"


def test_specular_change_is_zero_without_a_specular_layer_and_grows_as_roughness_falls():
    from prt_addon.methods.glossy import specular as auto

    light = np.zeros((sh.n_coeffs(4), 3))
    light[0] = 3.0
    light[2] = 1.5  # brighter above
    none = (0.6, 0.6, 0.6, 0.0, 0.5, 1.0, 0.5, 1.0, 1.0, 1.0)  # IOR 1: no reflection at all
    assert auto.specular_change([none], [1.0], light) == 0.0
    changes = [
        auto.specular_change([(0.6,) * 3 + (0.0, r, 1.5, 0.5, 1.0, 1.0, 1.0)], [1.0], light)
        for r in (1.0, 0.6, 0.3)
    ]
    assert changes[0] < changes[1] < changes[2]
    black = (0.0, 0.0, 0.0, 0.0, 1.0, 1.5, 0.5, 1.0, 1.0, 1.0)  # all its light is specular
    assert auto.specular_change([black], [1.0], light) == pytest.approx(1.0, abs=1e-9)


def test_a_mirror_reflects_through_sharp_lookups_or_is_clamped_with_a_warning(registered):
    mirror = GOLD[:4] + (0.0,) + GOLD[5:]
    outcome, values, _ = bake(patch_scene(mirror), sky_with_sun(), glossy_lmax=3)
    result = outcome.results["Patch"]
    assert not result.warnings and result.reasons["glossy_lmax"][-1].code == "sharp_reflections"
    np.testing.assert_array_equal(values.sharp, [0.0])  # its own roughness, kept for the lookups
    assert values.words is not None and values.words.shape == (144, 192)
    assert values.diffuse.ndim == 3  # gold bounces gold: per-channel diffuse (prt_R*, prt_G*, prt_B*)
    again = registered.decode(registered.encode(result))
    np.testing.assert_array_equal(again.words, values.words)
    np.testing.assert_array_equal(again.sharp, values.sharp)
    np.testing.assert_array_equal(again.diffuse, values.diffuse)  # the bits overwrite no channel
    outcome, values, _ = bake(patch_scene(mirror), sky_with_sun(), glossy_lmax=3, sharp_reflections=False)
    result = outcome.results["Patch"]
    assert values.words is None and (values.sharp < 0).all()
    assert [w.code for w in result.warnings] == ["roughness_clamped"]
    assert "'Patch'" in result.warnings[0].text()
    floor = result.warnings[0].values["clamped"]
    assert 0.0 < floor < 1.0
    np.testing.assert_allclose(values.materials[:, 4], floor)
    # the floor is the sharpest lobe that keeps half its response to a point light at that band
    # limit, and it falls as the band limit grows

    flat = 2.0 * np.arange(33) + 1.0
    assert brdf.band_limit(floor, flat, 0.5, lmax_cap=3)[1] <= 0.5
    assert brdf.band_limit(floor - 0.02, flat, 0.5, lmax_cap=3)[1] > 0.5
    assert brdf.min_roughness(6) < floor
    outcome, values, _ = bake(patch_scene(), sky_with_sun(), glossy_lmax=3)  # 0.5: not clamped
    assert not outcome.results["Patch"].warnings and values.materials[0, 4] == pytest.approx(0.5)


def test_the_lookup_alone_below_0_45_and_over_the_sh_lobe_above(registered):
    """Roughness 0.43, which glossy lmax 4 holds (its floor is about 0.41), is below 0.45: its
    World is the lookup alone, its SH lobe (the scene's reflection) at its own roughness, not
    clamped. At 0.5 the lookup only adds what is finer than the vertices: per vertex the bake
    relights exactly as with the lookups off (the same rays, the same matrices)."""

    assert brdf.min_roughness(4) < 0.43 < glossy.SHARP_ROUGHNESS
    brushed = GOLD[:4] + (0.43,) + GOLD[5:]
    outcome, values, _ = bake(patch_scene(brushed), sky_with_sun(), glossy_lmax=4)
    assert outcome.results["Patch"].reasons["glossy_lmax"][-1].code == "sharp_reflections"
    assert values.materials[0, 4] == pytest.approx(0.43) and values.sharp[0] == pytest.approx(0.43)
    assert values.alone.tolist() == [True] and values.grid == 32
    again = registered.decode(registered.encode(outcome.results["Patch"]))
    assert again.alone.tolist() == [True]
    scene = patch_scene()  # 0.5
    image = sky_with_sun()
    _, values, options = bake(scene, image, glossy_lmax=4)
    assert values.alone.tolist() == [False] and values.sharp[0] == pytest.approx(0.5)
    _, plain, _ = bake(scene, image, glossy_lmax=4, sharp_reflections=False)
    lighting = registered.project(image, 4, options)
    eye = np.array([-3.2, 0.4, 1.2])
    with_lookups = registered.relight(values, lighting, view=eye, surface=surface(scene))
    without = registered.relight(plain, lighting, view=eye, surface=surface(scene))
    np.testing.assert_allclose(with_lookups, without, rtol=1e-6, atol=1e-7)


def test_the_up_front_texture_sizes_bound_what_the_bake_draws(registered):
    scene = patch_scene()
    image = sky_with_sun()
    _, values, options = bake(scene, image, glossy_lmax=3)
    payload = registered.gpu_payload(values)
    drawn = [len(t) for t in payload.textures.values()] + [1] * len(payload.object_textures)
    settings = methods.Settings(
        4, 64, 1, options=registered.check_options({"glossy_lmax": 3}), environment=image
    )
    estimate = registered.gpu_textures(len(values), settings, 3)  # gold: coloured bounces
    # the lookups of the World (on by default): the bits drawn beside the tables, and the
    # prefiltered World, a frame texture of one part
    assert len(estimate) == len(drawn) + 1
    assert estimate[0] == drawn[0]  # the diffuse vectors: known before the bake
    assert estimate[1] >= drawn[1] and estimate[1] == 7 * len(values)  # the weights: CPCA's largest
    assert estimate[2:4] == [1, 1] and max(drawn[2:]) < 4096 * 16384  # tables: one texture part each
    # roughness 0.5, which the band limit holds: the coarser grid's bits, within the count
    assert values.grid == 16 and len(payload.textures["sharp_tex"]) < estimate[4] and estimate[5] == 1
    # a mirror: the finer grid's, as counted
    _, sharp, _ = bake(patch_scene(GOLD[:4] + (0.0,) + GOLD[5:]), image, glossy_lmax=3)
    sharp_payload = registered.gpu_payload(sharp)
    assert sharp.grid == 32 and len(sharp_payload.textures["sharp_tex"]) == estimate[4]
    off = dataclasses.replace(
        settings, options=registered.check_options({"glossy_lmax": 3, "sharp_reflections": False})
    )
    _, plain, _ = bake(scene, image, glossy_lmax=3, sharp_reflections=False)
    plain_drawn = [len(t) for t in registered.gpu_payload(plain).textures.values()] + [1]
    assert len(registered.gpu_textures(len(values), off, 3)) == len(plain_drawn)
    limits = (max(estimate), 5)  # a part the size of the largest texture, five samplers: six textures
    request = pipeline.Request(
        ["Patch"], method="GLOSSY", lmax=4, samples=64, options={"glossy_lmax": 3}, environment=image,
        gpu_limits=limits,
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"'Patch': at lmax 4 .* in 6 textures, over the 5 .*; no lmax fits"):
        pipeline.run(scene, request, raytrace.EmbreeOccluder)


def _state_products(state, light):
    """``(rows, 3)``: the stacked cluster tables applied to each channel's light (one table for
    the three, or one per channel)."""
    if state.ndim == 2:
        return (light.T @ state).T
    return np.stack([light[:, c] @ state[c] for c in range(3)], axis=1)


@pytest.mark.parametrize(
    "base, channels",
    [(GOLD, 3), ((0.6, 0.6, 0.6, 0.0, 0.4, 1.5, 0.5, 1.0, 1.0, 1.0), 1)],
    ids=["gold: a matrix per channel", "grey: one matrix"],
)
def test_gpu_payload_holds_the_relight_inputs(registered, base, channels):
    """The textures the shader reads are the CPU relight's inputs: per-vertex cluster, material
    and weights, the material tables on the view-cosine grid, and the stacked cluster tables
    whose product with a light is the per-cluster T L (per colour channel where the bounced
    light is coloured: the gold patch lights the floor gold)."""

    scene = patch_scene(base)
    _, values, options = bake(scene, sky_with_sun(), glossy_lmax=3)
    payload = registered.gpu_payload(values)
    assert payload.state.ndim == (2 if channels == 1 else 3)
    assert values.model.means.shape[1] == channels * 16**2
    d = payload.defines
    n, nv = int(d["GS_N"]), int(d["GS_NV"])
    vt = payload.textures["vertex_tex"].reshape(len(values), -1)
    np.testing.assert_array_equal(vt[:, 0], values.model.cluster)
    np.testing.assert_array_equal(vt[:, 1], values.material)
    np.testing.assert_array_equal(vt[:, 4 : 4 + nv], values.model.weights)
    mt = payload.textures["material_tex"].reshape(-1)
    np.testing.assert_allclose(mt[: len(brdf.MU_GRID)], brdf.MU_GRID, rtol=1e-7)
    rng = np.random.default_rng(1)
    light = rng.normal(size=(n, 3)).astype(np.float32)
    products = _state_products(payload.state, light).reshape(values.model.n_clusters, nv + 1, n, 3)
    cluster_light = glossy.transferred(values.model, light, n)
    want = products[values.model.cluster, 0] + np.einsum(
        "vj,vjic->vic", values.model.weights, products[values.model.cluster, 1:]
    )
    np.testing.assert_allclose(want, cluster_light, rtol=1e-4, atol=1e-5 * np.abs(cluster_light).max())
    lighting = registered.project(sky_with_sun(), 4, options)
    frame = registered.gpu_lighting(lighting, 0.3, 4, options)
    assert frame.rows.shape == (payload.lighting_vec4, 4)
    texels = frame.per_object(payload)["cluster_tex"]
    block = int(d["GS_BLOCK"])
    assert block >= n and block & (block - 1) == 0 and 4096 % block == 0
    assert texels.shape == (values.model.n_clusters * (nv + 1) * block, 4)
    laid = texels.reshape(values.model.n_clusters, nv + 1, block, 4)
    turned = np.asarray(lighting.rotated(0.3, 4), dtype=np.float32)[:n]
    want_products = _state_products(payload.state, turned).reshape(values.model.n_clusters, nv + 1, n, 3)
    np.testing.assert_allclose(laid[:, :, :n, :3], want_products, rtol=1e-5, atol=1e-6)
    assert not laid[:, :, n:].any()  # the padding stays 0
    assert frame.key == registered.gpu_lighting(lighting, 0.3, 4, options).key
    assert frame.key != registered.gpu_lighting(lighting, 0.31, 4, options).key


# Sharp reflections against the brute force (principled.specular_reference: the GGX lobe by
# half-vector quadrature against the image with every direction's visibility traced), gold at
# roughness 0.15 beside the box, no bounces: measured 3.0% relative RMSE over the patch (the split
# sum's lobe about R against the true lobe, the prefiltered levels' texels, the visibility taps).
SHARP_RMSE = 0.05


def _fine_sky():
    h, w = 64, 128
    from prt_addon import sh as shmath

    dirs = shmath.equirect_directions(h, w)
    image = np.empty((h, w, 3), dtype=np.float32)
    image[...] = 0.4 + 0.6 * np.clip(dirs[..., 2:3], 0.0, 1.0) * np.array([0.6, 0.8, 1.0])
    sun = np.array([-0.5, 0.3, 0.6]) / np.linalg.norm([-0.5, 0.3, 0.6])
    image[dirs @ sun > math.cos(math.radians(4.0))] = (40.0, 36.0, 30.0)
    return image


def _sharp_patch(method, row, *, bounces):
    """The patch in material ``row`` (sharper than glossy lmax 3 holds) baked under
    :func:`_fine_sky`: ``(scene, image, values, lighting, surface)``."""
    scene = patch_scene(row)
    image = _fine_sky()
    _, values, options = bake(scene, image, glossy_lmax=3, bounces=bounces)
    assert (values.sharp >= 0).all()
    return scene, image, values, method.project(image, 4, options), surface(scene)


def test_sharp_reflections_match_the_brute_force_lobe_with_traced_visibility(registered):
    from prt_addon import prefilter

    row = GOLD[:4] + (0.15,) + GOLD[5:]
    scene, image, values, lighting, surf = _sharp_patch(registered, row, bounces=0)
    eye = np.array([-3.2, 0.4, 1.2])
    got = registered.relight(values, lighting, view=eye, surface=surf)
    tracer = raytrace.EmbreeOccluder(scene.points, scene.triangles)
    material = brdf.Principled.from_row(row)
    want = np.zeros_like(got, dtype=np.float64)
    for k, (p, n) in enumerate(zip(surf["positions"], surf["normals"], strict=True)):
        view = (eye - p) / np.linalg.norm(eye - p)

        def radiance(w, p=p, n=n):
            start = np.repeat((p + 1e-4 * n)[None], len(w), axis=0).astype(np.float32)
            blocked = tracer.occluded(start, w.astype(np.float32))
            return prefilter._bilinear(image, w)[:, :3] * (~blocked)[:, None]

        want[k] = brdf.specular_reference(material, view, n, radiance, n_u=128, n_phi=64)
    error = np.linalg.norm(got - want) / np.linalg.norm(want)
    print(f"sharp reflections against the brute force: {error:.2%}")
    assert error < SHARP_RMSE
    # the box's shadow in the reflection: some vertices see it in their lobe, some the sky
    assert want.min(axis=1).min() < 0.5 * np.median(want.min(axis=1))


def test_long_rows_are_compressed_in_a_global_subspace_within_the_target():
    """Matrices per colour channel at lmax 6 (7203 floats a vertex) are fitted in the rows' global
    subspace (its truncation within a third of the target), and the model chosen meets the
    target on T L measured afresh over every vertex."""
    rng = np.random.default_rng(7)
    n = sh.n_coeffs(6)
    atoms = rng.normal(size=(40, 3 * n * n)).astype(np.float32)
    packed = (rng.normal(size=(500, 40)) @ atoms + 0.01 * rng.normal(size=(500, 3 * n * n))).astype(
        np.float32
    )
    lights = rng.normal(size=(n, 24))
    rows = np.arange(len(packed))
    space, directions = glossy._fit_space(packed, lights, 0.02, rows, 0, None)
    assert space is not None and len(space.basis) < 3 * n * n
    assert directions is not None and len(directions.basis) >= len(space.basis)
    model, error, tried = glossy.compress(packed, lights, 0.02)
    assert error <= 0.02 and glossy.matrix_error(packed, model, lights, rows) <= 0.02
    assert model.means.shape[1] == 3 * n * n


def test_a_black_mirror_metal_reflects_only_toward_grazing_views(registered):
    """Hard cases: a metal of black Base Color at roughness 0 (a sharp material: F82 from F0 = 0
    reflects nothing head-on and more toward grazing), viewed from straight above and at 85
    degrees: finite and non-negative, next to nothing head-on, its grazing reflection larger."""
    black = (0.0, 0.0, 0.0, 1.0, 0.0, 1.5, 0.5, 1.0, 1.0, 1.0)
    _, image, values, lighting, surf = _sharp_patch(registered, black, bounces=1)
    surf["albedo"] = np.zeros_like(surf["albedo"])
    centre = surf["positions"].mean(axis=0)
    above = registered.relight(values, lighting, view=centre + np.array([0.0, 0.0, 50.0]), surface=surf)
    far = np.array([-math.sin(math.radians(85.0)), 0.0, math.cos(math.radians(85.0))]) * 50.0
    grazing = registered.relight(values, lighting, view=centre + far, surface=surf)
    for radiance in (above, grazing):
        assert np.isfinite(radiance).all() and (radiance >= 0).all()
    sky = float(image.mean())
    assert above.mean() < 0.01 * sky
    assert grazing.mean() > 10.0 * max(above.mean(), 1e-6)


ROUGH = (0.6, 0.6, 0.6, 0.0, 1.0, 1.5, 0.5, 1.0, 1.0, 1.0)  # a rough dielectric


def two_region_patch():
    """The patch half gold (the triangles of x < -0.65), half a rough dielectric."""
    scene = patch_scene()
    lo, _ = scene.ranges["Patch"]
    tris = np.asarray(scene.triangles)
    mine = np.flatnonzero(tris[:, 0] >= lo)
    centre_x = np.asarray(scene.points)[tris[mine]].mean(axis=1)[:, 0]
    rough = mine[centre_x > -0.65]
    scene.surface["albedo"][rough] = ROUGH[:3]
    scene.surface["specular"][rough] = ROUGH[3:]
    return scene


def test_auto_models_the_metal_region_and_draws_the_rough_one_diffuse(registered):
    """Half gold, half a rough dielectric: Auto bakes it glossy (the metal region needs it), the
    rough region holds no matrices and relights exactly as diffuse transfer does, and what that
    leaves out against modelling it too is within the change Auto measured for it."""
    scene = two_region_patch()
    image = sky_with_sun()
    outcome = auto_bake(scene, image)
    choice = outcome.plan.choices["Patch"]
    assert choice.method == "GLOSSY"
    assert choice.reasons["surface"][0].code == "surface_glossy_regions"
    surface_values = choice.reasons["surface"][0].values
    assert (surface_values["glossy"], surface_values["regions"]) == (1, 2)
    assert 0.3 < surface_values["share"] < 0.8
    result = outcome.results["Patch"]
    region = result.reasons["regions"][0]
    assert region.code == "glossy_regions" and "'Patch'" in region.text()
    values = registered.decode(outcome.encoded["Patch"])
    gold_row = np.flatnonzero(values.materials[:, 3] == 1.0)
    rough_row = np.flatnonzero(values.materials[:, 3] == 0.0)
    assert len(gold_row) == 1 and len(rough_row) == 1
    np.testing.assert_array_equal(values.materials[rough_row, 6], [0.0])  # drawn without a specular layer
    rough_v = values.material == rough_row[0]
    zero = values.model.n_clusters - 1  # the appended cluster of no matrices
    assert rough_v.any() and (values.model.cluster[rough_v] == zero).all()
    assert not (values.model.means[zero].any() or values.model.bases[zero].any())
    assert (values.model.cluster[~rough_v] < zero).all()
    assert result.options["clusters"] == values.model.n_clusters - 1  # the fitted ones reported
    lighting = registered.project(image, 4, result.options)
    lo, hi = scene.ranges["Patch"]
    albedo = np.where(rough_v[:, None], ROUGH[:3], GOLD[:3])
    surf = {"albedo": albedo, "positions": scene.points[lo:hi], "normals": scene.normals[lo:hi]}
    eye = np.array([-3.0, 0.5, 1.5])
    got = registered.relight(values, lighting, rotation=0.3, view=eye, surface=surf)
    light = lighting.rotated(0.3, 4)
    d = values.diffuse
    irr = np.einsum("vkc,kc->vc", d, light[: d.shape[1]]) if d.ndim == 3 else d @ light[: d.shape[1]]
    np.testing.assert_allclose(
        got[rough_v], albedo[rough_v] / np.pi * np.maximum(irr[rough_v], 0.0), rtol=1e-5
    )
    # every region modelled: the rough region's radiance moves by no more than Auto measured
    request = pipeline.Request(
        ["Patch"], method="GLOSSY", environment=image, target=0.02, lmax=4, adaptive=False,
        samples=result.samples, options={"diffuse_regions": False},
    )  # fmt: skip
    whole = pipeline.run(scene, request, raytrace.EmbreeOccluder)
    assert "regions" not in whole.results["Patch"].reasons
    all_values = registered.decode(whole.encoded["Patch"])
    full = registered.relight(all_values, lighting, rotation=0.3, view=eye, surface=surf)
    change = np.sqrt(((full[rough_v] - got[rough_v]) ** 2).sum() / (full[rough_v] ** 2).sum())
    assert change <= 1.5 * region.values["limit"], (change, region.values)
    # and the gold region is the same in both (its own matrices, compressed alike)
    np.testing.assert_allclose(got[~rough_v], full[~rough_v], rtol=0.05, atol=0.02 * full[~rough_v].max())
    # the rough region's vertices cost no matrix rays
    assert result.rays < whole.results["Patch"].rays


def test_one_region_is_modelled_whole_and_the_option_is_checked(registered):
    outcome, values, _ = bake(patch_scene(ROUGH), sky_with_sun(), glossy_lmax=3)  # GLOSSY asked
    assert "regions" not in outcome.results["Patch"].reasons
    assert values.materials[0, 6] == pytest.approx(0.5)  # its specular layer kept
    assert np.abs(values.model.means).sum(axis=1).min() > 0.0  # no zero cluster appended
    with pytest.raises(ValueError, match="diffuse_regions must be True or False"):
        registered.check_options({"diffuse_regions": "yes"})


def test_each_regions_change_is_its_own_material_measured_alone():
    from prt_addon.methods.glossy import specular

    coeffs = sh.project_equirect(sky_with_sun(), gt.EFFECT_LMAX)
    rows = np.array(
        [
            ROUGH,
            GOLD,
            (0.2, 0.1, 0.05, 0.0, 0.3, 1.5, 0.5, 1.0, 1.0, 1.0),
            (0.6,) * 3 + (0.0, 1.0, 1.0) + (0.5, 1, 1, 1),
        ]
    )
    need, effect = specular.glossy_regions(rows, coeffs, 0.02)
    assert need[1] and np.isnan(effect[1])  # a metal: always, not measured
    for k in (0, 2, 3):
        assert effect[k] == pytest.approx(specular.specular_change(rows[k : k + 1], [1.0], coeffs), rel=1e-12)
        assert need[k] == (effect[k] > 0.02)
    assert effect[3] == pytest.approx(0.0, abs=1e-12)  # IOR 1: no reflection at all
    assert need[2] and not need[0]  # a dark smooth plastic is its reflection; a rough grey is not
