"""The README's artist workflow, step by step as an artist does it, headless: the pictures and
the time each step takes.

Steps (operators where an artist presses a button): a textured Suzanne on a ground plane,
*Load HDRI* (``prt.load_hdri``: forest.exr from the bpy wheel), *Bake All* (``prt.bake``, Auto),
F12 with the PRT render engine (``render.render``), a keyframed HDRI rotation rendered by
*Render Animation* (4 frames of a full turn), and the lighting written to a colour attribute
(``prt.export_colors``) and exported as glTF by Blender's own exporter.

Writes ``benchmarks/results/workflow/``: ``1_scene.png`` (the clay preview before the bake),
``2_f12.png`` (F12 after the bake), ``3_turntable.png`` (the 4 animation frames side by side)
and ``workflow.md`` (each step's time, the bake's choices, the glTF's size).

Usage: ./dev bench workflow   (or ./dev run benchmarks/workflow.py)
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time

import bpy
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

import scenes  # noqa: E402  (tools/, on sys.path through common)
from bl_ext.prt_source.prt import api  # noqa: E402
from bl_ext.prt_source.prt.bridge import storage  # noqa: E402
from bl_ext.prt_source.prt.prt_addon import records  # noqa: E402
from common import RESULTS, bundled_hdris  # noqa: E402

OUT = os.path.join(RESULTS, "workflow")
WIDTH, HEIGHT = 320, 240
FRAMES = 4


def _textured(material):
    """The README's textured material: bands and a checker through Hue/Saturation."""
    image = bpy.data.images.new("pattern", 64, 32, alpha=True)
    y, x = np.mgrid[0:32, 0:64]
    rgba = np.ones((32, 64, 4), dtype=np.float32)
    rgba[..., 0] = 0.55 + 0.4 * np.sin(2 * np.pi * 3 * x / 64)
    rgba[..., 1] = ((x // 8 + y // 8) % 2) * 0.6 + 0.2
    rgba[..., 2] = 0.3 + 0.5 * y / 31
    image.pixels.foreach_set(rgba.ravel())
    image.pack()
    nodes, links = material.node_tree.nodes, material.node_tree.links
    texture = nodes.new("ShaderNodeTexImage")
    texture.image = image
    hue = nodes.new("ShaderNodeHueSaturation")
    hue.inputs["Saturation"].default_value = 1.2
    links.new(texture.outputs["Color"], hue.inputs["Color"])
    links.new(hue.outputs["Color"], nodes["Principled BSDF"].inputs["Base Color"])


def _read_png(path) -> np.ndarray:
    image = bpy.data.images.load(path)
    try:
        pixels = np.empty(image.size[0] * image.size[1] * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
        return pixels.reshape(image.size[1], image.size[0], 4)
    finally:
        bpy.data.images.remove(image)


def _write_png(pixels: np.ndarray, path: str) -> None:
    """Display-referred pixels (as read from a PNG) written back unchanged."""
    height, width = pixels.shape[:2]
    image = bpy.data.images.new("strip", width, height, alpha=True)
    try:
        image.colorspace_settings.name = "sRGB"
        image.pixels.foreach_set(np.ascontiguousarray(pixels, dtype=np.float32).ravel())
        image.filepath_raw = path
        image.file_format = "PNG"
        image.save()
    finally:
        bpy.data.images.remove(image)


def main() -> None:
    os.makedirs(OUT, exist_ok=True)
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    scene = bpy.context.scene
    monkey, plane = scenes.suzanne_on_plane(bpy, subdivisions=1)
    material = bpy.data.objects[monkey].data.materials[0].copy()
    material.name = "Textured"
    _textured(material)
    bpy.data.objects[monkey].data.materials[0] = material
    bpy.ops.object.camera_add(location=(0.0, -5.2, 2.6), rotation=(math.radians(66), 0.0, 0.0))
    scene.camera = bpy.context.object
    scene.render.resolution_x, scene.render.resolution_y = WIDTH, HEIGHT
    scene.render.resolution_percentage = 100
    times = {}

    start = time.perf_counter()
    assert bpy.ops.prt.load_hdri(filepath=bundled_hdris()["forest"]) == {"FINISHED"}
    times["Load HDRI"] = time.perf_counter() - start
    api.render_preview(width=WIDTH, height=HEIGHT, path=os.path.join(OUT, "1_scene.png"))

    start = time.perf_counter()
    assert bpy.ops.prt.bake(target="ALL") == {"FINISHED"}
    times["Bake All (Auto, both objects)"] = time.perf_counter() - start
    summaries = {
        name: records.summary(storage.read_record(bpy.data.objects[name])) for name in (monkey, plane)
    }

    scene.render.engine = "PRT"
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = os.path.join(OUT, "2_f12.png")
    start = time.perf_counter()
    assert bpy.ops.render.render(write_still=True) == {"FINISHED"}
    times["F12 (PRT engine)"] = time.perf_counter() - start

    scene.prt.env_rotation = 0.0
    scene.keyframe_insert("prt.env_rotation", frame=1)
    scene.prt.env_rotation = 2.0 * math.pi
    scene.keyframe_insert("prt.env_rotation", frame=FRAMES + 1)
    for curve in _fcurves(scene):
        for key in curve.keyframe_points:
            key.interpolation = "LINEAR"
    scene.frame_start, scene.frame_end = 1, FRAMES
    with tempfile.TemporaryDirectory() as frames:
        scene.render.filepath = os.path.join(frames, "turn_")
        start = time.perf_counter()
        assert bpy.ops.render.render(animation=True) == {"FINISHED"}
        times[f"Render Animation ({FRAMES} frames)"] = time.perf_counter() - start
        strip = np.concatenate(
            [_read_png(os.path.join(frames, f"turn_{k:04d}.png")) for k in range(1, FRAMES + 1)], axis=1
        )
    _write_png(strip, os.path.join(OUT, "3_turntable.png"))

    scene.frame_set(1)
    bpy.ops.object.select_all(action="DESELECT")
    bpy.data.objects[monkey].select_set(True)
    bpy.context.view_layer.objects.active = bpy.data.objects[monkey]
    start = time.perf_counter()
    assert bpy.ops.prt.export_colors() == {"FINISHED"}
    times["Lighting to Color Attribute"] = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "suzanne.glb")
        start = time.perf_counter()
        bpy.ops.export_scene.gltf(filepath=path, use_selection=True, export_vertex_color="ACTIVE")
        times["glTF export (Blender's exporter)"] = time.perf_counter() - start
        gltf_kb = os.path.getsize(path) / 1024

    lines = [
        "# The artist workflow, headless",
        "",
        f"`./dev bench workflow`: Blender {bpy.app.version_string}, {WIDTH} x {HEIGHT}, "
        f"a textured Suzanne ({len(bpy.data.objects[monkey].data.vertices):,} vertices) on a ground plane, "
        "forest.exr. Times in seconds, one run on a shared 2-core machine (Mesa llvmpipe).",
        "",
        "| step | seconds |",
        "|---|---|",
        *(f"| {step} | {seconds:.2f} |" for step, seconds in times.items()),
        "",
        "What Auto baked:",
        "",
        *(f"- {name}: {summary}" for name, summary in summaries.items()),
        "",
        f"The glTF with Suzanne's baked lighting as vertex colours: {gltf_kb:.0f} KB.",
        "",
        "![the scene before the bake (clay preview)](1_scene.png) ![F12 with the PRT engine](2_f12.png)",
        "",
        f"![Render Animation: {FRAMES} frames of a keyframed HDRI turn](3_turntable.png)",
        "",
    ]
    with open(os.path.join(OUT, "workflow.md"), "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines))
    print("\n".join(lines))


def _fcurves(scene):
    """The scene action's F-curves (the slotted-action layout of Blender 5 or the flat one)."""
    action = scene.animation_data.action
    if hasattr(action, "fcurves") and len(action.fcurves):
        return list(action.fcurves)
    curves = []
    for layer in getattr(action, "layers", []):
        for strip in layer.strips:
            for bag in strip.channelbags:
                curves += list(bag.fcurves)
    return curves


main()
