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

__all__ = ["info", "render_preview", "bake", "relight", "bake_status", "render", "gpu_relight"]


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


def _camera(scene, camera):
    """The camera object to render from (by name or datablock; default the scene camera)."""
    camera = _lookup(bpy.data.objects, camera, "object") or scene.camera
    if camera is None:
        raise ValueError(f"scene {scene.name!r} has no camera; pass camera=")
    if camera.type != "CAMERA":
        raise ValueError(f"object {camera.name!r} is a {camera.type.lower()}, not a camera")
    return camera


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
    camera = _camera(scene, camera)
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


def bake(
    objects,
    *,
    mode="AUTO",
    lmax=None,
    samples=None,
    bounces=0,
    backend="AUTO",
    threads=None,
    target=0.02,
    refine="AUTO",
) -> dict:
    """Bake diffuse transfer into the objects' mesh attributes (synchronously).

    Parameters
    ----------
    objects : iterable of str or bpy.types.Object
        Mesh objects to bake. Every visible, render-enabled mesh in the view layer occludes.
    mode : {'AUTO', 'UNSHADOWED', 'SHADOWED', 'INTERREFLECTED'}
        'UNSHADOWED' is the closed-form clamped cosine (no rays); 'INTERREFLECTED' adds diffuse
        bounces and stores transfer per colour channel. 'AUTO' (the default, as in the UI)
        chooses per object with a short pilot (``prt_addon/auto.py``): unshadowed when shadowing
        changes the lighting by less than a quarter of ``target``, interreflected when the first
        bounce adds more than half of ``target``, shadowed otherwise; lmax (if None) and samples
        (if None) share ``target`` in quadrature between truncation error and noise.
    lmax : int, optional
        Highest SH band; None chooses it from the World's environment (``target`` irradiance
        error, at most 10, at least 2; 4 without an Environment Texture).
    samples : int, optional
        Rays per vertex; None chooses them per object: what the noise budget needs (see
        ``mode``), a multiple of 32 from 64 to 4096.
    bounces : int
        Interreflection bounces; 0 with 'INTERREFLECTED' or 'AUTO' means automatic (stop when a
        bounce adds less than 1% of the light).
    target : float
        Relative error target of the automatic choices (0.02 = 2%).
    refine : {'AUTO', True, False}
        For interreflection, split occluders whose triangles near an interreflected object are
        over 8 times the object's, until they are at most 4 times (bounced light is interpolated
        from the vertices a ray hits; ``prt_addon/refine.py``). The split is for the bounces
        only: no mesh changes. 'AUTO' splits when a small pilot says it changes the lighting by
        a quarter of ``target`` or more; False names them in a warning instead.
    backend : {'AUTO', 'EMBREE', 'BVH'}
    threads : int, optional
        Worker threads for Embree (default: all cores; the BVH runs on one).

    Returns
    -------
    dict
        ``time_s`` (pilot included), ``pilot_s`` (the pilots of the automatic choices), ``rays``,
        ``rays_per_second``, ``mode``, ``lmax``, ``lmax_reason``,
        ``samples`` ('AUTO' when chosen), ``target``, ``backend``, ``warnings``, ``notes`` (what
        the bake did, e.g. a refined bounce source) and ``objects``
        (per object: mode, lmax, samples, bounces, bounce_energy, vertices, storage, rays,
        ``lmax_reason``, ``reasons`` (mode, samples, bounces: one sentence each) and
        ``measures`` (shadow_effect, bounce_share, sample_change)).

    Raises
    ------
    ValueError
        For bad settings or objects (names the object); nothing is changed.
    RuntimeError
        When the bake fails; nothing is changed.
    """
    from . import baking

    if isinstance(objects, (str, bpy.types.Object)):
        objects = [objects]
    job = baking.BakeJob(
        bpy.context,
        list(objects),
        mode=mode,
        lmax=lmax,
        samples=samples,
        bounces=bounces,
        backend=backend,
        threads=threads,
        print_progress=bpy.app.background,
        target=target,
        refine=refine,
    )
    if bpy.app.background:
        samples_text = "automatic samples" if job.samples is None else f"{job.samples} samples"
        print(
            f"PRT: baking {len(job.names)} object(s), {job.mode.lower()}, lmax {job.lmax or 'automatic'}, {samples_text}",
            flush=True,
        )
    job.run()
    report = job.finish(bpy.context)
    if bpy.app.background:
        for note in report["notes"]:
            print(f"PRT: {note}", flush=True)
    if bpy.app.background and job.choices:
        print(f"PRT: {report['lmax_reason']}", flush=True)
        for name, entry in report["objects"].items():
            print(f"PRT: {name}: {entry['mode'].lower()}, {entry['samples']} samples", flush=True)
            for key, text in entry["reasons"].items():
                print(f"PRT:   {key}: {text}", flush=True)
    return report


