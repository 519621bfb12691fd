"""Gold Suzanne against Cycles: how much of PRT's error is band-limited visibility and how much
is the light metal reflects onto itself (issue 24's measurement).

For a seeded subset of the vertices facing the camera (the committed references
``tests/data/cycles/glossy/gold_r*_cam0.npz``: Cycles COMBINED toward the camera, 1024 samples), the
radiance toward the camera is computed four ways and each held to Cycles (relative RMSE over the
subset, and the mean of each colour channel over Cycles'):

- **PRT**: the glossy bake (lmax 6, 512 rays, 2 bounces, no adaptive detail: the references are
  per vertex of the artist's mesh), and the same with its transfer matrices built without the
  light blocked directions bring (blocked directions black, as the next one, but visibility and
  the BRDF band-limited);
- **exact visibility**: the same BRDF (``principled.specular_reference``: the Principled GGX lobe,
  its Fresnel and multiple-scattering compensation, over a half-vector quadrature) against the
  environment with every direction's visibility traced, blocked directions black;
- **+ the ground**: blocked directions that hit the ground carry its light (albedo over pi times
  its irradiance, traced with visibility at the ground's vertices and interpolated at the hit);
- **+ metal on metal**: blocked directions that hit Suzanne carry her own reflection toward the
  ray (the same BRDF at the hit's vertex, with exact visibility, one level deep).

The difference between PRT with blocked directions black and "exact visibility" is what
band-limiting visibility and the BRDF costs; the steps from there to PRT and to "+ metal on
metal" are the light blocked directions bring, in the bake (a metal occluder's lobe applied to
the light reaching it, one level, ``prt_addon.methods.glossy.bounces``; other occluders' diffuse
transfer times what their whole BSDF reflects, per colour channel) and by brute force. Writes
benchmarks/results/metal_split.md.
Command: ./dev run benchmarks/metal_split.py [--vertices N].
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
import time

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenes  # noqa: E402
from bl_ext.prt_source.prt import api  # noqa: E402
from bl_ext.prt_source.prt.prt_addon import envmap, principled, raytrace  # noqa: E402
from common import ROOT, bundled_hdris, machine, write  # noqa: E402
from glossy_cycles import facing  # noqa: E402  (the vertices its errors are over)

REFS = os.path.join(ROOT, "tests", "data", "cycles", "glossy")
CASES = ((0.2, "forest"), (0.4, "forest"), (0.6, "forest"), (0.4, "city"))
#: Half-vector quadrature of the subset's vertices and of a hit's own reflection.
QUADRATURE = (64, 32)
HIT_QUADRATURE = (16, 8)
GROUND_RAYS = 1024
#: Vertices whose brute force is checked against a quadrature twice as fine each way.
CHECKED = 40


def env_lookup(image, directions):
    """Bilinear equirect lookup in the layout of :func:`sh.equirect_directions` (row 0 at +Z,
    ``u = 0.5 - atan2(y, x) / 2 pi``), rotation 0."""
    h, w = image.shape[:2]
    d = np.asarray(directions, dtype=np.float64)
    theta = np.arccos(np.clip(d[:, 2], -1.0, 1.0))
    phi = np.arctan2(d[:, 1], d[:, 0])
    x = ((0.5 - phi / (2.0 * np.pi)) * w - 0.5) % w
    y = np.clip(theta / np.pi * h - 0.5, 0.0, h - 1.0)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    tx, ty = (x - x0)[:, None], (y - y0)[:, None]
    x1, y1 = (x0 + 1) % w, np.minimum(y0 + 1, h - 1)
    top = image[y0, x0] * (1 - tx) + image[y0, x1] * tx
    bottom = image[y1, x0] * (1 - tx) + image[y1, x1] * tx
    return top * (1 - ty) + bottom * ty


def world_mesh(obj):
    """World-space vertices, vertex normals and triangles of an object's evaluated mesh."""
    mesh = obj.data
    mesh.calc_loop_triangles()
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    nr = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("normal", nr)
    tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", tris)
    m = np.array(obj.matrix_world)
    points = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    normals = nr.reshape(-1, 3) @ np.linalg.inv(m[:3, :3])
    return points, normals / np.linalg.norm(normals, axis=1, keepdims=True), tris.reshape(-1, 3)


