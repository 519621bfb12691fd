"""Helpers for tests that need a fresh interpreter (blocked modules, a second add-on copy)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
from bundled import bundled_hdris  # noqa: F401  (re-exported for the tests; tools/ is on sys.path)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

BLOCKER = textwrap.dedent(
    """
    import importlib.abc, sys
    class _Blocker(importlib.abc.MetaPathFinder):
        def __init__(self, names):
            self.names = set(names)
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in self.names:
                raise ImportError(f"{name} is blocked by the test")
            return None
    def block(*names):
        for name in names:
            sys.modules.pop(name, None)
        sys.meta_path.insert(0, _Blocker(names))
    """
)


def run_python(code: str, *, timeout: float = 300, env: dict | None = None) -> dict:
    """Run ``code`` in a new interpreter (this one's) and return the JSON it prints last.

    The code gets ``block(*names)`` to make modules unimportable, and ``ROOT`` on ``sys.path``
    plus ``tools/``. It must end by printing one JSON object on the last line of stdout.
    """
    prelude = BLOCKER + f"\nsys.path[:0] = [{ROOT!r}, {os.path.join(ROOT, 'tools')!r}]\n"
    proc = subprocess.run(
        [sys.executable, "-c", prelude + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
        cwd=ROOT,
    )
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    if proc.returncode != 0 or not lines:
        raise AssertionError(
            f"subprocess failed ({proc.returncode})\n--- stdout\n{proc.stdout[-4000:]}\n--- stderr\n{proc.stderr[-4000:]}"
        )
    result = json.loads(lines[-1])
    result["_stdout"] = proc.stdout
    return result


def box_on_floor():
    """A 4x4 floor and a unit box on it (faces outwards): (vertices, triangles, vertex normals)."""
    floor = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0.0]])
    box = np.array([[x, y, z] for z in (0, 1) for y in (-0.5, 0.5) for x in (-0.5, 0.5)], dtype=float) + [
        1.0,
        0,
        0,
    ]
    faces = [[0, 1, 2], [0, 2, 3]]
    for a, b, c, d in [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]:
        faces += [[4 + a, 4 + b, 4 + c], [4 + a, 4 + c, 4 + d]]
    vertices = np.concatenate([floor, box])
    triangles = np.array(faces)
    # orient the box faces outwards (the floor faces up)
    centre = box.mean(axis=0)
    for i in range(2, len(triangles)):
        a, b, c = vertices[triangles[i]]
        if np.cross(b - a, c - a) @ (a + b + c - 3 * centre) < 0:
            triangles[i] = triangles[i][[0, 2, 1]]
    # vertex normals: floor up, box corners along the outward diagonal
    normals = np.concatenate([np.tile([0, 0, 1.0], (4, 1)), box - box.mean(axis=0)])
    return vertices, triangles, normals / np.linalg.norm(normals, axis=1)[:, None]


def mirror_plane_under_the_sun(bpy, material):
    """Add > Mesh > Plane (3 m) in ``material``, turned halfway between sunset.exr's sun and a
    camera 6 m away so that its centre mirrors the sun, the World that HDRI:
    ``(plane, camera, eye, sun, normal)`` (unit world vectors ``sun`` and ``normal``)."""
    from mathutils import Vector

    from prt_addon import envmap, sh

    path = bundled_hdris()["sunset"]
    image = envmap.load(path)
    dirs = sh.equirect_directions(*image.shape[:2]).reshape(-1, 3)
    sun = dirs[np.argmax(image.reshape(-1, 3).sum(axis=1))]
    to_camera = np.array([0.3, -1.0, 0.45]) / np.linalg.norm([0.3, -1.0, 0.45])
    normal = (sun + to_camera) / np.linalg.norm(sun + to_camera)
    bpy.ops.mesh.primitive_plane_add(size=3.0)
    plane = bpy.context.object
    plane.rotation_euler = Vector(normal).to_track_quat("Z", "Y").to_euler()
    plane.data.materials.append(material)
    import scenes

    scenes.environment_world(bpy, path)
    eye = to_camera * 6.0
    bpy.ops.object.camera_add(location=tuple(eye))
    camera = bpy.context.object
    camera.rotation_euler = Vector(-to_camera).to_track_quat("-Z", "Y").to_euler()
    bpy.context.scene.camera = camera
    return plane, camera, eye, sun, normal


def pixel_rays(bpy, camera, eye, width: int, height: int) -> np.ndarray:
    """``(height * width, 3)`` unit directions from ``eye`` through each pixel's centre of a
    ``width x height`` render from ``camera`` (row 0 at the bottom, as renders are read)."""
    bpy.context.view_layer.update()
    inverse = np.linalg.inv(
        np.array(camera.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(), x=width, y=height))
        @ np.array(camera.matrix_world.inverted())
    )
    ys, xs = np.mgrid[0:height, 0:width]
    ones = np.ones(xs.shape)
    ndc = np.stack([(xs + 0.5) / width * 2 - 1, (ys + 0.5) / height * 2 - 1, ones, ones], -1)
    far = ndc.reshape(-1, 4) @ inverse.T
    ray = far[:, :3] / far[:, 3:] - eye
    return ray / np.linalg.norm(ray, axis=1, keepdims=True)


def ggx_on_grid(mu_o: float, roughness: float, n: int):
    """The single-scatter GGX lobe (F = 1) seen from ``mu_o`` (the view in the XZ plane) on a
    uniform ``n x n`` (cos theta_i, phi) grid of incident directions: ``(wi (n^2, 3), f_cos
    (n^2,))`` with ``f cos = D G2 / (4 mu_o)``, the half vector from the two directions; each
    node's solid angle is ``2 pi / n^2``. Independent of the engine's half-vector quadrature."""
    from prt_addon import principled as brdf

    a = float(brdf.alpha(roughness))
    z = (np.arange(n) + 0.5) / n
    phi = (np.arange(n) + 0.5) / n * 2 * np.pi
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1 - zz**2)
    wi = np.stack([r * np.cos(pp), r * np.sin(pp), zz], axis=-1).reshape(-1, 3)
    v = np.array([np.sqrt(1 - mu_o**2), 0.0, mu_o])
    h = wi + v
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    g2 = 1 / (1 + brdf.smith_lambda(wi[:, 2], a) + brdf.smith_lambda(mu_o, a))
    return wi, brdf.ggx_d(h[:, 2], a) * g2 / (4 * mu_o)
