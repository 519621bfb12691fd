"""The method registry, the SH basis, the vector codec and the bake pipeline on arrays, each
against an independent computation (direct engine calls, brute-force sums)."""

import itertools
import math
import pathlib
import textwrap
import threading
import time

import numpy as np
import pytest
from helpers import box_on_floor

from prt_addon import auto, bases, codecs, effects, methods, pipeline, raytrace, reasons, sh, transfer
from prt_addon.bases.sh import SHLighting
from prt_addon.codecs import sh_vector
from prt_addon.methods.diffuse import SHVectorMethod
from prt_addon.progress import Cancelled, Progress
from prt_addon.scene import SceneArrays, digest


def box_scene(albedo=0.6):
    """The box on a floor as a SceneArrays with two objects: 'Floor' (4 vertices) and 'Box'."""
    vertices, triangles, normals = box_on_floor()
    surface = {"albedo": np.full((len(triangles), 3), albedo)}
    return SceneArrays(vertices, normals, triangles, surface, {"Floor": (0, 4), "Box": (4, 12)})


def lighting(lmax=4, seed=3):
    coeffs = np.random.default_rng(seed).normal(size=(sh.n_coeffs(lmax), 3))
    coeffs[0] += 4.0
    return SHLighting(coeffs)


# -- registry --------------------------------------------------------------------------------


def test_the_registry_lists_the_methods_cheapest_first():
    shipped = [
        "UNSHADOWED",
        "SHADOWED",
        "INTERREFLECTED",
        "ALL_FREQUENCY",
        "ALL_FREQUENCY_INTERREFLECTED",
        "GLOSSY",
    ]
    assert [name for name in methods.names() if name in shipped] == shipped  # cheapest first
    assert [m.order for m in methods.items()] == sorted(m.order for m in methods.items())
    assert pipeline.request_methods() == ["AUTO", *methods.names()]
    numbers = {m.name: m.enum_number for m in methods.items()}
    assert len(set(numbers.values())) == len(numbers) and 0 not in numbers.values()  # 0 is Auto
    # what .blend files of the first releases stored: never changed
    assert [numbers[name] for name in shipped] == [1, 2, 3, 4, 5, 6]
    assert methods.get("SHADOWED").rays == "occluded" and methods.get("UNSHADOWED").rays is None
    assert methods.get("INTERREFLECTED").scope == "SCENE" and methods.get("INTERREFLECTED").interreflects
    for method in methods.items():
        assert method.label and method.description and method.basis in bases.names()
        assert method.codec in codecs.names()


def test_registering_a_clash_or_an_unknown_name_is_a_clear_error():
    with pytest.raises(KeyError, match="unknown transfer method 'SPECULAR'; registered: UNSHADOWED"):
        methods.get("SPECULAR")
    with pytest.raises(KeyError, match="unknown lighting basis"):
        bases.get("HAAR")
    with pytest.raises(KeyError, match="unknown transfer codec"):
        codecs.get("cpca")

    class Copy(SHVectorMethod):
        name = "SHADOWED"
        enum_number = 99

    with pytest.raises(ValueError, match="already registered"):
        methods.register(Copy())

    class Reused(SHVectorMethod):
        name = "TEST_REUSED"
        enum_number = 2  # SHADOWED's

    with pytest.raises(ValueError, match="unique enum_number"):
        methods.register(Reused())
    assert "TEST_REUSED" not in methods.names()


# -- SH basis --------------------------------------------------------------------------------


def test_sh_lighting_pads_truncates_and_turns_as_the_mapping_node():
    light = lighting(lmax=3)
    assert light.lmax == 3
    np.testing.assert_array_equal(light.at(2), light.coeffs[:9])
    padded = light.at(5)
    assert padded.shape == (36, 3) and not padded[16:].any()
    angle = 0.7
    expected = sh.rotation_matrix(sh.mapping_node_rotation(angle), 3) @ light.coeffs
    np.testing.assert_allclose(light.rotated(angle), expected, atol=1e-14)
    # turning the map by angle shows at direction d what it showed at Rz(angle) d (the node's sense)
    d = np.array([[0.3, -0.5, 0.2]]) / np.linalg.norm([0.3, -0.5, 0.2])
    c, s = math.cos(angle), math.sin(angle)
    looked_up = d @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).T
    np.testing.assert_allclose(
        sh.reconstruct(light.rotated(angle), d), sh.reconstruct(light.coeffs, looked_up)
    )


