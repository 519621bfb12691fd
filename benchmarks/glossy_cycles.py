"""Glossy transfer against Cycles: radiance toward a camera on Suzanne (issue 12's references).

Writes benchmarks/results/glossy_cycles.md. For a subset of the committed references
(``tests/data/cycles/glossy/``, Cycles COMBINED toward the camera, 1024 samples; made by
``tools/cycles_references.py --glossy --samples 1024``), bakes Suzanne with the glossy method and, for comparison, with the
diffuse interreflected method, at lmax 6, 512 rays, 2 bounces, and relights toward each
reference's camera, all without adaptive detail (the references are per vertex of the artist's
mesh); then bakes each case again with the defaults (Auto, as the Bake button) and measures that.
Error: relative RMSE over the vertices that face the camera (cosine above 0.2), against
Cycles. Goals (issue 24, :data:`GOALS`): dielectrics within 4.5% from roughness 0.2; gold within
15% at 0.05, 10% at 0.2 and 5% from 0.4.
Command: ./dev bench glossy_cycles.
"""

from __future__ import annotations

import glob
import json
import os
import time

import bpy
import numpy as np
import scenes  # noqa: E402  (tools/, on sys.path through common)
from bl_ext.prt_source.prt import api  # noqa: E402
from bl_ext.prt_source.prt.bridge import storage  # noqa: E402
from bl_ext.prt_source.prt.prt_addon.methods.glossy import stacked_tables, turns  # noqa: E402
from common import ROOT, bundled_hdris, machine, write

REFS = os.path.join(ROOT, "tests", "data", "cycles", "glossy")
CASES = tuple(
    (material, roughness, hdri)
    for hdri in ("forest", "city", "sunset")
    for material in ("dielectric", "gold")
    for roughness in ((0.05,) if material == "gold" else ()) + (0.2, 0.4, 0.6, 0.8)
)
#: Issue 24's goals against Cycles, the worst of both cameras: (material, lowest roughness) to
#: the error allowed from that roughness up; a case takes the roughest entry at or below it.
GOALS = {("dielectric", 0.2): 0.045, ("gold", 0.05): 0.15, ("gold", 0.2): 0.10, ("gold", 0.4): 0.05}


def goal_for(material: str, roughness: float):
    """The error allowed a case, or None below every goal's range."""
    held = [(r, g) for (m, r), g in GOALS.items() if m == material and r <= roughness + 1e-9]
    return max(held)[1] if held else None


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


def goal_cell(material: str, roughness: float, errors) -> str:
    """The goal column: met or missed by the worst camera, with the error allowed."""
    goal = goal_for(material, roughness)
    return "(none)" if goal is None else ("met" if max(errors) <= goal else "missed") + f" ({goal:.1%})"


def worst_lines(title: str, worst: dict) -> list:
    """The summary under a table: per material, the worst error of each roughness."""
    lines = ["", title, ""]
    for material in ("dielectric", "gold"):
        cells = [f"{r}: {max(e):.1%}" for (m, r), e in sorted(worst.items()) if m == material]
        lines.append(f"- {material}: " + ", ".join(cells))
    return lines


def turn_ms(obj) -> float:
    """The CPU's share of a turn of the HDRI for the baked object (``turns.cluster_texels``: its
    cluster tables applied to one rotated light), median of 20 after a warm-up, milliseconds."""
    _record, values = storage.read_transfer(obj)
    n = (int(values.lmax) + 1) ** 2
    tables = stacked_tables(values.model, n)
    light = np.random.default_rng(0).normal(size=(n, 3)).astype(np.float32)
    turns.cluster_texels(tables, light)
    times = []
    for _ in range(20):
        start = time.perf_counter()
        turns.cluster_texels(tables, light)
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def defaults(lines: list) -> None:
    """The same cases baked as a user bakes them: Auto, every setting its default (adaptive detail
    off only, the references being per vertex of the artist's mesh)."""
    lines += [
        "",
        "## The defaults",
        "",
        "The same cases baked with `api.bake([name], adaptive=False)`: Auto chooses the method, lmax,",
        "rays, bounces and glossy lmax as the Bake button does.",
        "",
        "| material | roughness | HDRI | method | lmax | rays | bounces | glossy lmax | CPCA | bake, s | turn, ms |"
        " camera 0 | camera 1 | goal |",
        "|---|---:|---|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---|",
    ]
    worst = {}
    for material, roughness, hdri in CASES:
        obj = scene_for(material, roughness, hdri)
        refs = [np.load(os.path.join(REFS, f"{material}_r{roughness:g}_{hdri}_cam{k}.npz")) for k in (0, 1)]
        start = time.perf_counter()
        api.bake([obj.name], adaptive=False)
        bake = time.perf_counter() - start
        record = json.loads(obj.prt.bake_record)
        options = record.get("options", {})
        glossy = record["method"] == "GLOSSY"
        errors = []
        for ref in refs:
            keep = facing(obj, ref["camera"])
            errors.append(rmse(api.relight(obj.name, view=ref["camera"])[keep], ref["radiance"][keep]))
        worst.setdefault((material, roughness), []).append(max(errors))
        cpca_cell = f"{options['clusters']} x {options['vectors']}" if glossy else "-"
        lines.append(
            f"| {material} | {roughness} | {hdri} | {record['method']} | {record['lmax']} | {record['samples']} |"
            f" {record['bounces']} | {options.get('glossy_lmax', '-') if glossy else '-'} | {cpca_cell} |"
            f" {bake:.0f} | {f'{turn_ms(obj):.1f}' if glossy else '-'} | {errors[0]:.2%} | {errors[1]:.2%} |"
            f" {goal_cell(material, roughness, errors)} |"
        )
        print(f"defaults: {material} {roughness} {hdri}: {errors[0]:.2%} / {errors[1]:.2%}", flush=True)
    lines += worst_lines("Worst error against Cycles by roughness, the defaults:", worst)


