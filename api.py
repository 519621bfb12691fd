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

import dataclasses
import os

import bpy
import numpy as np

from . import properties
from .bridge import drawing, materials, storage, world
from .bridge import scene as bridge_scene
from .bridge import sidecar as sidecar_files
from .bridge.job import BakeJob, object_names
from .gpu_shaders import context as gpu_context
from .gpu_shaders import frame as gpu_frame
from .gpu_shaders import offscreen, prt_draw, shaders
from .gpu_shaders import render as gpu_render
from .prt_addon import frames, methods, raytrace
from .prt_addon.progress import Cancelled
from .prt_addon.request import Request

__all__ = [
    "Cancelled",
    "Request",
    "info",
    "can_bake",
    "render_preview",
    "bake_request",
    "bake",
    "start_bake",
    "finish_bake",
    "merge_sidecars",
    "bake_status",
    "read_bake",
    "delete_bake",
    "relight",
    "gpu_relight",
    "render",
    "render_frame",
    "load_hdri",
    "export_colors",
]


def info(backend: str = "AUTO") -> dict:
    """What this installation can do.

    Parameters
    ----------
    backend : {'AUTO', 'EMBREE', 'BVH'}
        The ray backend a bake asks for (a scene's Ray Backend setting).

    Returns
    -------
    dict
        ``ray_backend``: 'EMBREE' or 'BVH' (what such a bake uses);
        ``ray_backend_description``: one line naming it and, for the BVH, why Embree is not used;
        ``embree_version``: str or ``""``; ``gpu_backend``: e.g. 'OPENGL: llvmpipe ...' (creates
        a GPU context in background mode).
    """
    status = raytrace.embree_status()
    gpu_context.ensure_gpu_context()
    return {
        "ray_backend": raytrace.resolve_backend(backend),
        "ray_backend_description": raytrace.describe_backend(backend),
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
    evaluated meshes) and works in background Blender. Colours are the materials' albedo (the
    Principled Base Color, as a bake reads it).

    Parameters
    ----------
    objects : iterable of str or bpy.types.Object, optional
        Objects to draw; default: every visible mesh with ``Object.prt.use_prt``.
    camera : str or bpy.types.Object, optional
        Default: the scene camera.
    width, height : int
        Image size in pixels.
    exposure : float, optional
        Extra stops (default 0).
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
    width, height = offscreen.check_size(width, height)
    gpu_context.ensure_gpu_context()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    view_projection = gpu_render.camera_view_projection(depsgraph, camera, width, height)
    params = gpu_render.clay_params(view_projection, exposure=0.0 if exposure is None else exposure)
    draws = gpu_render.mesh_draws(bridge_scene.preview_meshes(depsgraph, names))
    pixels = gpu_render.render_offscreen(width, height, draws, params)
    if path:
        gpu_render.write_png(pixels, _output_path(path))
    return pixels


def _output_path(path: str) -> str:
    path = os.path.abspath(bpy.path.abspath(path))
    os.makedirs(os.path.dirname(path), exist_ok=True)
    return path


def can_bake(scene=None) -> str | None:
    """Why the scene cannot be baked now, in words for the status bar, or None when it can."""
    scene = _lookup(bpy.data.scenes, scene, "scene") or bpy.context.scene
    found = world.find(scene)
    if found is None or found.image is None:
        return "The World has no HDRI: load one with Load HDRI (PRT > Environment)"
    return None


def bake_request(objects, **settings) -> Request:
    """The bake of ``objects`` with ``settings`` as one checked request
    (:class:`prt_addon.request.Request`): what :func:`bake` and :func:`start_bake` run, and what
    the Bake button and farm tasks make. Settings left out take the defaults and the add-on's
    preferences (Threads, Bounce Memory).

    Raises
    ------
    ValueError
        Naming the object or the setting that is wrong; nothing is read or changed.
    """
    known = {f.name for f in dataclasses.fields(Request)} - {
        "names",
        "environment",
        "environment_name",
        "gpu_limits",
    }
    unknown = sorted(set(settings) - known)
    if unknown:
        raise ValueError(f"unknown bake setting {unknown[0]!r}; the settings are {', '.join(sorted(known))}")
    if settings.get("bounces") == 0:
        settings["bounces"] = None  # the UI's and the API's 0: automatic
    prefs = properties.preferences()
    if settings.get("threads") is None and prefs is not None:
        settings["threads"] = prefs.threads or None  # 0 in the preferences: every core
    if settings.get("memory") is None:
        settings["memory"] = properties.bounce_memory(prefs) or None  # 0: automatic
    names = object_names(objects)
    # each object's own Detail Budget and Smallest Edge, where the settings do not name them
    given = dict(settings.get("limits") or {})
    settings["limits"] = {
        name: given.get(name, properties.object_limits(bpy.data.objects[name])) for name in names
    }
    unknown = sorted(set(given) - set(names))
    if unknown:
        raise ValueError(
            f"limits name {unknown[0]!r}, which is not baked; the objects are {', '.join(names)}"
        )
    # refused before the bake, not at the first draw: what the viewport's shaders can read
    return Request(names, gpu_limits=shaders.gpu_limits(), **settings)