def bake_status(obj) -> tuple[str, str]:
    """``('NOT_BAKED' | 'BAKED' | 'STALE', reason)`` for an object (by name or datablock)."""
    from . import baking

    obj = _lookup(bpy.data.objects, obj, "object")
    return baking.status(obj, bpy.context.evaluated_depsgraph_get())


_PROJECTIONS: dict = {}
_IMAGES: dict = {}


def _environment_source(environment):
    """``(key, image array, mapping_z, strength)`` of the World's environment or of a file (cached)."""
    from . import environment as env_module
    from .prt_addon import envmap

    if environment is None:
        found = env_module.world_environment(bpy.context.scene)
        if found is None:
            raise ValueError("the World has no Environment Texture with an image; pass environment=PATH")
        image, mapping_z, strength = found
        key = ("image", image.name, image.filepath, tuple(image.size))
        if key not in _IMAGES:
            _IMAGES[key] = env_module.image_to_array(image)
        return key, _IMAGES[key], mapping_z, strength
    path = os.path.abspath(bpy.path.abspath(str(environment)))
    key = ("file", path, os.path.getmtime(path) if os.path.exists(path) else None)
    if key not in _IMAGES:
        _IMAGES[key] = envmap.load(path)
    return key, _IMAGES[key], 0.0, 1.0


def _environment_coefficients(environment, lmax: int):
    """(coefficients, mapping_z) of the World's environment or of a file, cached by source."""
    from .prt_addon import sh

    key, image, mapping_z, strength = _environment_source(environment)
    if (key, lmax) not in _PROJECTIONS:
        _PROJECTIONS[key, lmax] = sh.project_equirect(image, lmax)
    return _PROJECTIONS[key, lmax] * strength, mapping_z


def relight(obj, *, environment=None, rotation=0.0) -> np.ndarray:
    """Per-vertex outgoing radiance of a baked object, ``(n_vertices, 3)`` float32.

    Linear RGB with albedo applied (``albedo / pi * T . L``), for the vertices of the evaluated
    mesh in their order, clamped at 0 (SH ringing can dip below).

    Parameters
    ----------
    obj : str or bpy.types.Object
    environment : str, optional
        None: the scene World's Environment Texture (its Mapping node's Z rotation and the
        Background strength are applied); a path: that EXR or HDR file.
    rotation : float
        Radians about world Z, in the same sense as the Mapping node (added to it).
    """
    from . import baking
    from .prt_addon import sh

    obj = _lookup(bpy.data.objects, obj, "object")
    values = baking.read_transfer(obj)
    lmax = obj.prt.baked_lmax
    coeffs, mapping_z = _environment_coefficients(environment, lmax)
    lighting = sh.rotation_matrix(sh.mapping_node_rotation(mapping_z + float(rotation)), lmax) @ coeffs
    if values.ndim == 3:
        irradiance = np.einsum("vkc,kc->vc", values.astype(np.float64), lighting)
    else:
        irradiance = values.astype(np.float64) @ lighting
    mesh = obj.prt.transfer_mesh if obj.prt.baked_storage == "COMPANION" else obj.data
    albedo = baking.vertex_albedo(obj, mesh)
    return np.maximum(albedo / np.pi * irradiance, 0.0).astype(np.float32)


def _lighting(obj, environment, rotation):
    """Rotated lighting coefficients ``(n, 3)`` for a baked object's lmax."""
    from .prt_addon import sh

    lmax = obj.prt.baked_lmax
    coeffs, mapping_z = _environment_coefficients(environment, lmax)
    return sh.rotation_matrix(sh.mapping_node_rotation(mapping_z + float(rotation)), lmax) @ coeffs


def _prt_mesh(obj):
    """GPU resources of a baked object (built from its stored transfer)."""
    from . import baking
    from .gpu_shaders import prt_draw

    values = baking.read_transfer(obj)
    mesh = obj.prt.transfer_mesh if obj.prt.baked_storage == "COMPANION" else obj.data
    mesh.calc_loop_triangles()
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    albedo = baking.vertex_albedo(obj, mesh)
    model = np.array(obj.matrix_world, dtype=np.float32)
    return prt_draw.build(
        obj.name, co.reshape(-1, 3), tris.reshape(-1, 3), albedo, values, obj.prt.baked_lmax, model
    )


def gpu_relight(obj, *, environment=None, rotation=0.0) -> np.ndarray:
    """:func:`relight` computed by the PRT shader on the GPU and read back, ``(n_vertices, 3)``.

    The same per-vertex radiance the viewport draws (one pixel per vertex, no rasterization);
    tests compare it with :func:`relight`.
    """
    from .gpu_shaders import prt_draw

    obj = _lookup(bpy.data.objects, obj, "object")
    gpu_context.ensure_gpu_context()
    mesh = _prt_mesh(obj)
    return prt_draw.read_back_vertices(mesh, _lighting(obj, environment, rotation))


