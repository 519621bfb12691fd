"""Bake the Cycles references that the transfer tests compare against (``./dev run`` not needed).

Scene: ``tools/scenes.py:suzanne_on_plane`` (Suzanne, 2 subdivision levels applied, 7,958
vertices, on a subdivided ground plane, grey albedo 0.8). For each HDRI and Mapping rotation,
Cycles bakes Suzanne's vertices with DIFFUSE and pass_filter {COLOR, DIRECT} (matches shadowed
transfer) and {COLOR, DIRECT, INDIRECT} (interreflected). Results: float16 arrays in
``tests/data/cycles/<hdri>_<rotation>.npz`` with keys ``direct`` and ``global``, plus the sample
count. CI compares against these files; it never re-bakes.

``--sweep N`` bakes instead the full pass only at N Mapping rotations evenly spread over a full
turn, into ``tests/data/cycles/sweep/<hdri>_<k>of<N>.npz`` (keys ``full``, ``rotation``,
``samples``): the references of the rotation sweep (``benchmarks/rotation_sweep.py``).

``--glossy`` bakes the glossy references: Suzanne with a grey dielectric (Base Color 0.5, IOR
1.5) or a gold metal, at roughness 0.2, 0.4, 0.6 and 0.8 (gold at 0.05 too: ``GLOSSY_SHARP``), under forest, city and sunset, seen
from two cameras (``GLOSSY_CAMERAS``): Cycles COMBINED with ``view_from = 'ACTIVE_CAMERA'``, the
radiance toward the camera per vertex (diffuse and glossy, direct and indirect), into
``tests/data/cycles/glossy/<material>_r<roughness>_<hdri>_cam<k>.npz`` (roughness as ``%g``: r0.2, r0.05) (keys ``radiance``,
``camera``, ``samples``, the material's inputs). The committed glossy references are 1024-sample
bakes (``--glossy --samples 1024``, about 41 s each): at 256 samples two seeds differ by about
as much as the 4.5% and 5% goals allow.

Usage: .venv/blender-5.3/bin/python tools/cycles_references.py [--samples 256] [--hdri forest ...]
       [--sweep 16] [--glossy]
Takes about 30 s per bake on 2 cores at 256 samples.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import blender_session
import bundled
import scenes

ROOT = blender_session.ROOT
OUT = os.path.join(ROOT, "tests", "data", "cycles")
HDRIS = ("forest", "city", "sunset")
ROTATIONS = (0.0, 1.0)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--hdri", nargs="*", default=list(HDRIS))
    parser.add_argument("--sweep", type=int, default=0, help="full-pass bakes at this many rotations")
    parser.add_argument(
        "--glossy", action="store_true", help="the glossy references (COMBINED toward a camera)"
    )
    args = parser.parse_args(argv)
    blender_session.prepare_environment()
    import bpy
    import numpy as np

    maps = bundled.bundled_hdris()
    os.makedirs(OUT, exist_ok=True)
    if args.sweep:
        return sweep(bpy, np, maps, args)
    if args.glossy:
        return glossy(bpy, np, maps, args)
    for name in args.hdri:
        for rotation in ROTATIONS:
            bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
            monkey, _ = scenes.suzanne_on_plane(bpy)
            scenes.environment_world(bpy, maps[name], rotation_z=rotation)
            start = time.perf_counter()
            direct = scenes.cycles_vertex_bake(bpy, monkey, {"COLOR", "DIRECT"}, args.samples)
            full = scenes.cycles_vertex_bake(bpy, monkey, {"COLOR", "DIRECT", "INDIRECT"}, args.samples)
            path = os.path.join(OUT, f"{name}_{rotation:.1f}.npz")
            np.savez_compressed(
                path, direct=direct.astype(np.float16), full=full.astype(np.float16), samples=args.samples,
                blender=bpy.app.version_string,
            )  # fmt: skip
            print(f"{path}: {len(direct)} vertices, {time.perf_counter() - start:.0f} s", flush=True)
    return 0


def sweep(bpy, np, maps, args) -> int:
    """The full pass (COLOR, DIRECT, INDIRECT) at ``args.sweep`` rotations of each HDRI."""
    out = os.path.join(OUT, "sweep")
    os.makedirs(out, exist_ok=True)
    for name in args.hdri:
        for k in range(args.sweep):
            path = os.path.join(out, f"{name}_{k:02d}of{args.sweep}.npz")
            if os.path.exists(path):
                continue  # resumable: a sweep takes a while
            rotation = 2.0 * np.pi * k / args.sweep
            bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
            monkey, _ = scenes.suzanne_on_plane(bpy)
            scenes.environment_world(bpy, maps[name], rotation_z=rotation)
            start = time.perf_counter()
            full = scenes.cycles_vertex_bake(bpy, monkey, {"COLOR", "DIRECT", "INDIRECT"}, args.samples)
            np.savez_compressed(
                path, full=full.astype(np.float16), rotation=rotation, samples=args.samples,
                blender=bpy.app.version_string,
            )  # fmt: skip
            print(f"{path}: {time.perf_counter() - start:.0f} s", flush=True)
    return 0


GLOSSY_ROUGHNESS = (0.2, 0.4, 0.6, 0.8)
#: Sharper references, per material (a chrome-like metal: issue 24's goal at 0.05).
GLOSSY_SHARP = {"gold": (0.05,)}
#: Camera locations (looking at Suzanne's centre): in front of her face, and 50 degrees to her left.
GLOSSY_CAMERAS = ((1.7, -3.6, 1.4), (3.9, -1.0, 1.9))
GLOSSY_TARGET = (0.0, 0.0, 0.72)


def glossy(bpy, np, maps, args) -> int:
    """COMBINED radiance toward a camera per vertex of Suzanne, per material, roughness, map and
    camera (resumable)."""
    import mathutils

    out = os.path.join(OUT, "glossy")
    os.makedirs(out, exist_ok=True)
    for material, inputs in scenes.GLOSSY_MATERIALS.items():
        for roughness in GLOSSY_SHARP.get(material, ()) + GLOSSY_ROUGHNESS:
            for name in args.hdri:
                for k, location in enumerate(GLOSSY_CAMERAS):
                    path = os.path.join(out, f"{material}_r{roughness:g}_{name}_cam{k}.npz")
                    if os.path.exists(path):
                        continue
                    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
                    monkey, _ = scenes.suzanne_on_plane(bpy)
                    obj = bpy.data.objects[monkey]
                    mat = scenes.principled_with(
                        bpy, f"{material} {roughness}", {**inputs, "Roughness": roughness}
                    )
                    scenes.assign(obj, mat)
                    scenes.environment_world(bpy, maps[name])
                    camera_data = bpy.data.cameras.new("Camera")
                    camera = bpy.data.objects.new("Camera", camera_data)
                    bpy.context.scene.collection.objects.link(camera)
                    camera.location = location
                    direction = mathutils.Vector(GLOSSY_TARGET) - mathutils.Vector(location)
                    camera.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
                    bpy.context.scene.camera = camera
                    bpy.context.scene.render.bake.view_from = "ACTIVE_CAMERA"
                    start = time.perf_counter()
                    radiance = scenes.cycles_vertex_bake(
                        bpy, monkey, set(), args.samples, bake_type="COMBINED"
                    )
                    np.savez_compressed(
                        path, radiance=radiance.astype(np.float32), camera=np.array(location), samples=args.samples,
                        roughness=roughness, metallic=inputs["Metallic"], base_color=np.array(inputs["Base Color"]),
                        ior=inputs.get("IOR", mat.node_tree.nodes["Principled BSDF"].inputs["IOR"].default_value), blender=bpy.app.version_string,
                    )  # fmt: skip
                    print(f"{path}: {time.perf_counter() - start:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
