"""The built extension: a Blender session without embreex, and the Linux zip installed as an artist would."""

import glob
import os
import subprocess
import sys
import tomllib
import zipfile

import pytest
from helpers import ROOT, run_python

NO_EMBREE = """
import json
block("embreex")
import blender_session
blender_session.prepare_environment()
import bpy
module = blender_session.enable_source_addon()
api = blender_session.addon_module(module + ".api")
info = api.info()
bpy.ops.mesh.primitive_monkey_add()
bpy.ops.object.camera_add(location=(0, -5, 0), rotation=(1.5708, 0, 0))
bpy.context.scene.camera = bpy.context.object
pixels = api.render_preview(width=32, height=32)
result = {"info": info, "system_info": sorted(bpy.ops.prt.system_info()), "coverage": float((pixels[..., 3] > 0).mean())}
blender_session.disable(module)
result["unregistered"] = not hasattr(bpy.types.Scene, "prt")
print(json.dumps(result))
"""


@pytest.mark.gpu
def test_addon_works_without_embreex(gpu_backend):
    result = run_python(NO_EMBREE)
    assert "embreex is unavailable" in result["_stdout"]
    assert "baking will use Blender's BVH" in result["_stdout"]
    assert result["info"]["ray_backend"] == "BVH"
    assert result["info"]["ray_backend_description"].startswith("Blender BVH (Embree unavailable")
    assert result["info"]["gpu_backend"].startswith(gpu_backend)
    assert result["system_info"] == ["FINISHED"]
    assert result["coverage"] > 0.05
    assert result["unregistered"]


