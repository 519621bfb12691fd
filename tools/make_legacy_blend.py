"""Make ``tests/data/legacy_v1.blend`` and ``legacy_v1.relight.npy`` with the first release.

The file is a bake made by the add-on as of commit cdd16b7 (bake record schema 1: separate
``baked_*`` properties), which ``tests/blender/test_bridge.py`` opens to check that the current
add-on still reads, relights and re-bakes it. This script checks that commit out into a
temporary git worktree, runs the bake there in headless Blender, and removes the worktree.

Usage: .venv/blender-5.3/bin/python tools/make_legacy_blend.py
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import textwrap

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RELEASE = "cdd16b7"
OUT = os.path.join(ROOT, "tests", "data")

BAKE = """
import sys
import bpy
import numpy as np
import scenes
from bundled import bundled_hdris
from bl_ext.prt_source.prt import api

bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
scenes.environment_world(bpy, bundled_hdris()["courtyard"], rotation_z=0.4)
bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, radius=0.5, location=(0, 0, 0.5))
bpy.context.object.name = "Ball"
bpy.context.object.data.materials.append(scenes.principled(bpy, "Red", (0.8, 0.2, 0.1)))
bpy.ops.mesh.primitive_plane_add(size=3)
bpy.context.object.name = "Ground"
bpy.context.object.data.materials.append(scenes.principled(bpy, "Grey", (0.6, 0.6, 0.6)))
api.bake(["Ball", "Ground"], mode="INTERREFLECTED", lmax=2, samples=64, bounces=1, refine=False)
np.save(sys.argv[2], api.relight("Ball", rotation=0.3))
bpy.ops.wm.save_as_mainfile(filepath=sys.argv[1], compress=True)
"""


def main() -> int:
    work = tempfile.mkdtemp(prefix="prt-legacy-")
    tree = os.path.join(work, "release")
    try:
        subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", tree, RELEASE], check=True)
        script = os.path.join(work, "bake.py")
        with open(script, "w", encoding="utf-8") as handle:
            handle.write(textwrap.dedent(BAKE))
        blend = os.path.join(OUT, "legacy_v1.blend")
        relight = os.path.join(OUT, "legacy_v1.relight.npy")
        for old in (blend, blend + "1"):  # no .blend1 backup next to it
            if os.path.exists(old):
                os.remove(old)
        subprocess.run(
            [sys.executable, os.path.join(tree, "tools", "run_script.py"), script, blend, relight], check=True
        )
        print(f"wrote {blend} and {relight}")
    finally:
        subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", tree], check=False)
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
