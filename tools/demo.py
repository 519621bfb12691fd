"""The main job (``./dev demo``): install the built add-on into headless Blender, enable it,
make a small scene and render one frame through the add-on's own GPU code to a PNG.

Later issues grow this into the full bake-and-relight demo.

Usage: python tools/demo.py --zip dist/prt-<version>-linux_x64.zip [--out DIR] [--size W H]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

import blender_session

ROOT = blender_session.ROOT


def build_scene(bpy):
    """Suzanne with two subdivision levels on a ground plane, a coloured cube, and a camera."""
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    bpy.ops.mesh.primitive_plane_add(size=8)
    bpy.ops.mesh.primitive_monkey_add(location=(0, 0, 1), rotation=(0, 0, math.radians(-20)))
    monkey = bpy.context.object
    monkey.modifiers.new("Subdivision", "SUBSURF").levels = 2
    bpy.ops.object.shade_smooth()
    bpy.ops.mesh.primitive_cube_add(size=1, location=(1.9, 0.6, 0.5))
    red = bpy.data.materials.new("Red")
    red.diffuse_color = (0.8, 0.1, 0.05, 1.0)
    bpy.context.object.data.materials.append(red)
    bpy.ops.object.camera_add(location=(1.0, -7.5, 3.0), rotation=(math.radians(75), 0, math.radians(7)))
    bpy.context.scene.camera = bpy.context.object


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--zip", required=True, help="the built Linux extension zip")
    parser.add_argument("--out", default=os.path.join(ROOT, "out", "demo"), help="output folder")
    parser.add_argument("--size", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    args = parser.parse_args(argv)

    start = time.perf_counter()
    blender_session.prepare_environment()
    import bpy

    print(f"demo: Blender {bpy.app.version_string}, installing {os.path.relpath(args.zip, ROOT)}", flush=True)
    module = blender_session.install_zip(args.zip)
    api = blender_session.addon_module(module + ".api")
    info = api.info()
    print(f"demo: enabled {module}; baking would use {info['ray_backend_description']}", flush=True)
    print(f"demo: GPU {info['gpu_backend']}", flush=True)

    build_scene(bpy)
    path = os.path.abspath(os.path.join(args.out, "prt-frame.png"))
    t0 = time.perf_counter()
    result = bpy.ops.prt.render_preview(filepath=path, width=args.size[0], height=args.size[1])
    render_s = time.perf_counter() - t0
    if result != {"FINISHED"} or not os.path.isfile(path):
        print(f"demo: rendering failed ({result})", file=sys.stderr)
        return 1
    blender_session.disable(module)
    print(f"demo: wrote {path} ({args.size[0]}x{args.size[1]}, render {render_s:.2f} s)")
    print(f"demo: done in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