def bake(objects, *, sidecar=None, **settings) -> dict:
    """Bake transfer into the objects' mesh attributes (synchronously).

    Parameters
    ----------
    objects : iterable of str or bpy.types.Object
        Mesh objects to bake. Every visible, render-enabled mesh in the view layer occludes.
    method : str
        'AUTO' (the default, as in the UI) or a transfer method (``prt_addon.methods.names()``
        lists them: 'UNSHADOWED', 'SHADOWED', 'INTERREFLECTED', 'ALL_FREQUENCY',
        'ALL_FREQUENCY_INTERREFLECTED', 'GLOSSY'). 'AUTO' measures per object with a short pilot
        what it needs (shadows, bounces, sharp light, specular reflection: the reasons say how
        much each changes its lighting against ``target``) and bakes it with the cheapest method
        that models that; lmax (if None) and samples (if None) share ``target`` in quadrature
        between truncation and noise (``prt_addon/auto.py``).
    lmax : int, optional
        Highest SH band; None chooses it (Auto's pilot, or the World's environment at
        ``target``; at least 2, at most 10; 4 without an Environment Texture).
    samples : int, optional
        Rays per vertex; None chooses them per object: what the noise budget needs, a multiple
        of 32 from 64 to 4096.
    bounces : int
        Interreflection bounces; 0 (the default) adds bounces while each adds more than half of
        ``target`` of the light (1% at the default 2%). More than 0 needs a method that
        interreflects, or 'AUTO'.
    target : float
        Relative error target of the automatic choices (0.02 = 2%).
    refine : {'AUTO', True, False}
        For interreflection, split occluders whose triangles near an interreflected object are
        over 8 times the object's, until they are at most 4 times (bounced light is interpolated
        from the vertices a ray hits; ``prt_addon/refine.py``). The split is for the bake only:
        no mesh changes. 'AUTO' splits when a small pilot says it changes the lighting by a
        quarter of ``target`` or more; False names them in a warning instead.
    shadows : {'AUTO', 'SMOOTH', 'SHARP'}
        Under Auto: sharp shadows where the lighting has a concentrated peak (a sun, a lamp) and
        smooth ones where it is soft ('AUTO'), or always smooth, or always sharp.
    backend : {'AUTO', 'EMBREE', 'BVH'}
    threads : int, optional
        Worker threads for Embree (default: the add-on's Threads preference, whose 0 is every
        core; the BVH runs on one).
    options : dict, optional
        Methods' own options, each method taking the keys it knows: for the all-frequency
        methods ``relight`` ('SPLIT', the default, or 'HAAR'), ``cube_size`` (32 or 64),
        ``rays_per_texel`` (1 or 4), ``jitter`` (0 to 1), ``lights`` (at most 32),
        ``haar_terms``; for glossy ``glossy_lmax`` and ``cpca_target``.
    adaptive : {'AUTO', True, False}
        Adaptive detail: add vertices where an object's light changes across its faces (a sun's
        shadow on a 4-vertex ground), until interpolating between them is within half of
        ``target`` for every rotation of the HDRI, or the object's Detail Budget or Smallest
        Edge is reached (``prt_addon/adaptive.py``). The transfer is stored on a companion mesh
        (the object's own is untouched). 'AUTO' (the default) refines the objects a short pilot
        finds need it; True refines every baked object; False bakes at the vertices only.
    limits : dict, optional
        ``name -> (budget, smallest_edge)``: vertices an object may gain (None: a share of the
        bake's pool, a third of the baked objects' vertices, at least 4096, given
        where interpolation misses most; 0: none) and the shortest edge (scene units; 0: 1/512 of
        its size). Default: each object's Adaptive Detail, Detail Budget and Smallest Edge
        (Object Properties > PRT).
    memory : int, optional
        Bytes an interreflected bake may hold beyond the transfer it stores (default: the Bounce
        Memory preference; 0: within about twice the stored transfer). More is faster above about
        100k vertices: every ray's hit is kept, not traced again for each bounce.
    sidecar : str, optional
        A farm task: write the objects' transfer and records to this file (``.npz``; ``//`` is
        the .blend's folder) instead of their meshes, which stay as they were; every
        render-enabled mesh still occludes. :func:`merge_sidecars` stores the files later.

    Returns
    -------
    dict
        ``time_s`` (pilots included), ``pilot_s``, ``rays``, ``rays_per_second``, ``method``,
        ``lmax``, ``lmax_reason``, ``samples`` ('AUTO' when chosen), ``target``, ``backend``,
        ``threads`` (the worker threads used), ``warnings``, ``notes`` (what the bake did, e.g. a
        refined bounce source) and ``objects`` (per object: method, lmax, samples, bounces,
        bounce_energy, vertices, storage, rays, bytes, ``lmax_reason``, ``reasons`` (method,
        samples, bounces and what Auto measured: one line each) and ``measures``
        (shadow_effect, bounce_share, noise...)); with ``sidecar``, ``sidecar`` (the file's
        absolute path) and each object's storage is 'SIDECAR'.

    Raises
    ------
    ValueError
        For bad settings or objects (names the object); nothing is changed.
    RuntimeError
        When the bake fails (chained to the cause); nothing is changed.
    Cancelled
        When the bake was cancelled; nothing is changed.
    """
    if sidecar is not None:
        sidecar_files.check_folder(sidecar)  # before the long part, not after it
    request = bake_request(objects, **settings)
    job = BakeJob(bpy.context, request, print_progress=bpy.app.background)
    if bpy.app.background:
        _print_start(job.request)
    job.run()
    report = job.finish(bpy.context) if sidecar is None else sidecar_files.finish(job, bpy.context, sidecar)
    if bpy.app.background:
        _print_report(report, job.outcome.plan.choices is not None)
    return report


