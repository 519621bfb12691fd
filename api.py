"""Scripting API of the add-on: everything the operators do, callable from Python.

Inside Blender import it from the installed extension, e.g.
``from bl_ext.user_default.prt import api`` (the middle part is the extension repository's
module name), or look it up without knowing the repository::

    import addon_utils, importlib
    api = importlib.import_module(next(m.__name__ for m in addon_utils.modules()
                                       if m.__name__.endswith(".prt")) + ".api")

Functions take objects and cameras by name or as datablocks and never keep references to
Blender data between calls.
"""

from __future__ import annotations

import os

import bpy
import numpy as np

from .gpu_shaders import context as gpu_context
from .gpu_shaders import render as gpu_render
from .prt_addon import raytrace

__all__ = ["info", "render_preview"]


def info() -> dict:
    """What this installation can do.

    Returns
    -------
    dict
        ``ray_backend``: 'EMBREE' or 'BVH' (what an 'AUTO' bake uses);
        ``ray_backend_description``: one line naming it and, for the BVH, why Embree is not used;
        ``embree_version``: str or ``""``; ``gpu_backend``: e.g. 'OPENGL: llvmpipe ...' (creates
        a GPU context in background mode).
    """
    status = raytrace.embree_status()
    gpu_context.ensure_gpu_context()
    return {
        "ray_backend": raytrace.resolve_backend("AUTO"),
        "ray_backend_description": status.describe(),
        "embree_version": status.version,
        "gpu_backend": gpu_context.backend_description(),
    }


def _lookup(collection, item, kind: str):
    if item is None or not isinstance(item, str):
        return item
    found = collection.get(item)
    if found is None:
        raise ValueError(f"no {kind} named {item!r} in this file")
    return found


def render_preview(
    objects=None,
    *,
    camera=None,
    width: int = 512,
    height: int = 512,
    exposure: float | None = None,
    path: str | None = None,
) -> np.ndarray:
    """Draw mesh objects through the add-on's clay shader from a camera, offscreen.

    This exercises the add-on's own GPU path (create-info shader, uniform buffer, batches of
    evaluated meshes) and works in background Blender.

    Parameters
    ----------
    objects : iterable of str or bpy.types.Object, optional
        Objects to draw; default: every visible mesh with ``Object.prt.use_prt``.
    camera : str or bpy.types.Object, optional
        Default: the scene camera.
    width, height : int
        Image size in pixels.
    exposure : float, optional
        Stops; default ``Scene.prt.exposure``.
    path : str, optional
        Also write an 8-bit sRGB PNG there (folders are created).

    Returns
    -------
    (height, width, 4) ndarray of float32
        Linear RGBA, row 0 at the top.

    Raises
    ------
    ValueError
        For a missing object or camera, a camera that is not a camera, or a bad size.
    """
    scene = bpy.context.scene
    camera = _lookup(bpy.data.objects, camera, "object") or scene.camera
    if camera is None:
        raise ValueError(f"scene {scene.name!r} has no camera; pass camera=")
    if camera.type != "CAMERA":
        raise ValueError(f"object {camera.name!r} is a {camera.type.lower()}, not a camera")
    names = None
    if objects is not None:
        names = {_lookup(bpy.data.objects, obj, "object").name for obj in objects}
    width, height = int(width), int(height)
    if not (1 <= width <= 16384 and 1 <= height <= 16384):
        raise ValueError(f"render size must be between 1 and 16384 pixels, got {width}x{height}")

    gpu_context.ensure_gpu_context()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    view_projection = gpu_render.camera_view_projection(depsgraph, camera, width, height)
    params = gpu_render.clay_params(
        view_projection, exposure=scene.prt.exposure if exposure is None else exposure
    )
    draws = gpu_render.mesh_draws(depsgraph, names)
    pixels = gpu_render.render_offscreen(width, height, draws, params)
    if path:
        path = bpy.path.abspath(path)
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        gpu_render.write_png(pixels, path)
    return pixels
