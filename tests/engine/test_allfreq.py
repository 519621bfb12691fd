"""All-frequency transfer (prt_addon/visibility.py, prt_addon/codecs/cube_bits.py,
prt_addon/methods/allfreq/) against brute force: a vertex's light summed over every pixel of
the map with exact visibility, on the hard cases of the issue (a one-pixel sun of 3e4 next to a
0.3 sky at the zenith, on the horizon, on a cube edge and a corner; the night map; 1 and 4 rays
per texel; a hemisphere fully blocked), and the bounce split without double counting."""

import math

import numpy as np
import pytest
from helpers import box_on_floor, bundled_hdris

from prt_addon import envmap, methods, pipeline, raytrace, sh, shadowmap, transfer
from prt_addon.methods import allfreq
from prt_addon.methods.allfreq import cube_bits, visibility
from prt_addon.scene import SceneArrays

ALBEDO = 0.5


@pytest.fixture(scope="module")
def floor():
    """Receivers on the floor around the box (normals up) and the box as occluder."""
    vertices, triangles, normals = box_on_floor()
    rng = np.random.default_rng(1)
    xy = rng.uniform(-1.9, 1.9, size=(320, 2))
    xy = xy[~((np.abs(xy[:, 0] - 1.0) < 0.55) & (np.abs(xy[:, 1]) < 0.55))]
    points = np.concatenate([xy, np.zeros((len(xy), 1))], axis=1)
    up = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    scene = SceneArrays(
        np.concatenate([vertices, points]),
        np.concatenate([normals, up]),
        triangles,
        {"albedo": np.full((len(triangles), 3), ALBEDO)},
        {"Receivers": (len(vertices), len(vertices) + len(points))},
    )
    return scene, points, up, raytrace.EmbreeOccluder(vertices, triangles)


def brute_force(scene, points, normals, tracer, image):
    """``albedo / pi * sum_p L_p dOmega_p V(d_p) max(0, n . d_p)`` with a ray per map pixel."""
    h, w = image.shape[:2]
    directions = sh.equirect_directions(h, w).reshape(-1, 3)
    solid = np.repeat(sh.equirect_solid_angles(h, w), w)
    offset = transfer.default_offset(scene.points)
    out = np.zeros((len(points), 3))
    for k, (p, n) in enumerate(zip(points, normals, strict=True)):
        cosine = directions @ n
        up = np.flatnonzero(cosine > 0)
        origins = np.repeat((p + offset * n)[None], len(up), axis=0).astype(np.float32)
        seen = ~tracer.occluded(origins, directions[up].astype(np.float32))
        out[k] = (cosine[up][seen] * solid[up][seen]) @ image.reshape(-1, 3)[up][seen]
    return ALBEDO / math.pi * out


def bake_and_relight(scene, normals, image, *, method="ALL_FREQUENCY", lmax=4, rotation=0.0, **options):
    request = pipeline.Request(
        ["Receivers"], method=method, lmax=lmax, samples=64, bounces=1 if methods.get(method).interreflects else 0,
        options=options, environment=image,
    )  # fmt: skip
    outcome = pipeline.run(scene, request, raytrace.EmbreeOccluder)
    af = methods.get(method)
    values = af.decode(outcome.encoded["Receivers"])
    lighting = af.project(image, lmax, outcome.plan.groups[0].settings.options)
    surface = {"albedo": np.full((len(normals), 3), ALBEDO), "normals": normals}
    return af.relight(values, lighting, rotation=rotation, surface=surface), values


