"""The project commands a user runs: `./dev run SCRIPT` and the demo's scene + render path."""

import json
import os
import subprocess
import sys

import pytest
from helpers import ROOT

USER_SCRIPT = """
import json, sys
import bpy
from bl_ext.prt_source.prt import api
result = {"argv": sys.argv[1:], "ops": bpy.ops.prt.system_info() == {"FINISHED"},
          "backend": api.info()["ray_backend"], "name": __name__}
with open(sys.argv[1], "w") as handle:
    json.dump(result, handle)
"""


@pytest.mark.gpu
def test_run_script_enables_the_addon(tmp_path, gpu_backend):
    script = tmp_path / "user_script.py"
    script.write_text(USER_SCRIPT)
    out = tmp_path / "result.json"
    proc = subprocess.run(
        [sys.executable, os.path.join(ROOT, "tools", "run_script.py"), str(script), str(out), "extra"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result == {"argv": [str(out), "extra"], "ops": True, "backend": "EMBREE", "name": "__main__"}


def test_run_script_reports_a_missing_script(tmp_path):
    proc = subprocess.run(
        [sys.executable, os.path.join(ROOT, "tools", "run_script.py"), str(tmp_path / "nope.py")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "no such script" in proc.stderr


def test_missing_interpreter_is_named_with_how_to_get_it(tmp_path):
    """`./dev` never skips a Blender version silently: a missing Python stops it with its name."""
    import shutil

    copy = tmp_path / "checkout"
    (copy / "tools").mkdir(parents=True)
    shutil.copy(os.path.join(ROOT, "dev"), copy / "dev")
    shutil.copy(os.path.join(ROOT, "tools", "requirements-blender-5.3.txt"), copy / "tools")
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "PRT_PYTHON313": str(tmp_path / "no-python")}
    proc = subprocess.run(
        ["bash", str(copy / "dev"), "setup", "5.3"], capture_output=True, text=True, timeout=120, env=env
    )
    assert proc.returncode != 0
    assert "Blender 5.3 needs Python 3.13" in proc.stderr
    assert "pyenv install 3.13" in proc.stderr and "PRT_PYTHON313" in proc.stderr
    assert not (copy / ".venv" / "blender-5.3").exists()


def test_demo_takes_objects_from_a_blend(empty_scene, tmp_path):
    """`./dev demo --blend FILE [--object NAME]`: those meshes on the ground plane."""
    import bpy
    import demo

    bpy.ops.mesh.primitive_ico_sphere_add(location=(0, 0, 1))
    bpy.context.object.name = "Ball"
    bpy.ops.mesh.primitive_cube_add(location=(2, 0, 1))
    bpy.context.object.name = "Crate"
    bpy.ops.object.camera_add()
    path = str(tmp_path / "mine.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
    assert demo.build_scene(bpy, path, ["Ball"]) == ["Ball", "Ground"]
    assert "Crate" not in bpy.data.objects and bpy.context.scene.camera is not None
    assert sorted(demo.build_scene(bpy, path, None)) == ["Ball", "Crate", "Ground"]  # every mesh
    with pytest.raises(SystemExit, match="has no object named 'Nope'"):
        demo.build_scene(bpy, path, ["Nope"])
    with pytest.raises(SystemExit, match="no such .blend"):
        demo.build_scene(bpy, str(tmp_path / "missing.blend"), None)


def test_lint_needs_no_blender_environment(tmp_path):
    """`./dev lint` makes a small ruff-only environment; it never creates the bpy ones."""
    import shutil

    copy = tmp_path / "checkout"
    (copy / "tools").mkdir(parents=True)
    for name in ("dev", "pyproject.toml", "tools/requirements-lint.txt"):
        shutil.copy(os.path.join(ROOT, name), copy / name)
    (copy / "ok.py").write_text('"""Fine."""\n\nVALUE = 1\n')
    proc = subprocess.run(["bash", str(copy / "dev"), "lint"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (copy / ".venv" / "lint" / "bin" / "python").exists()
    assert not list((copy / ".venv").glob("blender-*"))
    (copy / "bad.py").write_text("import os\n")  # an unused import
    proc = subprocess.run(["bash", str(copy / "dev"), "lint"], capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "F401" in proc.stdout


def test_quick_tests_are_the_engine_tests_and_bench_takes_a_name():
    proc = subprocess.run(
        ["bash", os.path.join(ROOT, "dev"), "test", "--quick", "--collect-only", "-qq"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    collected = [line for line in proc.stdout.splitlines() if "::" in line]
    assert collected and all(line.startswith("tests/engine/") for line in collected)
    assert "tests/engine/test_methods.py::test_the_registry_lists_the_methods_cheapest_first" in collected
    proc = subprocess.run(
        ["bash", os.path.join(ROOT, "dev"), "bench", "nope"], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 2 and "no benchmark named nope" in proc.stderr and "pareto" in proc.stderr
