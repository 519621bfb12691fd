"""Run a user's script in headless bpy with the add-on enabled from this source tree
(``./dev run SCRIPT.py [ARGS...]``).

Inside the script, ``bpy.ops.prt.*`` work and the scripting API is importable as
``from bl_ext.prt_source.prt import api``. Blender's user folders point at a temporary
directory, so your own Blender configuration is never touched.
"""

from __future__ import annotations

import os
import runpy
import sys

import blender_session


def main() -> int:
    if len(sys.argv) < 2:
        print("usage: ./dev run [--blender 4.5|5.3] SCRIPT.py [ARGS...]", file=sys.stderr)
        return 2
    script = os.path.abspath(sys.argv[1])
    if not os.path.isfile(script):
        print(f"run: no such script: {sys.argv[1]}", file=sys.stderr)
        return 2
    blender_session.prepare_environment()
    import bpy  # noqa: F401  (starts Blender before the add-on is enabled)

    module = blender_session.enable_source_addon()
    print(f"run: {module} enabled; running {sys.argv[1]}", flush=True)
    sys.argv = sys.argv[1:]
    sys.path.insert(0, os.path.dirname(script))  # as `python script.py` does
    runpy.run_path(script, run_name="__main__")
    return 0


if __name__ == "__main__":
    sys.exit(main())