def test_uniform_sky_has_radiance_one_everywhere():
    sky = bases.get("SH").uniform(4)
    directions = np.random.default_rng(0).normal(size=(50, 3))
    np.testing.assert_allclose(sh.reconstruct(sky.coeffs, directions), 1.0, atol=1e-12)


# -- vector codec ----------------------------------------------------------------------------


def test_an_encoding_refuses_two_blocks_of_one_attribute_name():
    # two blocks of one name would overwrite each other's mesh attribute (the sharp bits once
    # shared the blue channel's prefix)
    rows = np.zeros((3, 16), dtype=np.float32)
    codecs.Encoded(
        "x", 1, [codecs.Block("prt_A0", "FLOAT4X4", rows), codecs.Block("prt_B0", "FLOAT4X4", rows)], {}
    )
    with pytest.raises(ValueError, match="prt_B0 is written by two blocks"):
        codecs.Encoded("x", 1, [codecs.Block("prt_B0", "FLOAT4X4", rows)] * 2, {})


@pytest.mark.parametrize("in_place", [False, True, "rows"], ids=["copied", "in-place", "rows-of-a-scene"])
@pytest.mark.parametrize("shape", [(7, 9), (7, 25, 3), (5, 441)])
def test_vector_codec_round_trips_and_zeroes_non_finite_values(shape, in_place):
    values = np.random.default_rng(1).normal(size=shape).astype(np.float32)
    values[0, 0] = np.nan
    values[1, -1] = np.inf
    channels = 3 if len(shape) == 3 else 1
    if in_place:  # computed into the encoder's layout: its blocks are views
        if in_place == "rows":  # one object's rows of a scene-wide transfer
            scene = sh_vector.allocate(shape[0] + 6, shape[1], channels)
            target = scene[4 : 4 + shape[0]]
        else:
            target = sh_vector.allocate(shape[0], shape[1], channels)
        target[:] = values
        values = target
    encoded = sh_vector.encode(values)
    if in_place:
        assert all(np.shares_memory(b.data, values) for b in encoded.blocks)
        assert np.all(values[0, 0] == 0.0) and np.all(values[1, -1] == 0.0)  # cleaned where it lies
    else:
        assert not any(np.shares_memory(b.data, values) for b in encoded.blocks)
    n = shape[1]
    assert [b.name for b in encoded.blocks] == sh_vector.block_names(n, channels)
    assert len(encoded.blocks) == channels * math.ceil(n / 16)
    assert all(b.kind == "FLOAT4X4" and b.data.shape == (shape[0], 16) for b in encoded.blocks)
    decoded = sh_vector.decode(encoded)
    expected = np.nan_to_num(values, nan=0.0, posinf=0.0, neginf=0.0)
    np.testing.assert_array_equal(decoded, expected)
    assert encoded.nbytes == channels * math.ceil(n / 16) * 16 * 4 * shape[0]


def test_vector_codec_copies_views_that_are_not_whole_rows_of_its_layout():
    scene = sh_vector.allocate(6, 25, 3)
    scene[:] = 1.0
    for view in (scene[:, :, 0], scene[:, :20], scene[::2]):
        encoded = sh_vector.encode(view)
        assert not any(np.shares_memory(b.data, scene) for b in encoded.blocks)
        np.testing.assert_array_equal(sh_vector.decode(encoded), view)
    with pytest.raises(ValueError, match="channels must be 1 or 3"):
        sh_vector.allocate(2, 9, 2)


def test_vector_codec_texels_follow_the_shader_layout():
    """Texel (v * C + c) * G + g holds coefficients 4g..4g+3 of channel c of vertex v."""
    values = np.random.default_rng(2).normal(size=(4, 10, 3)).astype(np.float32)
    texels = sh_vector.texels(values)
    groups = sh_vector.texel_groups(10)
    assert groups == 3 and texels.shape == (4 * 3 * groups, 4)
    for v in range(4):
        for c in range(3):
            for k in range(10):
                g, j = divmod(k, 4)
                assert texels[(v * 3 + c) * groups + g, j] == values[v, k, c]


