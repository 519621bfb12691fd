"""Render-farm bakes from the command line: split a big file's bake by objects across machines.

Each task a farm manager (Flamenco, Deadline, a shell loop) runs is one background Blender::

    blender -b scene.blend --python-expr "from bl_ext.user_default.prt import farm; farm.main()" \\
        -- bake --objects Rock Tree --out //prt/task_01.npz [--method SHADOWED --lmax 8 --samples 512]

and once all tasks are done, one merge stores their sidecar files into the .blend and saves it::

    blender -b scene.blend --python-expr "from bl_ext.user_default.prt import farm; farm.main()" \\
        -- merge "//prt/task_*.npz" --save

``plan --tasks N`` prints N lines of object names, balanced by vertex count (the ``--objects``
of each task). ``user_default`` is the extension repository the add-on was installed into.
Errors print one line, ``PRT farm: error: ...``, and exit with status 1 (a failed task);
Ctrl-C stops a bake with nothing written.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["main", "plan"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="farm", description="PRT farm bakes (see the module docstring)")
    commands = parser.add_subparsers(dest="command", required=True)
    bake = commands.add_parser("bake", help="bake named objects into a sidecar file")
    bake.add_argument("--objects", nargs="+", required=True, help="mesh objects to bake")
    bake.add_argument("--out", required=True, help="the sidecar file to write (// is the .blend's folder)")
    bake.add_argument("--method", default="AUTO", help="AUTO or a transfer method (e.g. SHADOWED)")
    bake.add_argument("--lmax", type=int, default=None)
    bake.add_argument("--samples", type=int, default=None)
    bake.add_argument("--bounces", type=int, default=0)
    bake.add_argument("--threads", type=int, default=None, help="0: every core (default: the preference)")
    bake.add_argument("--target", type=float, default=None, help="Auto's error target (default 0.02)")
    bake.add_argument(
        "--memory",
        type=float,
        default=None,
        help="bounce memory in MB (default: the preference; 0: automatic)",
    )
    bake.add_argument(
        "--refine",
        choices=("auto", "on", "off"),
        default="auto",
        help="split coarse bounce sources near this task's objects (off: as one bake of every object)",
    )
    bake.add_argument(
        "--detail",
        choices=("auto", "on", "off"),
        default="auto",
        help=(
            "adaptive detail: add vertices where an object's light changes across its faces (each object's"
            " Detail Budget); a task refines its own objects, the others bounce light from their own meshes"
        ),
    )
    merge = commands.add_parser("merge", help="store sidecar files into the .blend")
    merge.add_argument("files", nargs="+")
    merge.add_argument("--save", action="store_true", help="save the .blend after merging")
    split = commands.add_parser("plan", help="print the objects of N tasks, balanced by vertices")
    split.add_argument("--tasks", type=int, required=True)
    return parser


def plan(tasks: int) -> list[list[str]]:
    """The visible mesh objects in ``tasks`` groups of about equal vertex counts (largest first
    into the lightest group); empty groups are left out."""
    import bpy

    if tasks < 1:
        raise ValueError(f"tasks must be at least 1, got {tasks}")
    meshes = sorted(
        (o for o in bpy.context.view_layer.objects if o.type == "MESH" and o.visible_get()),
        key=lambda o: (-len(o.data.vertices), o.name),
    )
    groups = [[0, []] for _ in range(tasks)]
    for obj in meshes:
        lightest = min(groups, key=lambda g: g[0])
        lightest[0] += len(obj.data.vertices)
        lightest[1].append(obj.name)
    return [names for _, names in groups if names]


def _expand(patterns) -> list[str]:
    """Each pattern (``//`` is the .blend's folder; ``*`` and ``?`` match) as the files it names."""
    import glob

    import bpy

    files = []
    for pattern in patterns:
        path = bpy.path.abspath(pattern)
        if glob.has_magic(path):
            found = sorted(glob.glob(path))
            if not found:
                raise ValueError(f"no sidecar files match {pattern!r}")
            files += found
        else:
            files.append(path)
    return files


def main(argv=None) -> int:
    """Run one command; ``argv`` defaults to what follows ``--`` on Blender's command line.
    Exits Blender with status 1 on an error when run from the command line (``argv`` None)."""
    from . import api

    from_command_line = argv is None
    if argv is None:
        argv = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    args = _parser().parse_args(argv)
    try:
        if args.command == "bake":
            kwargs = {"target": args.target} if args.target is not None else {}
            if args.memory is not None:  # 0: automatic, within about twice the stored transfer
                kwargs["memory"] = int(args.memory * 2**20)
            api.bake(
                args.objects,
                method=args.method,
                lmax=args.lmax,
                samples=args.samples,
                bounces=args.bounces,
                threads=args.threads,
                refine={"auto": "AUTO", "on": True, "off": False}[args.refine],
                adaptive={"auto": "AUTO", "on": True, "off": False}[args.detail],
                sidecar=args.out,
                **kwargs,
            )
        elif args.command == "merge":
            api.merge_sidecars(_expand(args.files), save=args.save)
        else:
            for names in plan(args.tasks):
                print(" ".join(names), flush=True)
    except (ValueError, RuntimeError, api.Cancelled) as exc:
        print(f"PRT farm: error: {exc}", file=sys.stderr, flush=True)
        if from_command_line:
            sys.exit(1)
        raise
    return 0
