"""Bake a fixed set of configurations and write every stored byte, or compare two such files.

A refactoring of the engine must leave every bake bit-identical. This dev tool (not shipped)
bakes the same configurations with whatever add-on version the tree holds and writes all that a
bake stores: the encoded blocks and tables of every object, and the record's method, lmax,
samples, bounces and options. Run it on two trees and compare::

    ./dev run tools/compare_bakes.py --out /tmp/before.npz      # in a worktree of the old commit
    ./dev run tools/compare_bakes.py --out /tmp/after.npz
    ./dev run tools/compare_bakes.py --compare /tmp/before.npz /tmp/after.npz

Two kinds of configuration: engine bakes of array scenes (``pipeline.run``, every method, Auto
under smooth and peaked light, glossy and coloured surfaces, refined bounce sources) and
Blender bakes through ``api.bake`` of Suzanne on a ground plane (what the bridge gathers and
stores). The tool adapts to the API of the tree it runs in (``mode=`` or ``method=``).
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bundled import bundled_hdris  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def _addon():
    import addon_utils

    name = next(m.__name__ for m in addon_utils.modules() if m.__name__.endswith(".prt"))
    return importlib.import_module(name)


# -- array scenes -------------------------------------------------------------------------------


def _box_on_floor():
    sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))
    from helpers import box_on_floor

    return box_on_floor()


def _grid(n, size, z=0.0, centre=(0.0, 0.0)):
    xs = np.linspace(-size / 2, size / 2, n)
    gx, gy = np.meshgrid(xs + centre[0], xs + centre[1], indexing="ij")
    points = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    return points, np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


def _sphere(n, radius, centre):
    u, v = np.meshgrid(np.linspace(0, 2 * math.pi, 2 * n, endpoint=False), np.linspace(0.1, math.pi - 0.1, n))
    d = np.stack([np.sin(v) * np.cos(u), np.sin(v) * np.sin(u), np.cos(v)], axis=-1).reshape(-1, 3)
    idx = np.arange(n * 2 * n).reshape(n, 2 * n)
    right = np.roll(idx, -1, axis=1)
    quads = np.stack([idx[:-1], right[:-1], right[1:], idx[1:]], axis=-1).reshape(-1, 4)
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return centre + radius * d, d, tris


def scenes(SceneArrays):
    """name -> SceneArrays: the box on a floor (coloured), and a ball on a coarse ground beside a
    finely tessellated patch (a coarse bounce source), both with specular inputs."""
    vertices, triangles, normals = _box_on_floor()
    albedo = np.tile([0.7, 0.5, 0.3], (len(triangles), 1))
    specular = np.tile([0.0, 0.5, 1.5, 0.5, 1.0, 1.0, 1.0], (len(triangles), 1))
    specular[2:, 0] = 1.0  # the box a metal
    specular[2:, 1] = 0.35
    box = SceneArrays(
        vertices,
        normals,
        triangles,
        {"albedo": albedo, "specular": specular},
        {"Floor": (0, 4), "Box": (4, 12)},
    )
    ground, gtris = _grid(3, 8.0)
    ball, bnormals, btris = _sphere(12, 0.6, np.array([0.0, 0.0, 0.7]))
    points = np.concatenate([ground, ball])
    normals = np.concatenate([np.tile([0.0, 0.0, 1.0], (len(ground), 1)), bnormals])
    tris = np.concatenate([gtris, btris + len(ground)])
    albedo = np.full((len(tris), 3), 0.8)
    albedo[len(gtris) :] = (0.8, 0.2, 0.2)
    specular = np.tile([0.0, 0.5, 1.5, 0.5, 1.0, 1.0, 1.0], (len(tris), 1))
    ranges = {"Ground": (0, len(ground)), "Ball": (len(ground), len(points))}
    ball_scene = SceneArrays(points, normals, tris, {"albedo": albedo, "specular": specular}, ranges)
    far, fnormals, ftris = _sphere(8, 0.5, np.array([300.0, 0.0, 5.0]))  # nothing near it
    diffuse = SceneArrays(
        np.concatenate([points, far]),
        np.concatenate([normals, fnormals]),
        np.concatenate([tris, ftris + len(points)]),
        {"albedo": np.concatenate([albedo, np.full((len(ftris), 3), 0.5)])},
        {**ranges, "Far": (len(points), len(points) + len(far))},
    )
    metal = SceneArrays(
        far,
        fnormals,
        ftris,
        {
            "albedo": np.full((len(ftris), 3), 0.9),
            "specular": np.tile([1.0, 0.4, 1.5, 0.5, 1, 1, 1], (len(ftris), 1)),
        },
        {"Far": (0, len(far))},
    )
    return {"box": box, "ball": ball_scene, "diffuse": diffuse, "metal": metal}


#: (name, scene, request arguments): ``method`` is the method (old trees: also the method).
ENGINE = [
    ("unshadowed", "box", {"names": ["Floor", "Box"], "method": "UNSHADOWED", "lmax": 4}),
    ("shadowed", "box", {"names": ["Floor", "Box"], "method": "SHADOWED", "lmax": 6, "samples": 128}),
    ("shadowed_auto_rays", "ball", {"names": ["Ball"], "method": "SHADOWED", "env": "forest"}),
    ("shadowed_env_lmax", "ball", {"names": ["Ball"], "method": "SHADOWED", "samples": 64, "env": "forest"}),
    ("inter", "box", {"names": ["Floor", "Box"], "method": "INTERREFLECTED", "lmax": 4, "samples": 64}),
    (
        "inter_2",
        "ball",
        {"names": ["Ball", "Ground"], "method": "INTERREFLECTED", "lmax": 3, "samples": 96, "bounces": 2},
    ),
    (
        "inter_refined",
        "ball",
        {"names": ["Ball"], "method": "INTERREFLECTED", "lmax": 4, "samples": 64, "refine": True},
    ),
    ("allfreq", "ball", {"names": ["Ball", "Ground"], "method": "ALL_FREQUENCY", "env": "city"}),
    (
        "allfreq_haar",
        "ball",
        {"names": ["Ground"], "method": "ALL_FREQUENCY", "env": "sunrise", "options": {"relight": "HAAR"}},
    ),
    (
        "allfreq_inter_auto_rays",
        "ball",
        {"names": ["Ball"], "method": "ALL_FREQUENCY_INTERREFLECTED", "env": "city"},
    ),
    (
        "allfreq_inter",
        "ball",
        {"names": ["Ball"], "method": "ALL_FREQUENCY_INTERREFLECTED", "samples": 64, "env": "city"},
    ),
    ("glossy", "box", {"names": ["Box"], "method": "GLOSSY", "lmax": 4, "samples": 64, "env": "forest"}),
    ("auto_forest", "ball", {"names": ["Ball", "Ground"], "env": "forest"}),
    ("auto_city", "ball", {"names": ["Ball", "Ground"], "env": "city"}),
    ("auto_city_sh", "ball", {"names": ["Ball", "Ground"], "env": "city", "basis": "SH"}),
    ("auto_forest_cube", "ball", {"names": ["Ball"], "env": "forest", "basis": "CUBE", "target": 0.05}),
    ("auto_box_metal", "box", {"names": ["Floor", "Box"], "env": "sunset"}),
    ("auto_no_env", "box", {"names": ["Floor", "Box"], "target": 0.05}),
    ("auto_d_forest", "diffuse", {"names": ["Ball", "Ground", "Far"], "env": "forest"}),
    ("auto_d_city", "diffuse", {"names": ["Ball", "Ground", "Far"], "env": "city"}),
    ("auto_d_city_sh", "diffuse", {"names": ["Ball", "Ground"], "env": "city", "basis": "SH"}),
    ("auto_d_forest_cube", "diffuse", {"names": ["Ball", "Far"], "env": "forest", "basis": "CUBE"}),
    ("auto_d_loose", "diffuse", {"names": ["Ball", "Ground"], "env": "courtyard", "target": 0.2}),
    ("auto_d_rays", "diffuse", {"names": ["Ball"], "env": "forest", "samples": 96, "lmax": 5}),
    ("auto_d_no_env", "diffuse", {"names": ["Ball", "Ground", "Far"]}),
    ("auto_d_city_loose", "diffuse", {"names": ["Ball", "Ground"], "env": "city", "target": 0.3}),
    ("auto_lone_metal", "metal", {"names": ["Far"], "env": "forest"}),
    ("auto_lone_metal_rays", "metal", {"names": ["Far"], "env": "forest", "samples": 200}),
    ("shadowed_fixed_lmax_auto_rays", "diffuse", {"names": ["Ground"], "method": "SHADOWED", "lmax": 3}),
]


def _engine_request(pipeline, args, hdris, envmap):
    args = dict(args)
    env = args.pop("env", None)
    if env is not None:
        image = envmap.load(hdris[env])
        h, w = image.shape[0] // 4, image.shape[1] // 4  # a quarter size, its energy kept: fast
        args["environment"] = image[: 4 * h, : 4 * w].reshape(h, 4, w, 4, 3).mean(axis=(1, 3))
        args["environment_name"] = env
    fields = inspect.signature(pipeline.Request).parameters
    if "method" not in fields and "mode" in fields:
        args["mode"] = args.pop("method", "AUTO")
    if "shadows" in fields and "basis" in args:  # the user's word for it since the plugin round
        args["shadows"] = {"SH": "SMOOTH", "CUBE": "SHARP"}[args.pop("basis")]
    return pipeline.Request(**args)


def engine_bakes(addon, out: dict, meta: dict) -> None:
    engine = addon.prt_addon
    from_scene = importlib.import_module(addon.__name__ + ".prt_addon.scene")
    hdris = bundled_hdris()
    built = scenes(from_scene.SceneArrays)
    for name, scene_name, args in ENGINE:
        request = _engine_request(engine.pipeline, args, hdris, engine.envmap)
        outcome = engine.pipeline.run(built[scene_name], request, engine.raytrace.EmbreeOccluder)
        entry = {"lmax": outcome.plan.lmax, "objects": {}}
        groups = {n: g for g in outcome.plan.groups for n in g.names}
        for obj, encoded in outcome.encoded.items():
            result = outcome.results[obj]
            why = {**groups[obj].reasons.get(obj, {}), **result.reasons}
            _store(out, f"engine/{name}/{obj}", encoded)
            entry["objects"][obj] = {
                "method": result.method,
                "lmax": result.lmax,
                "samples": result.samples,
                "bounces": result.bounces,
                "rays": result.rays,
                "options": _plain(result.options),
                "codec": [encoded.codec, encoded.version, _plain(encoded.meta)],
            }
            entry["objects"][obj]["reasons"] = {t: [r.code for r in rs] for t, rs in why.items()}
        meta[f"engine/{name}"] = entry
        print(f"engine {name}: {sorted((o, e['method']) for o, e in entry['objects'].items())}", flush=True)


def _store(out, prefix, encoded):
    for block in encoded.blocks:
        out[f"{prefix}/block/{block.name}"] = np.ascontiguousarray(block.data)
    for table, values in encoded.tables.items():
        out[f"{prefix}/table/{table}"] = np.asarray(values)


def _plain(value):
    return json.loads(json.dumps(value, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v)))


# -- Blender bakes --------------------------------------------------------------------------------

BLENDER = [
    ("b_auto_forest", "forest", {}),
    ("b_auto_city", "city", {}),
    ("b_shadowed", "forest", {"method": "SHADOWED", "lmax": 5, "samples": 96}),
    ("b_inter", "courtyard", {"method": "INTERREFLECTED", "lmax": 4, "samples": 64}),
    ("b_allfreq", "city", {"method": "ALL_FREQUENCY"}),
    ("b_gold", "sunset", {"gold": True}),
]


def blender_bakes(addon, out: dict, meta: dict) -> None:
    import bpy

    sys.path.insert(0, HERE)
    import scenes as tool_scenes

    api = addon.api
    hdris = bundled_hdris()
    keyword = "mode" if "mode" in inspect.signature(api.bake).parameters else "method"
    for name, hdri, args in BLENDER:
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        monkey, plane = tool_scenes.suzanne_on_plane(bpy, subdivisions=1)
        tool_scenes.environment_world(bpy, hdris[hdri], rotation_z=0.4)
        args = dict(args)
        if args.pop("gold", False):
            tool_scenes.assign(
                bpy.data.objects[monkey],
                tool_scenes.principled_with(bpy, "Gold", tool_scenes.GLOSSY_MATERIALS["gold"]),
            )
        if "method" in args:
            args[keyword] = args.pop("method")
        report = api.bake([monkey, plane], **args)
        entry = {"lmax": report["lmax"], "objects": {}}
        for obj in (monkey, plane):
            record, encoded = addon.bridge.storage.read_encoded(bpy.data.objects[obj])
            _store(out, f"blender/{name}/{obj}", encoded)
            entry["objects"][obj] = {
                "method": record.method,
                "lmax": record.lmax,
                "samples": record.samples,
                "bounces": record.bounces,
                "options": _plain(record.options),
                "codec": [record.codec, record.codec_version, _plain(record.codec_meta)],
                "storage": record.storage,
                "reasons": {t: [r["code"] for r in rs] for t, rs in record.reasons.items()},
            }
        meta[f"blender/{name}"] = entry
        print(f"blender {name}: {sorted((o, e['method']) for o, e in entry['objects'].items())}", flush=True)


# -- comparing ----------------------------------------------------------------------------------


def compare(a_path: str, b_path: str) -> int:
    a, b = np.load(a_path), np.load(b_path)
    meta_a = json.loads(bytes(a["__meta__"]).decode())
    meta_b = json.loads(bytes(b["__meta__"]).decode())
    problems = []
    for key in sorted(set(a.files) | set(b.files)):
        if key == "__meta__":
            continue
        if key not in a.files or key not in b.files:
            problems.append(f"{key}: only in {'the first' if key in a.files else 'the second'}")
        elif a[key].dtype != b[key].dtype or a[key].shape != b[key].shape:
            problems.append(f"{key}: {a[key].dtype}{a[key].shape} against {b[key].dtype}{b[key].shape}")
        elif a[key].tobytes() != b[key].tobytes():
            diff = np.abs(a[key].astype(np.float64) - b[key].astype(np.float64))
            problems.append(f"{key}: differs (largest {np.nanmax(diff):.3g})")
    notes = []
    for config in sorted(set(meta_a) | set(meta_b)):
        entry_a, entry_b = _split_reasons(meta_a.get(config)), _split_reasons(meta_b.get(config))
        if entry_a[0] != entry_b[0]:
            problems.append(f"{config}: records differ\n  {entry_a[0]}\n  {entry_b[0]}")
        if entry_a[1] != entry_b[1]:
            notes.append(f"{config}: reasons differ\n  {entry_a[1]}\n  {entry_b[1]}")
    print("\n".join(notes))
    arrays = len([k for k in a.files if k != "__meta__"])
    if problems:
        print("\n".join(problems))
        print(f"compare: {len(problems)} difference(s) over {arrays} arrays and {len(meta_a)} configurations")
        return 1
    print(f"compare: bit-identical: {arrays} arrays, {len(meta_a)} configurations")
    return 0


def _split_reasons(entry):
    """``(entry without reasons, {object: reasons})``: reasons are compared apart (their codes
    may change where a mend means them to; the stored transfer may not)."""
    if entry is None:
        return None, None
    entry = json.loads(json.dumps(entry))
    reasons = {name: item.pop("reasons", None) for name, item in entry.get("objects", {}).items()}
    return entry, reasons


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", help="write the bakes of this tree to this .npz")
    parser.add_argument("--compare", nargs=2, metavar=("A", "B"))
    parser.add_argument("--only", choices=("engine", "blender"))
    args = parser.parse_args()
    if args.compare:
        return compare(*args.compare)
    if not args.out:
        parser.error("--out or --compare")
    addon = _addon()
    out, meta = {}, {}
    if args.only != "blender":
        engine_bakes(addon, out, meta)
    if args.only != "engine":
        blender_bakes(addon, out, meta)
    out["__meta__"] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
    np.savez(args.out, **out)
    print(f"wrote {len(out) - 1} arrays of {len(meta)} configurations to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