def test_decoding_a_newer_or_incomplete_encoding_is_refused():
    encoded = sh_vector.encode(np.zeros((3, 9), dtype=np.float32))
    newer = codecs.Encoded(encoded.codec, sh_vector.VERSION + 1, encoded.blocks, encoded.meta)
    with pytest.raises(ValueError, match="needs a newer add-on"):
        sh_vector.decode(newer)
    missing = codecs.Encoded(encoded.codec, encoded.version, [], encoded.meta)
    with pytest.raises(ValueError, match="prt_T0 are missing"):
        sh_vector.decode(missing)


# -- methods: relight and GPU payload ----------------------------------------------------------


@pytest.mark.parametrize("channels", [1, 3])
def test_sh_vector_relight_is_albedo_over_pi_times_the_dot_product_clamped(channels):
    rng = np.random.default_rng(4)
    shape = (6, 16) if channels == 1 else (6, 16, 3)
    values = rng.normal(size=shape).astype(np.float32)
    albedo = rng.uniform(size=(6, 3))
    light = lighting(lmax=3)
    out = methods.get("SHADOWED").relight(values, light, rotation=0.4, surface={"albedo": albedo})
    rotated = light.rotated(0.4)
    for v in range(6):
        for c in range(3):
            t = values[v] if channels == 1 else values[v, :, c]
            expected = max(0.0, albedo[v, c] / math.pi * float(np.dot(t.astype(np.float64), rotated[:, c])))
            assert out[v, c] == pytest.approx(expected, rel=1e-6, abs=1e-7)
    assert out.dtype == np.float32


def test_gpu_payload_and_lighting_rows_of_a_vector_method():
    values = np.zeros((5, 25), dtype=np.float32)
    payload = methods.get("INTERREFLECTED").gpu_payload(values)
    assert payload.variant.startswith("sh_vector_") and "vec3 prt_radiance(" in payload.source
    # the three diffuse methods draw with one shader; other defines, another variant
    assert methods.get("UNSHADOWED").gpu_payload(values).variant == payload.variant
    assert methods.get("SHADOWED").gpu_payload(np.zeros((5, 16), np.float32)).variant != payload.variant
    assert payload.defines == {"PRT_NCOEFF": "25", "PRT_GROUPS": "7", "PRT_CHANNELS": "1"}
    assert payload.textures["transfer_tex"].shape == (5 * 7, 4) and payload.lighting_vec4 == 25
    light = lighting(lmax=6)
    rows = methods.get("SHADOWED").gpu_lighting(light, 1.1, 4)
    assert rows.shape == (25, 4) and rows.dtype == np.float32 and not rows[:, 3].any()
    np.testing.assert_allclose(rows[:, :3], light.rotated(1.1, 4), rtol=1e-6, atol=1e-6)


# -- the pipeline against direct engine calls -----------------------------------------------------


def run(request, scene=None, progress=None):
    scene = scene or box_scene()
    return pipeline.run(scene, request, raytrace.EmbreeOccluder, progress)


def test_fixed_settings_give_exactly_the_direct_engine_results():
    scene = box_scene()
    tracer = raytrace.EmbreeOccluder(scene.points, scene.triangles)
    offset = transfer.default_offset(scene.points)
    shadowed = run(
        pipeline.Request(["Floor", "Box"], method="SHADOWED", lmax=3, samples=128, adaptive=False), scene
    )
    for name in ("Floor", "Box"):
        lo, hi = scene.ranges[name]
        direct = transfer.transfer_vectors(
            scene.points[lo:hi], scene.normals[lo:hi], 3, samples=128, occluded=tracer.occluded, offset=offset
        )
        np.testing.assert_array_equal(shadowed.results[name].values, direct)
        assert shadowed.results[name].rays > 0
        np.testing.assert_array_equal(sh_vector.decode(shadowed.encoded[name]), direct)
    unshadowed = run(pipeline.Request(["Box"], method="UNSHADOWED", lmax=2, adaptive=False), scene)
    np.testing.assert_array_equal(
        unshadowed.results["Box"].values, transfer.unshadowed_exact(scene.normals[4:12], 2).astype(np.float32)
    )
    assert unshadowed.results["Box"].rays == 0 and unshadowed.plan.lmax_reason[0].code == "user"
    inter = run(
        pipeline.Request(
            ["Floor", "Box"], method="INTERREFLECTED", lmax=2, samples=64, bounces=2, adaptive=False
        ),
        scene,
    )
    full, energies = transfer.interreflected_transfer(
        scene.points,
        scene.normals,
        scene.triangles,
        scene.albedo,
        2,
        intersect=tracer.intersect,
        samples=64,
        bounces=2,
    )
    np.testing.assert_array_equal(inter.results["Box"].values, full[4:12, :, 0])  # grey: stored as scalar
    assert inter.results["Box"].bounces == 2 and inter.results["Box"].bounce_energy == energies
    assert [g.method for g in inter.plan.groups] == ["INTERREFLECTED"]  # one pass for both objects