def relative(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def one_pixel_sun(direction, h=128, w=256, sun=3e4, sky=0.3):
    directions = sh.equirect_directions(h, w).reshape(-1, 3)
    closeness = np.round(directions @ (np.asarray(direction) / np.linalg.norm(direction)), 9)
    k = int(np.flatnonzero(closeness == closeness.max())[0])  # ties (45 degrees falls between two
    # pixels) go to the first, whatever the last bits of the dot products on this numpy
    image = np.full((h, w, 3), sky)
    image.reshape(-1, 3)[k] = sun
    return image


#: Relative RMS error against brute force over the 288 receivers (measured with the default
#: grid, 6 x 64 x 64 where the sun turns: 0.9, 3.1, 2.2, 4.1, 2.5, 6.3%). A point sun's shadow edge
#: is blurred over about a texel (the bilinear filter), where a receiver can be off by most of the
#: sun; the RMS is set by how many receivers lie that close to an edge of the box's shadow.
SUNS = {
    "zenith": ((0.0, 0.0, 1.0), 0.015),
    "high": ((0.4, -0.3, 0.8), 0.05),
    "horizon": ((1.0, 0.3, 0.02), 0.04),
    "cube edge": ((1.0, 1.0, 0.3), 0.06),
    "cube corner": ((1.0, 1.0, 1.0), 0.04),
    "low": ((0.2, 1.0, 0.25), 0.09),
}


@pytest.mark.parametrize("where", list(SUNS))
def test_a_one_pixel_sun_against_brute_force(floor, where):
    scene, points, normals, tracer = floor
    direction, tolerance = SUNS[where]
    image = one_pixel_sun(direction)
    reference = brute_force(scene, points, normals, tracer, image)
    estimate, _ = bake_and_relight(scene, normals, image)
    assert np.isfinite(estimate).all() and (estimate >= 0).all()
    assert relative(estimate, reference) < tolerance


def test_the_haar_product_with_every_term_is_the_grid_sum(floor):
    """With all 6 x 32 x 32 terms the Haar relight is the texel sum: exact for a sun at the
    centre of a texel (the zenith)."""
    scene, points, normals, tracer = floor
    image = one_pixel_sun((0.0, 0.0, 1.0))
    reference = brute_force(scene, points, normals, tracer, image)
    estimate, _ = bake_and_relight(scene, normals, image, relight="HAAR", haar_terms=6144)
    assert relative(estimate, reference) < 0.01
    fewer, _ = bake_and_relight(scene, normals, image, relight="HAAR", haar_terms=50)
    assert relative(fewer, reference) > relative(estimate, reference)  # fewer terms, less accurate
    chosen, values = bake_and_relight(scene, normals, image, relight="HAAR", haar_terms="AUTO")
    assert values.options["haar_target"] == 0.02  # the bake's target, kept with it
    assert relative(chosen, reference) < 0.02


def test_the_night_map_against_brute_force(floor):
    """A lamp over near-black: almost all of the light is the lamp."""
    scene, points, normals, tracer = floor
    image = envmap.load(bundled_hdris()["night"])
    image = image.reshape(128, 4, 256, 4, 3).mean(axis=(1, 3))  # 256 x 128, energy kept
    reference = brute_force(scene, points, normals, tracer, image)
    split, _ = bake_and_relight(scene, normals, image)
    sh_only = methods.get("SHADOWED")
    outcome = pipeline.run(
        scene,
        pipeline.Request(["Receivers"], method="SHADOWED", lmax=8, samples=1024),
        raytrace.EmbreeOccluder,
    )
    lighting = sh_only.project(image, 8)
    sh_estimate = sh_only.relight(
        outcome.results["Receivers"].values, lighting, surface={"albedo": np.full((len(points), 3), ALBEDO)}
    )
    print(
        f"night: all-frequency {relative(split, reference):.2%}, SH lmax 8 {relative(sh_estimate, reference):.2%}"
    )
    # measured on the 288 receivers: all-frequency 1.6%, SH 1.6% (the floor sees the lamp whole)
    assert relative(split, reference) < 0.03 and relative(split, reference) < 1.1 * relative(
        sh_estimate, reference
    )


@pytest.mark.parametrize("rays", [1, 4])
def test_bits_are_the_visibility_at_the_texel_centres_or_their_majority(floor, rays):
    scene, points, normals, tracer = floor
    words, transfer_sh, cast = visibility.cube_visibility(
        points, normals, n=16, lmax=2, occluded=tracer.occluded, rays_per_texel=rays, jitter=0.0
    )
    bits = visibility.unpack_bits(words, 6 * 16 * 16)
    from prt_addon.bases import cube

    assert cast == sum(
        int((visibility._ray_directions(16, visibility._STRATA[rays], 0.0, None, 1)[0] @ n > 0).sum())
        for n in normals
    )
    for k in (0, len(points) // 2):
        p, n = points[k], normals[k]
        strata = visibility._ray_directions(16, visibility._STRATA[rays], 0.0, None, 1)[0]  # (S, T, 3)
        seen = np.zeros(strata.shape[:2], dtype=bool)
        for s, dirs in enumerate(strata):
            up = dirs @ n > 0
            origins = np.repeat((p + transfer.default_offset(points) * n)[None], up.sum(), axis=0)
            hit = raytrace.occluded_reference(scene.points, scene.triangles, origins, dirs[up])
            seen[s, np.flatnonzero(up)[~hit]] = True
        expected = 2 * seen.sum(axis=0) >= rays
        np.testing.assert_array_equal(bits[k], expected)
    centres = cube.face_directions(16).reshape(-1, 3)
    solid = cube.texel_solid_angles(16).ravel()
    expected_sh = (bits * np.maximum(normals @ centres.T, 0) * solid) @ sh.evaluate_basis(centres, 2)
    np.testing.assert_allclose(transfer_sh, expected_sh, rtol=1e-5, atol=1e-6)


def test_fine_texels_have_rays_of_their_own_and_the_others_the_coarse_grids_bits(floor):
    """``fine``: those texels' stored bits are the full grid's; a lookup of any other texel reads
    the bit of the coarse texel holding it (the compact layout, through ``slot_of``); the SH
    transfer is the quadrature of those bits."""
    scene, points, normals, tracer = floor
    n, coarse = 16, 4
    tilted = normals + np.array([0.31, -0.17, 0.0])  # horizons that cut texels (none on a centre)
    tilted /= np.linalg.norm(tilted, axis=1, keepdims=True)
    fine = np.zeros(6 * n * n, dtype=bool)
    fine[np.random.default_rng(3).choice(6 * n * n, 400, replace=False)] = True
    kw = {"lmax": 2, "occluded": tracer.occluded}
    words, transfer_sh, rays = visibility.cube_visibility(points, tilted, n=n, fine=fine, coarse=coarse, **kw)
    full, _, full_rays = visibility.cube_visibility(points, tilted, n=n, **kw)
    big, _, _ = visibility.cube_visibility(points, tilted, n=coarse, **kw)
    fine_ids, count, slot_of = visibility.slot_layout(n, fine, coarse)
    assert words.shape[1] == math.ceil(count / 32) and count == 400 + 6 * coarse * coarse
    stored = visibility.unpack_bits(words, count)
    read = stored[:, slot_of]  # what a lookup of each texel reads
    np.testing.assert_array_equal(read[:, fine], visibility.unpack_bits(full, 6 * n * n)[:, fine])
    from prt_addon.bases import cube

    f, i, j = np.unravel_index(np.arange(6 * n * n), (6, n, n))
    parent = (f * coarse + i // (n // coarse)) * coarse + j // (n // coarse)
    coarse_bits = visibility.unpack_bits(big, 6 * coarse * coarse)[:, parent]
    np.testing.assert_array_equal(read[:, ~fine], coarse_bits[:, ~fine])
    assert rays < full_rays / 2
    centres = cube.face_directions(n).reshape(-1, 3)
    solid = cube.texel_solid_angles(n).ravel()
    expected = (read * np.maximum(tilted @ centres.T, 0) * solid) @ sh.evaluate_basis(centres, 2)
    np.testing.assert_allclose(transfer_sh, expected, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="needs jitter 0"):
        visibility.cube_visibility(points, tilted, n=n, fine=fine, coarse=coarse, jitter=1.0, **kw)
    with pytest.raises(ValueError, match="coarse must divide"):
        visibility.cube_visibility(points, tilted, n=n, fine=fine, coarse=6, **kw)


def test_finer_coarse_rays_store_their_majority_and_sharpen_the_residuals_quadrature(floor):
    """``coarse_rays``: the borrowed texels' visibility comes from a grid twice as fine as the
    stored coarse one. A stored coarse bit is the majority of the finer grid's bits in its texel
    (ties visible: against a full bake at the ray grid's size); the SH quadrature reads the
    finer bits, so it is the quadrature of what a lookup through the ray grid reads; and it is
    closer to the full-resolution transfer than with rays at the stored grid."""
    from prt_addon.bases import cube

    scene, points, normals, tracer = floor
    n, coarse, rays_grid = 32, 4, 8
    tilted = normals + np.array([0.31, -0.17, 0.0])
    tilted /= np.linalg.norm(tilted, axis=1, keepdims=True)
    fine = np.zeros(6 * n * n, dtype=bool)
    fine[np.random.default_rng(5).choice(6 * n * n, 600, replace=False)] = True
    kw = {"lmax": 2, "occluded": tracer.occluded}
    words, transfer_sh, rays = visibility.cube_visibility(
        points, tilted, n=n, fine=fine, coarse=coarse, coarse_rays=rays_grid, **kw
    )
    _, plain_sh, plain_rays = visibility.cube_visibility(points, tilted, n=n, fine=fine, coarse=coarse, **kw)
    full, full_sh, _ = visibility.cube_visibility(points, tilted, n=n, **kw)
    mid, _, _ = visibility.cube_visibility(points, tilted, n=rays_grid, **kw)
    mid_bits = visibility.unpack_bits(mid, 6 * rays_grid * rays_grid).astype(np.int64)
    fine_ids, count, slot_of = visibility.slot_layout(n, fine, coarse)
    stored = visibility.unpack_bits(words, count)
    # the stored coarse bits: the majority of the ray grid's bits in each coarse texel
    f, i, j = np.unravel_index(np.arange(6 * rays_grid * rays_grid), (6, rays_grid, rays_grid))
    k = rays_grid // coarse
    owner = (f * coarse + i // k) * coarse + j // k
    votes = np.stack([mid_bits[:, owner == c].sum(axis=1) for c in range(6 * coarse * coarse)], axis=1)
    borrowed = np.unique(slot_of[~fine]) - len(fine_ids)
    majority = 2 * votes >= k * k
    np.testing.assert_array_equal(stored[:, len(fine_ids) + borrowed], majority[:, borrowed])
    np.testing.assert_array_equal(
        stored[:, : len(fine_ids)], visibility.unpack_bits(full, 6 * n * n)[:, fine_ids]
    )
    # the quadrature: fine texels' own bits, the others their ray-grid texel's (at 32 texels a face)
    fn, fi, fj = np.unravel_index(np.arange(6 * n * n), (6, n, n))
    ray_parent = (fn * rays_grid + fi // (n // rays_grid)) * rays_grid + fj // (n // rays_grid)
    read = np.where(fine, visibility.unpack_bits(full, 6 * n * n), mid_bits[:, ray_parent])
    centres = cube.face_directions(n).reshape(-1, 3)
    solid = cube.texel_solid_angles(n).ravel()
    expected = (read * np.maximum(tilted @ centres.T, 0) * solid) @ sh.evaluate_basis(centres, 2)
    np.testing.assert_allclose(transfer_sh, expected, rtol=1e-5, atol=1e-6)
    assert np.linalg.norm(transfer_sh - full_sh) < np.linalg.norm(plain_sh - full_sh)
    assert plain_rays < rays
    with pytest.raises(ValueError, match="coarse_rays must be"):
        visibility.cube_visibility(points, tilted, n=n, fine=fine, coarse=coarse, coarse_rays=6, **kw)


@pytest.mark.parametrize("height", [0.0, 0.74, -0.3, 0.999, 1.0, 1 / math.sqrt(3)])
def test_the_lit_texels_hold_every_lookup_of_a_turning_light(height):
    """Every bilinear tap of a light at this height, at any azimuth, is a lit texel; a single
    height lights a band, not the sphere."""

    n = 32
    mask = allfreq.lit_texels([height], n)
    azimuth = np.random.default_rng(4).uniform(0, 2 * np.pi, 20000)
    r = math.sqrt(1 - height**2)
    dirs = np.stack([r * np.cos(azimuth), r * np.sin(azimuth), np.full_like(azimuth, height)], axis=1)
    index, weight = allfreq._bilinear_taps(dirs, n)
    assert mask[index[weight > 0]].all()
    assert mask.sum() < 0.1 * mask.size
    assert not allfreq.lit_texels([], n).any()


def test_a_bake_traces_finely_only_where_its_lights_turn(floor):
    """Under the bake's own lighting the lights read the same bits as a full-grid bake (the
    lights' direct light is identical) for far fewer rays; the heights are recorded."""
    scene, points, normals, tracer = floor
    image = one_pixel_sun((0.4, -0.3, 0.8))
    af = methods.get("ALL_FREQUENCY")
    outcomes = {}
    for grid in ("LIGHTS", "ALL"):
        request = pipeline.Request(
            ["Receivers"],
            method="ALL_FREQUENCY",
            lmax=4,
            options={"grid_rays": grid, "cube_size": 32},
            environment=image,
        )
        outcomes[grid] = pipeline.run(scene, request, raytrace.EmbreeOccluder)
    values = {grid: af.decode(o.encoded["Receivers"]) for grid, o in outcomes.items()}
    lighting = af.project(image, 4)
    assert len(values["LIGHTS"].options["light_heights"]) == len(lighting.lights.directions) == 1
    assert "light_heights" not in values["ALL"].options
    for rotation in (0.0, 0.7, 2.9):
        np.testing.assert_array_equal(
            af._direct_split(values["LIGHTS"], lighting, rotation, normals),
            af._direct_split(values["ALL"], lighting, rotation, normals),
        )
    rays = {grid: o.results["Receivers"].rays for grid, o in outcomes.items()}
    assert rays["LIGHTS"] < 0.2 * rays["ALL"]
    no_sky = pipeline.Request(  # no environment: every texel
        ["Receivers"], method="ALL_FREQUENCY", lmax=4, options={"cube_size": 32}
    )
    assert pipeline.run(scene, no_sky, raytrace.EmbreeOccluder).results["Receivers"].rays == rays["ALL"]
    # stored: the band's bits and the coarse grid's only (the compact layout), 6 x 32 x 32 in full
    assert values["LIGHTS"].options["layout"] == "COMPACT" and values["ALL"].options["layout"] == "GRID"
    assert values["ALL"].words.shape[1] == 192 and values["LIGHTS"].words.shape[1] < 192 / 4
    auto = pipeline.Request(["Receivers"], method="ALL_FREQUENCY", lmax=4, environment=image)
    chosen = af.decode(pipeline.run(scene, auto, raytrace.EmbreeOccluder).encoded["Receivers"])
    assert chosen.size == 64 and chosen.options["layout"] == "COMPACT"  # the finest within the budget
    assert 32 * chosen.words.shape[1] <= allfreq.BIT_BUDGET


def test_a_grid_finer_than_the_quadrature_averages_its_bits(floor):
    """At 64 the residual's SH is summed on the 32 grid with each texel's share of visible
    children (fractional visibility), against that sum done by hand from the bits."""
    scene, points, normals, tracer = floor
    words, transfer_sh, _ = visibility.cube_visibility(
        points, normals, n=64, lmax=3, occluded=tracer.occluded
    )
    from prt_addon.bases import cube

    bits = visibility.unpack_bits(words, 6 * 64 * 64).reshape(len(points), 6, 32, 2, 32, 2)
    cover = bits.mean(axis=(3, 5)).reshape(len(points), -1)
    centres = cube.face_directions(32).reshape(-1, 3)
    solid = cube.texel_solid_angles(32).ravel()
    expected = (cover * np.maximum(normals @ centres.T, 0) * solid) @ sh.evaluate_basis(centres, 3)
    np.testing.assert_allclose(transfer_sh, expected, rtol=1e-4, atol=1e-6)
    assert 0.0 < cover.mean() < 0.5 and ((cover > 0) & (cover < 1)).any()  # shares, not bits
    # compact: the children's bits as a lookup reads them (their own, or their coarse texel's)
    fine = allfreq.lit_texels([0.5], 64)
    words, transfer_sh, _ = visibility.cube_visibility(
        points, normals, n=64, lmax=3, occluded=tracer.occluded, fine=fine, coarse=8
    )
    _, count, slot_of = visibility.slot_layout(64, fine, 8)
    read = visibility.unpack_bits(words, count)[:, slot_of].reshape(len(points), 6, 32, 2, 32, 2)
    cover = read.mean(axis=(3, 5)).reshape(len(points), -1)
    expected = (cover * np.maximum(normals @ centres.T, 0) * solid) @ sh.evaluate_basis(centres, 3)
    np.testing.assert_allclose(transfer_sh, expected, rtol=1e-4, atol=1e-6)


def test_a_fully_blocked_hemisphere_sees_nothing():
    """A vertex inside a closed box: no bit set, no light, no NaN."""
    vertices, triangles, _ = box_on_floor()
    box = vertices[4:] - [1.0, 0.0, 0.0]  # the unit box at the origin, its faces outwards
    inside = np.array([[0.0, 0.0, 0.5]])
    tracer = raytrace.EmbreeOccluder(box * 3.0, triangles[2:] - 4)
    words, residual, _ = visibility.cube_visibility(inside, [[0.0, 0.0, 1.0]], occluded=tracer.occluded)
    assert not words.any() and not residual.any()


def test_bits_survive_the_codec_and_the_gpu_layout_bit_for_bit():
    rng = np.random.default_rng(2)
    words = rng.integers(0, 2**32, size=(5, 192), dtype=np.uint64).astype(np.uint32)
    words[0, :3] = [0x7FC00001, 0xFFFFFFFF, 0x7F800001]  # float NaN and infinity patterns
    values = cube_bits.AFValues(words, rng.normal(size=(5, 25)).astype(np.float32), None, 32, 4)
    decoded = cube_bits.decode(cube_bits.encode(values))
    np.testing.assert_array_equal(decoded.words, words)
    # SH coefficients are kept as half floats (11 bits: a relative 5e-4)
    np.testing.assert_allclose(decoded.residual, values.residual, rtol=5e-4, atol=1e-7)
    assert len(cube_bits.encode(values).blocks) == 12 + 1  # 192 words, 25 halves
    bit_data, _ = cube_bits.texels(values)
    per_vertex = cube_bits.bit_texels(192)
    floats = bit_data.reshape(5, per_vertex * 4)
    for t in (0, 1, 23, 24, 31, 32, 1000, 6143):  # bit t is bit t % 24 of float t // 24
        expected = visibility.bits_at(words, np.array([t]))[:, 0]
        got = (floats[:, t // 24].astype(np.uint32) >> (t % 24)) & 1
        np.testing.assert_array_equal(got, expected)


def test_a_first_version_bake_reads_as_the_whole_grid_and_a_newer_one_is_refused(floor):
    """Version 1 stored every texel of the grid (no layout in its options): read as before, and
    relit through bit t for texel t; a version from a newer add-on names what it needs."""
    import dataclasses

    scene, points, normals, tracer = floor
    image = one_pixel_sun((0.4, -0.3, 0.8))
    request = pipeline.Request(
        ["Receivers"], method="ALL_FREQUENCY", lmax=4, options={"grid_rays": "ALL"}, environment=image
    )
    encoded = pipeline.run(scene, request, raytrace.EmbreeOccluder).encoded["Receivers"]
    af = methods.get("ALL_FREQUENCY")
    now = af.decode(encoded)
    old_meta = {
        **encoded.meta,
        "options": {k: v for k, v in encoded.meta["options"].items() if k != "layout"},
    }
    old = af.decode(dataclasses.replace(encoded, version=1, meta=old_meta))
    np.testing.assert_array_equal(old.words, now.words)
    assert allfreq.stored_slots(old.options) is None and allfreq.stored_slots(now.options) is None
    lighting = af.project(image, 4, now.options)
    surface = {"albedo": np.full((len(normals), 3), ALBEDO), "normals": normals}
    np.testing.assert_array_equal(
        af.relight(old, lighting, surface=surface), af.relight(now, lighting, surface=surface)
    )
    with pytest.raises(ValueError, match="schema version 3 needs a newer add-on"):
        af.decode(dataclasses.replace(encoded, version=3))


def test_bounces_are_added_once(floor):
    """With black surfaces the interreflected method equals the shadowed one; with bright ones its
    bounce part is the SH method's bounce part (direct light is never counted twice)."""
    scene, points, normals, tracer = floor
    image = one_pixel_sun((0.4, -0.3, 0.8), sky=1.0)
    shadowed, _ = bake_and_relight(scene, normals, image)
    black = SceneArrays(
        scene.points,
        scene.normals,
        scene.triangles,
        {"albedo": np.zeros((len(scene.triangles), 3))},
        scene.ranges,
    )
    unlit, values = bake_and_relight(black, normals, image, method="ALL_FREQUENCY_INTERREFLECTED")
    np.testing.assert_allclose(unlit, shadowed, rtol=1e-5, atol=1e-6)
    assert values.bounce is not None and not values.bounce.any()
    lit, _ = bake_and_relight(scene, normals, image, method="ALL_FREQUENCY_INTERREFLECTED")
    # the bounce of all the light in SH through the gatherer's own bounce term (the same rays as
    # the bake's; a separate shadowed SH bake would differ from its direct part by its noise,
    # which under a 3e4 sun swamps the bounce)
    terms: list = []
    transfer.interreflected_transfer(
        scene.points,
        scene.normals,
        scene.triangles,
        scene.albedo,
        allfreq.BOUNCE_LMAX,
        intersect=raytrace.EmbreeOccluder(scene.points, scene.triangles).intersect,
        samples=64,
        bounces=1,
        bounce_terms=terms,
    )
    lo, hi = scene.ranges["Receivers"]
    light = sh.project_equirect(image, allfreq.BOUNCE_LMAX)
    gain_sh = ALBEDO / np.pi * (terms[1][lo:hi, :, 0] @ light)
    gain_af = lit - shadowed
    assert gain_af.mean() > 0.01 * shadowed.mean()  # the floor gets light back from the box
    # measured: within 0.1%; the sun's bounce is 43% of the gain here, so counting it twice (or
    # not at all) is off by 43%
    assert abs(gain_af.mean() - gain_sh.mean()) < 0.05 * gain_sh.mean()


def test_a_turning_sun_moves_its_shadow_smoothly(floor):
    """Over a slow turn, no receiver's light jumps by more than the sun's contribution times the
    share of a texel one step crosses (twice, for the texels' uneven size): the bilinear filter
    interpolates between texel centres. Nearest texels, the alternative, pop."""
    scene, points, normals, tracer = floor
    image = one_pixel_sun((0.5, 0.0, 0.6))
    steps = np.radians(np.arange(0.0, 90.0, 0.25))  # a quarter turn in quarter degrees
    surface = {"albedo": np.full((len(normals), 3), ALBEDO), "normals": normals}
    af = methods.get("ALL_FREQUENCY")
    jumps = {}
    for filter_ in ("BILINEAR", "NEAREST"):
        _, values = bake_and_relight(scene, normals, image, filter=filter_)
        lighting = af.project(image, 4, values.options)
        frames = np.array([af.relight(values, lighting, rotation=a, surface=surface)[:, 0] for a in steps])
        jumps[filter_] = np.abs(np.diff(frames, axis=0)).max() / frames.max()
    texel_degrees = 90.0 / 32  # a texel at the face centre spans about 2.8 degrees
    assert jumps["BILINEAR"] < 2.0 * 0.25 / texel_degrees
    assert jumps["NEAREST"] > 3 * jumps["BILINEAR"]


def test_auto_bakes_sharp_shadows_under_a_sun_and_sh_under_a_smooth_sky(floor):
    scene, points, normals, tracer = floor
    sunny = one_pixel_sun((0.4, -0.3, 0.8), h=64, w=128, sun=3e4, sky=0.3)
    smooth = np.full((64, 128, 3), 0.3)
    smooth[:32] = 1.0  # a bright sky over a dark ground: no peak
    choices = {}
    for label, image, basis in (
        ("sun", sunny, "AUTO"),
        ("sky", smooth, "AUTO"),
        ("forced", smooth, "SHARP"),
        ("sh", sunny, "SMOOTH"),
    ):
        request = pipeline.Request(
            ["Receivers"], target=0.05, environment=image, environment_name="map", shadows=basis
        )
        outcome = pipeline.run(scene, request, raytrace.EmbreeOccluder)
        choices[label] = outcome.plan.choices["Receivers"]
    assert choices["sun"].method.startswith("ALL_FREQUENCY") and "sharp shadows" in choices["sun"].text(
        "lighting"
    )
    assert choices["sun"].measures["peak_share"] > 0.9
    assert not choices["sky"].method.startswith("ALL_FREQUENCY") and "spherical harmonics" in choices[
        "sky"
    ].text("lighting")
    assert (
        choices["forced"].method.startswith("ALL_FREQUENCY")
        and choices["forced"].text("lighting") == "set by the user"
    )
    assert not choices["sh"].method.startswith("ALL_FREQUENCY")
    with pytest.raises(ValueError, match="shadows must be"):
        pipeline.Request(["Receivers"], shadows="HAAR")


def test_every_gpu_variant_is_a_glsl_identifier():
    """Shader variants name GLSL interfaces: no '-' or '.' may slip in (OpenGL rejects them)."""
    import re

    rng = np.random.default_rng(0)
    words = rng.integers(0, 2**32, size=(2, 192), dtype=np.uint32)
    for bounce_lmax, bounce in ((-1, None), (4, rng.normal(size=(2, 25)).astype(np.float32))):
        for relight in ("SPLIT", "HAAR"):
            options = methods.get("ALL_FREQUENCY").check_options({"relight": relight})
            values = cube_bits.AFValues(
                words, rng.normal(size=(2, 25)).astype(np.float32), bounce, 32, 4, bounce_lmax, options
            )
            variant = methods.get("ALL_FREQUENCY").gpu_payload(values).variant
            assert re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", variant), variant
    assert re.fullmatch(
        r"[A-Za-z_][A-Za-z0-9_]*", methods.get("SHADOWED").gpu_payload(np.zeros((2, 9, 3))).variant
    )


def test_payloads_with_other_defines_have_other_variants():
    """Compiled shaders are cached by variant name, so two bakes whose shaders differ (the compact
    layout's bits a vertex vary with the World's lights) must not share a name."""
    rng = np.random.default_rng(0)
    af = methods.get("ALL_FREQUENCY")
    seen = {}
    for width, size, lmax in ((4, 64, 4), (13, 64, 4), (30, 64, 4), (192, 32, 4), (13, 64, 6)):
        options = {**af.check_options({}), "layout": "COMPACT" if width < 192 else "GRID"}
        values = cube_bits.AFValues(
            rng.integers(0, 2**32, size=(2, width), dtype=np.uint32),
            np.zeros((2, (lmax + 1) ** 2), dtype=np.float32),
            None,
            size,
            lmax,
            -1,
            options,
        )
        payload = af.gpu_payload(values)
        key = tuple(sorted(payload.defines.items()))
        assert seen.setdefault(payload.variant, key) == key, payload.variant
    assert len(seen) == 5


def test_bad_options_are_clear_errors():
    with pytest.raises(ValueError, match="relight must be one of SPLIT, HAAR"):
        pipeline.Request(["Receivers"], options={"relight": "BOTH"})
    with pytest.raises(ValueError, match="unknown option 'colour'"):
        pipeline.Request(["Receivers"], options={"colour": 1})
    with pytest.raises(ValueError, match="haar_terms must be 'AUTO' or 0 or more"):
        pipeline.Request(["Receivers"], options={"haar_terms": "MANY"})
    with pytest.raises(ValueError, match="unknown option 'haar_target'"):
        pipeline.Request(["Receivers"], options={"haar_target": 0.1})  # a bake sets it
    with pytest.raises(ValueError, match="grid_rays must be one of LIGHTS, ALL"):
        pipeline.Request(["Receivers"], options={"grid_rays": "SOME"})
    with pytest.raises(ValueError, match="coarse_size must be 4, 8 or 16 and below cube_size 16"):
        pipeline.Request(["Receivers"], options={"coarse_size": 16, "cube_size": 16})
    with pytest.raises(ValueError, match="lights must be at most 32"):
        pipeline.Request(["Receivers"], options={"lights": 64})


def test_a_fixed_interreflected_grid_bake_with_automatic_bounces_says_so(floor):
    """The method fixed, its rays and bounces automatic: the pilots size the rays, the bake adds
    bounces and its reasons say so (they once said 'none' while the bake added bounces)."""
    scene, _, _, _ = floor
    image = one_pixel_sun((0.4, -0.3, 0.8), h=64, w=128, sky=1.0)
    request = pipeline.Request(
        ["Receivers"], method="ALL_FREQUENCY_INTERREFLECTED", environment=image, target=0.05
    )
    outcome = pipeline.run(scene, request, raytrace.EmbreeOccluder)
    choice, result = outcome.plan.choices["Receivers"], outcome.results["Receivers"]
    assert result.bounces >= 1 and choice.bounces is None
    assert [r.code for r in choice.reasons["bounces"]] == ["bounces_auto"]
    assert choice.reasons["method"][0].code == "user" and choice.samples == result.samples >= 64
    assert [r.code for r in choice.reasons["lmax"]] == ["lmax_residual"]  # the pilots' lmax is above 6


def test_a_traced_sun_added_to_the_lighting_without_it_is_the_brute_force(floor):
    """The floor around a box under a one-pixel 3e4 sun: the relight without the per-pixel sun
    plus its direct light traced at the receivers (Lighting to Image's split) against a ray per
    map pixel, closer than the per-vertex relight with the sun through the grid's bits (both
    within 6%: a receiver near the shadow's edge is off by its penumbra)."""
    scene, points, normals, tracer = floor
    image = one_pixel_sun((0.4, -0.3, 0.8))
    reference = brute_force(scene, points, normals, tracer, image)
    per_vertex, values = bake_and_relight(scene, normals, image)
    af = methods.get("ALL_FREQUENCY")
    lighting = af.project(image, 4, values.options)
    without, sun = af.split_pixel_lights(lighting, 0.0, values.options)
    assert sun is not None and len(sun[0]) == 1
    surface = {"albedo": np.full((len(normals), 3), ALBEDO), "normals": normals}
    rest = af.relight(values, without, rotation=0.0, surface=surface)
    offset = transfer.default_offset(scene.points)
    traced = rest + ALBEDO / math.pi * shadowmap.traced_irradiance(
        points, normals, sun, tracer.occluded, offset=offset
    )
    error_traced, error_vertex = relative(traced, reference), relative(per_vertex, reference)
    assert error_traced < 0.06 and error_traced < error_vertex, (error_traced, error_vertex)
    # nothing in the way: the split is exact (the sun's direct light is E n . d at every point)
    open_sky = shadowmap.traced_irradiance(
        points, normals, sun, lambda o, d: np.zeros(len(o), bool), offset=offset
    )
    np.testing.assert_allclose(open_sky, np.outer(normals @ sun[0][0], sun[1][0]), rtol=1e-9)


def test_auto_traces_the_coarse_grid_twice_as_fine_under_a_sky_bright_near_the_horizon():
    """horizon_share against the closed form (a uniform map: the band's share of the sphere's
    area, 0.2; a map lit only in the band: 1; black: 0), and the grid plan's 'AUTO' coarse rays:
    twice the coarse grid under sunrise (its residual 0.37 in the band), the grid itself under
    city (0.07) and wherever the size is fixed by hand."""
    h, w = 256, 512
    z = sh.equirect_directions(h, w)[..., 2]
    assert allfreq.horizon_share(np.ones((h, w, 3))) == pytest.approx(0.2, abs=0.01)
    band = np.where((np.abs(z) < 0.19)[..., None], 1.0, 0.0) * np.ones(3)
    assert allfreq.horizon_share(band) == pytest.approx(1.0)
    assert allfreq.horizon_share(np.zeros((h, w, 3))) == 0.0
    options = allfreq.check_options({})
    maps = bundled_hdris()
    chosen = {}
    for name in ("sunrise", "city"):
        plan = allfreq.grid_plan(options, envmap.load(maps[name]))
        chosen[name] = allfreq.coarse_rays(options, plan)
    assert chosen == {"sunrise": 16, "city": 8}
    fixed = allfreq.check_options({"coarse_rays": 8})
    assert allfreq.coarse_rays(fixed, allfreq.grid_plan(fixed, envmap.load(maps["sunrise"]))) == 8
