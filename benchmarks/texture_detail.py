"""Texture detail finer than the mesh: a checker on a 4-vertex plane, F12 against Cycles per
4x4-pixel box, with the albedo per pixel (the default) and per corner (as before it existed).

Scene: Add > Mesh > Plane (2 m, 4 vertices) with a 256-texel checker of 16 squares a side
(albedo 0.8 and 0.1, a warm tint) as its Principled Base Color (no specular layer, so the
comparison is of the albedo), lit by the bundled forest HDRI; a camera looking down at 50
degrees. The bake is the default (Auto); the PRT frame (``api.render``, which F12 equals)
against Cycles (CPU, no denoising, no pixel filter), over the boxes entirely on the plane; then
the same bake drawn with each corner's colour interpolated across the two triangles (the albedo
image switched off). Also textured emission: the same checker as its Emission Color.

Writes benchmarks/results/texture_detail.md. Run: ./dev run benchmarks/texture_detail.py
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
import warnings

import bpy

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenes  # noqa: E402
from bl_ext.prt_source.prt import api  # noqa: E402
from bl_ext.prt_source.prt.bridge import albedo_map  # noqa: E402
from bl_ext.prt_source.prt.prt_addon import envmap  # noqa: E402
from common import box_rmse, bundled_hdris, full_boxes, machine, write  # noqa: E402
from demo import cycles_frame  # noqa: E402

WIDTH, HEIGHT = 256, 192
SAMPLES = 256


def checker(size=256, squares=16):
    image, _ = scenes.checker(bpy, "checker", size, size // squares, tint=(1.0, 0.75, 0.5))
    image.file_format = "OPEN_EXR"
    image.pack()
    return image


def build(emission: bool):
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.object
    material = scenes.principled(bpy, "Checker", (0.5, 0.5, 0.5))
    bsdf = material.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    scenes.link_image(material, checker(), "Emission Color" if emission else "Base Color")
    if emission:
        bsdf.inputs["Base Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        bsdf.inputs["Emission Strength"].default_value = 2.0
    scenes.assign(plane, material)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scenes.environment_world(bpy, bundled_hdris()["forest"])
    bpy.ops.object.camera_add(location=(0.0, -2.2, 2.0), rotation=(math.radians(48), 0.0, 0.0))
    bpy.context.scene.camera = bpy.context.object
    return plane.name


def run(emission: bool, scratch: str) -> dict:
    name = build(emission)
    t0 = time.perf_counter()
    report = api.bake([name])
    seconds = time.perf_counter() - t0
    prt = api.render([name], width=WIDTH, height=HEIGHT, background="NONE")
    mask = prt[..., 3] > 0.99
    saved = albedo_map.albedo_map
    albedo_map.albedo_map = lambda obj, mesh, warnings=None: None  # per corner: as before
    try:
        corner = api.render([name], width=WIDTH, height=HEIGHT, background="NONE")
    finally:
        albedo_map.albedo_map = saved
    t0 = time.perf_counter()
    cycles = cycles_frame(bpy, envmap, bpy.context.scene, SAMPLES, WIDTH, HEIGHT, scratch, int(emission))
    cycles_s = time.perf_counter() - t0
    where = full_boxes(mask)
    return {
        "what": "Emission Color" if emission else "Base Color",
        "method": report["objects"][name]["method"],
        "bake_s": seconds,
        "cycles_s": cycles_s,
        "boxes": int(where.sum()),
        "per_pixel": box_rmse(prt, cycles, where),
        "per_corner": box_rmse(corner, cycles, where),
    }


def main() -> None:
    scratch = tempfile.mkdtemp(prefix="prt-texture-")
    rows = [run(False, scratch), run(True, scratch)]
    lines = [
        "# Texture detail finer than the mesh: a checker on a 4-vertex plane against Cycles",
        "",
        f"Machine: {machine()}; Blender {bpy.app.version_string}. Command: `./dev run benchmarks/texture_detail.py`."
        f" Frames {WIDTH} x {HEIGHT}, Cycles {SAMPLES} samples (CPU, no denoising, no pixel filter), PRT"
        f" anti-aliased {bpy.context.scene.prt.render_samples} x {bpy.context.scene.prt.render_samples}"
        " (the default); errors are"
        " relative RMSE over the 4x4-pixel boxes entirely on the plane, against Cycles. Bake: the default (Auto).",
        "",
        "| checker as | method | boxes | albedo per pixel (default) | per corner (before) | bake, s | Cycles frame, s |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| {row['what']} | {row['method'].lower()} | {row['boxes']} | {100 * row['per_pixel']:.1f}% |"
            f" {100 * row['per_corner']:.1f}% | {row['bake_s']:.1f} | {row['cycles_s']:.1f} |"
        )
    text = "\n".join(lines) + "\n"
    write("texture_detail.md", text)
    print(text)


if __name__ == "__main__":
    main()