def test_fixed_lmax_without_environment_is_the_default_with_its_reason():
    outcome = run(pipeline.Request(["Box"], method="SHADOWED", samples=32, adaptive=False))
    assert outcome.plan.lmax == 4 and outcome.plan.lmax_reason[0].code == "lmax_no_environment"
    assert outcome.plan.lmax_reason[0].text() == "no Environment Texture in the World: default lmax 4"


def test_auto_plan_groups_and_reasons():
    small = {"Floor": (64, 0.0), "Box": (64, 0.0)}  # some detail, quickly
    outcome = run(pipeline.Request(["Floor", "Box"], target=0.05, limits=small))
    assert outcome.plan.choices is not None and set(outcome.results) == {"Floor", "Box"}
    for group in outcome.plan.groups:
        for name in group.names:
            assert {"method", "samples", "bounces", "detail"} <= set(group.reasons[name])
            assert all(isinstance(r, reasons.Reason) for items in group.reasons[name].values() for r in items)
    assert outcome.pilot_seconds > 0 and outcome.seconds >= outcome.pilot_seconds


def test_bad_requests_are_clear_errors():
    with pytest.raises(ValueError, match="method must be one of AUTO, UNSHADOWED"):
        pipeline.Request(["Box"], method="SPECULAR")
    with pytest.raises(ValueError, match="error target"):
        pipeline.Request(["Box"], target=1.5)
    with pytest.raises(ValueError, match="samples must be a positive integer"):
        pipeline.Request(["Box"], samples=0)
    with pytest.raises(ValueError, match="lmax must be between 0 and 30"):
        pipeline.Request(["Box"], lmax=31)
    with pytest.raises(ValueError, match="refine must be"):
        pipeline.Request(["Box"], refine="yes")
    with pytest.raises(ValueError, match="no objects to bake"):
        pipeline.Request([])
    with pytest.raises(ValueError, match="'Nope' has no vertices"):
        run(pipeline.Request(["Nope"], method="UNSHADOWED", lmax=2))


# -- progress, cancel and Ctrl-C ------------------------------------------------------------------


def test_progress_goes_through_every_phase_and_ends_complete():
    seen, overall = [], []
    progress = Progress(lambda p: (seen.append((p.phase, p.fraction)), overall.append(p.overall)))
    small = {"Floor": (64, 0.0), "Box": (64, 0.0)}  # some detail, quickly
    run(pipeline.Request(["Floor", "Box"], target=0.05, limits=small), progress=progress)
    phases = [phase for phase, _ in seen]
    assert [p for i, p in enumerate(phases) if i == 0 or phases[i - 1] != p] == [
        "plan",
        "adapt",
        "refine",
        "compute",
        "encode",
    ]
    assert any(phase == "plan" and 0 < f < 1 for phase, f in seen)  # the pilots report progress too
    assert any(phase == "adapt" and 0 < f < 1 for phase, f in seen)  # and the refinement
    assert seen[-1] == ("encode", 1.0) and progress.overall == 1.0
    for phase in ("plan", "adapt", "compute"):
        fractions = [f for p, f in seen if p == phase]
        assert fractions == sorted(fractions), phase  # never goes back within a phase
    assert overall == sorted(overall)  # the progress bar over the whole bake never goes back