def main() -> None:
    samples = sorted({int(np.load(p)["samples"]) for p in glob.glob(os.path.join(REFS, "*.npz"))})
    samples = " or ".join(str(s) for s in samples)
    lines = [
        "# Glossy transfer against Cycles (radiance toward a camera)",
        "",
        f"Machine: {machine()}. Command: `./dev bench glossy_cycles`. Suzanne (7,958 vertices) on the ground",
        f"plane; references: Cycles COMBINED toward the camera, {samples} samples (`tests/data/cycles/glossy/`). Error:",
        "relative RMSE over the vertices facing the camera, against Cycles. First table: bakes at lmax 6,",
        "512 rays, 2 bounces; glossy lmax automatic (at most 6). The defaults (Auto) follow. The diffuse column bakes the same scene",
        "interreflected (Lambertian, Base Color) for comparison, its time the interreflected bake's (the",
        "glossy bake includes one: its diffuse part); the shadowed bake casts the same 512 rays a vertex",
        "without bounces (issue 24's goal: the glossy bake within 5 times it). Storage: bytes a vertex of the transfer matrices before CPCA",
        "and of the whole glossy bake after (diffuse vectors, weights, cluster and material index, and",
        "the tables' share). Turn: the CPU's share of a turn of the HDRI in the viewport (the cluster",
        "tables applied to the rotated light; the texture upload not included), goal 2 ms.",
        "",
        "Goals (worst of the two cameras): dielectrics at most 4.5% from roughness 0.2; gold at most 15%"
        " at 0.05, 10% at 0.2 and 5% from 0.4.",
        "",
        "| material | roughness | HDRI | glossy lmax | CPCA | glossy bake, s | shadowed bake, s | ratio | interreflected bake, s (ratio) |"
        " matrices, B/vertex | stored, B/vertex | relight, ms | turn, ms | camera 0 | camera 1 | diffuse only, camera 0 / 1 | goal |",
        "|---|---:|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    by_roughness, ratios, turn_times = {}, [], []
    for material, roughness, hdri in CASES:
        obj = scene_for(material, roughness, hdri)
        refs = [np.load(os.path.join(REFS, f"{material}_r{roughness:g}_{hdri}_cam{k}.npz")) for k in (0, 1)]
        start = time.perf_counter()
        report = api.bake([obj.name], method="GLOSSY", lmax=6, samples=512, bounces=2, adaptive=False)
        bake = time.perf_counter() - start
        stored = report["objects"][obj.name]["bytes"] / len(obj.data.vertices)
        turn = turn_ms(obj)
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
        start = time.perf_counter()
        api.bake([obj.name], method="INTERREFLECTED", lmax=6, samples=512, bounces=2, adaptive=False)
        interreflected = time.perf_counter() - start
        diffuse = api.relight(obj.name)
        flat = [
            rmse(diffuse[facing(obj, r["camera"])], r["radiance"][facing(obj, r["camera"])]) for r in refs
        ]
        start = time.perf_counter()
        api.bake([obj.name], method="SHADOWED", lmax=6, samples=512, adaptive=False)
        shadowed = time.perf_counter() - start
        ratios.append((bake / shadowed, bake / interreflected))
        turn_times.append(turn)
        by_roughness.setdefault((material, roughness), []).append(max(errors))
        lines.append(
            f"| {material} | {roughness} | {hdri} | {options['glossy_lmax']} | {options['clusters']} x"
            f" {options['vectors']} ({options['cpca_error']:.2%}) | {bake:.0f} | {shadowed:.1f} |"
            f" {bake / shadowed:.1f} | {interreflected:.1f} ({bake / interreflected:.1f}) | {before:,.0f} | {stored:,.0f} | {1e3 * min(times):.0f} | {turn:.1f} |"
            f" {errors[0]:.2%} | {errors[1]:.2%} | {flat[0]:.2%} / {flat[1]:.2%} |"
            f" {goal_cell(material, roughness, errors)} |"
        )
        print(f"glossy: {material} {roughness} {hdri}: {errors[0]:.2%} / {errors[1]:.2%}", flush=True)
    lines += worst_lines(
        "Worst error against Cycles by roughness (all HDRIs and cameras above):", by_roughness
    )
    over_shadowed, over_interreflected = zip(*ratios, strict=True)
    lines += [
        "",
        f"Bake time: the glossy bake is {min(over_shadowed):.0f} to {max(over_shadowed):.0f} times the shadowed"
        f" bake (goal 5: {'met' if max(over_shadowed) <= 5 else 'missed'}) and {min(over_interreflected):.1f}"
        f" to {max(over_interreflected):.1f} times the interreflected one. Turn: {min(turn_times):.1f} to"
        f" {max(turn_times):.1f} ms (goal 2 ms: {'met' if max(turn_times) <= 2 else 'missed'}).",
    ]
    defaults(lines)
    print(write("glossy_cycles.md", "\n".join(lines) + "\n"))


if __name__ == "__main__":
    main()
