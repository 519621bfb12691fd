"""Adaptive detail on the meshes artists make: a 4-vertex ground under Suzanne, two sun HDRIs,
a full turn, PRT frames against Cycles per 4x4-pixel box.

Scene: Add > Mesh > Plane scaled to a floor that fills the view (20 m, 4 vertices) and Suzanne (two subdivision levels, 7,958
vertices, smooth: the project's benchmark Suzanne) just above it, both grey (0.8); lit by the bundled ``sunrise`` and ``city`` HDRIs (suns of
3.5e4). Each HDRI is baked twice with the defaults a user gets (Auto, every object): with
Adaptive Detail (the default) and without it (as before it existed); each of 4 rotations through
a full turn (0, 100, 190, 280 degrees) is rendered by PRT (``api.render``, which F12 equals) and by Cycles (CPU, no
denoising, no pixel filter), and the ground once more by Cycles without Suzanne (to know where
she shades it).

Errors are the relative RMSE over 4x4-pixel boxes (their mean colour; Cycles' per-pixel noise
averages out) against Cycles: "shaded ground" over the boxes entirely on the ground where
Suzanne darkens it by 10% or more (her shadow and contact), "object" over the boxes entirely on
Suzanne. Then, under each HDRI, the ground uniformly subdivided (no adaptive detail, 81 to
10,404 vertices), each held at every rotation to the same boxes of the finest uniform ground's
frames (the converged bake of the same model: what interpolation misses) and of Cycles' (that
and the model's own error): the first whose worst over the turn against the converged bake is as
low as the adaptive bake's tells the vertices each needs (one bake serves the whole turn, so the
whole turn is what they are compared over). And the draw time of the
refined scene against the unrefined one (``api.render`` of the frame, median of 5). A third
bake keeps the suns per vertex (the all-frequency option ``shadow_maps`` 0: no per-pixel sun
shadows, so adaptive detail refines for the sun's shadow as it turns). Bake times are the best
of three, the two bakes interleaved.

Writes benchmarks/results/adaptive_ground.md and adaptive_ground.png (PRT, Cycles and the error
per box at rotation 0 for each HDRI, with and without adaptive detail).
Run: ./dev run benchmarks/adaptive_ground.py [--samples N] [--quick]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
import warnings

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenes  # noqa: E402
from bl_ext.prt_source.prt import api  # noqa: E402
from bl_ext.prt_source.prt.gpu_shaders import render as prt_render  # noqa: E402
from bl_ext.prt_source.prt.prt_addon import envmap  # noqa: E402
from common import box_rmse, boxes, bundled_hdris, full_boxes, heat, machine, write  # noqa: E402
from demo import cycles_frame  # noqa: E402

HDRIS = ("sunrise", "city")
#: Through a full turn; all but the first between the 16 turns the refinement's probe follows
#: the lights at (multiples of 22.5 degrees), so the frames test turns it did not look at.
ROTATIONS = tuple(math.radians(d) for d in (0.0, 100.0, 190.0, 280.0))
WIDTH, HEIGHT = 240, 180
#: Where Suzanne darkens the ground by at least this share, the ground is "shaded".
SHADED = 0.10
UNIFORM_CUTS = (7, 15, 31, 63, 100)  # 100: the most cuts Subdivide makes
#: The ground's own Detail Budget in the third bake (what the pool's warning advises: 3x the pool).
OWN = "suns per vertex"
#: The ground's side (m): a floor as an artist scales Add > Mesh > Plane to fill the view.
GROUND_SIZE = 20.0
HERE = os.path.dirname(os.path.abspath(__file__))


def build_scene():
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    bpy.ops.mesh.primitive_plane_add(size=GROUND_SIZE)
    ground = bpy.context.object
    ground.name = "Ground"
    bpy.ops.mesh.primitive_monkey_add(
        location=(0.0, 0.0, 0.9), rotation=(math.radians(-20), 0.0, math.radians(25))
    )
    monkey = bpy.context.object
    monkey.name = "Suzanne"
    modifier = monkey.modifiers.new("Subdivision", "SUBSURF")
    modifier.levels = 2
    bpy.ops.object.modifier_apply(modifier=modifier.name)
    bpy.ops.object.shade_smooth()
    grey = scenes.principled(bpy, "Grey", (0.8, 0.8, 0.8))
    for obj in (ground, monkey):
        scenes.assign(obj, grey)
    bpy.ops.object.camera_add(location=(0.0, -6.0, 4.2))
    camera = bpy.context.object
    direction = -np.array(camera.location) + np.array([0.0, 0.0, 0.5])
    camera.rotation_euler = _look(direction)
    camera.data.lens = 35
    bpy.context.scene.camera = camera
    return ground.name, monkey.name


def _look(direction):
    from mathutils import Vector

    return Vector(direction).to_track_quat("-Z", "Y").to_euler()


def masks(ground, monkey):
    """Per pixel: Suzanne, and the ground where Suzanne does not hide it."""
    alone = api.render([monkey], width=WIDTH, height=HEIGHT, background="NONE")[..., 3] > 0.99
    floor = api.render([ground], width=WIDTH, height=HEIGHT, background="NONE")[..., 3] > 0.99
    return alone, floor & ~alone


def bake(names, **settings):
    t0 = time.perf_counter()
    report = api.bake(names, **settings)
    return report, time.perf_counter() - t0


def frames_at(names, rotations) -> list:
    """PRT frames (``api.render``, as F12) at each rotation of the HDRI; the rotation reset after."""
    scene = bpy.context.scene
    frames = []
    for rotation in rotations:
        scene.prt.env_rotation = rotation
        frames.append(api.render(names, width=WIDTH, height=HEIGHT, background="NONE"))
    scene.prt.env_rotation = 0.0
    return frames


def draw_ms(names) -> float:
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        api.render(names, width=WIDTH, height=HEIGHT, background="NONE")
        times.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--samples", type=int, default=256, help="Cycles samples per pixel")
    parser.add_argument("--quick", action="store_true", help="rotation 0 only, no uniform sweep")
    args = parser.parse_args(sys.argv[1:])
    rotations = ROTATIONS[:1] if args.quick else ROTATIONS
    maps = bundled_hdris()
    scratch = tempfile.mkdtemp(prefix="prt-adaptive-")
    ground, monkey = build_scene()
    names = [ground, monkey]
    scene = bpy.context.scene
    rows, strips, sweep, details = [], [], {}, {}
    for hdri in HDRIS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scenes.environment_world(bpy, maps[hdri])
        runs = {}
        configurations = (("adaptive", {}), ("vertices only", {"adaptive": False}))
        timings = {label: [] for label, _ in configurations}
        for _ in range(2):  # interleaved, the best of each: the machine is shared
            for label, settings in configurations:
                timings[label].append(bake(names, **settings)[1])
        for label, settings in configurations:
            report, seconds = bake(names, **settings)
            seconds = min([seconds, *timings[label]])
            runs[label] = {"report": report, "seconds": seconds, "draw_ms": draw_ms(names)}
            runs[label]["frames"] = frames_at(names, rotations)
        # the suns' shadows per vertex (no shadow maps): detail refines for them (one bake)
        report, seconds = bake(names, options={"shadow_maps": 0})
        runs[OWN] = {"report": report, "seconds": seconds, "draw_ms": draw_ms(names)}
        runs[OWN]["frames"] = frames_at(names, rotations)
        details[hdri] = runs
        object_mask, ground_mask = masks(ground, monkey)
        references = []  # (rotation, Cycles frame, shaded boxes): what the uniform sweep is held to
        for k, rotation in enumerate(rotations):
            scene.prt.env_rotation = rotation
            cycles = cycles_frame(bpy, envmap, scene, args.samples, WIDTH, HEIGHT, scratch, 2 * k)
            bpy.data.objects[monkey].hide_render = True
            alone = cycles_frame(
                bpy, envmap, scene, max(64, args.samples // 8), WIDTH, HEIGHT, scratch, 2 * k + 1
            )
            bpy.data.objects[monkey].hide_render = False
            shading = 1.0 - boxes(cycles).sum(-1) / np.maximum(boxes(alone).sum(-1), 1e-30)
            shaded = full_boxes(ground_mask) & (shading >= SHADED)
            on_object = full_boxes(object_mask)
            entry = {"hdri": hdri, "rotation": rotation, "shaded_boxes": int(shaded.sum()), "shaded": shaded}
            for label, run in runs.items():
                frame = run["frames"][k]
                entry[label] = (box_rmse(frame, cycles, shaded), box_rmse(frame, cycles, on_object))
            if k == 0:  # Cycles' own noise at these samples: another seed against it, same boxes
                scene.cycles.seed = 1  # another noise pattern (the frames above all use seed 0)
                again = cycles_frame(bpy, envmap, scene, args.samples, WIDTH, HEIGHT, scratch, 101)
                scene.cycles.seed = 0
                entry["cycles noise"] = (box_rmse(again, cycles, shaded), box_rmse(again, cycles, on_object))
            rows.append(entry)
            if k == 0:
                strip = [cycles[..., :3]]
                for run in (runs["adaptive"], runs["vertices only"]):
                    frame = run["frames"][0][..., :3]
                    relative = np.abs(boxes(frame) - boxes(cycles)).sum(-1) / np.maximum(
                        boxes(cycles).sum(-1), 0.05 * boxes(cycles).sum(-1).mean()
                    )
                    hot = heat(relative)[: frame.shape[0], : frame.shape[1]]
                    strip += [frame, hot]
                strips.append(np.concatenate(strip, axis=1))
            references.append((rotation, cycles, shaded))
        if not args.quick:
            sweep[hdri] = uniform_sweep(names, ground, references)
        scene.prt.env_rotation = 0.0
    report_text = write_results(args, rows, details, sweep)
    if strips:
        image = np.concatenate(strips, axis=0)
        prt_render.write_png(
            np.clip(image, 0, None) / (1.0 + np.clip(image, 0, None)),
            os.path.join(HERE, "results", "adaptive_ground.png"),
        )
    print(report_text)


def uniform_sweep(names, ground, references):
    """The ground subdivided uniformly, no adaptive detail: its shaded-ground error at each of
    ``references``' rotations (the same Cycles frames and boxes as the adaptive bake's)."""
    obj = bpy.data.objects[ground]
    original = obj.data.copy()
    out = []
    try:
        for cuts in UNIFORM_CUTS:
            obj.data = original.copy()
            bpy.context.view_layer.objects.active = obj
            bpy.ops.object.mode_set(mode="EDIT")
            bpy.ops.mesh.select_all(action="SELECT")
            bpy.ops.mesh.subdivide(number_cuts=cuts)
            bpy.ops.object.mode_set(mode="OBJECT")
            report, seconds = bake(names, adaptive=False)
            frames = frames_at(names, [rotation for rotation, _, _ in references])
            errors = [
                box_rmse(f, cycles, shaded) for f, (_, cycles, shaded) in zip(frames, references, strict=True)
            ]
            out.append((len(obj.data.vertices), seconds, errors, frames))
    finally:
        obj.data = original
    return out


def write_results(args, rows, details, sweep) -> str:
    lines = [
        "# Adaptive detail: a 4-vertex ground under two suns, a full turn, against Cycles",
        "",
        f"Machine: {machine()}; Blender {bpy.app.version_string}. Command: `./dev run benchmarks/adaptive_ground.py`."
        f" Frames {WIDTH} x {HEIGHT}, Cycles {args.samples} samples (CPU, no denoising, no pixel filter), PRT"
        f" anti-aliased {bpy.context.scene.prt.render_samples} x {bpy.context.scene.prt.render_samples}"
        " (the default);"
        " errors are relative RMSE over 4x4-pixel boxes against Cycles. Bakes: the defaults (Auto), with and"
        " without Adaptive Detail, and with the suns' shadows per vertex (`shadow_maps` 0: adaptive detail"
        " refines for them; one bake, its time not best of three).",
        "",
        "## Bakes",
        "",
        "| HDRI | bake | ground vertices | Suzanne vertices | bake, s | frame draw, ms | ground: method, detail |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for hdri, runs in details.items():
        for label, run in runs.items():
            objects = run["report"]["objects"]
            g, m = objects["Ground"], objects["Suzanne"]
            lines.append(
                f"| {hdri} | {label} | {g['vertices']:,} | {m['vertices']:,} | {run['seconds']:.1f} |"
                f" {run['draw_ms']:.1f} | {g['method'].lower()}: {g['reasons'].get('detail', '')} |"
            )
        ratio = runs["adaptive"]["seconds"] / runs["vertices only"]["seconds"]
        lines.append(f"| {hdri} | ratio | | | {ratio:.2f}x | | |")
    lines += [
        "",
        "## Against Cycles (relative RMSE per 4x4 box)",
        "",
        "| HDRI | rotation | shaded ground boxes | shaded ground, adaptive | shaded ground, vertices only |"
        f" shaded ground, {OWN} | Suzanne, adaptive | Suzanne, vertices only | Suzanne, {OWN} |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        a, v, o = row["adaptive"], row["vertices only"], row[OWN]
        lines.append(
            f"| {row['hdri']} | {math.degrees(row['rotation']):.0f} deg | {row['shaded_boxes']} |"
            f" {100 * a[0]:.1f}% | {100 * v[0]:.1f}% | {100 * o[0]:.1f}% | {100 * a[1]:.1f}% |"
            f" {100 * v[1]:.1f}% | {100 * o[1]:.1f}% |"
        )
    noise = [r for r in rows if "cycles noise" in r]
    lines += [
        "",
        "Cycles' own noise in these figures (its frame at rotation 0 against one of another seed,"
        " same samples and boxes): "
        + "; ".join(
            f"{r['hdri']}: shaded ground {100 * r['cycles noise'][0]:.1f}%, Suzanne {100 * r['cycles noise'][1]:.1f}%"
            for r in noise
        )
        + " (a difference of two noisy frames: one frame against the converged image is about this over sqrt 2).",
    ]
    worst = {label: max(r[label][k] for r in rows) for label in ("adaptive", "vertices only") for k in (0,)}
    worst_obj = {label: max(r[label][1] for r in rows) for label in ("adaptive", "vertices only")}
    lines += [
        "",
        f"Worst over the turn: shaded ground {100 * worst['adaptive']:.1f}% with adaptive detail"
        f" ({100 * worst['vertices only']:.1f}% without); Suzanne {100 * worst_obj['adaptive']:.1f}%"
        f" ({100 * worst_obj['vertices only']:.1f}% without).",
    ]
    for hdri, runs in sweep.items():
        lines += _sweep_section(hdri, runs, rows, details)
    lines.append("")
    lines.append(
        "![PRT and Cycles at rotation 0: Cycles, then adaptive (frame, error per box), then vertices only](adaptive_ground.png)"
    )
    text = "\n".join(lines) + "\n"
    write("adaptive_ground.md", text)
    return text


def _sweep_section(hdri, runs, rows, details) -> list:
    """The uniform sweep's table under one HDRI and the vertices adaptive detail needs, judged
    against the converged bake of the same model (the finest uniform ground's frames: what
    interpolation misses, which Cycles' figures mix with the model's own error)."""
    adaptive_cycles = [r["adaptive"][0] for r in rows if r["hdri"] == hdri]
    references = [r["shaded"] for r in rows if r["hdri"] == hdri]
    converged = runs[-1][3]
    to_converged = lambda frames: [  # noqa: E731
        box_rmse(f, c, shaded) for f, c, shaded in zip(frames, converged, references, strict=True)
    ]
    adaptive = to_converged(details[hdri]["adaptive"]["frames"])
    added = details[hdri]["adaptive"]["report"]["objects"]["Ground"]["vertices"]
    turns = ", ".join(f"{math.degrees(r):.0f}" for r in ROTATIONS[: len(adaptive_cycles)])
    join = lambda errors: " / ".join(f"{100 * e:.1f}%" for e in errors)  # noqa: E731
    lines = [
        "",
        f"## Uniform subdivision against adaptive detail ({hdri}, shaded ground at {turns} deg)",
        "",
        f"Against the converged bake (the {runs[-1][0]:,}-vertex uniform ground's frames, the same model:"
        " what interpolation misses) and against Cycles (that and the model's own error).",
        "",
        "| ground vertices | bake, s | against the converged bake, each rotation | worst | against Cycles,"
        " each rotation | worst |",
        "|---:|---:|---:|---:|---:|---:|",
        f"| {added:,} (adaptive) | {details[hdri]['adaptive']['seconds']:.1f} | {join(adaptive)} |"
        f" {100 * max(adaptive):.1f}% | {join(adaptive_cycles)} | {100 * max(adaptive_cycles):.1f}% |",
    ]
    for v, sec, errors, frames in runs:
        mine = to_converged(frames)
        lines.append(
            f"| {v:,} (uniform) | {sec:.1f} | {join(mine)} | {100 * max(mine):.1f}% | {join(errors)} |"
            f" {100 * max(errors):.1f}% |"
        )
    reaching = [v for v, _s, _e, frames in runs[:-1] if max(to_converged(frames)) <= max(adaptive)]
    if reaching:
        lines.append(
            f"\nAgainst the converged bake, the first uniform ground as good over the whole turn has"
            f" {reaching[0]:,} vertices: adaptive detail needs {added / reaching[0]:.2f} of them."
        )
    else:
        lines.append(
            f"\nAgainst the converged bake, no uniform ground below {runs[-1][0]:,} vertices is as good"
            f" over the whole turn: adaptive detail needs under {added / runs[-1][0]:.2f} of them."
        )
    cycles_reaching = [v for v, _s, errors, _f in runs if max(errors) <= max(adaptive_cycles)]
    if cycles_reaching:
        lines.append(
            f"Against Cycles the first as good has {cycles_reaching[0]:,} vertices ({added / cycles_reaching[0]:.2f});"
            " where a coarser ground beats finer ones there, its interpolation offsets the model's own error."
        )
    return lines


if __name__ == "__main__":
    main()