@pytest.mark.parametrize("phase", ["plan", "compute"])
def test_a_cancel_stops_each_phase_at_its_next_report(phase):
    progress = Progress()
    calls = {"after": 0}

    def watch(p):
        if p.phase == phase and p.fraction > 0:
            if p.cancelled:
                calls["after"] += 1
            p.cancel()

    progress._on_update = watch
    with pytest.raises(Cancelled):
        run(pipeline.Request(["Floor", "Box"], target=0.05, samples=None, adaptive=False), progress=progress)
    assert progress.phase == phase and calls["after"] == 0  # the report after the cancel raised


def test_ctrl_c_is_not_a_cancel_and_drops_the_batches_not_started():
    """A KeyboardInterrupt (Ctrl-C arriving in the main thread) propagates as itself."""
    points = np.random.default_rng(5).normal(size=(4000, 3))
    started = []
    lock = threading.Lock()

    def occluded(origins, directions):
        with lock:
            started.append(len(origins))
        time.sleep(0.005)  # a batch takes a while, as real ray casting does
        return np.zeros(len(origins), dtype=bool)

    def interrupt(done, total):
        if done >= 512:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        transfer.transfer_vectors(
            points, points, 2, samples=8, occluded=occluded, progress=interrupt, chunk=64, threads=2
        )
    assert len(started) < 20  # of 63 batches: those not started when Ctrl-C came were dropped


# -- reasons and fingerprints ---------------------------------------------------------------------


def test_every_reason_code_is_worded_from_its_values():
    samples = {
        "text": "x",
        "bounces": 2,
        "lmax": 6,
        "error": 0.0123,
        "object": "Suzanne",
        "grid": 32,
        "glossy": 2,
        "regions": 3,
        "top": 10,
        "budget": 0.0141,
        "image": "forest.exr",
        "what": "irradiance",
        "error_percent": 1.2,
        "captured_percent": 99.1,
        "target_percent": 1.0,
        "effect": 0.131,
        "limit": 0.005,
        "share": 0.25,
        "threshold": 0.01,
        "bounce": 0.018,
        "noise": 0.0198,
        "pilot": 64,
        "samples": 96,
        "expected": 0.0162,
        "sources": "Ground",
        "source": "Ground",
        "receiver": "Suzanne",
        "ratio": 8.3,
        "splits": 3,
        "lights": 8,
        "source_edge": 0.5,
        "receiver_edge": 0.06,
        "metallic": 1.0,
        "needed": 2,
        "roughness": 0.05,
        "target": 0.01,
        "clamped": 0.35,
        "clusters": 256,
        "vectors": 16,
        "before_mb": 412.0,
        "after_mb": 9.1,
        "method": "Glossy",
        "added": 420,
        "rounds": 6,
        "left": 0.004,
        "edge": 0.015,
        "worst": 0.35,
        "pool": 8192,
    }
    for code in reasons.WORDING:
        text = reasons.Reason(code, samples).text()
        assert text and "{" not in text, code
    mode = reasons.Reason("mode_shadowed", {"effect": 0.131, "bounce": 0.0042, "threshold": 0.01})
    assert (
        mode.text()
        == "shadowing changes its lighting by 13.1%; the first bounce adds only 0.42% (under 1.0%)"
    )
    assert reasons.Reason.from_dict(mode.to_dict()) == mode
    clamp = reasons.Reason(
        "roughness_clamped", {"object": "Suzanne", "roughness": 0.0, "lmax": 6, "clamped": 0.35}
    )
    assert clamp.text().startswith("object 'Suzanne': roughness 0.00 is sharper than glossy lmax 6 holds")
    assert reasons.from_dicts({"method": [{"code": "from_a_newer_addon", "values": {}}]}) == {"method": []}
    with pytest.raises(ValueError, match="unknown reason code"):
        reasons.Reason("nonsense")


