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

Its normal map against the mesh's normals, over the texels of its UV map: the angle between the
mapped and the interpolated normal, and the unshadowed diffuse light (forest's SH to l = 2, times
the Base Color) at the one against the other, relative RMS: what shading the environment's
diffuse light per pixel by the map would change (docs/glossy.md, Normal maps).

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


def normal_map_effect(bottle) -> dict:
    """The normal map's tilt and its effect on the unshadowed diffuse light, over the texels."""
    from bl_ext.prt_source.prt.bridge import base_color, materials, normal_map
    from bl_ext.prt_source.prt.prt_addon import sh, uvmaps

    mesh = bottle.data
    mesh.calc_loop_triangles()
    loops = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("loops", loops)
    loops = loops.reshape(-1, 3)
    layer = base_color.render_uv_layer(mesh)
    uv = np.empty(len(mesh.loops) * 2, dtype=np.float32)
    layer.uv.foreach_get("vector", uv)
    coverage = uvmaps.rasterize(uv.reshape(-1, 2)[loops], 512, 512)
    corners, bary = loops[coverage.triangle], coverage.bary
    mapped = normal_map.point_normals(bottle, mesh, corners, bary)
    corner_normals = np.empty(len(mesh.loops) * 3, dtype=np.float32)
    mesh.corner_normals.foreach_get("vector", corner_normals)
    smooth = np.einsum("nk,nkd->nd", bary, corner_normals.reshape(-1, 3)[corners].astype(np.float64))
    smooth /= np.linalg.norm(smooth, axis=1, keepdims=True)
    to_world = np.linalg.inv(np.array(bottle.matrix_world)[:3, :3])  # normals: the inverse transpose

    def world(n):
        w = n @ to_world
        return w / np.linalg.norm(w, axis=1, keepdims=True)

    angle = np.degrees(np.arccos(np.clip((mapped * smooth).sum(axis=1), -1.0, 1.0)))
    light = sh.irradiance(sh.project_equirect(envmap.load(bundled_hdris()["forest"]), 2))
    albedo = materials.point_albedo(bottle, mesh, corners, bary)
    at_map = (sh.reconstruct(light, world(mapped)) * albedo).sum(axis=1)
    at_mesh = (sh.reconstruct(light, world(smooth)) * albedo).sum(axis=1)
    change = math.sqrt(((at_map - at_mesh) ** 2).sum() / max((at_mesh**2).sum(), 1e-30))
    return {
        "texels": len(angle),
        "median": float(np.median(angle)),
        "p90": float(np.quantile(angle, 0.9)),
        "max": float(angle.max()),
        "change": change,
    }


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
    bumps = normal_map_effect(bottle)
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
    text = results(report, entry, bake_seconds, rows, samples, bumps)
    if not args.quick:
        write("gltf_model.md", text)
        image = np.concatenate(strips, axis=0)
        image = np.clip(image, 0.0, None)
        prt_render.write_png(image / (1.0 + image), os.path.join(HERE, "results", "gltf_model.png"))
    print(text)


def results(report, entry, bake_seconds, rows, samples, bumps) -> str:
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
    lines += [
        "",
        f"Its normal map over {bumps['texels']:,} texels: the mapped normal {bumps['median']:.1f} degrees"
        f" from the mesh's at the median, {bumps['p90']:.1f} at the 90th percentile, {bumps['max']:.0f} at"
        f" most; the unshadowed diffuse light at the mapped normals differs from that at the mesh's by"
        f" {bumps['change']:.1%} RMS (the environment's diffuse light stays at the mesh's normals; the"
        " World's reflection and the suns follow the map per pixel).",
        "",
        "![Per camera: PRT, Cycles, the error per pixel](gltf_model.png)",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
