"""Where PRT's error floor against Cycles comes from: the tessellation of the bounce sources.

Interreflected transfer gathers each bounce from the transfer of the hit triangle's vertices,
interpolated; a coarse ground plane smears its contact shadow in the light it reflects onto the
object. Cycles does not depend on the plane's tessellation (a flat plane is the same surface), so
the committed references stay valid: only PRT's bake changes. Suzanne (7,958 vertices) on the
8 m plane subdivided with 15 cuts (17 x 17 vertices, the benchmark scene) and 63 cuts (65 x 65),
lmax 10, 1024 rays, without and (15 cuts) with the bounce sources split by the bake
(``refine=True``); errors at Mapping rotation 0 against DIRECT (shadowed) and DIRECT+INDIRECT
(interreflected). Writes benchmarks/results/ground_resolution.md.
Run: ./dev run benchmarks/ground_resolution.py
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenes  # noqa: E402
from bl_ext.prt_source.prt import api  # noqa: E402
from bl_ext.prt_source.prt.prt_addon import envmap, sh  # noqa: E402
from common import bundled_hdris, machine, write  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HDRIS = ("forest", "city", "sunset")


def relative_rmse(prt, cycles):
    return math.sqrt(((prt - cycles) ** 2).sum() / (cycles**2).sum())


def lit(values, coeffs, albedo):
    n = values.shape[1]
    e = (
        np.einsum("vkc,kc->vc", values.astype(np.float64), coeffs[:n])
        if values.ndim == 3
        else values @ coeffs[:n]
    )
    return np.maximum(albedo / np.pi * e, 0.0)


def main() -> None:
    maps = bundled_hdris()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", envmap.EnvmapWarning)
        coeffs = {name: sh.project_equirect(envmap.load(maps[name]), 10) for name in HDRIS}
    refs = {name: np.load(os.path.join(ROOT, "tests", "data", "cycles", f"{name}_0.0.npz")) for name in HDRIS}
    lines = [
        "# PRT against Cycles as the ground plane's tessellation changes",
        "",
        f"Machine: {machine()}. Command: `./dev run benchmarks/ground_resolution.py`. Relative RMSE per vertex.",
        "",
        "| ground vertices | mode | bake, s | forest | city | sunset |",
        "|---:|---|---:|---:|---:|---:|",
    ]
    for cuts in (15, 63):
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        monkey, plane = scenes.suzanne_on_plane(bpy)
        if cuts != 15:  # the same 8 m plane and material, more finely cut
            material = bpy.data.objects[plane].data.materials[0]
            bpy.data.objects.remove(bpy.data.objects[plane])
            bpy.ops.mesh.primitive_plane_add(size=8.0)
            plane = bpy.context.object.name
            bpy.ops.object.mode_set(mode="EDIT")
            bpy.ops.mesh.subdivide(number_cuts=cuts)
            bpy.ops.object.mode_set(mode="OBJECT")
            bpy.data.objects[plane].data.materials.append(material)
        ground = bpy.data.objects[plane]
        obj = bpy.data.objects[monkey]
        runs = [("SHADOWED", "direct", False), ("INTERREFLECTED", "full", False)]
        if cuts == 15:
            runs.append(("INTERREFLECTED", "full", True))  # the same coarse ground, split for the bounces
        for mode, key, refine in runs:
            start = time.perf_counter()
            report = api.bake([monkey], method=mode, lmax=10, samples=1024, refine=refine)
            seconds = time.perf_counter() - start
            bake = api.read_bake(obj)
            values, albedo = bake["values"], bake["albedo"]
            errors = [
                relative_rmse(lit(values, coeffs[n], albedo), refs[n][key].astype(np.float64)) for n in HDRIS
            ]
            how = (
                f"{mode.lower()}, {report['notes'][0].split(' (')[0].split(': ')[1]}"
                if report["notes"]
                else mode.lower()
            )
            lines.append(
                f"| {len(ground.data.vertices):,} | {how} | {seconds:.1f} | "
                + " | ".join(f"{100 * e:.1f}%" for e in errors)
                + " |"
            )
            print(lines[-1], flush=True)
    lines += [
        "",
        "Shadowed transfer does not depend on the ground's vertices (it only occludes); interreflected",
        "transfer gathers the ground's reflected light from its vertices, so a finer ground lowers the",
        "error against Cycles. `api.bake(refine=True)` (the default) splits the coarse ground for the",
        "bounces only, without changing the mesh (prt_addon/refine.py).",
        "",
    ]
    print(write("ground_resolution.md", "\n".join(lines)))


main()