@pytest.mark.parametrize("target", [0.02, 0.08])
def test_shadow_and_bounce_needs_follow_the_named_thresholds(target, monkeypatch):
    """shadow_needs switches exactly at UNSHADOWED_SHARE and BOUNCE_SHARE of the target, its
    reasons quote the thresholds it used (so changing a constant changes both), and the
    registry bakes each set of needs with the cheapest method that models it."""
    eps = 1e-9
    limit, threshold = auto.UNSHADOWED_SHARE * target, auto.BOUNCE_SHARE * target
    weights = {effect.name: effect.weight for effect in effects.items()}

    def method(effect, bounce):
        return methods.cheapest(auto.shadow_needs(effect, bounce, target)[0], weights).name

    assert auto.shadow_needs(limit - eps, 0.0, target)[0] == frozenset()
    assert method(limit - eps, 0.0) == "UNSHADOWED"
    assert method(limit + eps, threshold - eps) == "SHADOWED"
    needs, reason = auto.shadow_needs(limit + eps, threshold + eps, target)
    assert needs == {"shadows", "bounces"} and f"(over {threshold:.1%})" in reason.text()
    assert method(limit + eps, threshold + eps) == "INTERREFLECTED"
    monkeypatch.setattr(auto, "UNSHADOWED_SHARE", 0.5)
    needs, reason = auto.shadow_needs(0.4 * target, 0.0, target)
    assert needs == frozenset() and "50% of the target" in reason.text()


@pytest.mark.parametrize(
    "shadows, bounces, sharp, specular", list(itertools.product([False, True], repeat=4))
)
def test_the_registry_bakes_every_set_of_needs_as_auto_always_did(shadows, bounces, sharp, specular):
    """Auto's rule as it was written before methods declared what they model: glossy for
    specular reflection, else unshadowed without shadows, else shadowed or interreflected, on
    the all-frequency grid under sharp light (bounces and sharp light matter only with shadows)."""
    needs = {name for name, on in (("shadows", shadows), ("specular", specular)) if on}
    needs |= {name for name, on in (("bounces", bounces), ("sharp_light", sharp)) if on and shadows}
    if specular:
        expected = "GLOSSY"
    elif not shadows:
        expected = "UNSHADOWED"
    else:
        expected = "INTERREFLECTED" if bounces else "SHADOWED"
        if sharp:
            expected = {"SHADOWED": "ALL_FREQUENCY", "INTERREFLECTED": "ALL_FREQUENCY_INTERREFLECTED"}[
                expected
            ]
    weights = {effect.name: effect.weight for effect in effects.items()}
    assert methods.cheapest(needs, weights).name == expected, needs


def test_fixed_settings_stop_bounces_at_the_share_auto_uses():
    outcome = run(
        pipeline.Request(
            ["Floor", "Box"], method="INTERREFLECTED", lmax=2, samples=32, target=0.04, adaptive=False
        )
    )
    assert outcome.plan.groups[0].settings.bounce_threshold == auto.BOUNCE_SHARE * 0.04


def test_fingerprints_ignore_round_off_and_see_real_changes():
    a = np.random.default_rng(6).normal(size=(100, 3))
    assert digest(a) == digest(a + 1e-12)
    assert digest(a) != digest(a + np.array([0.0, 0.0, 1e-3]))


#: A toy method as a package of its own (docs/architecture.md walks through it).
TOY = pathlib.Path(__file__).parents[1] / "toy_method"


@pytest.fixture
def toy():
    loaded = methods.load(TOY)
    yield loaded
    methods.unload(loaded)
    assert "TEST_POSTER" not in methods.names() and "poster" not in effects.names()
    assert not set(loaded.wordings) & set(reasons.WORDING)


def _package(tmp_path, name, body):
    """A method package written for a test: ``__init__.py`` of ``body``, and a GLSL file."""
    folder = tmp_path / name
    folder.mkdir()
    (folder / "__init__.py").write_text(textwrap.dedent(body))
    (folder / "own.glsl").write_text(
        "vec3 prt_radiance(int v, vec3 a, vec3 p, vec3 n, vec3 e) { return a; }\n"
    )
    return folder


#: A package with everything of its own: a codec, an effect, a wording and a method.
OWN_CODEC = """
    import sys
    from ... import effects, reasons
    from ...codecs import register as register_codec, sh_vector
    from .. import register
    from ..diffuse.unshadowed import Unshadowed

    NAME, VERSION = "test_own_codec", 1

    def encode(values):
        encoded = sh_vector.encode(values)
        encoded.codec = NAME
        return encoded

    def decode(encoded):
        return sh_vector.decode(encoded)

    register_codec(sys.modules[__name__])
    reasons.add_wording({"test_own": "a test's own reason"})
    effects.register(effects.Effect("test_own", "a test's own effect", weight=0.5, topic="test"))

    class Own(Unshadowed):
        name, label, description = "TEST_OWN", "Own", "a test method"
        codec, glsl, provides, enum_number = NAME, ("own.glsl",), frozenset({"test_own"}), 9002

    register(Own())
    FAIL
"""


