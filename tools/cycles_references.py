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

Usage: .venv/blender-5.3/bin/python tools/cycles_references.py [--samples 256] [--hdri forest ...]
       [--sweep 16]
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
    args = parser.parse_args(argv)
    blender_session.prepare_environment()
    import bpy
    import numpy as np

    maps = bundled.bundled_hdris()
    os.makedirs(OUT, exist_ok=True)
    if args.sweep:
        return sweep(bpy, np, maps, args)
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


if __name__ == "__main__":
    sys.exit(main())
