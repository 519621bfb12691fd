"""The main job (``./dev demo``): bake a scene's light transport once, relight it through a full
turn of the HDRI on the GPU, and measure every frame against Cycles.

Steps: install the built extension zip into headless Blender and enable it; make the demo scene
(Suzanne with two subdivision levels on a ground plane, and a red ball beside her for colour
bleeding; or the mesh objects of your .blend on that plane); for each HDRI (forest and city by
default: a soft sky and a hard sun) put it in the World, bake every object with Auto (what the
scene and that lighting need: sharp all-frequency shadows under the sun), render 8 frames with
``api.render`` while the HDRI turns through a full circle (the World's Mapping node turns with
it), render the same 8 frames with Cycles, and write to the output folder:

- ``<hdri>_prt_strip.png``, ``<hdri>_cycles_strip.png``: the 8 frames side by side (scene view
  transform);
- ``<hdri>_error_strip.png``: per-pixel relative error of PRT against Cycles on the objects
  (black 0, red 10%, yellow 20%, white 30% and more);
- ``overview.png``: every strip stacked, HDRI by HDRI (the README's picture, docs/demo_strips.png);
- ``frames/``: every frame of each;
- ``report.md``: per HDRI the bake's time and choices, per-frame relight and render times, and
  the error per frame (relative RMSE over the objects' pixels, linear radiance).

Usage: python tools/demo.py --zip dist/prt-<version>-linux_x64.zip [--out DIR]
    [--hdri FILE.exr|FILE.hdr ...] [--blend FILE.blend [--object NAME ...]] [--quality low|medium|high]
    [--material diffuse|gold|plastic]

With ``--material gold`` (or ``plastic``) the objects are glossy: Auto bakes them with glossy
transfer and the PRT frames are relit toward the camera, so the highlights are compared with
Cycles' frame by frame too.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time

import blender_session
import bundled
import scenes

ROOT = blender_session.ROOT

#: --material -> the Principled inputs given to the objects (not the ground); 'diffuse' keeps theirs
MATERIALS = {
    "diffuse": None,
    "gold": {"Base Color": (1.0, 0.766, 0.336, 1.0), "Metallic": 1.0, "Roughness": 0.5},
    "plastic": {"Base Color": (0.6, 0.05, 0.04, 1.0), "Metallic": 0.0, "Roughness": 0.4},
}
#: quality -> (lmax, samples, width, height, Cycles samples)
QUALITY = {
    "low": (4, 256, 160, 120, 32),
    "medium": (6, 512, 256, 192, 64),
    "high": (8, 1024, 480, 360, 128),
}
FRAMES = 8


def say(text: str) -> None:
    print(f"demo: {text}", flush=True)


def apply_material(bpy, names, material: str) -> None:
    """Give every object but the ground the ``--material`` (a new Principled BSDF each)."""
    inputs = MATERIALS[material]
    if inputs is None:
        return
    for name in names:
        if name == "Ground":
            continue
        scenes.assign(bpy.data.objects[name], scenes.principled_with(bpy, f"Demo {material}", inputs))


def build_scene(bpy, blend: str | None = None, objects: list | None = None) -> list:
    """The demo scene; returns the names of the objects to bake (all its meshes)."""
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    if blend is None:
        monkey, plane = scenes.suzanne_on_plane(bpy)
        # Per-vertex transfer wants smooth surfaces: a ball rather than a box with 8 shared corners.
        bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=4, radius=0.5, location=(1.75, 0.45, 0.5))
        bpy.ops.object.shade_smooth()
        ball = bpy.context.object
        ball.name = "Red ball"
        ball.data.materials.append(scenes.principled(bpy, "Red", (0.8, 0.08, 0.04)))
        names = [monkey, plane, ball.name]
    else:
        names = append_objects(bpy, blend, objects)
        bpy.ops.mesh.primitive_plane_add(size=8.0)
        plane = bpy.context.object
        plane.name = "Ground"
        plane.data.materials.append(scenes.principled(bpy, "Grey", (0.8, 0.8, 0.8)))
        names.append(plane.name)
    bpy.ops.object.camera_add(location=(1.2, -6.6, 2.6), rotation=(math.radians(73), 0, math.radians(9)))
    bpy.context.scene.camera = bpy.context.object
    return names


def append_objects(bpy, blend: str, wanted: list | None) -> list:
    """Link the mesh objects ``wanted`` (default: every mesh) of ``blend`` into the scene."""
    if not os.path.isfile(blend):
        raise SystemExit(f"demo: no such .blend file: {blend}")
    with bpy.data.libraries.load(blend, link=False) as (data_from, data_to):
        available = list(data_from.objects)
        chosen = wanted or available
        missing = [name for name in chosen if name not in available]
        if missing:
            raise SystemExit(
                f"demo: {blend} has no object named {missing[0]!r} (it has: {', '.join(available)})"
            )
        data_to.objects = chosen
    names = []
    for obj in data_to.objects:
        if obj is not None and obj.type == "MESH":
            bpy.context.scene.collection.objects.link(obj)
            names.append(obj.name)
    if not names:
        raise SystemExit(f"demo: {blend} has no mesh objects to bake")
    return names


def cycles_frame(bpy, envmap, scene, samples: int, width: int, height: int, folder: str, index: int):
    """A Cycles render of the scene as it is: linear RGB (H, W, 3), row 0 at the top."""
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.filter_size = 0.01  # no pixel filter: comparable with a rasterizer
    bpy.ops.render.render()
    settings = scene.render.image_settings
    saved = (settings.file_format, settings.color_depth)
    path = os.path.join(folder, f"cycles_{index}.exr")
    try:
        settings.file_format, settings.color_depth = "OPEN_EXR", "32"
        bpy.data.images["Render Result"].save_render(path, scene=scene)
    finally:
        settings.file_format, settings.color_depth = saved
    return envmap.load_exr(path)


def stack_pngs(bpy, paths, out_path) -> None:
    """Stack 8-bit PNGs of equal width top to bottom, byte for byte (no colour conversion)."""
    import numpy as np

    rows = []
    for path in paths:
        image = bpy.data.images.load(path)
        try:
            width, height = image.size
            data = np.empty(width * height * 4, dtype=np.float32)
            image.pixels.foreach_get(data)  # byte images: the stored values / 255
            rows.append(data.reshape(height, width, 4))
        finally:
            bpy.data.images.remove(image)
    stacked = np.concatenate(rows[::-1], axis=0)  # Blender's rows run bottom-up
    image = bpy.data.images.new("PRT overview", stacked.shape[1], stacked.shape[0], alpha=True)
    try:
        image.pixels.foreach_set(stacked.ravel())
        image.filepath_raw = out_path
        image.file_format = "PNG"
        image.save()
    finally:
        bpy.data.images.remove(image)


def heat(relative, mask):
    """Relative error to colours (linear RGB): black 0, red 0.1, yellow 0.2, white >= 0.3."""
    import numpy as np

    t = np.clip(relative / 0.3, 0.0, 1.0)
    rgb = np.stack([np.clip(3 * t, 0, 1), np.clip(3 * t - 1, 0, 1), np.clip(3 * t - 2, 0, 1)], axis=-1)
    rgb = rgb**2.2  # the PNG writer encodes sRGB: these become the ramp's display colours
    rgb[~mask] = 0.18
    return rgb


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--zip", required=True, help="the built Linux extension zip")
    parser.add_argument("--out", default=os.path.join(ROOT, "out", "demo"), help="output folder")
    parser.add_argument(
        "--hdri",
        nargs="+",
        help="EXR or HDR environments, one strip each: files, or the names of the HDRIs inside the bpy wheel"
        " (city.exr, forest, ...; default: forest.exr and city.exr)",
    )
    parser.add_argument("--blend", help="a .blend whose mesh objects replace Suzanne and the ball")
    parser.add_argument(
        "--object", nargs="*", default=None, help="objects of --blend to use (default: its meshes)"
    )
    parser.add_argument("--quality", choices=sorted(QUALITY), default="medium")
    parser.add_argument(
        "--material",
        choices=sorted(MATERIALS),
        default="diffuse",
        help="the objects' material (not the ground's): their own (diffuse), a gold metal at roughness 0.5,"
        " or a red plastic at roughness 0.4 (both baked glossy by Auto)",
    )
    args = parser.parse_args(argv)
    settings = QUALITY[args.quality]

    start = time.perf_counter()
    blender_session.prepare_environment()
    import bpy

    shipped = bundled.bundled_hdris()
    hdris = []
    for name in args.hdri or ["forest", "city"]:
        bare = not os.path.dirname(name) and not os.path.isfile(name)  # 'city.exr': the wheel's
        hdri = shipped.get(os.path.splitext(name)[0]) if bare else name
        if not hdri or not os.path.isfile(hdri):
            print(
                f"demo: no such HDRI: {name} (a file, or one of {', '.join(sorted(shipped))})",
                file=sys.stderr,
            )
            return 2
        hdris.append(hdri)
    say(f"Blender {bpy.app.version_string}, installing {os.path.relpath(args.zip, ROOT)}")
    module = blender_session.install_zip(args.zip)
    addon = {
        "api": blender_session.addon_module(module + ".api"),
        "render": blender_session.addon_module(module + ".gpu_shaders.render"),
        "envmap": blender_session.addon_module(module + ".prt_addon.envmap"),
    }
    info = addon["api"].info()
    say(f"enabled {module}; rays: {info['ray_backend_description']}; GPU: {info['gpu_backend']}")
    names = build_scene(bpy, args.blend, args.object)
    apply_material(bpy, names, args.material)
    for hdri in hdris:
        try:
            addon["envmap"].load(hdri)  # a clear error for a bad file before anything else
        except (ValueError, FileNotFoundError) as exc:
            print(f"demo: {exc}", file=sys.stderr)
            return 2
    out = os.path.abspath(args.out)
    os.makedirs(os.path.join(out, "frames"), exist_ok=True)
    runs = [run_hdri(bpy, addon, names, hdri, settings, out, args.quality) for hdri in hdris]
    stack_pngs(bpy, [path for run in runs for path in run["strips"]], os.path.join(out, "overview.png"))
    write_report(out, runs, names, args.quality, settings, bpy)
    blender_session.disable(module)
    say(f"wrote {out}/report.md, the strips of each HDRI, overview.png and frames/")
    say(f"done in {time.perf_counter() - start:.1f} s")
    return 0


def run_hdri(bpy, addon, names, hdri, settings, out, quality) -> dict:
    """Bake under one HDRI (Auto: what the scene and this lighting need), render the turn with PRT
    and Cycles, and write the three strips of this HDRI."""
    import numpy as np

    api, render, envmap = addon["api"], addon["render"], addon["envmap"]
    lmax, samples, width, height, cycles_samples = settings
    scene = bpy.context.scene
    tag = os.path.splitext(os.path.basename(hdri))[0]
    scenes.environment_world(bpy, os.path.abspath(hdri))
    say(f"scene: {', '.join(names)}; HDRI {os.path.basename(hdri)}; quality {quality}")
    say(f"baking with Auto (lmax at most {lmax}, {samples} rays per vertex for the bounces)")
    report = api.bake(names, lmax=lmax, samples=samples)
    for warning in report["warnings"]:
        say(f"bake warning: {warning}")
    for note in report["notes"]:
        say(f"bake: {note}")
    for name, entry in report["objects"].items():
        say(
            f"{name}: {entry['method'].lower()}"
            + (f" ({entry['reasons']['lighting']})" if "lighting" in entry["reasons"] else "")
        )
    vertices = sum(entry["vertices"] for entry in report["objects"].values())
    say(f"baked {vertices:,} vertices in {report['time_s']:.1f} s ({report['rays'] / 1e6:.1f} M rays)")
    frames_dir = os.path.join(out, "frames")
    scratch = tempfile.mkdtemp(prefix="prt-demo-")
    prt_frames, cycles_frames, heat_frames, rows = [], [], [], []
    for index in range(FRAMES):
        angle = 2.0 * math.pi * index / FRAMES
        scene.prt.env_rotation = angle  # the World's Mapping node: Cycles turns with it
        t0 = time.perf_counter()
        for name in names:
            api.relight(name)
        relight_ms = 1e3 * (time.perf_counter() - t0)
        t0 = time.perf_counter()
        shown = api.render(width=width, height=height, background="MAP")
        render_ms = 1e3 * (time.perf_counter() - t0)
        coverage = api.render(width=width, height=height, background="NONE")[..., 3]
        t0 = time.perf_counter()
        cycles = cycles_frame(bpy, envmap, scene, cycles_samples, width, height, scratch, index)
        cycles_s = time.perf_counter() - t0
        # Objects' pixels, one pixel in from their outline (no anti-aliasing in the rasterizer).
        inside = coverage > 0.99
        inside[1:-1, 1:-1] &= inside[:-2, 1:-1] & inside[2:, 1:-1] & inside[1:-1, :-2] & inside[1:-1, 2:]
        prt_rgb = shown[..., :3].astype(np.float64)
        diff = prt_rgb[inside] - cycles[inside]
        rmse = math.sqrt((diff**2).sum() / max((cycles[inside] ** 2).sum(), 1e-30))
        relative = np.abs(prt_rgb - cycles).sum(axis=-1) / np.maximum(
            cycles.sum(axis=-1), 0.05 * cycles[inside].sum(-1).mean()
        )
        for kind, pixels in (("prt", shown), ("cycles", cycles)):
            render.write_view_transformed(
                pixels, os.path.join(frames_dir, f"{tag}_{kind}_{index}.png"), scene
            )
        heat_rgb = heat(relative, inside)
        render.write_png(heat_rgb, os.path.join(frames_dir, f"{tag}_error_{index}.png"))
        prt_frames.append(shown[..., :3])
        cycles_frames.append(cycles)
        heat_frames.append(heat_rgb)
        rows.append((index, angle, relight_ms, render_ms, cycles_s, rmse, float(np.median(relative[inside]))))
        say(
            f"{tag} frame {index + 1}/{FRAMES}: rotation {math.degrees(angle):.0f} deg, PRT relight {relight_ms:.1f} ms,"
            f" render {render_ms:.0f} ms; Cycles {cycles_s:.1f} s; error {100 * rmse:.1f}%"
        )
    strips = [os.path.join(out, f"{tag}_{kind}_strip.png") for kind in ("prt", "cycles", "error")]
    for path, frames in zip(strips[:2], (prt_frames, cycles_frames), strict=True):
        render.write_view_transformed(np.concatenate(frames, axis=1), path, scene)
    render.write_png(np.concatenate(heat_frames, axis=1), strips[2])
    return {"hdri": hdri, "tag": tag, "report": report, "rows": rows, "strips": strips}


def write_report(out, runs, names, quality, settings, bpy) -> None:
    lmax, samples, width, height, cycles_samples = settings
    lines = [
        "# PRT demo: one bake per HDRI, a full turn of it, every frame against Cycles",
        "",
        f"Blender {bpy.app.version_string}; scene {', '.join(names)}; quality {quality}. Frames: {width}x{height};"
        f" Cycles {cycles_samples} samples per pixel, no denoising. Bakes: Auto, lmax at most {lmax}, {samples}"
        " rays per vertex for bounces.",
    ]
    for run in runs:
        report, rows = run["report"], run["rows"]
        mean_rmse = sum(r[5] for r in rows) / len(rows)
        lines += [
            "",
            f"## {os.path.basename(run['hdri'])}",
            "",
            f"Bake: {report['time_s']:.2f} s, {sum(e['vertices'] for e in report['objects'].values()):,} vertices"
            f" ({report['rays'] / 1e6:.1f} M rays, {report['backend']}); per object: "
            + "; ".join(
                f"{n} {e['method'].lower()}, lmax {e['lmax']}, {e['bounces']} bounces"
                for n, e in report["objects"].items()
            )
            + ".",
            *(f"Bake note: {note}" for note in report["notes"]),
            "",
            "| frame | HDRI rotation | PRT relight, ms (CPU, all objects) | PRT render, ms | Cycles render, s | relative RMSE | median per-pixel error |",
            "|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for index, angle, relight_ms, render_ms, cycles_s, rmse, median in rows:
            lines.append(
                f"| {index} | {math.degrees(angle):.0f} deg | {relight_ms:.1f} | {render_ms:.0f} | {cycles_s:.1f} |"
                f" {100 * rmse:.1f}% | {100 * median:.1f}% |"
            )
        tag = run["tag"]
        lines += [
            "",
            f"Mean relative RMSE over the frames: {100 * mean_rmse:.1f}% (over the objects' pixels, linear"
            " radiance; Cycles' own noise at this sample count is part of it).",
            "",
            f"![PRT]({tag}_prt_strip.png)",
            "",
            f"![Cycles]({tag}_cycles_strip.png)",
            "",
            f"![Relative error: black 0, red 10%, yellow 20%, white 30% and more]({tag}_error_strip.png)",
        ]
    with open(os.path.join(out, "report.md"), "w", encoding="utf-8") as handle:
        handle.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