def test_a_package_loads_unloads_and_loads_again_and_a_failed_one_leaves_nothing(tmp_path):
    good = _package(tmp_path, "own_codec", OWN_CODEC.replace("    FAIL\n", ""))
    for _ in range(2):  # unloaded without a trace, so it loads again
        loaded = methods.load(good)
        assert (loaded.methods, loaded.codecs, loaded.effects, loaded.wordings) == (
            ["TEST_OWN"],
            ["test_own_codec"],
            ["test_own"],
            ["test_own"],
        )
        assert methods.get("TEST_OWN").codec == "test_own_codec"
        methods.unload(loaded)
        assert "TEST_OWN" not in methods.names() and "test_own_codec" not in codecs.names()
        assert "test_own" not in effects.names() and "test_own" not in reasons.WORDING
    bad = _package(tmp_path, "broken", OWN_CODEC.replace("FAIL", "raise RuntimeError('broken on import')"))
    with pytest.raises(RuntimeError, match="broken on import"):
        methods.load(bad)
    assert "TEST_OWN" not in methods.names() and "test_own_codec" not in codecs.names()
    assert "test_own" not in effects.names() and "test_own" not in reasons.WORDING
    methods.unload(methods.load(good))  # nothing of the failed one is left in the way
    with pytest.raises(ValueError, match="no method package at"):
        methods.load(tmp_path / "nothing here")


def test_a_method_package_is_loaded_with_one_line_and_auto_bakes_what_it_models(toy):
    """The toy package registers its method, its effect and its wordings; Auto bakes an object
    that needs its effect with it (and one that does not without), the pipeline, the codec and
    the relight take it without other edits."""
    assert toy.methods == ["TEST_POSTER"] and toy.effects == ["poster"]
    assert set(toy.wordings) == {"poster_flat", "poster_not_flat"}
    assert "TEST_POSTER" in pipeline.request_methods()
    with pytest.raises(ValueError, match="loaded already"):
        methods.load(TOY)
    scene = box_scene(albedo=(0.9, 0.05, 0.05))  # one flat, saturated colour
    outcome = run(pipeline.Request(["Box"], target=0.05, lmax=2, adaptive=False), scene)
    choice = outcome.plan.choices["Box"]
    assert choice.method == "TEST_POSTER" and choice.reasons["poster"][0].code == "poster_flat"
    assert choice.text("poster").startswith("one flat colour of saturation 94%")
    assert choice.reasons["method"][-1].code == "need_unmet"  # its shadows: the poster look won
    grey_request = pipeline.Request(["Box"], target=0.05, lmax=2, adaptive=False)
    grey = run(grey_request, box_scene(0.6)).plan.choices["Box"]
    assert grey.method != "TEST_POSTER" and grey.reasons["poster"][0].code == "poster_not_flat"
    method = methods.get("TEST_POSTER")
    decoded = method.decode(outcome.encoded["Box"])
    np.testing.assert_array_equal(
        decoded, transfer.unshadowed_exact(scene.normals[4:12], 2).astype(np.float32)
    )
    light, albedo = lighting(lmax=2), np.full((8, 3), 0.5)
    irradiance = transfer.unshadowed_exact(scene.normals[4:12], 2) @ light.rotated(0.4)
    expected = albedo / math.pi * np.maximum(irradiance, 0) ** 2 / (np.maximum(irradiance, 0) + 1)
    np.testing.assert_allclose(
        method.relight(decoded, light, rotation=0.4, surface={"albedo": albedo}),
        expected,
        rtol=1e-5,
        atol=1e-7,
    )
    payload = method.gpu_payload(decoded)  # its GLSL after the diffuse irradiance it calls
    assert payload.source.index("vec3 prt_sh_irradiance(") < payload.source.index("vec3 prt_radiance(")
    assert payload.variant != methods.get("UNSHADOWED").gpu_payload(decoded).variant