class Scene:
    """Suzanne and the ground as one traced mesh, the ground's irradiance at its vertices."""

    def __init__(self, monkey, ground, image, ground_albedo):
        mp, mn, mt = world_mesh(monkey)
        gp, gn, gt = world_mesh(ground)
        self.points = np.concatenate([mp, gp])
        self.normals = np.concatenate([mn, gn])
        self.triangles = np.concatenate([mt, gt + len(mp)])
        self.monkey_tris = len(mt)
        self.tracer = raytrace.EmbreeOccluder(self.points, self.triangles)
        self.image = image
        self.offset = 1e-4
        self.ground_albedo = np.asarray(ground_albedo, dtype=np.float64)
        rng = np.random.default_rng(7)
        u1, u2 = rng.random(GROUND_RAYS), rng.random(GROUND_RAYS)
        local = np.stack(
            [np.sqrt(u1) * np.cos(2 * np.pi * u2), np.sqrt(u1) * np.sin(2 * np.pi * u2), np.sqrt(1 - u1)], 1
        )
        irradiance = np.zeros((len(gp), 3))
        for k, p in enumerate(gp):  # the ground faces up: local frame = world
            seen = self.visible(np.repeat(p[None], GROUND_RAYS, 0), np.array([0.0, 0.0, 1.0]), local)
            irradiance[k] = np.pi * (env_lookup(image, local) * seen[:, None]).mean(axis=0)
        self.ground_radiance = self.ground_albedo / np.pi * irradiance  # (G, 3) at the ground's vertices

    def visible(self, points, normal, directions):
        origins = (points + self.offset * normal).astype(np.float32)
        return ~np.asarray(self.tracer.occluded(origins, directions.astype(np.float32)), dtype=bool)

    def direct(self, point, normal, directions):
        """The environment through exact visibility, blocked directions black."""
        seen = self.visible(np.repeat(point[None], len(directions), 0), normal, directions)
        return env_lookup(self.image, directions) * seen[:, None]

    def bounced(self, point, normal, directions, material, *, metal: bool):
        """The environment where a direction is open, else the light of what it hits: the
        ground's (interpolated), and with ``metal`` Suzanne's own reflection toward the ray."""
        origins = np.repeat((point + self.offset * normal)[None], len(directions), 0).astype(np.float32)
        prim, u, v = self.tracer.intersect(origins, directions.astype(np.float32))
        out = env_lookup(self.image, directions) * (prim < 0)[:, None]
        ground = prim >= self.monkey_tris
        if ground.any():
            corners = self.triangles[prim[ground]] - (len(self.points) - len(self.ground_radiance))
            w = np.stack([1 - u[ground] - v[ground], u[ground], v[ground]], 1)
            out[ground] = np.einsum("hk,hkc->hc", w, self.ground_radiance[corners])
        gold = (prim >= 0) & ~ground
        if metal and gold.any():
            corners = self.triangles[prim[gold]]
            w = np.stack([1 - u[gold] - v[gold], u[gold], v[gold]], 1)
            hit_points = np.einsum("hk,hkd->hd", w, self.points[corners])
            hit_normals = np.einsum("hk,hkd->hd", w, self.normals[corners])
            hit_normals /= np.linalg.norm(hit_normals, axis=1, keepdims=True)
            for i, (p, n, d) in enumerate(zip(hit_points, hit_normals, directions[gold], strict=True)):
                out[np.flatnonzero(gold)[i]] = principled.specular_reference(
                    material, -d, n, lambda dirs, p=p, n=n: self.direct(p, n, dirs), n_u=HIT_QUADRATURE[0],
                    n_phi=HIT_QUADRATURE[1],
                )  # fmt: skip
        return out


@contextlib.contextmanager
def blocked_black():
    """The glossy bake's transfer matrices without the light blocked directions bring (their
    ``bounced`` rows left out: ``api.bake``'s bounces=0 means automatic, and no setting turns
    them off alone); for a metal, whose diffuse part is zero, that is the glossy bake with
    blocked directions black."""
    engine = importlib.import_module("bl_ext.prt_source.prt.prt_addon.methods.glossy")
    original = engine.gt.transfer_matrices

    def without(*args, **kwargs):
        return original(*args, **{**kwargs, "bounced": None})

    engine.gt.transfer_matrices = without
    try:
        yield
    finally:
        engine.gt.transfer_matrices = original


def brute_force(scene, material, camera, k) -> dict:
    """The three brute-force radiances toward ``camera`` of vertex ``k`` (the module docstring)."""
    p, n = scene.points[k], scene.normals[k]
    view = (camera - p) / np.linalg.norm(camera - p)
    q = {"n_u": QUADRATURE[0], "n_phi": QUADRATURE[1]}
    return {
        "exact visibility": principled.specular_reference(
            material, view, n, lambda d: scene.direct(p, n, d), **q
        ),
        "+ the ground": principled.specular_reference(
            material, view, n, lambda d: scene.bounced(p, n, d, material, metal=False), **q
        ),
        "+ metal on metal": principled.specular_reference(
            material, view, n, lambda d: scene.bounced(p, n, d, material, metal=True), **q
        ),
    }


def quadrature_error(scene, material, camera, vertices, coarse) -> float:
    """The brute force's own error: its exact-visibility radiance at ``vertices`` (``coarse``,
    in their order) against a half-vector quadrature twice as fine each way, relative RMSE."""
    fine = []
    for k in vertices:
        p, n = scene.points[k], scene.normals[k]
        view = (camera - p) / np.linalg.norm(camera - p)
        fine.append(
            principled.specular_reference(
                material,
                view,
                n,
                lambda d, p=p, n=n: scene.direct(p, n, d),
                n_u=2 * QUADRATURE[0],
                n_phi=2 * QUADRATURE[1],
            )  # fmt: skip
        )
    return rmse(np.array(coarse[: len(fine)]), np.array(fine))