def start_bake(objects, **settings) -> BakeJob:
    """Start a bake (the settings of :func:`bake`) in a worker thread and return it at once, for
    a UI that stays responsive: ``job.progress`` (``overall``, ``status_line()``),
    ``job.cancel()`` (Esc), ``job.done``; then :func:`finish_bake` on the main thread. The
    scene is read now; a change made meanwhile leaves the stored result stale."""
    job = BakeJob(bpy.context, bake_request(objects, **settings), print_progress=bpy.app.background)
    job.start()
    return job


def finish_bake(job: BakeJob) -> dict:
    """Store a bake :func:`start_bake` ran (main thread, once ``job.done``) and return its report
    (as :func:`bake`'s). Raises ``Cancelled`` when it was cancelled and ``RuntimeError`` when it
    failed, with nothing changed."""
    job.wait()
    return job.finish(bpy.context)


def _print_start(request) -> None:
    samples_text = "automatic samples" if request.samples is None else f"{request.samples} samples"
    lmax_text = request.lmax if request.lmax is not None else "automatic"
    print(
        f"Baking {len(request.names)} object(s), {request.method.lower()}, lmax {lmax_text}, {samples_text}",
        flush=True,
    )


def merge_sidecars(paths, *, save: bool = False) -> dict:
    """Store farm tasks' sidecar files (``api.bake(..., sidecar=...)``) into the open file.

    Every file is read and checked before anything is written: an object missing here, with
    other vertices, baked by two of the files, or whose geometry fingerprint no longer matches
    the one it was baked with raises ``ValueError`` naming the object and the file, and nothing
    changes. ``save`` saves the .blend afterwards (it must have been saved before).

    Returns
    -------
    dict
        ``objects`` (name: storage), ``files`` (absolute paths) and ``warnings`` (e.g. the
        occluders differ from a task's: its objects are stored but stale).
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    if save and not bpy.data.filepath:
        raise ValueError("the file has never been saved; save it once before merging with save=True")
    result = sidecar_files.merge([os.fspath(p) for p in paths], bpy.context)
    if save:
        bpy.ops.wm.save_mainfile()
    if bpy.app.background:
        for warning in result["warnings"]:
            print(f"Warning: {warning}", flush=True)
        print(f"Merged {len(result['objects'])} object(s) from {len(result['files'])} file(s)", flush=True)
    return result


def _print_report(report: dict, automatic: bool) -> None:
    if "sidecar" in report:
        print(f"Wrote {len(report['objects'])} object(s) to {report['sidecar']}", flush=True)
    for note in report["notes"]:
        print(note, flush=True)
    if automatic:
        print(report["lmax_reason"], flush=True)
        for name, entry in report["objects"].items():
            print(f"{name}: {entry['method'].lower()}, {entry['samples']} samples", flush=True)
            for key, text in entry["reasons"].items():
                print(f"  {key}: {text}", flush=True)


def bake_status(obj) -> tuple[str, str]:
    """``('NOT_BAKED' | 'BAKED' | 'STALE', reason)`` for an object (by name or datablock)."""
    obj = _lookup(bpy.data.objects, obj, "object")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    split = storage.split_names([obj])
    return storage.status(obj, bridge_scene.gather(depsgraph, include={obj.name}, split=split))


def read_bake(obj) -> dict:
    """An object's stored bake as arrays, for pipelines and analysis.

    Returns
    -------
    dict
        ``method``, ``lmax``, ``samples``, ``bounces``, ``backend``, ``storage``; ``values``
        (the method's transfer: for the diffuse SH methods ``(V, n)`` or ``(V, n, 3)`` float32
        in ``l(l+1)+m`` order; for GLOSSY a ``GlossyValues`` with the diffuse vectors, the
        CPCA model and the material rows), ``albedo`` ``(V, 3)`` (the per-vertex albedo
        relighting multiplies with), ``options`` (the method's options as baked, with what it
        resolved, e.g. GLOSSY's ``glossy_lmax``, ``clusters``, ``vectors``, ``cpca_error``,
        ``matrices_mb`` and ``compressed_mb``), ``reasons`` (topic -> lines),
        ``lmax_reason`` (lines), ``positions`` ``(V, 3)`` (object space: where each row is, the
        vertices of the mesh holding the bake, e.g. a refined object's: its own first) and
        ``detail`` (what adaptive detail added: ``original`` vertices, ``added``, ``rounds``,
        ``stopped``, ``error``, ``worst``, ``budget``, ``min_edge``; empty when none).

    Raises
    ------
    ValueError
        Naming the object when it has no bake, or its attributes are missing.
    """
    obj = _lookup(bpy.data.objects, obj, "object")
    record, values = storage.read_transfer(obj)
    positions = drawing.current_geometry(obj, storage.holder(obj, record))[0]
    return {
        "method": record.method,
        "lmax": record.lmax,
        "samples": record.samples,
        "bounces": record.bounces,
        "backend": record.backend,
        "storage": record.storage,
        "values": values,
        "albedo": materials.vertex_albedo(obj, storage.holder(obj, record)),
        "options": dict(record.options),
        "reasons": {topic: record.reason_text(topic) for topic in record.reasons},
        "lmax_reason": record.reason_text(),
        "positions": positions,
        "detail": dict(record.detail),
    }


def delete_bake(obj) -> bool:
    """Remove an object's bake (attributes, companion mesh, record); False when it had none.

    Raises ``ValueError`` naming the object when it is in Edit Mode (nothing is changed)."""
    obj = _lookup(bpy.data.objects, obj, "object")
    if obj.mode == "EDIT":
        raise ValueError(f"object {obj.name!r} is in Edit Mode; leave it (Tab) to delete its bake")
    return storage.remove(obj)


def load_hdri(path: str, *, scene=None) -> dict:
    """Light a scene (default the current one) with an EXR or HDR file through its World's nodes.

    Creates or reuses the World, its Background, an Environment Texture, a Mapping and a Texture
    Coordinate node, so the rotation reaches Cycles and EEVEE too (``bridge/hdri.py``).

    Returns
    -------
    dict
        ``image`` (name), ``created`` (what was added), ``notes`` (what was replaced or kept).

    Raises
    ------
    ValueError
        Naming the file when it is not an EXR or HDR file, is missing or unreadable; nothing is
        changed then.
    """
    from .bridge import hdri

    scene = _lookup(bpy.data.scenes, scene, "scene") or bpy.context.scene
    return hdri.load_hdri(scene, path)


#: Colour attribute types :func:`export_colors` writes.
EXPORT_KINDS = {"BYTE": "BYTE_COLOR", "FLOAT": "FLOAT_COLOR"}


def export_colors(obj, *, name: str = "PRT Radiance", kind: str = "BYTE", rotation=0.0, view=None) -> str:
    """Write an object's relit radiance into a colour attribute of its mesh: the point domain, or
    the corner domain where corners of a vertex differ (a flat-shaded or sharp-edged mesh, whose
    bake is at its split sites; for diffuse bakes also material borders and textures, each corner
    with its own colour).

    The radiance is :func:`relight`'s at the World's current rotation plus ``rotation`` (toward
    ``view`` for glossy objects); the attribute becomes the active and render colour, so
    Blender's glTF and FBX exporters and game engines receive the baked lighting.

    Parameters
    ----------
    name : str
        The attribute (replaced when it exists).
    kind : {'BYTE', 'FLOAT'}
        'BYTE': 8-bit sRGB-encoded (radiance above 1 clips); 'FLOAT': linear float, unclipped.

    Returns
    -------
    str
        The attribute's name.

    Raises
    ------
    ValueError
        Naming the object when it has no bake, is in Edit Mode, or its bake lives on a companion
        mesh (modifiers change its vertices: apply them to export); nothing is changed then.
    """
    obj = _lookup(bpy.data.objects, obj, "object")
    if kind not in EXPORT_KINDS:
        raise ValueError(f"kind must be one of {', '.join(EXPORT_KINDS)}, got {kind!r}")
    if not name or name.startswith("prt_"):
        raise ValueError(
            f"{name!r} cannot name a colour attribute (empty, or the prt_ prefix of the bake's own)"
        )
    if obj.mode == "EDIT":
        raise ValueError(f"object {obj.name!r} is in Edit Mode; leave it (Tab) to export its colours")
    record = storage.read_record(obj)
    if record is None:
        raise ValueError(f"object {obj.name!r} has no PRT bake")
    mesh = obj.data
    holder = storage.holder(obj, record)
    refined = storage.refined_geometry(holder) is not None
    own_vertices = not len(obj.modifiers) and mesh.users == 1  # the evaluated mesh is the object's
    split = (  # a flat-shaded or sharp-edged mesh baked at its split sites: its corners are ours
        record.storage == "COMPANION"
        and holder is not None
        and own_vertices
        and (refined or len(holder.loops) == len(mesh.loops))
    )
    if record.storage != "MESH" and not split:
        if mesh.users > 1:
            raise ValueError(
                f"object {obj.name!r} shares its mesh with other objects (linked duplicates), which each"
                " have their own lighting; make it single user (Object > Relations) and bake again to export"
            )
        raise ValueError(
            f"object {obj.name!r}: its modifiers change its vertices, so its bake is on its evaluated mesh;"
            " apply the modifiers and bake again to export colours"
        )
    radiance = relight(obj, rotation=rotation, view=view)
    glow = drawing.relight_inputs(obj)[2].get("emission")  # per vertex: what is not reflected
    emitting = glow is not None
    radiance = radiance - glow if emitting else radiance
    domain = "POINT"
    if refined:
        # the refined vertices' first rows are the mesh's own sites: its corners read those
        original = int(record.detail.get("original", len(mesh.vertices)))
        site = np.empty(len(mesh.loops), dtype=np.int64)
        mesh.loops.foreach_get("vertex_index", site)
        if record.split:
            sites = bridge_scene.split_sites(mesh, bridge_scene.vertex_normals(mesh))
            site = site if sites is None else sites[2]
        split = record.split
        corners = materials.corner_albedo(obj, mesh)
        mean = materials.vertex_albedo(obj, holder)[:original][site]
        radiance = radiance[:original]
        glow = glow[:original] if emitting else None
        corner_glow = materials.corner_emission(obj, mesh) if emitting else None
    else:
        site = np.empty(len(holder.loops), dtype=np.int64)
        holder.loops.foreach_get("vertex_index", site)
        corners = materials.corner_albedo(obj, holder)
        mean = materials.vertex_albedo(obj, holder, corners)[site]
        corner_glow = materials.corner_emission(obj, holder) if emitting else None
    own = np.all(corners.astype(np.float32) == mean.astype(np.float32))
    if emitting:  # the emission at each corner, where it differs from its vertex's
        own &= np.all(corner_glow.astype(np.float32) == glow[site].astype(np.float32))
    if not methods.get(record.method).view_dependent and not own:
        # a diffuse relight is linear in the albedo: each corner its own colour (material
        # borders and UV seams stay sharp, as in the viewport), and its own emission
        ratio = np.where(mean > 0.0, corners / np.where(mean > 0.0, mean, 1.0), 0.0)
        radiance, domain = radiance[site] * ratio, "CORNER"
        if emitting:
            radiance = radiance + corner_glow
    elif split or (emitting and not own):  # each corner the colour of its site
        radiance, domain = radiance[site] + (corner_glow if emitting else 0.0), "CORNER"
    elif emitting:
        radiance = radiance + glow
    rgba = np.ones((len(radiance), 4), dtype=np.float32)
    rgba[:, :3] = radiance
    if name in mesh.attributes:
        mesh.attributes.remove(mesh.attributes[name])
    attribute = mesh.color_attributes.new(name, EXPORT_KINDS[kind], domain)
    attribute.data.foreach_set("color", rgba.ravel())  # scene-linear in; bytes are stored as sRGB
    mesh.color_attributes.active_color = attribute
    mesh.color_attributes.render_color_index = mesh.color_attributes.active_color_index
    mesh.update()
    return attribute.name


#: Sizes Lighting to Image makes (texels a side).
IMAGE_SIZES = (256, 512, 1024, 2048, 4096)


def export_image(
    obj,
    *,
    name: str | None = None,
    size: int = 1024,
    uv_map: str | None = None,
    rotation=0.0,
    view=None,
    path: str | None = None,
) -> dict:
    """Bake an object's relit radiance into an image in a UV map (a lightmap for game engines).

    The radiance is :func:`relight`'s at the World's current rotation plus ``rotation`` (toward
    ``view`` for glossy objects), per texel: the per-vertex light of the mesh that holds the bake
    (a refined object's detail included) interpolated at the texel's point of the surface, times
    the albedo there (a texture finer than the mesh stays sharp), plus its emission. The lights
    the viewport draws per pixel (a sun's shadow, ``shadow_maps``) are traced at each texel
    instead, against every visible render-enabled mesh, over their discs (soft edges). Each chart
    is padded (:func:`bridge.lightmap.padding_for`) so mipmaps and bilinear filtering do not
    bleed.

    Parameters
    ----------
    name : str, optional
        The image datablock (replaced when it exists); default ``'PRT Lighting <object>'``.
    size : {256, 512, 1024, 2048, 4096}
    uv_map : str, optional
        The UV map to bake into; default the object's second UV map, else one made by Lightmap
        Pack (named 'PRT Lightmap', added to the object's mesh; its active UV map is kept).
    path : str, optional
        Also write the image there (``.exr``: linear float; ``.png``: 8-bit sRGB).

    Returns
    -------
    dict
        ``image`` (its name), ``uv_map``, ``made_uv_map`` (bool), ``size``, ``padding``
        (texels), ``coverage`` (the share of texels the charts cover), ``path``.

    Raises
    ------
    ValueError
        Naming the object when it has no bake, is in Edit Mode or lacks the UV map; or for a bad
        size. Nothing is changed then.
    """
    from .bridge import lightmap

    obj = _lookup(bpy.data.objects, obj, "object")
    if int(size) not in IMAGE_SIZES:
        raise ValueError(f"size must be one of {', '.join(map(str, IMAGE_SIZES))}, got {size!r}")
    if obj.mode == "EDIT":
        raise ValueError(f"object {obj.name!r} is in Edit Mode; leave it (Tab) to export its lighting")
    record = storage.read_record(obj)
    if record is None:
        raise ValueError(f"object {obj.name!r} has no PRT bake")
    if path is not None and os.path.splitext(path)[1].lower() not in (".exr", ".png"):
        raise ValueError(f"{path!r}: Lighting to Image writes .exr or .png files")
    size = int(size)
    # may refuse: nothing made yet; a per-pixel sun is traced per texel instead
    base, per_albedo, sun = _light_parts(obj, rotation=rotation, view=view)
    uv_name, made = lightmap.lightmap_uv(obj, uv_map)
    name = name or f"PRT Lighting {obj.name}"
    image = None
    try:
        holder = storage.holder(obj, record)
        padding = lightmap.padding_for(size)
        pixels, coverage = lightmap.bake_image(
            obj,
            holder,
            uv_name,
            size,
            padding,
            base,
            per_albedo,
            bpy.context.evaluated_depsgraph_get(),
            sun=sun,
        )
        image = bpy.data.images.new(name + " (exporting)", size, size, alpha=True, float_buffer=True)
        image.pixels.foreach_set(pixels.ravel())  # row 0 at v = 0: Blender's order
        if path is not None:
            absolute = os.path.abspath(bpy.path.abspath(path))
            os.makedirs(os.path.dirname(absolute), exist_ok=True)
            image.filepath_raw = absolute
            image.file_format = "OPEN_EXR" if absolute.lower().endswith(".exr") else "PNG"
            image.save()
    except BaseException:  # a failed export leaves the object as it was: no image, no UV map made
        if image is not None:
            bpy.data.images.remove(image)
        if made and uv_name in obj.data.uv_layers:
            obj.data.uv_layers.remove(obj.data.uv_layers[uv_name])
        raise
    old = bpy.data.images.get(name)
    if old is not None:
        bpy.data.images.remove(old)
    image.name = name
    return {
        "image": image.name,
        "uv_map": uv_name,
        "made_uv_map": made,
        "size": size,
        "padding": padding,
        "coverage": coverage,
        "path": None if path is None else os.path.abspath(bpy.path.abspath(path)),
    }


def _relight_setup(obj, environment, rotation, view):
    """What relighting ``obj`` takes: its transfer and surface (cached while the bake is
    unchanged), method, lighting, the rotation in the frame it was baked in, and the eye point
    there (None for a diffuse method)."""
    record, values, surface = drawing.relight_inputs(obj)
    method = methods.get(record.method)
    point = _eye_point(obj, method, view)
    frame = drawing.object_frame(obj, record)  # relit where it was baked: light and eye turned there
    if point is not None:
        point = np.asarray(frame.eye((*point, 1.0))[:3])
    src = world.source(bpy.context.scene, environment)
    lighting = src.lighting(method, record.lmax, record.options)
    turn = frames.effective_rotation(
        src.mapping_z + float(rotation), frame.relative, z_only=method.rotation == "Z"
    )
    return values, surface, method, lighting, turn, point


def _light_parts(obj, *, rotation=0.0, view=None) -> tuple:
    """Per vertex of the mesh holding the bake, ``(base, per_albedo, pixel_lights)``: the relit
    radiance is ``base + per_albedo * albedo`` (``(V, 3)``; a diffuse method's base is 0;
    glossy's its specular part), the emitters' light included, the object's own emission not,
    and the lights the draw adds per pixel left out: ``pixel_lights`` as
    ``GPULighting.pixel_lights`` in world space (None: none, or the object moved since its
    bake, which keeps them in the parts)."""
    values, surface, method, lighting, turn, point = _relight_setup(obj, None, rotation, view)
    lights = None
    if drawing.object_frame(obj).relative is None:
        record = storage.read_record(obj)
        lighting, lights = method.split_pixel_lights(lighting, turn, record.options)
    ones, zeros = np.ones_like(surface["albedo"]), np.zeros_like(surface["albedo"])
    lit = method.relight(values, lighting, rotation=turn, view=point, surface={**surface, "albedo": ones})
    base = method.relight(values, lighting, rotation=turn, view=point, surface={**surface, "albedo": zeros})
    per_albedo = np.asarray(lit, dtype=np.float64) - base
    if surface.get("emitted") is not None:
        per_albedo = per_albedo + surface["emitted"] / np.pi
    return np.asarray(base, dtype=np.float64), per_albedo, lights


def _view_point(view):
    """A world-space eye point from a camera (name or datablock) or a point; None stays None."""
    if view is None:
        return None
    if isinstance(view, (str, bpy.types.Object)):
        camera = _lookup(bpy.data.objects, view, "object")
        if camera.type != "CAMERA":
            raise ValueError(f"object {camera.name!r} is a {camera.type.lower()}, not a camera")
        return np.array(camera.matrix_world.translation, dtype=np.float64)
    point = np.asarray(view, dtype=np.float64)
    if point.shape != (3,) or not np.isfinite(point).all():
        raise ValueError(f"view must be a camera or a finite world-space point (x, y, z), got {view!r}")
    return point


def relight(obj, *, environment=None, rotation=0.0, view=None) -> np.ndarray:
    """Per-vertex outgoing radiance of a baked object, ``(n_vertices, 3)`` float32.

    Linear RGB with albedo applied, for the vertices of the evaluated mesh in their order (where
    the bake split them at corner normals or added detail: the rows of the mesh holding it, the
    object's own first; :func:`read_bake` gives their ``positions``), clamped at 0 (SH ringing can dip below); computed on the CPU by the object's transfer method
    (for diffuse methods ``albedo / pi * T . L``).

    Parameters
    ----------
    obj : str or bpy.types.Object
    environment : str, optional
        None: the scene World's Environment Texture (its Mapping node's Z rotation and the
        Background strength are applied); a path: that EXR or HDR file.
    rotation : float
        Radians about world Z, in the same sense as the Mapping node (added to it).
    view : str, bpy.types.Object or (3,) array_like, optional
        A camera or a world-space point the radiance goes toward. Methods whose radiance does
        not depend on the view (all diffuse ones) ignore it; for the others None means the scene
        camera (a ``ValueError`` naming the object when the scene has none).
    """
    obj = _lookup(bpy.data.objects, obj, "object")
    values, surface, method, lighting, turn, point = _relight_setup(obj, environment, rotation, view)
    radiance = method.relight(values, lighting, rotation=turn, view=point, surface=surface)
    return (radiance + drawing.added_light(surface)).astype(np.float32)


def _eye_point(obj, method, view):
    """The world-space eye point a view-dependent method relights toward (None otherwise)."""
    if not method.view_dependent:
        return None
    if view is None:
        camera = bpy.context.scene.camera
        if camera is None:
            raise ValueError(
                f"object {obj.name!r} is baked with a view-dependent method ({method.label}); pass view= or"
                " give the scene a camera"
            )
        view = camera
    return _view_point(view)


def gpu_relight(obj, *, environment=None, rotation=0.0, view=None) -> np.ndarray:
    """:func:`relight` computed by the PRT shader on the GPU and read back, ``(n_vertices, 3)``.

    The same per-vertex radiance the viewport draws (one pixel per vertex, no rasterization);
    tests compare it with :func:`relight`.
    """
    obj = _lookup(bpy.data.objects, obj, "object")
    gpu_context.ensure_gpu_context()
    mesh = prt_draw.build(drawing.draw_data(obj))
    point = _eye_point(obj, methods.get(mesh.method), view)
    frame = drawing.object_frame(obj)
    eye = (0.0, 0.0, 1.0, 0.0) if point is None else frame.eye((*point, 1.0))
    rows = gpu_frame.lighting(bpy.context.scene, mesh, frame, rotation=rotation, environment=environment)
    return prt_draw.read_back_vertices(mesh, rows, eye=eye)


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
    samples: int | None = None,
) -> np.ndarray:
    """Render baked objects through their PRT shaders offscreen, as the viewport draws them.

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
        Extra stops on the linear radiance (default 0; the scene's Color Management exposure
        applies when the image is written or shown, as for any render).
    background : {'NONE', 'MAP', 'SH'}, optional
        The environment behind the objects (default ``Scene.prt.display_background``, or
        'NONE' where Render Properties > Film > Transparent is on, as F12 draws it): the map,
        or its SH reconstruction at the highest baked lmax (shows the band limit and ringing).
    path : str, optional
        Also write an 8-bit PNG through the scene's colour management.
    samples : int, optional
        Anti-aliasing: each pixel the mean of ``samples`` x ``samples`` draws over it (default
        ``Scene.prt.render_samples``, 2; 1 draws one sample a pixel, at its centre).

    Returns
    -------
    (height, width, 4) ndarray of float32
        Linear RGB radiance times ``2 ** exposure`` and coverage alpha (1 where a background is
        drawn), row 0 at the top.
    """
    scene = bpy.context.scene
    camera = _camera(scene, camera)
    if objects is None:
        chosen = [o for o in scene.objects if o.type == "MESH" and o.prt.is_baked and o.visible_get()]
    else:
        chosen = [_lookup(bpy.data.objects, o, "object") for o in objects]
        for obj in chosen:
            if not obj.prt.is_baked:
                raise ValueError(f"object {obj.name!r} has no PRT bake")
    gpu_context.ensure_gpu_context()
    pixels = render_frame(
        scene,
        bpy.context.evaluated_depsgraph_get(),
        chosen,
        camera,
        width,
        height,
        rotation=rotation,
        environment=environment,
        exposure=exposure,
        background=background,
        samples=samples,
    )
    if path:
        gpu_render.write_view_transformed(pixels, _output_path(path), scene)
    return pixels


#: :func:`render`'s image for resolved objects and camera, in a GPU context that exists (the
#: render engine calls it from F12 with the render's depsgraph):
#: ``render_frame(scene, depsgraph, objects, camera, width, height, *, rotation=0.0,
#: environment=None, exposure=None, background=None, samples=None)``.
render_frame = gpu_render.render_baked