@pytest.fixture(scope="module")
def built_zips(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    subprocess.run(
        [sys.executable, os.path.join(ROOT, "tools", "build.py"), "--output-dir", str(out)],
        check=True,
        timeout=900,
    )
    return {os.path.basename(p): p for p in glob.glob(os.path.join(out, "*.zip"))}


@pytest.mark.slow
def test_zips_per_platform_bundle_only_their_wheels(built_zips):
    with open(os.path.join(ROOT, "blender_manifest.toml"), "rb") as handle:
        manifest = tomllib.load(handle)
    version = manifest["version"]
    tags = {
        "linux_x64": "manylinux",
        "windows_x64": "win_amd64",
        "macos_arm64": "arm64",
        "macos_x64": "x86_64",
    }
    assert sorted(built_zips) == sorted(f"prt-{version}-{p}.zip" for p in tags)
    for platform, tag in tags.items():
        with zipfile.ZipFile(built_zips[f"prt-{version}-{platform}.zip"]) as archive:
            names = archive.namelist()
        wheels = sorted(n for n in names if n.endswith(".whl"))
        assert len(wheels) == 4, wheels  # embreex and OpenEXR, for cp311 and cp313
        assert all(tag in w and ("macosx" in w) == platform.startswith("macos") for w in wheels), wheels
        assert {w.split("-")[2] for w in wheels} == {"cp311", "cp313"}
        assert not any("numpy" in w for w in wheels)
        assert (
            "__init__.py" in names
            and "prt_addon/raytrace.py" in names
            and "gpu_shaders/clay_vert.glsl" in names
        )
        for dev_only in (
            "tests/",
            "tools/",
            "benchmarks/",
            "docs/",
            ".ci/",
            "dev",
            "pyproject.toml",
            ".gitignore",
        ):
            assert not any(n == dev_only or n.startswith(dev_only) for n in names), dev_only
    assert set(manifest["permissions"]) == {"files"}


INSTALL = """
import importlib.abc, importlib.machinery, json, os, sys

class OnlyBundledWheels(importlib.abc.MetaPathFinder):
    # embreex and OpenEXR may come only from the wheels Blender installed from the zip
    # (<user>/extensions/.local/...), never from this test environment's site-packages.
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] not in ("embreex", "OpenEXR"):
            return None
        local = [p for p in sys.path if os.sep + os.path.join("extensions", ".local") + os.sep in p]
        spec = importlib.machinery.PathFinder.find_spec(name, path if "." in name else local)
        if spec is None:
            raise ImportError(f"{name} is not among the bundled wheels")
        return spec

sys.meta_path.insert(0, OnlyBundledWheels())
import blender_session
blender_session.prepare_environment()
import bpy
module = blender_session.install_zip(__ZIP__)
result = {"module": module,
          "ops": sorted(n for n in ("system_info", "render_preview", "bake") if n in dir(bpy.ops.prt)),
          "scene_prt": hasattr(bpy.types.Scene, "prt"), "object_prt": hasattr(bpy.types.Object, "prt"),
          "backend": bpy.context.scene.prt.ray_backend}
api = blender_session.addon_module(module + ".api")
result["ray_backend"] = api.info()["ray_backend"]
import embreex, OpenEXR
result["wheels_from"] = [os.path.relpath(m.__file__, os.environ["BLENDER_USER_RESOURCES"]).split(os.sep)[:2]
                         for m in (embreex, OpenEXR)]
blender_session.disable(module)
result["after_disable"] = [hasattr(bpy.types.Scene, "prt"), "system_info" in dir(bpy.ops.prt)]
print(json.dumps(result))
"""


@pytest.mark.slow
@pytest.mark.gpu
def test_linux_zip_installs_enables_and_disables(built_zips, gpu_backend):
    zip_path = next(p for name, p in built_zips.items() if name.endswith("linux_x64.zip"))
    result = run_python(INSTALL.replace("__ZIP__", repr(zip_path)))
    assert result["module"] == "bl_ext.prt_installed.prt"
    assert result["ops"] == ["bake", "render_preview", "system_info"]
    assert result["scene_prt"] and result["object_prt"]
    assert result["backend"] == "AUTO"
    assert result["ray_backend"] == "EMBREE"  # from the bundled embreex wheel
    assert result["wheels_from"] == [["extensions", ".local"]] * 2
    assert result["after_disable"] == [False, False]


def run_demo(built_zips, *args, timeout=600):
    zip_path = next(p for name, p in built_zips.items() if name.endswith("linux_x64.zip"))
    return subprocess.run(
        [sys.executable, os.path.join(ROOT, "tools", "demo.py"), "--zip", zip_path, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.slow
def test_demo_bakes_relights_and_compares_with_cycles(built_zips, gpu_backend, tmp_path):
    """The README's main command, at low quality: 8 frames of PRT and Cycles, error maps, report."""
    out = tmp_path / "demo"
    proc = run_demo(built_zips, "--out", out, "--quality", "low")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for tag in ("forest", "city"):  # a soft sky and a hard sun
        for kind in ("prt", "cycles", "error"):
            assert (out / f"{tag}_{kind}_strip.png").is_file(), (tag, kind)
        assert len(list((out / "frames").glob(f"{tag}_prt_*.png"))) == 8
        assert f"{tag} frame 8/8" in proc.stdout  # progress on the terminal
    assert (out / "overview.png").is_file()
    assert "all_frequency" in proc.stdout  # Auto's sharp shadows under city's sun
    report = (out / "report.md").read_text()
    rows = [line.split("|") for line in report.splitlines() if line.startswith("| ") and "deg" in line]
    errors = [float(row[6].strip().rstrip("%")) for row in rows]
    assert len(errors) == 16
    assert max(errors) < 20.0  # PRT against Cycles (32 samples) per frame; about 6 to 12% measured


def test_demo_rejects_a_bad_hdri(built_zips, tmp_path):
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an image")
    proc = run_demo(built_zips, "--out", tmp_path, "--hdri", bad, timeout=300)
    assert proc.returncode == 2 and "bad.exr" in proc.stderr


def test_demo_names_a_missing_hdri_and_the_wheels_it_knows(built_zips, tmp_path):
    """A bare name that is not a file is looked up among the wheel's HDRIs (`--hdri city.exr`);
    an unknown one stops the demo naming it and those it knows, before anything is baked."""
    proc = run_demo(built_zips, "--out", tmp_path, "--hdri", "nowhere.exr", timeout=300)
    assert proc.returncode == 2 and "nowhere.exr" in proc.stderr and "city" in proc.stderr
    assert not list(tmp_path.iterdir())