def render(
    objects=None,
    *,
    camera=None,
    width: int = 512,
    height: int = 512,
    rotation: float = 0.0,
    environment=None,
    exposure: float | None = None,
    background: str | None = None,
    path: str | None = None,
) -> np.ndarray:
    """Render baked objects through the PRT shader offscreen, as the viewport draws them.

    Parameters
    ----------
    objects : iterable of str or bpy.types.Object, optional
        Default: every visible baked object.
    camera : str or bpy.types.Object, optional
        Default: the scene camera.
    width, height : int
    rotation : float
        Radians about world Z, in the Mapping node's sense (added to the World's Mapping node).
    environment : str, optional
        None: the World's Environment Texture; a path: that file.
    exposure : float, optional
        Stops; default ``Scene.prt.exposure``.
    background : {'NONE', 'MAP', 'SH'}, optional
        The environment behind the objects (default ``Scene.prt.display_background``): the map,
        or its SH reconstruction at the highest baked lmax (shows the band limit and ringing).
    path : str, optional
        Also write an 8-bit sRGB PNG.

    Returns
    -------
    (height, width, 4) ndarray of float32
        Linear RGB radiance times ``2 ** exposure`` and coverage alpha (1 where a background is
        drawn), row 0 at the top.
    """
    from .gpu_shaders import background as gpu_background
    from .gpu_shaders import prt_draw

    scene = bpy.context.scene
    camera = _camera(scene, camera)
    if objects is None:
        chosen = [o for o in scene.objects if o.type == "MESH" and o.prt.is_baked and o.visible_get()]
    else:
        chosen = [_lookup(bpy.data.objects, o, "object") for o in objects]
        for obj in chosen:
            if not obj.prt.is_baked:
                raise ValueError(f"object {obj.name!r} has no PRT bake")
    width, height = int(width), int(height)
    if not (1 <= width <= 16384 and 1 <= height <= 16384):
        raise ValueError(f"render size must be between 1 and 16384 pixels, got {width}x{height}")
    exposure = scene.prt.exposure if exposure is None else float(exposure)
    background = scene.prt.display_background if background is None else background
    if background not in gpu_background.MODES:
        raise ValueError(f"background must be one of {', '.join(gpu_background.MODES)}, got {background!r}")
    gpu_context.ensure_gpu_context()
    import gpu

    depsgraph = bpy.context.evaluated_depsgraph_get()
    view_projection = gpu_render.camera_view_projection(depsgraph, camera, width, height)
    meshes = [(_prt_mesh(obj), _lighting(obj, environment, rotation)) for obj in chosen]
    offscreen = gpu.types.GPUOffScreen(width, height, format="RGBA32F")
    pixels = np.empty((height, width, 4), dtype=np.float32)
    saved = (gpu.state.depth_test_get(), gpu.state.depth_mask_get(), gpu.state.blend_get())
    try:
        with offscreen.bind():
            framebuffer = gpu.state.active_framebuffer_get()
            framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.depth_test_set("LESS_EQUAL")
            gpu.state.depth_mask_set(True)
            gpu.state.blend_set("NONE")
            for mesh, lighting in meshes:
                prt_draw.draw(mesh, prt_draw.lighting_block(view_projection, lighting, exposure=exposure))
            if background != "NONE":
                _draw_background(background, environment, rotation, exposure, view_projection, chosen)
            framebuffer.read_color(
                0, 0, width, height, 4, 0, "FLOAT", data=gpu.types.Buffer("FLOAT", (height, width, 4), pixels)
            )
    finally:
        gpu.state.depth_test_set(saved[0])
        gpu.state.depth_mask_set(saved[1])
        gpu.state.blend_set(saved[2])
        offscreen.free()
    pixels = pixels[::-1].copy()
    if path:
        path = bpy.path.abspath(path)
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        gpu_render.write_view_transformed(pixels, path, scene)
    return pixels


def _draw_background(mode, environment, rotation, exposure, view_projection, objects, display_lut=None):
    """The environment behind the drawn objects (see :func:`render`)."""
    from .gpu_shaders import background as gpu_background

    key, image, mapping_z, strength = _environment_source(environment)
    coeffs = None
    if mode == "SH":
        lmax = max([o.prt.baked_lmax for o in objects] or [4])
        coeffs, _ = _environment_coefficients(environment, lmax)
        coeffs = coeffs / strength if strength else coeffs
    texture = gpu_background.environment_texture(key, image, mode=mode, coeffs=coeffs)
    gpu_background.draw(
        texture,
        np.linalg.inv(np.asarray(view_projection, dtype=np.float64)),
        rotation=mapping_z + float(rotation),
        exposure=exposure + (np.log2(strength) if strength > 0 else 0.0),
        display_lut=display_lut,
    )
