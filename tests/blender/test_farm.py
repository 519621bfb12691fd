"""Farm bakes: tasks in separate background processes each bake some objects of a saved .blend
into a sidecar file (the command `farm.py` documents), and the merge stores them; the result
equals one bake of all the objects in one process. A sidecar whose object changed since is
refused, naming the object and the file, with nothing changed."""

import json
import os
import subprocess
import sys
import textwrap

import bpy
import numpy as np
import pytest
import scenes
from helpers import ROOT, bundled_hdris

TASK = """
import sys
import bpy
bpy.ops.wm.open_mainfile(filepath={blend!r})
sys.argv = ["blender", "--", *{args!r}]  # as `blender -b file --python-expr ... -- ARGS` gives them
from bl_ext.prt_source.prt import farm
farm.main()
print("the task went on", flush=True)
"""


def start_task(tmp_path, blend, args, label):
    script = tmp_path / f"task_{label}.py"
    script.write_text(textwrap.dedent(TASK.format(blend=str(blend), args=list(args))))
    return subprocess.Popen(
        [sys.executable, os.path.join(ROOT, "tools", "run_script.py"), str(script)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def finished(proc, timeout=240):
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


@pytest.fixture
def farm_file(empty_scene, tmp_path):
    """Suzanne on a ground plane and a flat-shaded cube (baked at its split sites), saved."""
    monkey, ground = scenes.suzanne_on_plane(bpy, subdivisions=1)
    bpy.ops.mesh.primitive_cube_add(size=0.6, location=(1.6, 0.4, 0.35))
    cube = bpy.context.object
    cube.name = "Box"
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    blend = tmp_path / "farm.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    return blend, [monkey, ground, cube.name]


def baked_values(api, names):
    return {name: np.asarray(api.read_bake(name)["values"]) for name in names}


@pytest.mark.slow
@pytest.mark.parametrize(
    "settings",
    [
        # without detail: a task refines its own objects only, and the others' refined triangles
        # would trace (to float rounding) as a bake of all of them does (test_detail.py: a
        # refined object through a sidecar)
        ["--method", "SHADOWED", "--lmax", "4", "--samples", "64", "--detail", "off"],
        # 20 kB of Bounce Memory: rays traced again for each bounce, in the tasks and in the one
        # bake alike
        [
            "--method",
            "INTERREFLECTED",
            "--lmax",
            "3",
            "--samples",
            "64",
            "--bounces",
            "2",
            "--refine",
            "off",
            "--detail",
            "off",  # a task refines its own objects only: the others' bounce light would differ
            "--memory",
            "0.02",
        ],
    ],
    ids=["shadowed", "interreflected"],
)
def test_two_tasks_and_a_merge_equal_one_bake(api, farm_file, tmp_path, settings):
    blend, (monkey, ground, cube) = farm_file
    first, second = tmp_path / "prt" / "first.npz", tmp_path / "prt" / "second.npz"  # a folder the tasks make
    tasks = [
        start_task(tmp_path, blend, ["bake", "--objects", monkey, "--out", str(first), *settings], "a"),
        start_task(
            tmp_path, blend, ["bake", "--objects", ground, cube, "--out", str(second), *settings], "b"
        ),
    ]
    for proc in tasks:
        code, out, err = finished(proc)
        assert code == 0 and "the task went on" in out, out + err
        assert "Wrote" in out
    # the tasks changed nothing in the .blend: it reopens unbaked
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    assert not any(bpy.data.objects[n].prt.is_baked for n in (monkey, ground, cube))
    # the merge as the farm runs it: a pattern, and the .blend saved
    code, out, err = finished(
        start_task(tmp_path, blend, ["merge", str(tmp_path / "prt" / "*.npz"), "--save"], "m")
    )
    assert code == 0 and "Merged 3 object(s) from 2 file(s)" in out, out + err
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    assert bpy.data.objects[cube].prt.transfer_mesh is not None  # flat: stored at split sites
    merged = baked_values(api, [monkey, ground, cube])
    for name in (monkey, ground, cube):
        assert api.bake_status(name)[0] == "BAKED", api.bake_status(name)
    # one bake of all three in this process, from the same file
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    mode, lmax, samples = settings[1], int(settings[3]), int(settings[5])
    bounces = int(settings[settings.index("--bounces") + 1]) if "--bounces" in settings else 0
    memory = int(float(settings[settings.index("--memory") + 1]) * 2**20) if "--memory" in settings else None
    kwargs = {"method": mode, "lmax": lmax, "samples": samples, "bounces": bounces, "refine": False}
    if "--detail" in settings:
        kwargs["adaptive"] = {"auto": "AUTO", "off": False}[settings[settings.index("--detail") + 1]]
    if memory is not None:  # the budget is small enough that rays are traced again
        traced = api.bake([monkey, ground, cube], **kwargs, memory=memory)["rays"]
        assert traced > api.bake([monkey, ground, cube], **kwargs)["rays"]
        bpy.ops.wm.open_mainfile(filepath=str(blend))
    api.bake([monkey, ground, cube], **kwargs, memory=memory)
    once = baked_values(api, [monkey, ground, cube])
    for name in (monkey, ground, cube):
        assert merged[name].shape == once[name].shape
        np.testing.assert_allclose(merged[name], once[name], rtol=0, atol=1e-6 * np.abs(once[name]).max())
        assert np.abs(once[name]).max() > 0


@pytest.mark.slow
def test_a_changed_object_a_twice_baked_one_and_a_failed_task_are_refused(api, farm_file, tmp_path):
    blend, (monkey, ground, cube) = farm_file
    sidecar, other = tmp_path / "task.npz", tmp_path / "again.npz"
    settings = ["--method", "SHADOWED", "--lmax", "2", "--samples", "32", "--detail", "off"]
    ok = start_task(tmp_path, blend, ["bake", "--objects", monkey, "--out", str(sidecar), *settings], "ok")
    bad = start_task(tmp_path, blend, ["bake", "--objects", "Nothing", "--out", str(other), *settings], "bad")
    code, out, err = finished(ok)
    assert code == 0, out + err
    code, out, err = finished(bad)
    assert code == 1 and "PRT farm: error: no object named 'Nothing'" in err, out + err
    assert "the task went on" not in out and not other.exists()

    bpy.ops.wm.open_mainfile(filepath=str(blend))
    with pytest.raises(ValueError, match="is in two sidecars"):
        api.merge_sidecars([str(sidecar), str(sidecar)])
    bpy.data.objects[monkey].location.x += 0.25  # moved since the task: its fingerprint differs
    bpy.context.view_layer.update()
    with pytest.raises(ValueError, match=rf"task\.npz.*{monkey}.*has changed since the task baked it"):
        api.merge_sidecars([str(sidecar)])
    assert not bpy.data.objects[monkey].prt.is_baked  # nothing was stored
    with pytest.raises(ValueError, match="cannot be read"):
        (tmp_path / "junk.npz").write_bytes(b"not a zip")
        api.merge_sidecars([str(tmp_path / "junk.npz")])
    with pytest.raises(ValueError, match="cannot make the folder"):  # under a file: no folder there
        api.bake([monkey], method="SHADOWED", sidecar=str(tmp_path / "junk.npz" / "x.npz"))
    bpy.data.objects[monkey].location.x -= 0.25  # back where the task baked it: the merge stores it
    bpy.context.view_layer.update()
    assert api.merge_sidecars([str(sidecar)])["objects"] == {monkey: "MESH"}
    assert api.bake_status(monkey)[0] == "BAKED"


def test_plan_balances_tasks_by_vertices(addon, farm_file):
    from importlib import import_module

    farm = import_module(addon.__name__ + ".farm")
    blend, (monkey, ground, cube) = farm_file
    groups = farm.plan(2)
    assert groups[0] == [monkey] and sorted(groups[1]) == sorted([ground, cube])
    assert farm.plan(5) == [[monkey], [ground], [cube]]  # no empty tasks
    with pytest.raises(ValueError, match="at least 1"):
        farm.plan(0)


def _rewrite_manifest(path, change):
    """The sidecar at ``path`` with its manifest changed by ``change(manifest)``."""
    with np.load(path) as data:
        arrays = {key: data[key] for key in data.files}
    manifest = json.loads(bytes(arrays["manifest"]).decode())
    change(manifest)
    arrays["manifest"] = np.frombuffer(json.dumps(manifest).encode(), dtype=np.uint8)
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)


def test_a_sidecar_of_the_first_format_merges_and_a_newer_one_is_refused(api, farm_file, tmp_path):
    """Format 1 wrote each record without its storage fields (they come from the blocks)."""
    blend, (monkey, _, _) = farm_file
    path = tmp_path / "first.npz"
    api.bake([monkey], method="SHADOWED", lmax=2, samples=16, sidecar=str(path), adaptive=False)
    stored = ("storage", "codec", "codec_version", "codec_meta", "blocks", "vertices", "tables", "split")

    def first_format(manifest):
        manifest["version"] = 1
        for entry in manifest["objects"].values():
            entry["record"] = {k: v for k, v in entry["record"].items() if k not in stored}

    _rewrite_manifest(path, first_format)
    assert api.merge_sidecars([str(path)])["objects"] == {monkey: "MESH"}
    baked = api.read_bake(monkey)
    assert baked["method"] == "SHADOWED" and baked["lmax"] == 2 and api.bake_status(monkey)[0] == "BAKED"
    api.bake([monkey], method="SHADOWED", lmax=2, samples=16, adaptive=False)
    np.testing.assert_array_equal(np.asarray(baked["values"]), np.asarray(api.read_bake(monkey)["values"]))
    _rewrite_manifest(path, lambda manifest: manifest.update(version=4))
    with pytest.raises(ValueError, match=r"written by a newer add-on \(format 4\)"):
        api.merge_sidecars([str(path)])