@pytest.mark.parametrize(
    "method, albedo, channels", [("SHADOWED", 0.6, 1), ("INTERREFLECTED", (0.9, 0.2, 0.1), 3)]
)
def test_a_transfer_too_large_for_the_viewport_is_refused_before_any_ray(method, albedo, channels):
    scene = box_scene(albedo)
    boxes = scene.count(["Box"])
    # one texture part holding the Box's transfer at lmax 5 (9 texels a channel), not at 6 (13)
    budget = (boxes * channels * sh_vector.texel_groups(sh.n_coeffs(5)), 1)
    traced = []

    def make_tracer(points, triangles):
        traced.append(len(triangles))
        return raytrace.EmbreeOccluder(points, triangles)

    request = pipeline.Request(["Box"], method=method, lmax=6, samples=32, gpu_limits=budget, adaptive=False)
    with pytest.raises(
        ValueError,
        match=r"'Box': at lmax 6 .* GiB of GPU texture in 2 textures, over the 1 .*the largest that fits is lmax 5",
    ):
        pipeline.run(scene, request, _counting(make_tracer, traced))
    assert -1 not in traced  # a tracer may be built, but no ray was cast
    request = pipeline.Request(["Box"], method=method, lmax=5, samples=32, gpu_limits=budget, adaptive=False)
    assert pipeline.run(scene, request, raytrace.EmbreeOccluder).results["Box"].lmax == 5


def drawn_texels(method, values) -> list[int]:
    """Texels of each texture a draw reads, from the method's own payload (lighting-sized ones
    as 1), in the order of :meth:`TransferMethod.gpu_textures`."""
    payload = method.gpu_payload(values)
    lighting_sized = len(payload.object_textures) + len(payload.frame_textures)
    return [len(texels) for texels in payload.textures.values()] + [1] * lighting_sized


def sunny_sky(h=32, w=64):
    image = np.full((h, w, 3), 0.4)
    image[6:8, 20:23] = 3e3  # a sun: the all-frequency bake's compact grid follows it
    return image


@pytest.mark.parametrize(
    "method, coloured, options",
    [
        ("SHADOWED", False, {}),
        ("INTERREFLECTED", True, {}),
        ("ALL_FREQUENCY", False, {}),
        ("ALL_FREQUENCY", False, {"relight": "HAAR", "cube_size": 32}),
        ("ALL_FREQUENCY_INTERREFLECTED", True, {}),
    ],
)
def test_the_up_front_texture_sizes_are_what_the_bake_draws(method, coloured, options):
    scene = box_scene((0.9, 0.3, 0.1) if coloured else 0.6)
    image = sunny_sky()
    m = methods.get(method)
    request = pipeline.Request(
        ["Box"], method=method, lmax=4, samples=32, bounces=1 if m.interreflects else 0, options=options,
        environment=image, adaptive=False,
    )  # fmt: skip
    values = m.decode(pipeline.run(scene, request, raytrace.EmbreeOccluder).encoded["Box"])
    settings = methods.Settings(4, 32, 1, options=m.check_options(options), environment=image)
    channels = 3 if coloured and m.interreflects else 1
    estimate = m.gpu_textures(scene.count(["Box"]), settings, channels)
    assert estimate == drawn_texels(m, values)  # these methods know their sizes before the bake
    # one texture part of the largest: the all-frequency bits and SH need two whatever the lmax
    limits = (max(estimate), 1)
    request = pipeline.Request(
        ["Box"], method=method, lmax=4, samples=32, options=options, environment=image, gpu_limits=limits,
        adaptive=False,
    )  # fmt: skip
    if len(estimate) == 1:
        pipeline.run(scene, request, raytrace.EmbreeOccluder)  # fits
    else:
        with pytest.raises(ValueError, match="no lmax fits; a smaller cube_size option may"):
            pipeline.run(scene, request, raytrace.EmbreeOccluder)


def _counting(make_tracer, traced):
    """A tracer factory whose tracers record every ray query (none may run before the check)."""

    class Counted:
        def __init__(self, points, triangles):
            self.inner = make_tracer(points, triangles)

        def occluded(self, origins, directions):
            traced.append(-1)
            return self.inner.occluded(origins, directions)

        def intersect(self, origins, directions):
            traced.append(-1)
            return self.inner.intersect(origins, directions)

    return Counted
