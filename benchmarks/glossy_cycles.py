"""Glossy transfer against Cycles: radiance toward a camera on Suzanne (issue 12's references).

Writes benchmarks/results/glossy_cycles.md. For a subset of the committed references
(``tests/data/cycles/glossy/``, Cycles COMBINED toward the camera, 256 samples; made by
``tools/cycles_references.py --glossy``), bakes Suzanne with the glossy method and, for comparison, with the
diffuse interreflected method, at lmax 6, 512 rays, 2 bounces, and relights toward each
reference's camera, all without adaptive detail (the references are per vertex of the artist's
mesh). Error: relative RMSE over the vertices that face the camera (cosine above 0.2), against
Cycles. Goal (issue 12): at most 5% at roughness 0.4 and above.
Command: ./dev bench glossy_cycles.
"""

from __future__ import annotations

import json
import os
import time

import bpy
import numpy as np
import scenes  # noqa: E402  (tools/, on sys.path through common)
from bl_ext.prt_source.prt import api  # noqa: E402
from common import ROOT, bundled_hdris, machine, write

REFS = os.path.join(ROOT, "tests", "data", "cycles", "glossy")
CASES = tuple(
    (material, roughness, hdri)
    for hdri in ("forest", "city", "sunset")
    for material in ("dielectric", "gold")
    for roughness in ((0.05,) if material == "gold" else ()) + (0.2, 0.4, 0.6, 0.8)
)
GOAL = 0.05


def scene_for(material, roughness, hdri):
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    monkey, _ = scenes.suzanne_on_plane(bpy)
    obj = bpy.data.objects[monkey]
    scenes.assign(
        obj,
        scenes.principled_with(bpy, material, {**scenes.GLOSSY_MATERIALS[material], "Roughness": roughness}),
    )
    scenes.environment_world(bpy, bundled_hdris()[hdri])
    return obj


def facing(obj, eye):
    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    nr = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("normal", nr)
    m = np.array(obj.matrix_world)
    world = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    normals = nr.reshape(-1, 3) @ np.linalg.inv(m[:3, :3])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    to_eye = eye - world
    to_eye /= np.linalg.norm(to_eye, axis=1, keepdims=True)
    return (normals * to_eye).sum(axis=1) > 0.2


def rmse(a, b):
    return float(np.sqrt(((a - b) ** 2).mean()) / np.sqrt((b**2).mean()))


def main() -> None:
    lines = [
        "# Glossy transfer against Cycles (radiance toward a camera)",
        "",
        f"Machine: {machine()}. Command: `./dev bench glossy_cycles`. Suzanne (7,958 vertices) on the ground",
        "plane; references: Cycles COMBINED toward the camera, 256 samples (`tests/data/cycles/glossy/`). Error:",
        "relative RMSE over the vertices facing the camera, against Cycles. Bakes: lmax 6, 512 rays, 2",
        "bounces; glossy lmax automatic (at most 6). The diffuse column bakes the same scene",
        "interreflected (Lambertian, Base Color) for comparison; the shadowed bake casts the same 512",
        "rays a vertex without bounces. Storage: bytes a vertex of the transfer matrices before CPCA",
        "and of the whole glossy bake after (diffuse vectors, weights, cluster and material index, and",
        "the tables' share).",
        "",
        f"Goal: at most {GOAL:.0%} at roughness 0.4 and above.",
        "",
        "| material | roughness | HDRI | glossy lmax | CPCA | glossy bake, s | shadowed bake, s | ratio |"
        " matrices, B/vertex | stored, B/vertex | relight, ms | camera 0 | camera 1 | diffuse only, camera 0 / 1 | goal |",
        "|---|---:|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    by_roughness = {}
    for material, roughness, hdri in CASES:
        obj = scene_for(material, roughness, hdri)
        refs = [np.load(os.path.join(REFS, f"{material}_r{roughness:g}_{hdri}_cam{k}.npz")) for k in (0, 1)]
        start = time.perf_counter()
        report = api.bake([obj.name], method="GLOSSY", lmax=6, samples=512, bounces=2, adaptive=False)
        bake = time.perf_counter() - start
        stored = report["objects"][obj.name]["bytes"] / len(obj.data.vertices)
        errors, times = [], []
        for ref in refs:
            api.relight(obj.name, view=ref["camera"])  # warm: lobe tables, decoded transfer
            start = time.perf_counter()
            out = api.relight(obj.name, view=ref["camera"])
            times.append(time.perf_counter() - start)
            keep = facing(obj, ref["camera"])
            errors.append(rmse(out[keep], ref["radiance"][keep]))
        options = json.loads(obj.prt.bake_record)["options"]
        before = options["matrices_mb"] * 1e6 / len(obj.data.vertices)
        api.bake([obj.name], method="INTERREFLECTED", lmax=6, samples=512, bounces=2, adaptive=False)
        diffuse = api.relight(obj.name)
        flat = [
            rmse(diffuse[facing(obj, r["camera"])], r["radiance"][facing(obj, r["camera"])]) for r in refs
        ]
        start = time.perf_counter()
        api.bake([obj.name], method="SHADOWED", lmax=6, samples=512, adaptive=False)
        shadowed = time.perf_counter() - start
        met = max(errors) <= GOAL
        by_roughness.setdefault((material, roughness), []).append(max(errors))
        lines.append(
            f"| {material} | {roughness} | {hdri} | {options['glossy_lmax']} | {options['clusters']} x"
            f" {options['vectors']} ({options['cpca_error']:.2%}) | {bake:.0f} | {shadowed:.1f} |"
            f" {bake / shadowed:.1f} | {before:,.0f} | {stored:,.0f} | {1e3 * min(times):.0f} |"
            f" {errors[0]:.2%} | {errors[1]:.2%} | {flat[0]:.2%} / {flat[1]:.2%} |"
            f" {('met' if met else 'missed') if roughness >= 0.4 else '(below the goal range)'} |"
        )
        print(f"glossy: {material} {roughness} {hdri}: {errors[0]:.2%} / {errors[1]:.2%}", flush=True)
    lines += ["", "Worst error against Cycles by roughness (all HDRIs and cameras above):", ""]
    for material in ("dielectric", "gold"):
        cells = [
            f"{roughness}: {max(errs):.1%}"
            for (m, roughness), errs in sorted(by_roughness.items())
            if m == material
        ]
        lines.append(f"- {material}: " + ", ".join(cells))
    print(write("glossy_cycles.md", "\n".join(lines) + "\n"))


if __name__ == "__main__":
    main()
