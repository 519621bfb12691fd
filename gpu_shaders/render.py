"""Offscreen drawing through the add-on's shaders, read back as numpy arrays.

Renders of baked objects (:func:`render_baked`: ``api.render`` and F12) draw through the same
loop as the viewport (:func:`.frame.draw`). The clay preview (``api.render_preview``): preview
meshes from the bridge become GPU batches (:func:`mesh_draws`), per-frame parameters go into
one uniform buffer, and :func:`render_offscreen` draws into a float framebuffer and reads it
back (:mod:`.offscreen`). Also the camera matrix and the writers of PNG files.
"""

from __future__ import annotations

import dataclasses

import bpy
import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ..bridge import drawing
from . import background as gpu_background
from . import display, frame, offscreen, prt_draw, shaders, shadows

__all__ = [
    "render_baked",
    "MeshDraw",
    "mesh_draws",
    "clay_params",
    "render_offscreen",
    "camera_view_projection",
    "camera_eye",
    "linear_to_srgb",
    "write_png",
    "write_view_transformed",
]


@dataclasses.dataclass
class MeshDraw:
    """One object (or instance) to draw: a batch and its matrices (row-major 4x4)."""

    name: str
    batch: gpu.types.GPUBatch
    model: np.ndarray
    normal_matrix: np.ndarray
    n_vertices: int


def mesh_draws(meshes) -> list[MeshDraw]:
    """Clay-shader batches for preview meshes (``bridge.scene.preview_meshes``: per-corner
    ``pos``, ``nor``, ``color`` arrays and matrices); instances sharing arrays share a batch."""
    shader = shaders.get("clay")
    batches: dict[int, gpu.types.GPUBatch] = {}
    draws = []
    for mesh in meshes:
        key = id(mesh.arrays)
        if key not in batches:
            batches[key] = batch_for_shader(shader, "TRIS", mesh.arrays)
        draws.append(
            MeshDraw(mesh.name, batches[key], mesh.model, mesh.normal_matrix, len(mesh.arrays["pos"]))
        )
    return draws


def _matrix(m) -> np.ndarray:
    return np.array(m, dtype=np.float32).reshape(4, 4)


def camera_view_projection(depsgraph, camera, width: int, height: int) -> np.ndarray:
    """World-to-clip matrix (4x4 float32, row-major as in mathutils) of a camera object."""
    cam_eval = camera.evaluated_get(depsgraph)
    projection = cam_eval.calc_matrix_camera(depsgraph, x=width, y=height, scale_x=1.0, scale_y=1.0)
    return _matrix(projection @ cam_eval.matrix_world.inverted())


def camera_eye(depsgraph, camera) -> tuple:
    """The ``eye`` of the PRT lighting block for a camera: its position ``(x, y, z, 1)``, or for an
    orthographic camera the direction towards it ``(x, y, z, 0)`` (world space)."""
    cam_eval = camera.evaluated_get(depsgraph)
    m = cam_eval.matrix_world
    if cam_eval.data.type == "ORTHO":
        axis = m.to_3x3().col[2].normalized()  # the camera looks along its -Z
        return (axis.x, axis.y, axis.z, 0.0)
    return (m.translation.x, m.translation.y, m.translation.z, 1.0)


def clay_params(
    view_projection: np.ndarray,
    *,
    light_direction=(0.4, -0.55, 0.73),
    light_color=(0.7, 0.7, 0.7),
    ambient: float = 0.15,
    exposure: float = 0.0,
) -> np.ndarray:
    """Pack the clay shader's ``PRTViewParams`` uniform block (std140) as float32.

    Parameters
    ----------
    view_projection : (4, 4) array_like
        World-to-clip matrix, row-major (``mathutils`` order); stored column-major for GLSL.
    light_direction : (3,) array_like
        Direction towards the key light, world space (normalised here).
    light_color : (3,) array_like
        Linear RGB scale of the key light.
    ambient : float
        Constant term added to the Lambert factor.
    exposure : float
        Stops; the output is multiplied by ``2 ** exposure``.

    Returns
    -------
    (CLAY_PARAMS_FLOATS,) ndarray of float32
    """
    direction = np.asarray(light_direction, dtype=np.float64)
    norm = np.linalg.norm(direction)
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"light_direction must be a non-zero finite vector, got {light_direction!r}")
    data = np.zeros(shaders.CLAY_PARAMS_FLOATS, dtype=np.float32)
    data[0:16] = np.asarray(view_projection, dtype=np.float32).reshape(4, 4).T.ravel()
    data[16:19] = direction / norm
    data[20:23] = light_color
    data[23] = ambient
    data[24] = 2.0**exposure
    return data


