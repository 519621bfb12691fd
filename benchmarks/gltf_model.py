"""A real PBR asset against Cycles: Khronos' WaterBottle (glTF, textured Base Color,
metallic-roughness, normal and emissive maps), imported with Blender's glTF importer, standing
on Add > Mesh > Plane under forest.exr, baked with the defaults (Auto, refinement on), F12 with
the PRT engine (``api.render``, which F12 equals) against Cycles from two cameras.

Per camera: relative RMSE over the bottle's pixels (``sqrt(sum |p - c|^2 / sum |c|^2)``) and the
median per-pixel relative error (``|p - c|_1 / max(|c|_1, 5% of the mean)``), against Cycles
(CPU, no denoising, no pixel filter); Cycles' own noise is the same measures between two seeds.
The bottle's pixels: where PRT draws it alone, one pixel in from its outline. The picture
(benchmarks/results/gltf_model.png): per camera PRT, Cycles and the per-pixel error (black 0,
red 10%, yellow 20%, white 30%).

The asset (CC0, textures scaled to 512 pixels): benchmarks/assets/WaterBottle/. Writes
benchmarks/results/gltf_model.md and gltf_model.png.
Command: ./dev run benchmarks/gltf_model.py [--samples N] [--quick].
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenes  # noqa: E402
from bl_ext.prt_source.prt import api  # noqa: E402
from bl_ext.prt_source.prt.gpu_shaders import render as prt_render  # noqa: E402
from bl_ext.prt_source.prt.prt_addon import envmap  # noqa: E402
from common import bundled_hdris, machine, write  # noqa: E402
from demo import cycles_frame  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
ASSET = os.path.join(HERE, "assets", "WaterBottle", "WaterBottle.gltf")
WIDTH, HEIGHT = 160, 240
#: (location, target) of each camera, metres: the bottle is 0.26 m tall about the origin.
CAMERAS = (((0.05, -0.62, 0.08), (0.0, 0.0, 0.0)), ((0.42, 0.36, 0.3), (0.0, 0.0, -0.01)))
GOALS = (0.20, 0.10)  # relative RMSE, median per-pixel error (issue 24)


def build():
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    bpy.ops.import_scene.gltf(filepath=ASSET)
    bottle = next(o for o in bpy.context.scene.objects if o.type == "MESH")
    bpy.ops.mesh.primitive_plane_add(size=1.2, location=(0.0, 0.0, -0.1303))
    ground = bpy.context.object
    ground.data.materials.append(scenes.principled(bpy, "Ground", (0.5, 0.5, 0.5)))
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    return bottle, ground


def place_camera(location, target):
    from mathutils import Vector

    scene = bpy.context.scene
    if scene.camera is None:
        bpy.ops.object.camera_add()
        scene.camera = bpy.context.object
    camera = scene.camera
    camera.location = location
    camera.rotation_euler = (Vector(target) - Vector(location)).to_track_quat("-Z", "Y").to_euler()
    camera.data.lens = 50.0
    bpy.context.view_layer.update()
    return camera


def inside(mask):
    """The mask one pixel in from its outline."""
    out = mask.copy()
    out[1:-1, 1:-1] &= mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    out[[0, -1], :] = False
    out[:, [0, -1]] = False
    return out


def measures(image, reference, where) -> tuple[float, float]:
    p, c = image[..., :3][where].astype(np.float64), reference[..., :3][where].astype(np.float64)
    rmse = math.sqrt(((p - c) ** 2).sum() / max((c**2).sum(), 1e-30))
    floor = 0.05 * c.sum(axis=1).mean()
    relative = np.abs(p - c).sum(axis=1) / np.maximum(c.sum(axis=1), floor)
    return rmse, float(np.median(relative))


def heat(relative):
    t = np.clip(relative / 0.3, 0.0, 1.0)
    rgb = np.stack([np.clip(3 * t, 0, 1), np.clip(3 * t - 1, 0, 1), np.clip(3 * t - 2, 0, 1)], axis=-1)
    return rgb**2.2


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=256, help="Cycles samples a pixel")
    parser.add_argument("--quick", action="store_true", help="one camera, 32 samples, no results written")
    args = parser.parse_args(sys.argv[1:])
    samples = 32 if args.quick else args.samples
    bottle, ground = build()
    names = [bottle.name, ground.name]
    started = time.perf_counter()
    report = api.bake(names)
    bake_seconds = time.perf_counter() - started
    entry = report["objects"][bottle.name]
    scene = bpy.context.scene
    rows, strips = [], []
    with tempfile.TemporaryDirectory() as scratch:
        for k, (location, target) in enumerate(CAMERAS[:1] if args.quick else CAMERAS):
            camera = place_camera(location, target)
            started = time.perf_counter()
            frame = api.render(names, camera=camera.name, width=WIDTH, height=HEIGHT, background="NONE")
            first_seconds = time.perf_counter() - started  # the World prefiltered, shaders built
            started = time.perf_counter()
            frame = api.render(names, camera=camera.name, width=WIDTH, height=HEIGHT, background="NONE")
            prt_seconds = (first_seconds, time.perf_counter() - started)
            alone = api.render(
                [bottle.name], camera=camera.name, width=WIDTH, height=HEIGHT, background="NONE"
            )
            where = inside(alone[..., 3] > 0.99)
            started = time.perf_counter()
            cycles = cycles_frame(bpy, envmap, scene, samples, WIDTH, HEIGHT, scratch, 2 * k)
            cycles_seconds = time.perf_counter() - started
            scene.cycles.seed = 1
            again = cycles_frame(bpy, envmap, scene, samples, WIDTH, HEIGHT, scratch, 2 * k + 1)
            scene.cycles.seed = 0
            scene.render.engine = "PRT"
            rmse, median = measures(frame, cycles, where)
            noise = measures(again, cycles, where)
            rows.append((k, int(where.sum()), rmse, median, noise, prt_seconds, cycles_seconds))
            print(
                f"camera {k}: {rmse:.1%} RMSE, {median:.1%} median (Cycles noise {noise[0]:.1%} / {noise[1]:.1%})"
            )
            c = cycles[..., :3]
            relative = np.abs(frame[..., :3] - c).sum(-1) / np.maximum(
                c.sum(-1), 0.05 * c[where].sum(-1).mean()
            )
            hot = np.where(where[..., None], heat(relative), 0.0)
            strips.append(np.concatenate([np.where(where[..., None], frame[..., :3], c), c, hot], axis=1))
    text = results(report, entry, bake_seconds, rows, samples)
    if not args.quick:
        write("gltf_model.md", text)
        image = np.concatenate(strips, axis=0)
        image = np.clip(image, 0.0, None)
        prt_render.write_png(image / (1.0 + image), os.path.join(HERE, "results", "gltf_model.png"))
    print(text)


def results(report, entry, bake_seconds, rows, samples) -> str:
    lines = [
        "# A glTF PBR asset against Cycles (F12)",
        "",
        f"Machine: {machine()}; Blender {bpy.app.version_string}. Command: `./dev run benchmarks/gltf_model.py`.",
        "Khronos' WaterBottle (CC0; `benchmarks/assets/WaterBottle/`, textures at 512 pixels) imported"
        " with Blender's glTF importer: textured Base Color, metallic-roughness through Separate Color,"
        " a normal map and an emissive map; on Add > Mesh > Plane under forest.exr. Baked with the"
        " defaults (Auto). F12 frames with the PRT engine against Cycles (CPU,"
        f" {samples} samples, no denoising, no pixel filter), {WIDTH} x {HEIGHT}; errors over the"
        " bottle's pixels (one pixel in from its outline), against Cycles. Cycles' noise: the same"
        " measures between two of its seeds.",
        "",
        f"Bake: {bake_seconds:.1f} s; the bottle: {entry['method'].lower()}; its glossy band limit:"
        f" {entry['reasons'].get('glossy_lmax', '-')}.",
        "",
        "Warnings: " + ("; ".join(report["warnings"]) or "none"),
        "",
        f"Goals: at most {GOALS[0]:.0%} relative RMSE and {GOALS[1]:.0%} median per-pixel error.",
        "",
        "| camera | pixels | relative RMSE | median per-pixel error | Cycles noise (RMSE / median) | PRT frame, s (first / next) | Cycles frame, s | goals |",
        "|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for k, n, rmse, median, noise, prt_s, cycles_s in rows:
        met = "met" if rmse <= GOALS[0] and median <= GOALS[1] else "missed"
        lines.append(
            f"| {k} | {n:,} | {rmse:.1%} | {median:.1%} | {noise[0]:.1%} / {noise[1]:.1%} | {prt_s[0]:.2f} / {prt_s[1]:.2f} |"
            f" {cycles_s:.1f} | {met} |"
        )
    lines += ["", "![Per camera: PRT, Cycles, the error per pixel](gltf_model.png)", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
