"""Build the installable extension zips: ``./dev build``.

1. Read the pinned wheels from ``blender_manifest.toml`` and download each exact file (by
   name, version, Python tag and platform tag) into ``./wheels`` with pip, unless it is there.
2. Check that every requirement of a bundled wheel is bundled too, or is numpy (which Blender
   ships and which is never bundled).
3. Validate the manifest and build one zip per platform (``--split-platforms``) with
   Blender's own extension tool, ``blender_ext.py`` from the bpy wheel, then validate each zip.

Usage: python tools/build.py [--output-dir DIR] [--platform linux-x64 ...]
Run with a Python that has bpy installed (the project's venvs do).
"""

from __future__ import annotations

import argparse
import email.parser
import importlib.util
import os
import re
import subprocess
import sys
import tomllib
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: Blender platform name -> pip platform tag used to fetch wheels for it (the manifest's wheel
#: file names say which tag each wheel carries; pip needs one compatible tag to look it up).
PIP_PLATFORMS = {
    "linux-x64": "manylinux_2_28_x86_64",
    "windows-x64": "win_amd64",
    "macos-arm64": "macosx_13_0_arm64",
    "macos-x64": "macosx_13_0_x86_64",
}


def blender_ext_path() -> str:
    """Path of ``blender_ext.py`` inside the installed bpy wheel."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        sys.exit("build: bpy is not installed in this Python; run ./dev build")
    base = os.path.dirname(spec.origin)
    for entry in sorted(os.listdir(base)):
        candidate = os.path.join(base, entry, "scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py")
        if os.path.isfile(candidate):
            return candidate
    sys.exit(f"build: blender_ext.py not found under {base}")


def load_manifest() -> dict:
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as handle:
        return tomllib.load(handle)


_WHEEL = re.compile(r"^(?P<name>[^-]+)-(?P<version>[^-]+)-(?P<py>[^-]+)-(?P<abi>[^-]+)-(?P<plat>[^-]+)\.whl$")


def wheel_platform(platform_tag: str) -> str:
    """Blender platform name of a wheel platform tag."""
    if "manylinux" in platform_tag and platform_tag.endswith("x86_64"):
        return "linux-x64"
    if platform_tag == "win_amd64":
        return "windows-x64"
    if platform_tag.startswith("macosx") and platform_tag.endswith("arm64"):
        return "macos-arm64"
    if platform_tag.startswith("macosx") and platform_tag.endswith("x86_64"):
        return "macos-x64"
    raise ValueError(f"unsupported wheel platform tag {platform_tag!r}")


def fetch_wheels(manifest: dict) -> list[str]:
    """Download the manifest's wheels that are missing; return their paths."""
    paths = []
    for entry in manifest.get("wheels", []):
        path = os.path.normpath(os.path.join(ROOT, entry))
        paths.append(path)
        if os.path.isfile(path):
            continue
        match = _WHEEL.match(os.path.basename(path))
        if not match:
            sys.exit(f"build: cannot parse wheel file name {entry!r}")
        plat = PIP_PLATFORMS[wheel_platform(match["plat"])]
        py = match["py"].removeprefix("cp")
        print(f"build: downloading {os.path.basename(path)}", flush=True)
        subprocess.run(
            [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:",
             "--platform", plat, "--python-version", py, "--implementation", "cp", "--abi", match["abi"],
             "--dest", os.path.dirname(path), f"{match['name']}=={match['version']}"],
            check=True,
        )  # fmt: skip
        if not os.path.isfile(path):
            sys.exit(f"build: pip did not produce {entry} (the registry served another file)")
    return paths


def check_dependencies(paths: list[str]) -> None:
    """Every Requires-Dist of a bundled wheel must be bundled too or be numpy."""
    bundled = {_WHEEL.match(os.path.basename(p))["name"].lower().replace("_", "-") for p in paths}
    for path in paths:
        with zipfile.ZipFile(path) as archive:
            meta_name = next(n for n in archive.namelist() if n.endswith(".dist-info/METADATA"))
            meta = email.parser.Parser().parsestr(archive.read(meta_name).decode("utf-8"))
        for req in meta.get_all("Requires-Dist") or []:
            if "extra ==" in req:
                continue
            name = re.split(r"[ ;<>=!~\[(]", req, maxsplit=1)[0].lower().replace("_", "-")
            if name != "numpy" and name not in bundled:
                sys.exit(f"build: {os.path.basename(path)} requires {name!r}, which is not bundled")


def run_ext(tool: str, *args: str) -> None:
    subprocess.run([sys.executable, tool, *args], check=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--output-dir", default=os.path.join(ROOT, "dist"))
    parser.add_argument(
        "--validate-only",
        action="store_true",
        help="only validate the manifest and the zips already in --output-dir with this bpy's tool",
    )
    args = parser.parse_args(argv)

    manifest = load_manifest()
    tool = blender_ext_path()
    if args.validate_only:
        zips = sorted(f for f in os.listdir(args.output_dir) if f.endswith(".zip"))
        if not zips:
            sys.exit(f"build: no zips in {args.output_dir} to validate")
        run_ext(tool, "validate", ROOT)
        for name in zips:
            run_ext(tool, "validate", os.path.join(args.output_dir, name))
        print(f"build: {len(zips)} zips valid for Blender {tool.split(os.sep)[-6]}'s blender_ext.py")
        return 0
    paths = fetch_wheels(manifest)
    check_dependencies(paths)
    os.makedirs(args.output_dir, exist_ok=True)
    for old in os.listdir(args.output_dir):
        if old.startswith(f"{manifest['id']}-") and old.endswith(".zip"):
            os.remove(os.path.join(args.output_dir, old))
    run_ext(tool, "validate", ROOT)
    run_ext(tool, "build", "--source-dir", ROOT, "--output-dir", args.output_dir, "--split-platforms")
    zips = sorted(f for f in os.listdir(args.output_dir) if f.endswith(".zip"))
    for name in zips:
        run_ext(tool, "validate", os.path.join(args.output_dir, name))
    print("build: wrote " + ", ".join(os.path.join(os.path.relpath(args.output_dir, ROOT), z) for z in zips))
    return 0


if __name__ == "__main__":
    sys.exit(main())