def render_offscreen(
    width: int,
    height: int,
    draws: list[MeshDraw],
    params: np.ndarray,
    *,
    background=(0.0, 0.0, 0.0, 0.0),
) -> np.ndarray:
    """Draw with the clay shader into a float framebuffer and read it back.

    Parameters
    ----------
    width, height : int
        Framebuffer size in pixels (1 to 16384).
    draws : list of MeshDraw
    params : ndarray of float32
        Packed uniform block from :func:`clay_params`.
    background : 4-tuple of float
        Linear RGBA clear colour.

    Returns
    -------
    (height, width, 4) ndarray of float32
        Linear RGBA, row 0 at the top of the image.
    """
    width, height = offscreen.check_size(width, height)
    shader = shaders.get("clay")
    ubo = gpu.types.GPUUniformBuf(gpu.types.Buffer("FLOAT", len(params), params))

    def draw_all():
        shader.bind()
        shader.uniform_block("params", ubo)
        for draw in draws:
            shader.uniform_float("model", draw.model.T.ravel().tolist())
            shader.uniform_float("normal_matrix", draw.normal_matrix.T.ravel().tolist())
            draw.batch.draw(shader)

    return offscreen.render(width, height, draw_all, clear=background)[::-1].copy()


def render_baked(
    scene,
    depsgraph,
    objects,
    camera,
    width,
    height,
    *,
    rotation=0.0,
    environment=None,
    exposure=None,
    background=None,
    samples=None,
) -> np.ndarray:
    """Baked objects relit and drawn from ``camera``, offscreen, as the viewport draws them:
    ``(height, width, 4)`` float32 linear radiance and coverage alpha, row 0 at the top (see
    ``api.render``). Each pixel is the mean of ``samples`` x ``samples`` draws over it (default
    ``Scene.prt.render_samples``; fewer where the drawn size would pass the GPU's limit). Needs
    a GPU context."""
    width, height = offscreen.check_size(width, height)
    k = int(getattr(scene.prt, "render_samples", 1) if samples is None else samples)
    if k < 1:
        raise ValueError(f"samples must be 1 or more, got {samples!r}")
    k = max(1, min(k, offscreen.MAX_SIZE // max(width, height)))
    exposure = 0.0 if exposure is None else float(exposure)
    if background is None:  # Film > Transparent: nothing behind the objects, alpha 0 (as Cycles)
        background = "NONE" if scene.render.film_transparent else scene.prt.display_background
    if background not in gpu_background.MODES:
        raise ValueError(f"background must be one of {', '.join(gpu_background.MODES)}, got {background!r}")
    view_projection = camera_view_projection(depsgraph, camera, width, height)  # the aspect: k cancels
    eye = camera_eye(depsgraph, camera)

    def mesh_for(obj):
        return prt_draw.build(drawing.draw_data(obj, depsgraph)), drawing.object_frame(obj)

    def draw_all():
        frame.draw(
            scene,
            objects,
            view_projection,
            mesh_for=mesh_for,
            eye=eye,
            rotation=rotation,
            exposure=exposure,
            background=background,
            environment=environment,
        )

    try:
        pixels = offscreen.render(k * width, k * height, draw_all)[::-1]
    finally:
        shadows.forget()  # the render's batches go with it
    if k == 1:
        return pixels.copy()
    # the box filter over each pixel (alpha is coverage; radiance where nothing is drawn is 0)
    return pixels.reshape(height, k, width, k, 4).mean(axis=(1, 3), dtype=np.float64).astype(np.float32)


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) on linear values clipped to [0, 1]."""
    x = np.clip(np.nan_to_num(linear, nan=0.0), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def write_png(pixels: np.ndarray, path: str) -> None:
    """Write linear RGBA pixels (row 0 at the top) as an 8-bit sRGB PNG via Blender's image IO.

    The image datablock used for writing is removed again.
    """
    height, width = pixels.shape[:2]
    encoded = np.empty((height, width, 4), dtype=np.float32)
    encoded[..., :3] = linear_to_srgb(pixels[..., :3])
    encoded[..., 3] = np.clip(pixels[..., 3], 0.0, 1.0) if pixels.shape[2] == 4 else 1.0
    image = bpy.data.images.new("PRT write_png", width, height, alpha=True, float_buffer=False)
    try:
        image.pixels.foreach_set(encoded[::-1].ravel())  # Blender stores rows bottom-up
        image.filepath_raw = path
        image.file_format = "PNG"
        image.save()
    finally:
        bpy.data.images.remove(image)


def write_view_transformed(pixels: np.ndarray, path: str, scene, *, depth: str = "8") -> None:
    """Write linear RGBA pixels (row 0 at the top) as an 8-bit (or ``depth="16"``) PNG through ``scene``'s colour
    management: its view transform (Standard, AgX, Filmic, ...), look, exposure, gamma and display
    device, exactly as Blender saves a render of that scene (``Image.save_render``).
    """
    height, width = pixels.shape[:2]
    image = bpy.data.images.new("PRT write", width, height, alpha=True, float_buffer=True)
    settings = scene.render.image_settings
    saved = (settings.file_format, settings.color_mode, settings.color_depth)
    try:
        image.colorspace_settings.name = display.linear_colorspace()
        rgba = np.ones((height, width, 4), dtype=np.float32)
        rgba[..., : pixels.shape[2]] = np.nan_to_num(pixels, nan=0.0)
        image.pixels.foreach_set(rgba[::-1].ravel())  # Blender stores rows bottom-up
        settings.file_format = "PNG"
        settings.color_mode = "RGBA"
        settings.color_depth = depth
        image.save_render(path, scene=scene)
    finally:
        settings.file_format, settings.color_mode, settings.color_depth = saved
        bpy.data.images.remove(image)