def rmse(a, b):
    return float(np.sqrt(((a - b) ** 2).mean()) / np.sqrt((b**2).mean()))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--vertices", type=int, default=200, help="facing vertices measured per case")
    parser.add_argument("--quick", action="store_true", help="the first case only (no results written)")
    args = parser.parse_args(sys.argv[1:])
    maps = bundled_hdris()
    rows = []
    for roughness, hdri in CASES[:1] if args.quick else CASES:
        bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
        monkey, ground = scenes.suzanne_on_plane(bpy)
        obj = bpy.data.objects[monkey]
        inputs = {**scenes.GLOSSY_MATERIALS["gold"], "Roughness": roughness}
        scenes.assign(obj, scenes.principled_with(bpy, "gold", inputs))
        scenes.environment_world(bpy, maps[hdri])
        ref = np.load(os.path.join(REFS, f"gold_r{roughness:g}_{hdri}_cam0.npz"))
        camera = np.asarray(ref["camera"], dtype=np.float64)
        keep = np.flatnonzero(facing(obj, camera))
        subset = np.sort(
            np.random.default_rng(3).choice(keep, size=min(args.vertices, len(keep)), replace=False)
        )
        with blocked_black():
            api.bake([monkey], method="GLOSSY", lmax=6, samples=512, bounces=2, adaptive=False)
        prt_direct = api.relight(monkey, view=camera)[subset]
        api.bake([monkey], method="GLOSSY", lmax=6, samples=512, bounces=2, adaptive=False)
        prt = api.relight(monkey, view=camera)[subset]
        image = envmap.load(maps[hdri])
        scene = Scene(obj, bpy.data.objects[ground], image, (0.8, 0.8, 0.8))
        material = principled.Principled(tuple(inputs["Base Color"]), 1.0, roughness)
        ways = {"exact visibility": [], "+ the ground": [], "+ metal on metal": []}
        started = time.perf_counter()
        for k in subset:
            for name, value in brute_force(scene, material, camera, k).items():
                ways[name].append(value)
        seconds = time.perf_counter() - started
        cycles = ref["radiance"][subset]
        row = {"roughness": roughness, "hdri": hdri, "n": len(subset), "seconds": seconds}
        row["quadrature"] = quadrature_error(
            scene, material, camera, subset[:CHECKED], ways["exact visibility"]
        )
        prts = (("PRT, blocked black", prt_direct), ("PRT", prt))
        for name, values in (*prts, *((k, np.array(v)) for k, v in ways.items())):
            row[name] = (rmse(values, cycles), values.mean(axis=0) / cycles.mean(axis=0))
        rows.append(row)
        print(row, flush=True)
    names = ("PRT, blocked black", "exact visibility", "PRT", "+ the ground", "+ metal on metal")
    lines = [
        "# Gold Suzanne: band-limited visibility against metal on metal",
        "",
        f"Machine: {machine()}; Blender {bpy.app.version_string}. Command: `./dev run benchmarks/metal_split.py`.",
        "Radiance toward camera 0 on a seeded subset of the vertices facing it, against Cycles COMBINED"
        f" ({int(np.load(os.path.join(REFS, 'gold_r0.4_forest_cam0.npz'))['samples'])} samples,"
        " `tests/data/cycles/glossy/`). PRT: the glossy bake (lmax 6, 512 rays, 2 bounces; and"
        " with its matrices built without the blocked directions' light, the band-limited counterpart"
        " of exact visibility, blocked directions black)."
        " The others: the same Principled GGX BRDF by brute force over the half vector"
        f" ({QUADRATURE[0]} x {QUADRATURE[1]}) with every direction's visibility traced; then blocked"
        " directions carrying the ground's light, then Suzanne's own reflection (one level,"
        f" {HIT_QUADRATURE[0]} x {HIT_QUADRATURE[1]}). Each cell: relative RMSE over the subset, and"
        " the mean of R / G / B over Cycles'. The brute force's own error: its exact-visibility radiance"
        f" against {2 * QUADRATURE[0]} x {2 * QUADRATURE[1]} nodes on {CHECKED} of the vertices (relative"
        " RMSE); where it is large (a sun inside the lobe) only the brute-force columns' means say something.",
        "",
        "| roughness | HDRI | vertices | "
        + " | ".join(names)
        + " | brute force's own error | brute force, s |",
        "|---:|---|---:|" + "---:|" * len(names) + "---:|---:|",
    ]
    for row in rows:
        cells = [f"{100 * row[n][0]:.1f}% ({' / '.join(f'{c:.2f}' for c in row[n][1])})" for n in names]
        lines.append(
            f"| {row['roughness']} | {row['hdri']} | {row['n']} | "
            + " | ".join(cells)
            + f" | {100 * row['quadrature']:.1f}% | {row['seconds']:.0f} |"
        )
    text = "\n".join(lines) + "\n"
    print(text if args.quick else write("metal_split.md", text))


if __name__ == "__main__":
    main()
